#!/usr/bin/env bash
# Regenerates the [F2] sections of docs/RESULTS.md from commands run here.
# Usage:
#   scripts/results-f2.sh learn [SEEDS...]   online RT-EXPO-FT runs (default seeds 0 1 2), then
#                                            renders the learning table from every
#                                            runs/f2/seed*/summary.json present
#   scripts/results-f2.sh learn-demos N [SEEDS...]
#                                            the same runs with only N demonstrations seeded
#                                            into the replay (runs/f2-demosN, section
#                                            F2-LEARN-DEMOSN)
#   scripts/results-f2.sh learn-utd U [SEEDS...]
#                                            the same runs with U critic steps per update call
#                                            (runs/f2-utdU, section F2-LEARN-UTDU)
#   scripts/results-f2.sh learn-edits U E [SEEDS...]
#                                            the same with U critic steps and E edit-policy and
#                                            temperature steps per update call
#                                            (runs/f2-utdU-editsE, section F2-LEARN-UTDU-EDITSE)
#   scripts/results-f2.sh render             renders the learning table only
#   scripts/results-f2.sh render-kept DIR SECTION
#                                            renders kept earlier runs (DIR/seed*) into SECTION
#   scripts/results-f2.sh nets               rtexpo bench nets: the fused sampling forward
#                                            against the burn forward
#   scripts/results-f2.sh bench              rtexpo bench system (table + JSON)
#   scripts/results-f2.sh wallclock [SECS]   wall-clock mode, 100 ms injected latency, d = 5
#   scripts/results-f2.sh diagnose SEED      the fine-tuned run's execution-time system in-process
#                                            (edit + Q selection vs Q selection among base
#                                            candidates vs one base sample), 30 episodes each
#   scripts/results-f2.sh diagnose-runs RUN...
#                                            the same for the final weights of each run
#                                            directory RUN (section F2-DIAGNOSE-RUNS, or
#                                            $SECTION when set)
#   scripts/results-f2.sh oracle NETS...     rtexpo oracle: how the critics NETS (actor.nets
#                                            files) rank the base candidates of chunks 0 and 1
#                                            against the outcomes they lead to
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release
DIR=runs/ball_balance
RESULTS=docs/RESULTS.md
OUT=$(mktemp)
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo " (with uncommitted changes)" || true)
stamp="Commit \`$commit\`$dirty, $(date -u +%Y-%m-%d), $(nproc) cores."
make build >/dev/null
make pretrain >/dev/null

# A frozen copy of the binaries in $frozen: a run takes most of an hour and must not pick up
# later builds of the tree (rtexpo train starts the three processes from its own directory).
freeze() {
  frozen=runs/f2/bin-$commit${dirty:++dirty}
  if [ ! -x "$frozen/rtexpo" ]; then
    mkdir -p "$frozen.tmp"
    cp $BIN/rtexpo $BIN/rtexpo-actor $BIN/rtexpo-learner $BIN/rtexpo-inference-server "$frozen.tmp"/
    mv "$frozen.tmp" "$frozen"
  fi
}

# config_with FILE KEY=VALUE...: deploy/config/ball_balance.toml with each `KEY = n` line set to
# VALUE, written to FILE; stops if a key has no such line.
config_with() {
  local file=$1 kv; shift
  cp deploy/config/ball_balance.toml "$file"
  for kv in "$@"; do
    sed -i "s/^${kv%%=*} = [0-9]*/${kv%%=*} = ${kv#*=}/" "$file"
    grep -q "^${kv%%=*} = ${kv#*=} " "$file" || { echo "no '${kv%%=*} = ' line in the config" >&2; exit 1; }
  done
}

