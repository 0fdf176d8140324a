#!/usr/bin/env bash
# Regenerates the [F7] section of docs/RESULTS.md: `make fault-test` (rtexpo fault, every
# scenario on a short supervised training run of ball balancing with the embedded config and
# the default demos and checkpoint). Run it with nothing else on the machine: the latency
# columns are times.
# Usage:
#   scripts/results-f7.sh [STEPS] [EVAL]   env steps per scenario (default 600: 20 s on the
#                                          clock) and final-evaluation episodes (default 5)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release
DIR=runs/ball_balance
RESULTS=docs/RESULTS.md
OUT=$(mktemp)
STEPS=${1:-600}
EVAL=${2:-5}
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no | grep -q . && echo " (with uncommitted changes)" || true)
cpu=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')
stamp="Commit \`$commit\`$dirty, $(date -u +%Y-%m-%d), $(nproc) cores ($cpu)."
make pretrain >/dev/null
start=$(date +%s)
table=$($BIN/rtexpo fault --checkpoint $DIR/pretrained.ckpt --demos $DIR/demos.mcap \
  --env-steps "$STEPS" --final-eval-episodes "$EVAL" --out $DIR/fault 2>$DIR/fault.stderr)
took=$(( $(date +%s) - start ))
{
  echo "## [F7] Faults: \`rtexpo fault\` (the fault-injection latency tests)"
  echo
  echo "$stamp Regenerate with \`scripts/results-f7.sh $STEPS $EVAL\` (\`make fault-test"
  echo "FAULT_STEPS=$STEPS\` with $EVAL final-evaluation episodes); nothing else running; all"
  echo "scenarios took $took s. Each row is one supervised \`rtexpo train\` run of ball balancing"
  echo "(embedded config, learner seed 0, one actor, $STEPS env steps, then $EVAL evaluation"
  echo "episodes on evaluation seeds 1000000..), 30 Hz wall clock with 100 ms injected unless"
  echo "the row says otherwise. A fault strikes 300 ms after the third episode end (a learner"
  echo "kill also waits for its first update call). \`sent / stored / lost / dup\`: transitions"
  echo "the actor incarnations published against the learner's replay log read back from"
  echo "disk. Success is over $EVAL episodes: it says the run went on, not how well it learned."
  echo
  echo '```'
  echo "\$ rtexpo fault --checkpoint $DIR/pretrained.ckpt --demos $DIR/demos.mcap --env-steps $STEPS --final-eval-episodes $EVAL"
  echo '```'
  echo "$table"
} > "$OUT"
python3 scripts/replace-section.py "$RESULTS" F7-FAULT "$OUT"
echo "F7-FAULT written ($took s)"
