#!/usr/bin/env bash
# The F11-DIAGNOSE section of docs/RESULTS.md: why a robot task's fine-tuning stalls, measured on
# the base stage of scripts/results-f11.sh (runs/f11/base/TASK/pretrained.ckpt).
#   scripts/diagnose-f11.sh chunks TASK      the base policy at d = 0 with C = 1, 4 and 8, and
#                                            naive against rtc-prefix at d = 0..5 (50 episodes)
#   scripts/diagnose-f11.sh oracle TASK RUN  rtexpo oracle: at chunks 1-3 of 20 evaluation seeds,
#                                            what the N base candidates lead to against how the
#                                            critics of RUN/final/actor.nets rank them
#   scripts/diagnose-f11.sh select TASK RUN...  the base policy alone (rtc-prefix) against the
#                                            actor's selection (Q argmax over the 2N edited and
#                                            base windows, and over the N base windows) with the
#                                            critics of a 200-step run that made no update call
#                                            (untrained) and of each RUN/final (50 episodes, d)
#   scripts/diagnose-f11.sh render           the section from runs/f11/diagnose/
# F11_BIN as in results-f11.sh (default: target/release/rtexpo, built if missing).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${F11_BIN:-target/release/rtexpo}
[ -x "$BIN" ] || make build >/dev/null
out=runs/f11/diagnose
mkdir -p "$out"
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs/RESULTS.md' | grep -q . && echo "+dirty" || true)
commit=${F11_COMMIT:-$commit$dirty}

# One markdown row per eval cell: mode, delay, C, successes / episodes, Wilson 95%.
cells() {
  python3 -c '
import json, math, sys
def wilson(k, n, z=1.96):
    p = k / n; d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d; h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return f"{100 * max(0, c - h):.0f}-{100 * min(1, c + h):.0f}"
for line in sys.stdin:
    if line.startswith("{"):
        j = json.loads(line)
        k, n = j["successes"], j["episodes"]
        mode, d, c = j["mode"], j["delay"], j["exec_horizon"]
        print(f"| {mode} | {d} | {c} | {k}/{n} = {100 * k / n:.0f}% [{wilson(k, n)}] |")
'
}

case ${1:-render} in
  chunks)
    t=$2
    ckpt=runs/f11/base/$t/pretrained.ckpt
    {
      echo "#### $t: the base policy by execution horizon and by delay"
      echo
      echo "\`$BIN eval --task $t --checkpoint $ckpt --episodes 50 --json\` with \`--delay 0 --mode rtc-prefix --exec-horizon C\`, then \`--delay 0,1,2,3,5 --mode naive,rtc-prefix\` (the config's C); evaluation seeds 1000000..1000049; commit \`$commit\`."
      echo
      echo "| mode | d | C | success |"
      echo "|---|---:|---:|---|"
      for c in 1 4 8; do
        $BIN eval --task "$t" --checkpoint "$ckpt" --delay 0 --exec-horizon "$c" --episodes 50 --json 2>/dev/null | cells
      done
      $BIN eval --task "$t" --checkpoint "$ckpt" --delay 0,1,2,3,5 --mode naive,rtc-prefix --episodes 50 \
        --json 2>/dev/null | cells
      echo
    } > "$out/$t-chunks.md.tmp"
    mv "$out/$t-chunks.md.tmp" "$out/$t-chunks.md"
    cat "$out/$t-chunks.md"
    ;;
  oracle)
    t=$2 run=$3
    name=$(basename "$(dirname "$run")")-$(basename "$run")
    {
      echo "#### $t: can a critic pick a better chunk than the base policy's first sample? ($run)"
      echo
      echo "\`$BIN oracle --task $t --checkpoint runs/f11/base/$t/pretrained.ckpt --actor-nets $run/final/actor.nets --chunk 1,2,3 --states 20 --continuations 2\`; commit \`$commit\`. Per state, the base policy proposes 32 candidates from the same delayed observation; each is executed and the episode finished twice by the base policy. \`random pick\`: the candidates' mean success (one sample, rtc-prefix); \`oracle pick\`: the candidates best on the first continuation, scored on the second (held out); then the critics' argmax and the rank correlation of their scores with the outcomes."
      echo
      $BIN oracle --task "$t" --checkpoint runs/f11/base/"$t"/pretrained.ckpt --actor-nets "$run"/final/actor.nets \
        --chunk 1,2,3 --states 20 --continuations 2 2>/dev/null
      echo
    } > "$out/$t-oracle-$name.md.tmp"
    mv "$out/$t-oracle-$name.md.tmp" "$out/$t-oracle-$name.md"
    cat "$out/$t-oracle-$name.md"
    ;;
  select)
    t=$2
    shift 2
    ckpt=runs/f11/base/$t/pretrained.ckpt
    untrained=$out/work/$t-untrained
    if [ ! -f "$untrained/final/actor.nets" ]; then
      rm -rf "$untrained"
      mkdir -p "$out/work"
      $BIN train --task "$t" --checkpoint "$ckpt" --demos runs/f11/base/"$t"/demos.mcap --env-steps 200 \
        --baseline-episodes 0 --final-eval-episodes 1 --out "$untrained" > "$untrained.log" 2>&1
    fi
    {
      echo "#### $t: what the actor's selection does with untrained and with fine-tuned critics"
      echo
      echo "\`$BIN eval --task $t --checkpoint $ckpt --actor-nets NETS --select edit,base --delay config --episodes 50\` (the same seeds 1000000..1000049 for every row; \`rtc-prefix\`: one sample, no selection); the untrained NETS are those of a 200-step \`rtexpo train\` that made no update call ($untrained); commit \`$commit\`."
      echo
      echo "| critics | mode | d | C | success |"
      echo "|---|---|---:|---:|---|"
      for run in "$untrained" "$@"; do
        $BIN eval --task "$t" --checkpoint "$ckpt" --actor-nets "$run"/final/actor.nets --select edit,base \
          --delay config --episodes 50 --json 2>/dev/null | cells | sed "s#^|#| \`$run\` |#"
      done
      echo
    } > "$out/$t-select.md.tmp"
    mv "$out/$t-select.md.tmp" "$out/$t-select.md"
    cat "$out/$t-select.md"
    ;;
  render)
    tmp=$(mktemp)
    {
      echo "### Why fine-tuning stalls on a robot task: diagnostics"
      echo
      echo "\`scripts/diagnose-f11.sh chunks TASK\` and \`scripts/diagnose-f11.sh oracle TASK RUN\`; each table names its command and commit."
      echo
      for f in "$out"/*.md; do cat "$f"; done
    } > "$tmp"
    python3 scripts/replace-section.py docs/RESULTS.md F11-DIAGNOSE "$tmp"
    rm -f "$tmp"
    ;;
  *) echo "usage: $0 chunks TASK | oracle TASK RUN | select TASK RUN... | render" >&2; exit 2 ;;
esac