# learn_variant RUNS SECTION SUBCOMMAND SEEDS TITLE EXTRA-ARGS HOW NOTE: the learning runs of the
# main table with EXTRA-ARGS added (seeds in RUNS/seed*), then the section SECTION from every
# finished run in RUNS.
learn_variant() {
  local runs=$1 section=$2 sub=$3 seeds=$4 title=$5 extra=$6 how=$7 note=$8 demos
  case "$extra" in *--demos*) demos="" ;; *) demos="--demos $DIR/demos.mcap" ;; esac
  for s in $seeds; do
    # shellcheck disable=SC2086
    $frozen/rtexpo train --checkpoint $DIR/pretrained.ckpt $demos --seed "$s" \
      --out $runs/seed"$s" $extra --json > $runs/seed"$s".json 2> $runs/seed"$s".log
    echo "$commit$dirty" > $runs/seed"$s"/commit
  done
  {
    echo "### The same $title (\`$runs\`)"
    echo
    done_seeds=$(for f in $runs/seed*/summary.json; do basename "$(dirname "$f")" | sed 's/seed//'; done | sort -n | xargs)
    echo "\`scripts/results-f2.sh $sub $done_seeds\` (one invocation per seed, run in parallel), i.e. $how"
    echo "per seed the command of the main table with \`$extra\`. $note"
    echo
    python3 scripts/render-f2.py $runs | tail -n +5
  } > "$OUT"
  python3 scripts/replace-section.py "$RESULTS" "$section" "$OUT"
}

render() {
  python3 scripts/render-f2.py runs/f2 > "$OUT"
  python3 scripts/replace-section.py "$RESULTS" F2-LEARN "$OUT"
}

