#!/usr/bin/env bash
# Regenerates the Kinetix base-policy sections of docs/RESULTS.md (F9-PROBE, F9-BASE) from
# commands run here. Every stage skips what it already made, so a stopped run goes on where it
# stopped (pretraining itself resumes from its saved state: `rtexpo pretrain --resume`).
# Usage:
#   scripts/results-f9.sh probe [LEVELS...]  how imitable the planner is (examples/labeller_probe,
#                                          F9_PROBE_EPISODES episodes a level, default 10)
#   scripts/results-f9.sh base [LEVELS...]   per level: planner demos -> BC -> F9_ROUNDS DAgger
#                                          rounds (default 0; each `rtexpo demos --relabel`, then
#                                          BC from the previous policy on all data), each round's
#                                          input policy evaluated at d = 0 (50 episodes); the last
#                                          one at d = 0 and at d = 4 in every mode (100 episodes a
#                                          cell)
#   scripts/results-f9.sh dagger [LEVELS...] the same with F9_ROUNDS (default 2) DAgger rounds, in
#                                          runs/f9/dagger/ (its demos and first policy those of
#                                          runs/f9/base/ when they exist)
#   scripts/results-f9.sh expert [LEVELS...] per level: a PPO expert (`rtexpo expert`, its
#                                          curriculum starting on the planner's successful demos,
#                                          F9_EXPERT_STEPS env steps at most)
#                                          -> F9_EXPERT_EPISODES (default 1000) expert demos (its
#                                          Gaussian sampled, as the benchmark records, with std
#                                          F9_EXPERT_SAMPLE_STD; `own`: the expert's; `mean`: its
#                                          mean action, unsampled)
#                                          -> BC (F9_STEPS steps)
#                                          -> d = 0 and d = 4 in every mode (100 episodes a cell),
#                                          in runs/f9/expert/. Each level's PPO budget, label std
#                                          and BC steps: deploy/config/kinetix-experts.toml (the
#                                          variables override it). A larger PPO budget goes on
#                                          from the saved state (what the old expert made kept in
#                                          ppo-N/); another pretraining budget goes on from the
#                                          saved state too (the old policy kept in bc-N/)
#   scripts/results-f9.sh delay-probe [LEVELS...] what delay costs a perfect clone of each
#                                          level's expert (examples/delay_probe, 100 episodes)
#   scripts/results-f9.sh inpaint-probe [LEVELS...] how closely each mode's chunks follow the
#                                          actions in flight (examples/inpaint_probe, 50 episodes)
#   scripts/results-f9.sh grid-data [LEVELS...] links the experts' demos and base policies where
#                                          `rtexpo bench learn` finds them (grids with
#                                          data = "runs/f9/grid-data")
#   scripts/results-f9.sh render           the tables from runs/f9/
# F9_PROPOSE=1 shows the planner the policy's chunk when relabelling (`--propose`).
# F9_STEPS overrides the config's pretraining steps (each round trains that many).
set -euo pipefail
cd "$(dirname "$0")/.."
RESULTS=docs/RESULTS.md
LEVELS_ALL="car_launch cartpole_thrust catapult catcher_v3 h17_unicycle hard_lunar_lander mjc_half_cheetah trampoline chain_lander grasp_easy"
if [ -z "${F9_BIN:-}" ]; then
  commit=$(git rev-parse --short HEAD)
  dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo "+dirty" || true)
  F9_COMMIT=$commit$dirty
  F9_BIN=runs/f9/bin-$F9_COMMIT
  if [ ! -x "$F9_BIN/rtexpo" ]; then
    flock /work/cpu.lock make build >/dev/null 2>&1 || make build >/dev/null
    cargo build --release -p rtexpo-tasks --example labeller_probe >/dev/null 2>&1
    cargo build --release -p rtexpo-expert --example expert_probe >/dev/null 2>&1
    mkdir -p "$F9_BIN"
    cp target/release/rtexpo "$F9_BIN/rtexpo.tmp" && mv "$F9_BIN/rtexpo.tmp" "$F9_BIN/rtexpo"
    cp target/release/examples/labeller_probe "$F9_BIN/labeller_probe"
    cp target/release/examples/expert_probe "$F9_BIN/expert_probe"
    cargo build --release -p rtexpo-expert --example delay_probe >/dev/null 2>&1
    cp target/release/examples/delay_probe "$F9_BIN/delay_probe"
    cargo build --release -p rtexpo-rollout --example inpaint_probe >/dev/null 2>&1
    cp target/release/examples/inpaint_probe "$F9_BIN/inpaint_probe"
  fi
  export F9_BIN F9_COMMIT
