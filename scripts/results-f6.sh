#!/usr/bin/env bash
# Regenerates the [F6] sections of docs/RESULTS.md from commands run here. Run each with
# nothing else on the machine: every figure is a time.
# Usage:
#   scripts/results-f6.sh nets              make bench-torch, then rtexpo bench nets (F6-NETS)
#   scripts/results-f6.sh bench             rtexpo bench system (F6-BENCH)
#   scripts/results-f6.sh wallclock [STEPS] rtexpo train --latency wall-clock --inject-latency-ms
#                                           100: training on the clock for STEPS env steps
#                                           (default 9000: 5 min at 30 Hz), then 20 evaluation
#                                           episodes on the clock (F6-WALLCLOCK)
#   scripts/results-f6.sh run               make run from an empty runs directory, each phase
#                                           timed (F6-RUN)
#   scripts/results-f6.sh learn [SEEDS]     the main ball-balancing table's runs on this code
#                                           (default seeds 0 1 2, run in parallel), rendered
#                                           like F2-LEARN (F6-LEARN)
#   scripts/results-f6.sh variant [SEED]    the config that reaches 90% on ball balancing (UTD 80,
#                                           20 edit-policy steps per update call), one seed
#                                           (default 0) of rtexpo train, timed (F6-VARIANT)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release
DIR=runs/ball_balance
RESULTS=docs/RESULTS.md
OUT=$(mktemp)
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo " (with uncommitted changes)" || true)
cpu=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')
stamp="Commit \`$commit\`$dirty, $(date -u +%Y-%m-%d), $(nproc) cores ($cpu)."
make build >/dev/null

