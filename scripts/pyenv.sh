#!/usr/bin/env bash
# Makes (once) the Python virtual environment the log tests read MCAP files with: the official
# `mcap` and `mcap-protobuf-support` packages, an independent reader of our logs. Prints the
# path of its python. The environment lives in target/pyenv (shared by parallel tests).
set -euo pipefail
cd "$(dirname "$0")/.."
ENV=target/pyenv
mkdir -p target
exec 9> target/pyenv.lock
flock 9
if [ ! -x "$ENV/bin/python" ] || ! "$ENV/bin/python" -c "import mcap, mcap_protobuf" 2>/dev/null; then
  rm -rf "$ENV"
  python3 -m venv "$ENV" >&2
  "$ENV/bin/pip" install --quiet --disable-pip-version-check \
    "mcap==1.6.0" "mcap-protobuf-support==0.6.0" >&2
fi
echo "$PWD/$ENV/bin/python"
