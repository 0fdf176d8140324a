#!/usr/bin/env bash
# Regenerates the [F7] section of docs/RESULTS.md: `make fault-test` (rtexpo fault, every
# scenario on a short supervised training run of ball balancing with the embedded config and
# the default demos and checkpoint). Run it with nothing else on the machine: the latency
# columns are times.
# Usage:
#   scripts/results-f7.sh [STEPS] [EVAL]   every scenario on the clock (F7-FAULT): env steps
#                                          per scenario (default 600: 20 s at 30 Hz) and
#                                          final-evaluation episodes (default 5)
#   scripts/results-f7.sh chunk-delay [STEPS] [EVAL]
#                                          the kills and bad inputs on the chunk-delay
#                                          timeline, where the actor waits for the learner's
#                                          update calls at episode ends, so a learner kill
#                                          lands inside a 5-10 s call (F7-FAULT-CD; default
#                                          1000 steps, 5 episodes)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release
DIR=runs/ball_balance
RESULTS=docs/RESULTS.md
OUT=$(mktemp)
if [ "${1:-}" = chunk-delay ]; then
  MODE=chunk-delay; shift
  STEPS=${1:-1000}; EVAL=${2:-5}
  SECTION=F7-FAULT-CD; FOLDER=$DIR/fault-cd
  EXTRA="--latency chunk-delay --scenario fault-free,kill-server,kill-learner,kill-actor,corrupt-weights,nan-observation"
  TITLE="### [F7] The kills and bad inputs on the chunk-delay timeline"
  WHAT="the chunk-delay timeline (d = 5, C = 8: the actor waits for the learner's update calls at every episode end, so the learner kill lands inside a call)"
  AGAIN="chunk-delay $STEPS $EVAL"
else
  MODE=clock
  STEPS=${1:-600}; EVAL=${2:-5}
  SECTION=F7-FAULT; FOLDER=$DIR/fault
  EXTRA=""
  TITLE="## [F7] Faults: \`rtexpo fault\` (the fault-injection latency tests)"
  WHAT="30 Hz wall clock with 100 ms injected unless the row says otherwise"
  AGAIN="$STEPS $EVAL"
fi
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo " (with uncommitted changes)" || true)
cpu=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')
stamp="Commit \`$commit\`$dirty, $(date -u +%Y-%m-%d), $(nproc) cores ($cpu)."
make pretrain >/dev/null
start=$(date +%s)
# shellcheck disable=SC2086
table=$($BIN/rtexpo fault --checkpoint $DIR/pretrained.ckpt --demos $DIR/demos.mcap $EXTRA \
  --env-steps "$STEPS" --final-eval-episodes "$EVAL" --out "$FOLDER" 2>"$FOLDER.stderr")
took=$(( $(date +%s) - start ))
{
  echo "$TITLE"
  echo
  echo "$stamp Regenerate with \`scripts/results-f7.sh $AGAIN\`; nothing else running; all"
  echo "scenarios took $took s. Each row is one supervised \`rtexpo train\` run of ball balancing"
  echo "(embedded config, learner seed 0, one actor, $STEPS env steps, then $EVAL evaluation"
  echo "episodes on evaluation seeds 1000000..), $WHAT. A fault strikes 300 ms after the third episode end (a learner"
  echo "kill also waits for its first update call). \`sent / stored / lost / dup\`: transitions"
  echo "the actor incarnations published against the learner's replay log read back from"
  echo "disk. Success is over $EVAL episodes: it says the run went on, not how well it learned."
  echo
  echo '```'
  echo "\$ rtexpo fault --checkpoint $DIR/pretrained.ckpt --demos $DIR/demos.mcap $EXTRA --env-steps $STEPS --final-eval-episodes $EVAL" | tr -s ' '
  echo '```'
  echo "$table"
} > "$OUT"
python3 scripts/replace-section.py "$RESULTS" "$SECTION" "$OUT"
echo "$SECTION written ($took s, $MODE)"