case "${1:-learn}" in
  learn)
    shift || true
    seeds=${*:-0 1 2}
    freeze
    for s in $seeds; do
      $frozen/rtexpo train --checkpoint $DIR/pretrained.ckpt --demos $DIR/demos.mcap --seed "$s" \
        --out runs/f2/seed"$s" --json > runs/f2/seed"$s".json 2> runs/f2/seed"$s".log
      echo "$commit$dirty" > runs/f2/seed"$s"/commit
    done
    render
    ;;
  learn-demos)
    # The same runs with only the first N demonstrations seeded into the replay (and fitting the
    # critic's input statistics): scripts/results-f2.sh learn-demos N [SEEDS...]; the runs go to
    # runs/f2-demosN and the table to the section F2-LEARN-DEMOSN.
    shift
    n=${1:?learn-demos N [SEEDS...]}; shift
    runs=runs/f2-demos$n
    freeze
    mkdir -p $runs
    [ -f $runs/demos.mcap ] || $frozen/rtexpo demos --episodes "$n" --seed 0 --out $runs/demos.mcap
    learn_variant $runs F2-LEARN-DEMOS$n "learn-demos $n" "${*:-0 1 2}" \
      "with $n demonstrations seeded" "--demos $runs/demos.mcap" \
      "\`rtexpo demos --episodes $n --seed 0 --out $runs/demos.mcap\` (the first $n of the pretraining demonstrations), then" \
      "The base policy is the same pretrained checkpoint (500 demonstrations)."
    ;;
  learn-utd)
    # The same runs with U critic steps per update call instead of the config's 20:
    # scripts/results-f2.sh learn-utd U [SEEDS...]; runs/f2-utdU, section F2-LEARN-UTDU.
    shift
    u=${1:?learn-utd U [SEEDS...]}; shift
    runs=runs/f2-utd$u
    freeze
    mkdir -p $runs
    config_with $runs/config.toml utd=$u
    learn_variant $runs F2-LEARN-UTD$u "learn-utd $u" "${*:-0 1 2}" \
      "with $u critic steps per update call" "--config $runs/config.toml" \
      "\`$runs/config.toml\` (\`deploy/config/ball_balance.toml\` with \`utd = $u\`), then" ""
    ;;
  learn-edits)
    # The same runs with U critic steps and E edit-policy (and temperature) steps per update
    # call instead of the config's 20 and 1: scripts/results-f2.sh learn-edits U E [SEEDS...].
    shift
    u=${1:?learn-edits U E [SEEDS...]}; e=${2:?learn-edits U E [SEEDS...]}; shift 2
    runs=runs/f2-utd$u-edits$e
    freeze
    mkdir -p $runs
    config_with $runs/config.toml utd=$u edit_steps=$e
    learn_variant $runs F2-LEARN-UTD$u-EDITS$e "learn-edits $u $e" "${*:-0 1 2}" \
      "with $u critic steps and $e edit-policy steps per update call" "--config $runs/config.toml" \
      "\`$runs/config.toml\` (\`deploy/config/ball_balance.toml\` with \`utd = $u\` and \`edit_steps = $e\`), then" ""
    ;;
  render) render ;;
  render-kept)
    # An earlier, kept set of runs (e.g. runs/f2-<commit>) into its own section, to compare
    # settings: scripts/results-f2.sh render-kept DIR SECTION.
    kept=${2:?render-kept DIR SECTION}; section=${3:?render-kept DIR SECTION}
    {
      echo "### Kept runs: \`$kept\`"
      echo
      echo "Rendered with \`scripts/results-f2.sh render-kept $kept $section\` from the runs' own"
      echo "summaries; each was made with \`scripts/results-f2.sh learn\` on the commit in its row."
      echo
      python3 scripts/render-f2.py "$kept" | tail -n +5
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" "$section" "$OUT"
    ;;
  nets)
    {
      echo "### The sampling forward: fused against burn (\`rtexpo bench nets\`)"
      echo
      echo "$stamp Regenerate with \`scripts/results-f2.sh nets\`; nothing else running. \`sample 32 x 10"
      echo "Euler\` is \`BasePolicy::sample\` (the fused forward of \`shared/nets/src/fused.rs\`); \`same, burn"
      echo "forward\` integrates the same request with the burn model's forward, in the same process."
      echo
      $BIN/rtexpo bench nets 2>/dev/null
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" F2-NETS "$OUT"
    ;;
  bench)
    {
      echo "### \`rtexpo bench system\`"
      echo
      echo "$stamp Regenerate with \`scripts/results-f2.sh bench\`; nothing else running."
      echo
      echo '```'
      echo "\$ rtexpo bench system --checkpoint $DIR/pretrained.ckpt"
      $BIN/rtexpo bench system --checkpoint $DIR/pretrained.ckpt 2>/dev/null
      echo '```'
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" F2-BENCH "$OUT"
    ;;
  wallclock)
    secs=${2:-300}
    prefix="rtxwall$$_"; ns="wall$$"; tmp=$(mktemp -d)
    common=(--namespace "$ns" --ipc-domain "$prefix")
    $BIN/rtexpo-learner "${common[@]}" --checkpoint $DIR/pretrained.ckpt --demos $DIR/demos.mcap \
      --log "$tmp/learner.mcap" 2> "$tmp/learner.err" & lp=$!
    $BIN/rtexpo-inference-server "${common[@]}" --checkpoint $DIR/pretrained.ckpt \
      --log "$tmp/server.mcap" 2> "$tmp/server.err" & sp=$!
    cmd=(--latency wall-clock --inject-latency-ms 100 --delay 5 --duration-s "$secs")
    $BIN/rtexpo-actor "${common[@]}" "${cmd[@]}" --log "$tmp/actor.mcap" \
      --summary "$tmp/actor.json" 2> "$tmp/actor.err" & ap=$!
    while [ ! -s "$tmp/actor.json" ]; do sleep 2; done
    kill -INT $ap $lp $sp; wait $ap $lp $sp || true
    $BIN/rtexpo remove-domain "$prefix" 2>/dev/null || true
    {
      echo "### Wall-clock mode: 30 Hz on the monotonic clock, 100 ms injected latency, d = 5, $secs s"
      echo
      echo "$stamp Regenerate with \`scripts/results-f2.sh wallclock $secs\` (learner, server and"
      echo "actor as processes; the actor trains as it runs)."
      echo
      echo '```'
      echo "\$ rtexpo-actor --latency wall-clock --inject-latency-ms 100 --delay 5 --duration-s $secs ..."
      grep "wall-clock" "$tmp/actor.err"
      cat "$tmp/actor.json"
      echo '```'
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" F2-WALLCLOCK "$OUT"
    rm -rf "$tmp"
    ;;
  diagnose)
    seed=${2:?seed}; run=runs/f2/seed$seed/final
    {
      echo "### What the critic's selection does (final weights of seed $seed)"
      echo
      echo "$stamp Regenerate with \`scripts/results-f2.sh diagnose $seed\`. The fine-tuned base policy"
      echo "and actor networks of the run, in-process, chunk-delay d = 5, the evaluation seeds:"
      echo "\`rtc-prefix\` samples one chunk; \`select=base\` samples 32 and takes the argmax of"
      echo "min(Q_i, Q_k) among them; \`select=edit\` is the actor's rule (32 base + 32 edited)."
      echo
      echo "\`rtexpo eval --checkpoint $run/base.ckpt --actor-nets $run/actor.nets --select edit,base --delay 5 --episodes 30 --seed 1000000\`"
      echo
      $BIN/rtexpo eval --checkpoint $run/base.ckpt --actor-nets $run/actor.nets --select edit,base \
        --delay 5 --episodes 30 --seed 1000000 2>/dev/null
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" F2-DIAGNOSE "$OUT"
    ;;
  diagnose-runs)
    shift
    [ $# -gt 0 ] || { echo "diagnose-runs: give the run directories (e.g. runs/f2-utd80/seed0)" >&2; exit 2; }
    section=${SECTION:-F2-DIAGNOSE-RUNS}
    {
      echo "### What the critic's selection does (final weights of several runs)"
      echo
      echo "$stamp Regenerate with \`${SECTION:+SECTION=$SECTION }scripts/results-f2.sh diagnose-runs $*\`. Per run, its fine-tuned"
      echo "base policy and actor networks (\`RUN/final\`), in-process, chunk-delay d = 5, evaluation seeds"
      echo "1000000..1000029: \`rtc-prefix\` samples one chunk; \`select=base\` samples 32 and takes the"
      echo "argmax of min(Q_i, Q_k) among them; \`select=edit\` is the actor's rule (32 base + 32 edited)."
      echo "Per run: \`rtexpo eval --checkpoint RUN/final/base.ckpt --actor-nets RUN/final/actor.nets --select edit,base --delay 5 --episodes 30 --seed 1000000\`."
      for run in "$@"; do
        [ -f "$run/final/actor.nets" ] || { echo "diagnose-runs: $run/final/actor.nets not found" >&2; exit 1; }
        echo
        echo "\`$run\` (trained at \`$(cat "$run/commit" 2>/dev/null || echo unknown)\`):"
        echo
        $BIN/rtexpo eval --checkpoint "$run/final/base.ckpt" --actor-nets "$run/final/actor.nets" \
          --select edit,base --delay 5 --episodes 30 --seed 1000000 2>/dev/null | grep '^|'
      done
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" "$section" "$OUT"
    ;;
  oracle)
    shift
    [ $# -gt 0 ] || { echo "oracle: give the actor.nets files of the critics to compare" >&2; exit 2; }
    nets=$(IFS=,; echo "$*")
    cmd="rtexpo oracle --checkpoint $DIR/pretrained.ckpt --actor-nets $nets --chunk 0,1 --states 30 --candidates 32 --continuations 4 --seed 1000000"
    {
      echo "### How well the critics rank the base candidates (\`rtexpo oracle\`)"
      echo
      echo "$stamp Regenerate with \`scripts/results-f2.sh oracle $*\`. For each of the"
      echo "evaluation seeds 1000000..1000029 the pretrained base policy (rtc-prefix) runs up to chunk k,"
      echo "proposes 32 candidates there, and each candidate is executed and the episode finished by the base"
      echo "policy four times (the task is deterministic after its reset; the branches differ only in the base"
      echo "policy's sampling noise): its success rate p. \`random pick\` is the mean p (one sample,"
      echo "rtc-prefix). \`oracle pick (held out)\` ranks the candidates by their outcomes without selection"
      echo "bias: the best over the first two continuations, scored on the other two (a lower bound on a"
      echo "perfect ranking); \`best in sample\` picks and scores on the same four and is biased upwards"
      echo "(a lucky candidate looks perfect). Each critic scores the same candidates on the latest"
      echo "observation at the boundary, without edits; its picks are scored on all four continuations."
      echo "Spearman is the rank correlation of the ensemble mean with p over the states whose candidates'"
      echo "outcomes differ (informative)."
      echo
      echo "\`$cmd\`"
      echo
      # shellcheck disable=SC2086
      $BIN/$cmd 2>/dev/null
    } > "$OUT"
    python3 scripts/replace-section.py "$RESULTS" F2-ORACLE "$OUT"
    ;;
  *) echo "usage: $0 learn [SEEDS..] | learn-demos N [SEEDS..] | learn-utd U [SEEDS..] | learn-edits U E [SEEDS..] | nets | render | bench | wallclock [SECS] | diagnose SEED | diagnose-runs RUN.. | oracle NETS.." >&2; exit 2 ;;
esac
cat "$OUT"
