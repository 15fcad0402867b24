#!/usr/bin/env bash
# Batch encoding by stprim and by alphacsc 0.4.1 on the reference instance
# (`stprim synth --channels 8 --lengths 64,64,64,64 --frames 2000 --seed
# SEED`), CPU time side by side. By hand, never in CI: it installs alphacsc
# from the Python package index into a virtual environment (VENV, default
# ~/.cache/stprim-alphacsc) the first time.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/alphacsc_env.sh
. scripts/alphacsc_env.sh
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
target/release/stprim synth --channels 8 --lengths 64,64,64,64 --frames 2000 \
    --seed "${SEED:-1}" --out-dir "$dir" >/dev/null
"$venv/bin/python" scripts/compare_alphacsc.py "$dir" target/release/stprim
