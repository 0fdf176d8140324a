#!/usr/bin/env bash
# Regenerates the backend comparison of docs/RESULTS.md: `rtexpo bench nets` from a build that
# has every CPU backend that builds offline here (flex, and the deprecated ndarray behind the
# `ndarray` feature; CubeCL `cpu` needs a download at build time). Both rows come from one run.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p rtexpo --features ndarray >/dev/null 2>&1
commit=$(git rev-parse --short HEAD)
OUT=$(mktemp)
{
  echo "## [F1] CPU backends compared"
  echo
  echo "Commit \`$commit\`, $(date -u +%Y-%m-%d), $(nproc) cores. Regenerate with \`scripts/results-backends.sh\`."
  echo
  echo "\`cargo build --release -p rtexpo --features ndarray && rtexpo bench nets\`"
  echo
  target/release/rtexpo bench nets 2>/dev/null
} > "$OUT"
# Back to the default build (flex only).
cargo build --release -p rtexpo >/dev/null 2>&1
scripts/replace-section.py docs/RESULTS.md F1-BACKENDS "$OUT"
rm -f "$OUT"
echo "updated docs/RESULTS.md"