fi
BIN=$F9_BIN/rtexpo
commit=$F9_COMMIT
cmd=${1:-render}
shift || true
levels=${*:-$LEVELS_ALL}
case "$cmd" in
  dagger) rounds=${F9_ROUNDS:-2}; kind=dagger ;;
  *) rounds=${F9_ROUNDS:-0}; kind=base ;;
esac
steps=${F9_STEPS:+--steps $F9_STEPS}
propose=${F9_PROPOSE:+--propose}
mkdir -p runs/f9/probe runs/f9/base runs/f9/dagger runs/f9/expert

render() {
  for section in F9-PROBE F9-BASE F9-DAGGER F9-EXPERT F9-DELAY F9-PPO; do
    out=$(mktemp)
    python3 scripts/render-f9.py runs/f9 "$section" > "$out"
    python3 scripts/replace-section.py "$RESULTS" "$section" "$out"
  done
}

# level_setting LEVEL KEY: the level's value in deploy/config/kinetix-experts.toml, else [default]'s.
level_setting() {
  python3 -c 'import sys, tomllib
t = tomllib.load(open("deploy/config/kinetix-experts.toml", "rb"))
print(t.get(sys.argv[1], {}).get(sys.argv[2], t["default"][sys.argv[2]]))' "$1" "$2"
}

# probe_into OUT INPUT CMD...: OUT (a .txt) made by CMD, again when INPUT has changed since;
# the commit beside it in OUT's .commit.
probe_into() {
  local out=$1 input=$2
  shift 2
  [ -s "$out" ] && [ "$out" -nt "$input" ] && return 0
  "$@" > "$out.tmp"
  mv "$out.tmp" "$out"
  echo "$commit" > "${out%.txt}.commit"
  cat "$out"
}

# eval NAME CKPT DELAY MODES EPISODES: one JSON line per cell into runs/f9/base/L/eval-NAME.jsonl
evaluate() {
  local out=$dir/eval-$1.jsonl
  [ -s "$out" ] && return 0
  $BIN eval --task kinetix/"$l" --checkpoint "$2" --delay "$3" --exec-horizon 4 --mode "$4" \
    --episodes "$5" --json 2>/dev/null > "$out.tmp"
  mv "$out.tmp" "$out"
}

