# shellcheck shell=bash
# Sourced by scripts/main.sh and scripts/test.sh: find Python and cargo, create
# the virtual environment if it is missing, install the project into it
# (editable; the Rust extension is rebuilt incrementally), and activate it.
#
#   SMGRAPH_VENV   where the environment lives (default: ~/.cache/smgraph/venv,
#                  outside the checkout so every clone reuses the few-GB torch)
#   SMGRAPH_EXTRAS pip extras to install (default: none)
set -euo pipefail

die() { echo "error: $*" >&2; exit 1; }

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${SMGRAPH_VENV:-$HOME/.cache/smgraph/venv}"

PYTHON="${PYTHON:-}"
if [ -z "$PYTHON" ]; then
    for candidate in python3.11 python3.12 python3.13 python3; do
        if command -v "$candidate" >/dev/null 2>&1; then PYTHON="$candidate"; break; fi
    done
fi
[ -n "$PYTHON" ] || die "Python 3.11 or newer is required and none was found on PATH (install python3.11 and python3.11-venv)."
"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
    || die "$PYTHON is $("$PYTHON" -V 2>&1); smgraph needs Python 3.11 or newer (set PYTHON=/path/to/python3.11)."
command -v cargo >/dev/null 2>&1 \
    || die "cargo (Rust) is required to build the extension smgraph._native and was not found on PATH (install it with rustup: https://rustup.rs)."

if [ ! -x "$VENV/bin/python" ]; then
    echo ">> creating virtual environment $VENV"
    mkdir -p "$(dirname "$VENV")"
    "$PYTHON" -m venv "$VENV" || die "could not create a virtual environment at $VENV (on Debian: apt-get install python3-venv)."
    "$VENV/bin/python" -m pip install --quiet --upgrade pip
fi
# shellcheck disable=SC1091
source "$VENV/bin/activate"

extras="${SMGRAPH_EXTRAS:-}"
spec="."
[ -z "$extras" ] || spec=".[$extras]"
echo ">> installing smgraph ($spec) into $VENV (torch is downloaded only the first time)"
python -m pip install --quiet "maturin>=1.9,<2"
(cd "$ROOT" && python -m pip install --quiet --no-build-isolation -e "$spec") \
    || die "installing smgraph failed (see the pip/maturin output above)."
cd "$ROOT"
