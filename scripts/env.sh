# shellcheck shell=bash
# Sourced by scripts/main.sh and scripts/test.sh: find Python, cargo and uv,
# create or update this checkout's virtual environment (.venv) from the lock
# file uv.lock, and activate it. The project itself is installed editable; its
# Rust extension is rebuilt when src/, Cargo.* or pyproject.toml change.
#
#   SMGRAPH_EXTRAS  optional-dependency group to install as well (test: pytest,
#                   hypothesis, ruff)
#   UV_PROJECT_ENVIRONMENT  another place for the environment (default .venv)
#   UV_CACHE_DIR    uv's cache (default ~/.cache/uv): every checkout's .venv
#                   hard-links the large wheels (torch, CUDA libraries) from it,
#                   so they are downloaded once per machine.
set -euo pipefail

die() { echo "error: $*" >&2; exit 1; }

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# The uv release the lock was written with; any uv at least this new reads it.
UV_VERSION="0.13.15"

PYTHON="${PYTHON:-}"
if [ -z "$PYTHON" ]; then
    for candidate in python3.11 python3.12 python3.13 python3; do
        if command -v "$candidate" >/dev/null 2>&1; then PYTHON="$candidate"; break; fi
    done
fi
[ -n "$PYTHON" ] || die "Python 3.11 or newer is required and none was found on PATH (install python3.11 and python3.11-venv)."
"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
    || die "$PYTHON is $("$PYTHON" -V 2>&1); smgraph needs Python 3.11 or newer (set PYTHON=/path/to/python3.11)."
# The interpreter itself, not a shim (pyenv): uv keys the environment on it.
PYTHON="$("$PYTHON" -c 'import sys; print(sys.executable)')"
command -v cargo >/dev/null 2>&1 \
    || die "cargo (Rust) is required to build the extension smgraph._native and was not found on PATH (install it with rustup: https://rustup.rs)."

# uv: the one on PATH, else a private copy under ~/.cache/smgraph (installed
# once with pip into a small virtual environment of its own).
UV="${UV:-}"
if [ -z "$UV" ] && command -v uv >/dev/null 2>&1; then UV="$(command -v uv)"; fi
if [ -z "$UV" ]; then
    tools="${XDG_CACHE_HOME:-$HOME/.cache}/smgraph/uv-$UV_VERSION"
    if [ ! -x "$tools/bin/uv" ]; then
        echo ">> installing uv $UV_VERSION into $tools"
        "$PYTHON" -m venv "$tools" \
            || die "could not create $tools (on Debian: apt-get install python3-venv)."
        "$tools/bin/python" -m pip install --quiet "uv==$UV_VERSION" \
            || die "could not install uv from PyPI (see pip's output above)."
    fi
    UV="$tools/bin/uv"
fi

sync_args=(--locked --python "$PYTHON")
[ -z "${SMGRAPH_EXTRAS:-}" ] || sync_args+=(--extra "$SMGRAPH_EXTRAS")
# Keep packages the other script installed (main.sh must not remove pytest).
[ -n "${SMGRAPH_EXTRAS:-}" ] || sync_args+=(--inexact)
echo ">> syncing $ROOT/.venv with uv.lock (large wheels come from uv's cache after the first time)"
(cd "$ROOT" && "$UV" sync "${sync_args[@]}") \
    || die "uv sync failed (see above). If pyproject.toml changed, refresh the lock: scripts/lock.sh"
VENV="${UV_PROJECT_ENVIRONMENT:-$ROOT/.venv}"
# shellcheck disable=SC1091
source "$VENV/bin/activate"
cd "$ROOT"
