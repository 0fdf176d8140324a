#!/usr/bin/env bash
# Regenerates the F11-TASKS section of docs/RESULTS.md: the simulated robot tasks' scripted
# demonstrators at d = 0 and at the task's delay, and their pretrained base policies under the
# chunk-delay condition. Every stage skips what it already made.
# Usage:
#   scripts/results-f11.sh demonstrator [TASKS...]  rtexpo rollout --policy demo, 100 episodes,
#                                                 obs delay 0 and the config's d
#   scripts/results-f11.sh base [TASKS...]          demos + pretraining (make demos pretrain),
#                                                 then rtexpo eval at d = 0 and the config's d,
#                                                 naive, rtc-guided, rtc-prefix, 100 episodes
#   scripts/results-f11.sh learn [TASKS...]         rtexpo train (Real-Time EXPO-FT, chunk-delay,
#                                                 the task's config and budget) on the base
#                                                 stage's checkpoint and demos, seeds F11_SEEDS
#                                                 (default 0 1 2); an interrupted run resumes
#   scripts/results-f11.sh wallclock [TASKS...]     the same, seed 0, on the 30 Hz wall clock with
#                                                 100 ms injected latency, the learner beside
#   scripts/results-f11.sh probe TASK NAME KEY=VALUE...
#                                                 learn's seed 0 with the task's config changed in
#                                                 the values given (VALUE as TOML: "x" for a string)
#   scripts/results-f11.sh render
set -euo pipefail
cd "$(dirname "$0")/.."
RESULTS=docs/RESULTS.md
TASKS_ALL="ball_balance soccer_kick object_passing dynamic_picking"
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo "+dirty" || true)
commit=${F11_COMMIT:-$commit$dirty}
# The binaries of this commit, frozen (rtexpo train starts its siblings from the same folder);
# F11_BIN/F11_COMMIT reuse binaries frozen before (a sequence of stages across doc commits).
BIN=${F11_BIN:-runs/f11/bin-$commit/rtexpo}
if [ ! -x "$BIN" ]; then
  flock /work/cpu.lock make build >/dev/null 2>&1 || make build >/dev/null
  mkdir -p "$(dirname "$BIN")"
  for b in rtexpo-learner rtexpo-actor rtexpo-inference-server rtexpo; do
    cp target/release/$b "$(dirname "$BIN")/$b.tmp" && mv "$(dirname "$BIN")/$b.tmp" "$(dirname "$BIN")/$b"
  done
fi
cmd=${1:-render}
shift || true
args=("$@")
tasks=${*:-$TASKS_ALL}
mkdir -p runs/f11/demonstrator runs/f11/base

# The task's deployment delay d from its embedded config.
delay_of() { sed -n 's/^delay *= *\([0-9]*\).*/\1/p' deploy/config/"$1".toml | head -1; }

render() {
  for section in tasks learn wallclock probe; do
    out=$(mktemp)
    python3 scripts/render-f11.py runs/f11 "$section" > "$out"
    [ -s "$out" ] && python3 scripts/replace-section.py "$RESULTS" "F11-${section^^}" "$out"
    rm -f "$out"
  done
}

# rtexpo train on TASK's base checkpoint and demos into OUT (resumed if it was interrupted):
# its summary line goes to OUT.json, the commit to OUT.commit.
train() {
  local t=$1 out=$2
  shift 2
  [ -s "$out.json" ] && return 0
  local base=runs/f11/base/$t resume=()
  [ -f "$base/pretrained.ckpt" ] || { echo "$t: run the base stage first" >&2; return 1; }
  [ -d "$out" ] && resume=(--resume)
  mkdir -p "$(dirname "$out")"
  $BIN train --task "$t" --checkpoint "$base/pretrained.ckpt" --demos "$base/demos.mcap" \
    --out "$out" --json "${resume[@]}" "$@" > "$out.json.tmp" 2> "$out.log"
  mv "$out.json.tmp" "$out.json"
  echo "$commit" > "$out.commit"
}

case "$cmd" in
  demonstrator)
    for t in $tasks; do
      [ -f deploy/config/"$t".toml ] || { echo "no task $t yet" >&2; continue; }
      out=runs/f11/demonstrator/$t.jsonl
      [ -s "$out" ] && continue
      for d in 0 "$(delay_of "$t")"; do
        $BIN rollout --task "$t" --policy demo --obs-delay "$d" --episodes 100 --seed 0 --json 2>/dev/null
      done > "$out.tmp"
      mv "$out.tmp" "$out"
      echo "$commit" > runs/f11/demonstrator/"$t".commit
      cat "$out"
    done
    render
    ;;
  base)
    for t in $tasks; do
      [ -f deploy/config/"$t".toml ] || { echo "no task $t yet" >&2; continue; }
      dir=runs/f11/base/$t
      mkdir -p "$dir"
      [ -f "$dir"/demos.mcap ] || $BIN demos --task "$t" --out "$dir"/demos.mcap > "$dir"/demos.log 2>&1
      [ -f "$dir"/pretrained.ckpt ] ||
        $BIN pretrain --task "$t" --demos "$dir"/demos.mcap --out "$dir"/pretrained.ckpt --resume \
          > "$dir"/pretrain.log 2>&1
      out=$dir/eval.jsonl
      if [ ! -s "$out" ]; then
        $BIN eval --task "$t" --checkpoint "$dir"/pretrained.ckpt --delay 0,config \
          --mode naive,rtc-guided,rtc-prefix --episodes 100 --json 2>/dev/null > "$out.tmp"
        mv "$out.tmp" "$out"
        echo "$commit" > "$dir"/commit
      fi
      cat "$out"
    done
    render
    ;;
  learn)
    for t in $tasks; do
      for seed in ${F11_SEEDS:-0 1 2}; do
        train "$t" runs/f11/learn/$t/seed$seed --seed "$seed"
      done
    done
    render
    ;;
  wallclock)
    for t in $tasks; do
      train "$t" runs/f11/wallclock/$t --seed 0 --latency wall-clock --inject-latency-ms 100
    done
    render
    ;;
  probe)
    t=${args[0]:?probe TASK NAME KEY=VALUE...} name=${args[1]:?probe TASK NAME KEY=VALUE...}
    out=runs/f11/probe/$t-$name
    mkdir -p runs/f11/probe
    cp deploy/config/"$t".toml "$out.toml"
    for kv in "${args[@]:2}"; do
      key=${kv%%=*} value=${kv#*=}
      sed -i "s|^$key = .*|$key = $value|" "$out.toml"
      grep -qF "$key = $value" "$out.toml" || { echo "no '$key = ' line in $t's config" >&2; exit 1; }
    done
    echo "${args[*]:2}" > "$out.what"
    train "$t" "$out" --seed 0 --config "$out.toml"
    render
    ;;
  render) render ;;
  *) echo "unknown subcommand '$cmd'" >&2; exit 2 ;;
esac
