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
#        scripts/results-f8.sh bridge [ENV_STEPS]   F8-BRIDGE (paper: ENV_STEPS, default 2000; small: ten times): `rtexpo bench bridge --netns`
#                                                   (as root) with both model sizes, after
#                                                   the scale runs made the small one
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${1:-}" = bridge ]; then
  STEPS=${2:-2000}
  OUT=$(mktemp)
  commit=$(git rev-parse --short HEAD)
  dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo " (with uncommitted changes)" || true)
  cpu=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')
  {
    echo "## [F8] Two hosts over the bridge: \`rtexpo bench bridge --netns\`"
    echo
    echo "Commit \`$commit\`$dirty, $(date -u +%Y-%m-%d), $(nproc) cores ($cpu). Regenerate with"
    echo "\`scripts/results-f8.sh bridge $STEPS\` (as root, nothing else running). Each table is one"
    echo "\`rtexpo bench bridge\`: the same short \`rtexpo train\` run of Real-Time EXPO-FT on ball"
    echo "balancing (2 actors on the chunk-delay timeline, learner seed 0, the"
    echo "learner training beside them without gating the actors) once on one host (\`local\`) and"
    echo "once split over two network namespaces joined by a veth pair (\`bridged\`: learner,"
    echo "inference server and a bridge in one; a bridge and the actors in the other; Zenoh over"
    echo "TCP between them). Stored / sent: transition records (one per env step) the learner"
    echo "stored, each once, against those the actors published; resent: sent again because no"
    echo "acknowledgement covered them (the learner, at idle priority beside actors that keep both"
    echo "cores busy, lets its stream buffer overwrite; the actors resend until all are stored)."
    echo "Transitions/s: transitions the learner stored per second of the actors'"
    echo "collection; RTT: the actors' chunk round trip (median of their p50s, worst p99), and the"
    echo "same less the server's model time."
    for model in small paper; do
      if [ $model = small ]; then
        args="--config results/scale/ball_balance-small.toml --checkpoint results/scale/small-pretrained.ckpt"
        steps=$((STEPS * 10))
      else
        args="--config results/scale/ball_balance-paper.toml --checkpoint runs/ball_balance/pretrained.ckpt"
        steps=$STEPS
      fi
      cmd="rtexpo bench bridge $args --demos runs/ball_balance/demos.mcap --actors 2 --env-steps $steps --netns"
      echo
      echo "\`$model\` base policy, $steps env steps in all:"
      echo
      echo '```'
      echo "\$ $cmd"
      echo '```'
      # shellcheck disable=SC2086
      target/release/$cmd 2>>/tmp/rtexpo-bench-bridge.stderr | grep '^|'
    done
  } > "$OUT"
  python3 scripts/replace-section.py docs/RESULTS.md F8-BRIDGE "$OUT"
  echo "F8-BRIDGE written"
  exit 0
fi
REPORT=
if [ "${1:-}" = report ]; then REPORT=--report-only; shift; fi
BIN=target/release
DIR=runs/ball_balance
RESULTS=docs/RESULTS.md
SECONDS_PER_RUN=${1:-20}
ACTORS=${2:-1,2,4,8,16}
OUT=$(mktemp)
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo " (with uncommitted changes)" || true)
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
  echo "GFLOP/s they reached in the run (C env steps per request); of bound: env steps/s over it"
  echo "(wall clock: the ticks that did not hold, since the 30 Hz clock steps on without a chunk);"
  echo "RTT: the actors' chunk round"
  echo "trip (median of their p50s, worst p99); slack: d control periods (wall clock: the d the"
  echo "actors used; a wall-clock actor sees an answer at a tick, so an RTT equal to the slack"
  echo "is in time); late: answers the server sent past their deadline; hold ticks: wall-clock"
  echo "ticks without a chunk; learner calls behind: update"
  echo "calls due by the stored transitions but not run when collection ended; cores: CPU"
  echo "seconds per second of collection the actors (together), the server and the learner used"
  echo "(of the machine's $(nproc)). In the last table, \"the cores allow\" is the 8-actor / 1-actor"
  echo "ratio this machine can give at the CPU per env step of one actor: its cores over those"
  echo "the 1-actor run's actors and server kept busy (batching can lower the server's part of"
  echo "it, nothing else)."
  echo
  echo '```'
  echo "\$ $cmd"
  echo '```'
  echo "$table"
} > "$OUT"
python3 scripts/replace-section.py "$RESULTS" F8-SCALE "$OUT"
echo "F8-SCALE written"
