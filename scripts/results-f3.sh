#!/usr/bin/env bash
# Regenerates the [F3] sections of docs/RESULTS.md (the 10 Kinetix levels) from commands run here.
# Usage:
#   scripts/results-f3.sh demonstrator [LEVELS...]  the planner demonstrator, 100 episodes a level
#                                                 (rtexpo rollout --policy demo --json)
#   scripts/results-f3.sh data [LEVELS...]          demos + pretrained checkpoint per level
#                                                 (what make demos pretrain TASK=kinetix/L runs),
#                                                 timed
#   scripts/results-f3.sh pretrain [LEVELS...]      the checkpoint only, from the existing demos
#   scripts/results-f3.sh pipeline [LEVELS...]      data (or F3_STEP=pretrain: the checkpoint
#                                                 only), and eval of each level as soon as its
#                                                 checkpoint exists (two jobs at a time)
#   scripts/results-f3.sh eval [LEVELS...]          the pretrained policy: d = 0 naive; d = 4 naive,
#                                                 rtc-guided, rtc-prefix (C = 4), 100 episodes a cell
#   scripts/results-f3.sh render                    renders the table from runs/f3/
#   scripts/results-f3.sh filmstrips [LEVELS...]    docs/kinetix/<level>.png (pretrained if present)
#
# The binary is built once and copied to runs/f3/bin-<commit>/, so long runs are not affected by
# later edits of the tree (and every figure names the commit that made it).
set -euo pipefail
cd "$(dirname "$0")/.."
RESULTS=docs/RESULTS.md
LEVELS_ALL="car_launch cartpole_thrust catapult catcher_v3 h17_unicycle hard_lunar_lander mjc_half_cheetah trampoline chain_lander grasp_easy"
# Nested calls (pipeline) inherit the binary and commit of the outermost one.
if [ -z "${F3_BIN:-}" ]; then
  commit=$(git rev-parse --short HEAD)
  dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo "+dirty" || true)
  F3_COMMIT=$commit$dirty
  F3_BIN=runs/f3/bin-$F3_COMMIT/rtexpo
  if [ ! -x "$F3_BIN" ]; then
    make build >/dev/null
    mkdir -p "$(dirname "$F3_BIN")"
    cp target/release/rtexpo "$F3_BIN.tmp" && mv "$F3_BIN.tmp" "$F3_BIN"
  fi
  export F3_BIN F3_COMMIT
fi
BIN=$F3_BIN
commit=$F3_COMMIT
dirty=""
cmd=${1:-render}
shift || true
levels=${*:-$LEVELS_ALL}
mkdir -p runs/f3/demonstrator runs/f3/data runs/f3/eval

render() {
  out=$(mktemp)
  python3 scripts/render-f3.py runs/f3 > "$out"
  python3 scripts/replace-section.py "$RESULTS" F3-KINETIX "$out"
}

case "$cmd" in
  demonstrator)
    for l in $levels; do
      $BIN rollout --task kinetix/"$l" --policy demo --episodes 100 --seed 0 --json \
        > runs/f3/demonstrator/"$l".json 2>/dev/null
      echo "$commit$dirty" > runs/f3/demonstrator/"$l".commit
      cat runs/f3/demonstrator/"$l".json
    done
    render
    ;;
  data)
    for l in $levels; do
      dir=runs/kinetix/"$l"
      mkdir -p "$dir"
      start=$(date +%s)
      # The commands of `make demos pretrain TASK=kinetix/$l`, with the frozen binary.
      $BIN demos --task kinetix/"$l" --out "$dir"/demos.mcap > runs/f3/data/"$l".demos.log 2>&1
      mid=$(date +%s)
      $BIN pretrain --task kinetix/"$l" --demos "$dir"/demos.mcap --out "$dir"/pretrained.ckpt \
        > runs/f3/data/"$l".pretrain.log 2>&1
      end=$(date +%s)
      echo "{\"level\": \"$l\", \"demos_s\": $((mid - start)), \"pretrain_s\": $((end - mid)), \"commit\": \"$commit$dirty\"}" \
        > runs/f3/data/"$l".json
      cat runs/f3/data/"$l".json
    done
    render
    ;;
  pretrain)
    # Only the checkpoint, from the level's existing demos (after a change of the BC settings).
    for l in $levels; do
      dir=runs/kinetix/"$l"
      start=$(date +%s)
      $BIN pretrain --task kinetix/"$l" --demos "$dir"/demos.mcap --out "$dir"/pretrained.ckpt \
        > runs/f3/data/"$l".pretrain.log 2>&1
      end=$(date +%s)
      python3 - "$l" $((end - start)) "$commit$dirty" <<'PY'
import json, sys
level, secs, commit = sys.argv[1], int(sys.argv[2]), sys.argv[3]
path = f"runs/f3/data/{level}.json"
d = json.load(open(path))
d.update({"pretrain_s": secs, "pretrain_commit": commit})
json.dump(d, open(path, "w"))
print(json.dumps(d))
PY
    done
    render
    ;;
  eval)
    for l in $levels; do
      ckpt=runs/kinetix/"$l"/pretrained.ckpt
      {
        $BIN eval --task kinetix/"$l" --checkpoint "$ckpt" --delay 0 --exec-horizon 4 \
          --mode naive --episodes 100 --json 2>/dev/null
        $BIN eval --task kinetix/"$l" --checkpoint "$ckpt" --delay 4 --exec-horizon 4 \
          --mode naive,rtc-guided,rtc-prefix --episodes 100 --json 2>/dev/null
      } > runs/f3/eval/"$l".jsonl
      echo "$commit$dirty" > runs/f3/eval/"$l".commit
      cat runs/f3/eval/"$l".jsonl
    done
    render
    ;;
  pipeline)
    # Evaluate level k while level k+1 pretrains.
    prev=""
    for l in $levels; do
      "$0" "${F3_STEP:-data}" "$l"
      [ -n "$prev" ] && wait "$prev"
      "$0" eval "$l" & prev=$!
    done
    [ -n "$prev" ] && wait "$prev"
    render
    ;;
  render) render ;;
  filmstrips)
    mkdir -p docs/kinetix
    for l in $levels; do
      ckpt=runs/kinetix/"$l"/pretrained.ckpt
      extra=()
      [ -f "$ckpt" ] && extra=(--checkpoint "$ckpt")
      $BIN render --task kinetix/"$l" "${extra[@]}" --out docs/kinetix/"$l".png
    done
    ;;
  *) echo "unknown subcommand '$cmd'" >&2; exit 2 ;;
esac
