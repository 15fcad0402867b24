#!/usr/bin/env bash
# Training by stprim and by alphacsc 0.4.1 on the same recordings (a
# generator of scripts/compare_alphacsc_train.py, seeds SEEDS, default
# "1 2 3"), CPU time and test error side by side. By hand, never in CI: it
# installs alphacsc from the Python package index into a virtual
# environment (VENV, default ~/.cache/stprim-alphacsc) the first time.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/alphacsc_env.sh
. scripts/alphacsc_env.sh
# shellcheck disable=SC2086
"$venv/bin/python" scripts/compare_alphacsc_train.py target/release/stprim ${SEEDS:-1 2 3}
