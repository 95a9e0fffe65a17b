#!/usr/bin/env bash
# Pack what an offline GPU machine with its own Python and torch needs to train
# and evaluate from a copy of this checkout: the project's abi3 wheel (the Rust
# extension, built here) and the wheels of the store format's dependencies
# (zarr and its needs, in the versions uv.lock gives for that Python).
#
#   scripts/gpu_bundle.sh [OUT_DIR] [PYTHON_VERSION]   # default .whl/bundle 3.12
#
# On the GPU machine, in the checkout's copy (docs/gpu.md):
#   python3 -m pip install -q --no-index --no-deps --target /tmp/site OUT_DIR/deps/*.whl
#   python3 -m zipfile -e OUT_DIR/native/smgraph-*.whl /tmp/nat && cp /tmp/nat/smgraph/_native*.so smgraph/
#   export PYTHONPATH=/tmp/site:$PWD
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="${1:-$ROOT/.whl/bundle}"
PYV="${2:-3.12}"
source "$ROOT/scripts/env.sh"
mkdir -p "$OUT/deps" "$OUT/native"
# The store format's dependencies as the lock pins them for that Python.
"$UV" export --locked --no-hashes --no-emit-project --format requirements-txt \
    | python -c '
import sys
from packaging.markers import Marker
env = {"python_version": sys.argv[1], "python_full_version": sys.argv[1] + ".0",
       "sys_platform": "linux", "platform_system": "Linux", "platform_machine": "x86_64",
       "implementation_name": "cpython", "platform_python_implementation": "CPython"}
wanted = {"zarr", "numcodecs", "donfig", "google-crc32c", "msgspec"}
for line in sys.stdin:
    req, _, marker = line.strip().partition(";")
    name = req.split("==")[0].strip()
    if name in wanted and (not marker.strip() or Marker(marker).evaluate(env)):
        print(req.strip())
' "$PYV" > "$OUT/deps/requirements.txt"
[ -s "$OUT/deps/requirements.txt" ] || die "found no store dependencies for Python $PYV in uv.lock"
echo ">> dependencies for Python $PYV: $(tr '\n' ' ' < "$OUT/deps/requirements.txt")"
"$UV" run --no-project --with pip python -m pip download --quiet --no-deps --only-binary=:all: \
    --python-version "$PYV" --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    -d "$OUT/deps" -r "$OUT/deps/requirements.txt" || die "pip download failed (see above)"
"$UV" run --no-project --with "maturin>=1.9,<2" maturin build --release --quiet \
    -m "$ROOT/Cargo.toml" -o "$OUT/native" || die "maturin build failed (see above)"
echo ">> bundle in $OUT:"; ls -la "$OUT/deps" "$OUT/native"