case "${1:-}" in
  nets)
    make bench-torch >/dev/null
    {
      echo "### Network operations beside PyTorch (\`rtexpo bench nets\`)"
      echo
      echo "$stamp Regenerate with \`scripts/results-f6.sh nets\`; nothing else running. The"
      echo "PyTorch column is \`scripts/bench-torch.py\` (\`make bench-torch\`: torch from PyPI in"
      echo "\`target/torchenv\`, eager mode, one thread, the same shapes), run just before; every other"
      echo "column is one \`rtexpo bench nets\` process, the SGEMM rate included."
      echo
      echo '```'
      echo "\$ make bench-torch && rtexpo bench nets"
      echo '```'
      echo
      $BIN/rtexpo bench nets 2>/dev/null
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" F6-NETS "$OUT"
    ;;
  bench)
    make pretrain >/dev/null
    {
      echo "### \`rtexpo bench system\`"
      echo
      echo "$stamp Regenerate with \`scripts/results-f6.sh bench\`; nothing else running."
      echo
      echo '```'
      echo "\$ rtexpo bench system --checkpoint $DIR/pretrained.ckpt"
      echo '```'
      echo
      $BIN/rtexpo bench system --checkpoint $DIR/pretrained.ckpt 2>/dev/null
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" F6-BENCH "$OUT"
    ;;
  wallclock)
    steps=${2:-9000}
    make pretrain >/dev/null
    out=runs/f6-wallclock
    rm -rf "$out"
    cmd=(train --task ball_balance --checkpoint $DIR/pretrained.ckpt --demos $DIR/demos.mcap
         --latency wall-clock --inject-latency-ms 100 --env-steps "$steps" --eval-every 0
         --final-eval-episodes 20 --baseline-episodes 0 --out "$out")
    $BIN/rtexpo "${cmd[@]}" > "$out.table" 2>/dev/null
    {
      echo "### Wall-clock training: 30 Hz on the monotonic clock, 100 ms injected latency, learner beside"
      echo
      echo "$stamp Regenerate with \`scripts/results-f6.sh wallclock $steps\`: the three processes"
      echo "from \`rtexpo train\`, the actor training on the clock for $steps env steps (the learner"
      echo "running update calls on the same cores at SCHED_IDLE), then 20 evaluation episodes on"
      echo "the clock (seeds 1000000..1000019); d >= 5 (the config's delay), C = 8, H = 16."
      echo
      echo '```'
      echo "\$ rtexpo ${cmd[*]}"
      echo '```'
      cat "$out.table"
      echo
      echo '```'
      echo "\$ rtexpo inspect latency $out/actor0.mcap $out/server.mcap"
      echo '```'
      echo
      $BIN/rtexpo inspect latency "$out/actor0.mcap" "$out/server.mcap" 2>/dev/null
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" F6-WALLCLOCK "$OUT"
    ;;
  run)
    runs=$(mktemp -d /tmp/rtexpo-f6-run.XXXX)
    t0=$(date +%s)
    make demos RUNS="$runs" >/dev/null 2>&1
    t1=$(date +%s)
    make pretrain RUNS="$runs" >/dev/null 2>&1
    t2=$(date +%s)
    make run RUNS="$runs" > "$runs/table" 2>/dev/null
    t3=$(date +%s)
    {
      echo "### \`make run\` from an empty runs directory"
      echo
      echo "$stamp Regenerate with \`scripts/results-f6.sh run\` (binaries already built;"
      echo "nothing else running). \`make run\` uses the embedded \`deploy/config/ball_balance.toml\`"
      utd=$(sed -n 's/^utd = \([0-9]*\).*/\1/p' deploy/config/ball_balance.toml)
      echo "(UTD $utd and 20 edit steps per update call, a half-width mixer and 5 flow steps; the"
      echo "paper's 18k env steps; seed 0: the config says why each differs from the paper)."
      echo
      echo "| phase | command | wall time |"
      echo "|---|---|---:|"
      echo "| demonstrations | \`make demos\` | $((t1 - t0)) s |"
      echo "| pretraining | \`make pretrain\` | $((t2 - t1)) s |"
      echo "| demos + pretraining | | $(((t2 - t0) / 60)) min $(((t2 - t0) % 60)) s |"
      echo "| online training + evaluation | \`make run\` | $(((t3 - t2) / 60)) min $(((t3 - t2) % 60)) s |"
      echo
      echo "The table \`make run\` printed:"
      cat "$runs/table"
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" F6-RUN "$OUT"
    rm -rf "$runs"
    ;;
  learn)
    shift
    seeds=${*:-0 1 2}
    make pretrain >/dev/null
    runs=runs/f6-learn
    mkdir -p $runs
    for s in $seeds; do
      rm -rf $runs/seed"$s"
      $BIN/rtexpo train --checkpoint $DIR/pretrained.ckpt --demos $DIR/demos.mcap --seed "$s" \
        --out $runs/seed"$s" --json > $runs/seed"$s".json 2> $runs/seed"$s".log &
    done
    wait
    for s in $seeds; do echo "$commit$dirty" > $runs/seed"$s"/commit; done
    {
      echo "### The main table on this code (\`$runs\`)"
      echo
      echo "$stamp Regenerate with \`scripts/results-f6.sh learn $seeds\` (the seeds run in"
      echo "parallel, so their wall times are not the quiet machine's: F6-RUN has that), i.e. per"
      echo "seed the command of F2-LEARN, on a checkpoint pretrained by this code's \`make pretrain\`."
      echo
      python3 scripts/render-f2.py $runs | tail -n +5
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" F6-LEARN "$OUT"
    ;;
  variant)
    seed=${2:-0}
    make pretrain >/dev/null
    out=runs/f6-utd80-edits20
    mkdir -p $out
    sed -e 's/^utd = [0-9]* /utd = 80 /' -e 's/^edit_steps = [0-9]* /edit_steps = 20 /' \
      deploy/config/ball_balance.toml > $out/config.toml
    grep -q '^utd = 80 ' $out/config.toml && grep -q '^edit_steps = 20 ' $out/config.toml \
      || { echo "variant: no 'utd = ' or 'edit_steps = ' line in the config" >&2; exit 1; }
    rm -rf $out/seed"$seed"
    t0=$(date +%s)
    $BIN/rtexpo train --checkpoint $DIR/pretrained.ckpt --demos $DIR/demos.mcap --seed "$seed" \
      --config $out/config.toml --out $out/seed"$seed" > $out/seed"$seed".table 2>/dev/null
    t1=$(date +%s)
    {
      echo "### The 90% config (UTD 80, 20 edit-policy steps per update call), timed"
      echo
      echo "$stamp Regenerate with \`scripts/results-f6.sh variant $seed\` (nothing else running):"
      echo "the main table's \`rtexpo train\` with \`--config $out/config.toml\`"
      echo "(\`deploy/config/ball_balance.toml\` with \`utd = 80\`, \`edit_steps = 20\`), seed $seed,"
      echo "the checkpoint and demos of \`make pretrain\`."
      echo
      echo "Wall time of \`rtexpo train\`: $(((t1 - t0) / 60)) min $(((t1 - t0) % 60)) s."
      cat $out/seed"$seed".table
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" F6-VARIANT "$OUT"
    ;;
  *) echo "usage: $0 nets | bench | wallclock [STEPS] | run | learn [SEEDS] | variant [SEED]" >&2; exit 2 ;;
esac
rm -f "$OUT"
