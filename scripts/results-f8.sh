#!/usr/bin/env bash
# Regenerates the [F8] scaling section of docs/RESULTS.md: `rtexpo bench scale` (real training
# runs of ball balancing with 1..16 actors sharing one inference server, the paper-size and a
# small base policy, on the chunk-delay timeline and on the 30 Hz clock). Run it with nothing
# else on the machine: the columns are rates and times.
# Usage: scripts/results-f8.sh [SECONDS] [ACTORS]   about SECONDS of collection per run
#                                                   (default 20), actor counts (1,2,4,8,16)
#        scripts/results-f8.sh report [SECONDS] [ACTORS]
#                                                   the section again from the runs in
#                                                   results/scale (nothing is run)
set -euo pipefail
cd "$(dirname "$0")/.."
REPORT=
if [ "${1:-}" = report ]; then REPORT=--report-only; shift; fi
BIN=target/release
DIR=runs/ball_balance
RESULTS=docs/RESULTS.md
SECONDS_PER_RUN=${1:-20}
ACTORS=${2:-1,2,4,8,16}
OUT=$(mktemp)
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no | grep -q . && echo " (with uncommitted changes)" || true)
cpu=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')
stamp="Commit \`$commit\`$dirty, $(date -u +%Y-%m-%d), $(nproc) cores ($cpu)."
make pretrain >/dev/null
mkdir -p results/scale
start=$(date +%s)
cmd="rtexpo bench scale --actors $ACTORS --models paper,small --latency chunk-delay,wall-clock --seconds $SECONDS_PER_RUN --data $DIR --out results/scale"
if [ -n "$REPORT" ]; then
  # shellcheck disable=SC2086
  table=$($BIN/$cmd $REPORT 2>>results/scale/stderr)
  ran=$(cat results/scale/ran-on)
else
  # shellcheck disable=SC2086
  table=$($BIN/$cmd 2>results/scale/stderr)
  ran="$stamp All runs took $(( $(date +%s) - start )) s."
  echo "$ran" > results/scale/ran-on
fi
{
  echo "## [F8] Scale-out: \`rtexpo bench scale\`"
  echo
  echo "Runs: $ran Tables printed at commit \`$commit\`$dirty. Regenerate with"
  echo "\`scripts/results-f8.sh $SECONDS_PER_RUN $ACTORS\` (nothing else running; \`report\` first re-prints these runs). Each row is one \`rtexpo train\` run of Real-Time EXPO-FT on"
  echo "ball balancing (learner seed 0, actors on training seeds 2000000 + 1000000 i.., N = 32"
  echo "candidates, d = 5, C = 8, 10 Euler steps), about $SECONDS_PER_RUN s of collection, the learner training"
  echo "beside it at idle priority without gating the actors (\`rl.sync_slack\` unbounded), one"
  echo "inference server. \`paper\`: the task config's MLP-mixer (256/512/64, 4 blocks, its"
  echo "pretrained checkpoint); \`small\`: channels 32/64/16, 2 blocks (pretrained on the same"
  echo "demonstrations). FLOP bound: the env steps/s the server's forward passes allow at the"
  echo "GFLOP/s they reached in the run (C env steps per request); RTT: the actors' chunk round"
  echo "trip (median of their p50s, worst p99); slack: d control periods (wall clock: the d the"
  echo "actors used); hold ticks: wall-clock ticks without a chunk; learner calls behind: update"
  echo "calls due by the stored transitions but not run when collection ended."
  echo
  echo '```'
  echo "\$ $cmd"
  echo '```'
  echo "$table"
} > "$OUT"
python3 scripts/replace-section.py "$RESULTS" F8-SCALE "$OUT"
echo "F8-SCALE written"
