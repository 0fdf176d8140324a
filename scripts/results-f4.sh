#!/usr/bin/env bash
# Regenerates the README's "Inspecting runs" section from a real run: the three processes in
# wall-clock mode (ball balancing, 100 ms injected latency, d = 5) for SECS seconds (default 60),
# logged to runs/f4/, stopped with SIGINT; then `rtexpo inspect summary`, `latency` and
# `episodes` of those logs, and `rtexpo inspect plot` to docs/inspect.png.
# Usage: scripts/results-f4.sh [SECS]
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
BIN=target/release
DIR=runs/ball_balance
LOGS=runs/f4
make build >/dev/null
make pretrain >/dev/null
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo " (with uncommitted changes)" || true)
rm -rf "$LOGS"; mkdir -p "$LOGS"
load=$(cut -d' ' -f1 /proc/loadavg)
prefix="rtxf4$$_"; ns="f4$$"
common=(--namespace "$ns" --ipc-domain "$prefix")
$BIN/rtexpo-learner "${common[@]}" --checkpoint $DIR/pretrained.ckpt --demos $DIR/demos.mcap \
  --log "$LOGS/learner.mcap" 2> "$LOGS/learner.err" & lp=$!
$BIN/rtexpo-inference-server "${common[@]}" --checkpoint $DIR/pretrained.ckpt \
  --log "$LOGS/server.mcap" 2> "$LOGS/server.err" & sp=$!
$BIN/rtexpo-actor "${common[@]}" --latency wall-clock --inject-latency-ms 100 --delay 5 \
  --duration-s "$secs" --log "$LOGS/actor0.mcap" --summary "$LOGS/actor0.json" \
  2> "$LOGS/actor0.err" & ap=$!
while [ ! -s "$LOGS/actor0.json" ]; do sleep 2; done
kill -INT $ap $lp $sp; wait $ap $lp $sp || true
$BIN/rtexpo remove-domain "$prefix" 2>/dev/null || true
files=("$LOGS"/actor0.mcap "$LOGS"/learner.mcap "$LOGS"/server.mcap)
$BIN/rtexpo inspect plot --out docs/inspect.png "${files[@]}" >/dev/null
out=$(mktemp)
{
  echo "From a real run (commit \`$commit\`$dirty, $(date -u +%Y-%m-%d), $(nproc) cores, load average"
  echo "$load at the start; above 1 means other jobs shared the 2 cores and slowed inference):"
  echo "\`scripts/results-f4.sh $secs\`"
  echo "starts learner, inference server and one actor in wall-clock mode (30 Hz, 100 ms injected"
  echo "latency, ball balancing) for $secs s, stops them with SIGINT, and runs:"
  echo
  echo '```'
  echo "\$ rtexpo inspect summary runs/f4/actor0.mcap runs/f4/learner.mcap runs/f4/server.mcap"
  $BIN/rtexpo inspect summary "${files[@]}"
  echo
  echo "\$ rtexpo inspect latency runs/f4/*.mcap"
  $BIN/rtexpo inspect latency "${files[@]}"
  echo
  echo "\$ rtexpo inspect episodes runs/f4/actor0.mcap | tail -4"
  $BIN/rtexpo inspect episodes "$LOGS"/actor0.mcap | tail -4
  echo '```'
  echo
  echo "\`rtexpo inspect plot --out docs/inspect.png runs/f4/*.mcap\` (learning curve: episode"
  echo "success in file order when the run has no evaluations; histogram: chunk round trip):"
  echo
  echo "![inspect plot](docs/inspect.png)"
} > "$out"
python3 scripts/replace-section.py README.md INSPECT "$out"
cat "$out"
