#!/usr/bin/env bash
# Regenerates the [F1] section of docs/RESULTS.md: every figure there is the output of the
# command printed above it, run on the commit named in the section header.
# Usage: scripts/results-f1.sh            (uses runs/ball_balance/{demos.mcap,pretrained.ckpt},
#                                          making them with timing if missing)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/rtexpo
DIR=runs/ball_balance
OUT=$(mktemp)
RESULTS=docs/RESULTS.md
make build >/dev/null
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo " (with uncommitted changes)" || true)
{
  echo "## [F1] Ball balancing: demonstrator, pretrained policy, delay"
  echo
  echo "Commit \`$commit\`$dirty, $(date -u +%Y-%m-%d), $(nproc) cores. Regenerate with \`scripts/results-f1.sh\`."
  echo
  echo "### Demonstrator at zero delay and acting on observations 5 steps old (100 episodes, seeds 0..99)"
  echo
  for d in 0 5; do
    echo '```'
    echo "\$ rtexpo rollout --task ball_balance --policy demo --obs-delay $d --episodes 100 --seed 0"
    $BIN rollout --task ball_balance --policy demo --obs-delay $d --episodes 100 --seed 0 2>/dev/null
    echo '```'
  done
  if [ ! -f "$DIR/pretrained.ckpt" ]; then
    rm -rf "$DIR"; mkdir -p "$DIR"
    echo
    echo "### Making the default demos and checkpoint (wall time on this machine)"
    echo
    echo '```'
    start=$(date +%s)
    echo "\$ rtexpo demos --task ball_balance --out $DIR/demos.mcap"
    $BIN demos --task ball_balance --out $DIR/demos.mcap 2>/dev/null
    echo "\$ rtexpo pretrain --task ball_balance --demos $DIR/demos.mcap --out $DIR/pretrained.ckpt"
    $BIN pretrain --task ball_balance --demos $DIR/demos.mcap --out $DIR/pretrained.ckpt 2>/dev/null
    echo "total wall time: $(( $(date +%s) - start )) s"
    echo '```'
  fi
  echo
  echo "### Pretrained policy under the chunk-delay condition (100 episodes per cell, seeds 1000000..1000099)"
  echo
  echo "\`rtexpo eval --task ball_balance --checkpoint $DIR/pretrained.ckpt --delay 0,5 --exec-horizon 8 --mode naive,rtc-guided,rtc-prefix --episodes 100 --seed 1000000\`"
  echo
  $BIN eval --task ball_balance --checkpoint $DIR/pretrained.ckpt --delay 0,5 --exec-horizon 8 \
    --mode naive,rtc-guided,rtc-prefix --episodes 100 --seed 1000000 2>/dev/null
  echo
  echo "### Network timings per CPU backend (\`rtexpo bench nets\`)"
  echo
  $BIN bench nets 2>/dev/null
} > "$OUT"
# Replace the section between the F1 markers of docs/RESULTS.md with the fresh output.
scripts/replace-section.py "$RESULTS" F1 "$OUT"
rm -f "$OUT"
echo "updated $RESULTS"