case "$cmd" in
  probe)
    for l in $levels; do
      out=runs/f9/probe/$l.txt
      [ -s "$out" ] && continue
      "$F9_BIN"/labeller_probe "$l" "${F9_PROBE_EPISODES:-10}" > "$out.tmp"
      mv "$out.tmp" "$out"
      echo "$commit" > runs/f9/probe/"$l".commit
      cat "$out"
    done
    render
    ;;
  base | dagger)
    for l in $levels; do
      dir=runs/f9/$kind/$l
      mkdir -p "$dir"
      if [ "$kind" = dagger ]; then
        for f in demos.mcap demos.log bc0.ckpt; do
          [ -f runs/f9/base/"$l"/$f ] && [ ! -f "$dir"/$f ] && cp runs/f9/base/"$l"/$f "$dir"/$f
        done
      fi
      task=(--task kinetix/"$l")
      [ -f "$dir"/demos.mcap ] ||
        $BIN demos "${task[@]}" --out "$dir"/demos.mcap > "$dir"/demos.log 2>&1
      [ -f "$dir"/bc0.ckpt ] ||
        $BIN pretrain "${task[@]}" --demos "$dir"/demos.mcap --out "$dir"/bc0.ckpt $steps --resume \
          > "$dir"/bc0.log 2>&1
      # Each round's policy at d = 0 (the last one's is the final table's).
      [ "$rounds" -gt 0 ] && evaluate bc0 "$dir"/bc0.ckpt 0 naive 50
      relabelled=()
      for r in $(seq 1 "$rounds"); do
        prev=$dir/bc$((r - 1)).ckpt
        [ -f "$dir"/relabel$r.mcap ] ||
          $BIN demos "${task[@]}" --relabel "$prev" $propose --seed $((1000 * r)) \
            --out "$dir"/relabel$r.mcap > "$dir"/relabel$r.log 2>&1
        relabelled+=(--relabelled "$dir"/relabel$r.mcap)
        [ -f "$dir"/bc$r.ckpt ] ||
          $BIN pretrain "${task[@]}" --demos "$dir"/demos.mcap "${relabelled[@]}" --init "$prev" \
            --out "$dir"/bc$r.ckpt $steps --resume > "$dir"/bc$r.log 2>&1
        [ "$r" -lt "$rounds" ] && evaluate bc$r "$dir"/bc$r.ckpt 0 naive 50
      done
      evaluate final-d0 "$dir"/bc"$rounds".ckpt 0 naive 100
      evaluate final-d4 "$dir"/bc"$rounds".ckpt 4 naive,rtc-guided,rtc-prefix 100
      echo "{\"rounds\": $rounds, \"propose\": ${F9_PROPOSE:-0}, \"steps\": \"${F9_STEPS:-config}\", \"commit\": \"$commit\"}" \
        > "$dir"/run.json
      cat "$dir"/eval-final-d0.jsonl "$dir"/eval-final-d4.jsonl
    done
    render
    ;;
  expert)
    for l in $levels; do
      dir=runs/f9/expert/$l
      mkdir -p "$dir"
      task=(--task kinetix/"$l")
      ppo_steps=${F9_EXPERT_STEPS:-$(level_setting "$l" ppo_env_steps)}
      sample_std=${F9_EXPERT_SAMPLE_STD:-$(level_setting "$l" label_std)}
      want=${F9_STEPS:-$(level_setting "$l" bc_steps)}
      steps=()
      [ "$want" = config ] || steps=(--steps "$want")
      planner=runs/f9/base/$l/demos.mcap
      if [ ! -f "$planner" ]; then
        planner=$dir/planner.mcap
        [ -f "$planner" ] || $BIN demos "${task[@]}" --out "$planner" > "$dir"/planner.log 2>&1
      fi
      # A larger PPO budget than the expert was trained to: what that expert made is kept in
      # ppo-STEPS/ (with a copy of its state) and training goes on from the state.
      if [ -f "$dir"/expert.json ] && [ "$ppo_steps" != config ]; then
        had=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['env_steps'])" "$dir"/expert.json)
        done_at_goal=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1])).get('stopped') == 'goal')" "$dir"/expert.json)
        if [ "$had" -lt "$ppo_steps" ] && [ "$done_at_goal" = False ]; then
          keep=$dir/ppo-$had
          mkdir -p "$keep"
          for f in "$dir"/{expert.json,demos.mcap,demos.log,demos.std,probe.txt,bc.ckpt,bc.ckpt.state,bc.log} \
            "$dir"/{eval-final-d0.jsonl,eval-final-d4.jsonl,run.json} "$dir"/bc-* "$dir"/sample-*; do
            [ -e "$f" ] && mv "$f" "$keep"/
          done
          cp "$dir"/expert.state "$dir"/progress.jsonl "$keep"/
        fi
      fi
      if [ ! -f "$dir"/expert.json ]; then
        budget=()
        [ "$ppo_steps" = config ] || budget=(--env-steps "$ppo_steps")
        $BIN expert "${task[@]}" --out "$dir" --starts "$planner" --resume --json \
          "${budget[@]}" > "$dir"/expert.json.tmp 2>> "$dir"/expert.log
        mv "$dir"/expert.json.tmp "$dir"/expert.json
      fi
      # Demonstrations sampled with another standard deviation than the ones made: those and
      # everything made from them are kept in sample-STD/.
      # (mean: the expert's mean action, no sampling); ones kept from an earlier switch come back.
      made=$(cat "$dir"/demos.std 2>/dev/null || echo own)
      if [ -f "$dir"/demos.mcap ] && [ "$made" != "$sample_std" ]; then
        mkdir -p "$dir"/sample-"$made"
        for f in "$dir"/{demos.mcap,demos.log,demos.std,probe.txt,bc.ckpt,bc.ckpt.state,bc.log} \
          "$dir"/{eval-final-d0.jsonl,eval-final-d4.jsonl,run.json} "$dir"/bc-*; do
          [ -e "$f" ] && mv "$f" "$dir"/sample-"$made"/
        done
        if [ -d "$dir"/sample-"$sample_std" ]; then
          mv "$dir"/sample-"$sample_std"/* "$dir"/
          rmdir "$dir"/sample-"$sample_std"
        fi
      fi
      std_arg=(--expert-sample)
      case "$sample_std" in
        own) ;;
        mean) std_arg=() ;;
        *) std_arg+=(--expert-sample-std "$sample_std") ;;
      esac
      if [ ! -f "$dir"/demos.mcap ]; then
        $BIN demos "${task[@]}" --expert "$dir"/expert.state "${std_arg[@]}" \
          --episodes "${F9_EXPERT_EPISODES:-1000}" --out "$dir"/demos.mcap > "$dir"/demos.log 2>&1
        echo "$sample_std" > "$dir"/demos.std
      fi
      if [ ! -s "$dir"/probe.txt ]; then
        case "$sample_std" in
          mean) echo "kinetix/$l: mean labels: two answers differ by 0.000 (fraction of range)" > "$dir"/probe.txt ;;
          own) "$F9_BIN"/expert_probe "$dir"/expert.state 10 > "$dir"/probe.txt ;;
          *) "$F9_BIN"/expert_probe "$dir"/expert.state 10 "$sample_std" > "$dir"/probe.txt ;;
        esac
      fi
      # Another pretraining budget than the one made: the finished one is kept in bc-STEPS/ and
      # pretraining goes on from its saved state.
      have=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['steps'])" "$dir"/run.json 2>/dev/null || echo none)
      if [ "$have" != none ] && [ "$have" != "$want" ]; then
        mkdir -p "$dir"/bc-"$have"
        mv "$dir"/bc.ckpt "$dir"/bc.log "$dir"/eval-final-d0.jsonl "$dir"/eval-final-d4.jsonl "$dir"/run.json "$dir"/bc-"$have"/
        cp "$dir"/bc.ckpt.state "$dir"/bc-"$have"/
      fi
      [ -f "$dir"/bc.ckpt ] ||
        $BIN pretrain "${task[@]}" --demos "$dir"/demos.mcap --out "$dir"/bc.ckpt "${steps[@]}" --resume \
          >> "$dir"/bc.log 2>&1
      evaluate final-d0 "$dir"/bc.ckpt 0 naive 100
      evaluate final-d4 "$dir"/bc.ckpt 4 naive,rtc-guided,rtc-prefix 100
      # The commit that made this policy and its evaluations (kept when they were made earlier).
      [ "$have" = "$want" ] ||
        echo "{\"rounds\": 0, \"steps\": \"$want\", \"commit\": \"$commit\"}" > "$dir"/run.json
      cat "$dir"/eval-final-d0.jsonl "$dir"/eval-final-d4.jsonl
    done
    render
    ;;
  delay-probe)
    # What delay costs a perfect clone of each level's expert (F9-DELAY).
    for l in $levels; do
      dir=runs/f9/expert/$l
      [ -f "$dir"/expert.json ] || continue
      probe_into "$dir"/delay-probe.txt "$dir"/expert.state \
        "$F9_BIN"/delay_probe "$dir"/expert.state "${F9_DELAY_EPISODES:-100}" 0 4
    done
    render
    ;;
  inpaint-probe)
    # How closely each mode's chunks follow the in-flight actions (F9-DELAY's second table).
    for l in $levels; do
      dir=runs/f9/expert/$l
      [ -f "$dir"/bc.ckpt ] || continue
      probe_into "$dir"/inpaint-probe.txt "$dir"/bc.ckpt \
        "$F9_BIN"/inpaint_probe kinetix/"$l" "$dir"/bc.ckpt "${F9_INPAINT_EPISODES:-50}" 4 4
    done
    render
    ;;
  grid-data)
    # `rtexpo bench learn` reads <data>/<task>/{demos.mcap,pretrained.ckpt}: the experts' ones.
    for l in $levels; do
      [ -f runs/f9/expert/"$l"/bc.ckpt ] || continue
      mkdir -p runs/f9/grid-data/kinetix/"$l"
      ln -sfn ../../../expert/"$l"/demos.mcap runs/f9/grid-data/kinetix/"$l"/demos.mcap
      ln -sfn ../../../expert/"$l"/bc.ckpt runs/f9/grid-data/kinetix/"$l"/pretrained.ckpt
    done
    ;;
  render) render ;;
  *) echo "unknown subcommand '$cmd'" >&2; exit 2 ;;
esac
