#!/usr/bin/env bash
# Refresh uv.lock deliberately: resolve every dependency to its newest version
# allowed by pyproject.toml, install that into .venv and run the whole suite on
# it. The new lock is kept only when the suite passes; otherwise the old one is
# restored (and .venv re-synced to it) and the failing run's log is kept.
#
#   scripts/lock.sh            # upgrade everything, test, keep or restore
#   scripts/lock.sh --check    # only say whether uv.lock matches pyproject.toml
#   scripts/lock.sh --no-upgrade  # re-lock after editing pyproject.toml, keeping
#                                 # the locked versions that still satisfy it
# Extra arguments after -- go to pytest.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
UV="${UV:-$(command -v uv || ls "${XDG_CACHE_HOME:-$HOME/.cache}"/smgraph/uv-*/bin/uv 2>/dev/null | tail -1 || true)}"
[ -n "$UV" ] || { echo "error: uv not found; run scripts/test.sh once (it installs uv) or pip install uv" >&2; exit 1; }

mode=upgrade
if [ "${1:-}" = "--check" ]; then exec "$UV" lock --check; fi
if [ "${1:-}" = "--no-upgrade" ]; then mode=keep; shift; fi
[ "${1:-}" != "--" ] || shift

cp uv.lock /tmp/smgraph-uv.lock.bak
if [ "$mode" = upgrade ]; then "$UV" lock --upgrade; else "$UV" lock; fi
echo ">> the lock now differs from the last one in:"
git --no-pager diff --stat -- uv.lock || true
"$UV" tree --depth 1 --locked 2>/dev/null | head -40 || true

log="$ROOT/target/lock-refresh.log"
mkdir -p "$ROOT/target"
if bash scripts/test.sh "$@" 2>&1 | tee "$log"; then
    echo ">> the suite passed on the refreshed lock: commit uv.lock (and raise the lower bounds in pyproject.toml if you rely on new versions)"
else
    echo ">> the suite FAILED on the refreshed lock (log: $log); restoring the previous uv.lock" >&2
    cp /tmp/smgraph-uv.lock.bak uv.lock
    "$UV" sync --locked --extra test >/dev/null
    exit 1
fi
