# Sourced by the alphacsc comparisons: sets `venv` to a virtual environment
# (VENV, default ~/.cache/stprim-alphacsc) holding alphacsc 0.4.1, installed
# from the Python package index the first time, and builds stprim.
venv=${VENV:-$HOME/.cache/stprim-alphacsc}
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c 'import alphacsc' 2>/dev/null; then
    python3 -m venv "$venv"
    # alphacsc 0.4.1 predates numpy 2 (its full-rank coordinate descent
    # assigns a 1-element array to a scalar, an error since numpy 2).
    "$venv/bin/pip" install -q alphacsc==0.4.1 "numpy<2"
fi
cargo build --release -q -p stprim
