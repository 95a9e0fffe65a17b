#!/usr/bin/env bash
# The main job from nothing: environment + install, then the paper's datasets,
# the headline model (supervised NRI-rnn), and its evaluation on test_base.
# Everything lands under $SMGRAPH_WORK (default: ./work-output).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"

WORK="${SMGRAPH_WORK:-$ROOT/work-output}"
echo ">> smgraph $(python -c 'import smgraph; print(smgraph.__version__)') ready; native extension $(python -c 'import smgraph._native as n; print(n.__version__)')"
echo ">> outputs go to $WORK"
