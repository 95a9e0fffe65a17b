#!/usr/bin/env bash
# The test suite from nothing: environment + editable install with the test
# extra, then `cargo test` (pure-Rust core) and `pytest` (Python + binding).
# Extra arguments go to pytest, e.g. `scripts/test.sh -k store -x`.
set -euo pipefail
SMGRAPH_EXTRAS=test source "$(dirname "${BASH_SOURCE[0]}")/env.sh"

echo ">> uv.lock agrees with pyproject.toml"
"$UV" lock --check || die "uv.lock is out of date with pyproject.toml: run scripts/lock.sh"

echo ">> ruff"
ruff check . && ruff format --check .

echo ">> cargo test"
cargo test --locked

echo ">> pytest"
# Small test tensors: one intra-op thread is fastest and avoids oversubscribing
# a busy 2-core machine.
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
status=0
python -m pytest "$@" || status=$?
if [ "$status" -eq 5 ]; then
    echo "error: pytest collected no tests" >&2
    exit 1
fi
exit "$status"
