#!/usr/bin/env bash
# Regenerates an [F5] section of docs/RESULTS.md from a benchmark grid run here:
#   scripts/results-f5.sh [GRID] [JOBS]     (default: quick 2)
# runs `rtexpo bench learn --grid deploy/grids/GRID.toml --jobs JOBS` from a frozen copy of the
# binaries (runs/f5/bin-<commit>/, so later edits of the tree do not change a long run), copies
# its curves and final-success figure to docs/f5-GRID-{curves,final}.png and puts its table, command, commit and wall time into
# the section F5-GRID. Finished runs under results/GRID/runs/ are kept (delete them to redo).
set -euo pipefail
cd "$(dirname "$0")/.."
grid=${1:-quick}
jobs=${2:-2}
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo "+dirty" || true)
bin=runs/f5/bin-$commit$dirty
if [ ! -x "$bin/rtexpo" ]; then
  make build >/dev/null
  mkdir -p "$bin"
  for b in rtexpo rtexpo-actor rtexpo-learner rtexpo-inference-server; do
    cp target/release/$b "$bin/$b"
  done
fi
mkdir -p results/"$grid"
start=$(date +%s)
status=0
log=$(mktemp)
"$bin"/rtexpo bench learn --grid deploy/grids/"$grid".toml --jobs "$jobs" --json \
  > results/"$grid"/bench.json 2> "$log" || status=$?
secs=$(( $(date +%s) - start ))
# Runs this call finished (its progress lines `[k/n] id: successes/episodes = ...`).
ran=$(grep -cE 'bench_learn::jobs: \[[0-9]+/[0-9]+\] [^ ]+: [0-9]+/[0-9]+ = ' "$log" || true)
# Every call's progress lines are kept (runs done by an earlier call keep their own commit).
{ echo "# $(date -u +%FT%TZ) scripts/results-f5.sh $grid $jobs at $commit$dirty"; cat "$log"; } \
  >> results/"$grid"/bench.log
cp results/"$grid"/curves.png docs/f5-"$grid"-curves.png
cp results/"$grid"/final.png docs/f5-"$grid"-final.png
out=$(mktemp)
{
  echo "## [F5] Benchmark grid \`$grid\`"
  echo
  echo "Commit \`$commit$dirty\`, $(date -u +%Y-%m-%d), $(nproc) cores. Regenerate with \`scripts/results-f5.sh $grid $jobs\`:"
  echo
  echo '```'
  echo "rtexpo bench learn --grid deploy/grids/$grid.toml --jobs $jobs"
  echo '```'
  echo
  stopped=$(grep -q '^error: interrupted' "$log" && echo "stopped by Ctrl-C: " || true)
  echo "This call ran $ran run(s) in $((secs / 60)) min $((secs % 60)) s of wall time (${stopped}exit status $status; load average at the end: $(cut -d' ' -f1-3 /proc/loadavg)); runs finished by earlier calls were kept, each with the commit it ran at (\`results/$grid/runs/*.json\`, progress of every call in \`results/$grid/bench.log\`)."
  echo "The grid file states the tasks, methods, seeds, env-step budget and evaluation episodes;"
  echo "evaluation episodes use the seeds 1000000.. of each task's config, the same for every method."
  echo
  cat results/"$grid"/table.md
  echo
  echo "![learning curves of the $grid grid](f5-$grid-curves.png)"
  echo
  echo "![final success per row of the $grid grid](f5-$grid-final.png)"
  if [ "$status" -ne 0 ]; then
    echo
    echo "Failed runs (their logs are under \`results/$grid/work/\`):"
    echo
    grep 'FAILED' "$log" | sed 's/^/    /'
  fi
} > "$out"
python3 scripts/replace-section.py docs/RESULTS.md "F5-${grid^^}" "$out"
cat "$out"
