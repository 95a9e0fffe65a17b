#!/usr/bin/env bash
# The main job from nothing: environment + install, then the paper's datasets
# (all seven splits), the headline model (supervised NRI-rnn), and its
# evaluation on test_base. Every step is resumable: rerun it after an
# interruption and it continues where it stopped.
#
#   SMGRAPH_WORK    output folder (default ./work-output): data/, runs/, results/
#   SMGRAPH_DEVICE  cpu | cuda | auto (default auto: CUDA when there is a GPU)
#   SMGRAPH_EPOCHS  training epochs (default 30; early stopping on valid)
#   SMGRAPH_SEED    seed of data and training (default 0)
# Extra arguments go to `python -m softsim.generate` (e.g. --configs 10).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"

WORK="${SMGRAPH_WORK:-$ROOT/work-output}"
DEVICE="${SMGRAPH_DEVICE:-auto}"
EPOCHS="${SMGRAPH_EPOCHS:-30}"
SEED="${SMGRAPH_SEED:-0}"
DATA="$WORK/data"
RUN="$WORK/runs/sup-nri-rnn"
RESULTS="$WORK/results"
mkdir -p "$DATA" "$RESULTS"

gen_device=()
[ "$DEVICE" = "auto" ] || gen_device=(--device "$DEVICE")

echo ">> [1/3] datasets -> $DATA"
python -m softsim.generate --out "$DATA" --seed "$SEED" "${gen_device[@]}" "$@"

echo ">> [2/3] training supervised NRI-rnn -> $RUN"
resume=()
[ ! -f "$RUN/last.pt" ] || resume=(--resume)
python -m smgraph.train --data "$DATA" --model nri-rnn --edges supervised \
    --epochs "$EPOCHS" --seed "$SEED" --device "$DEVICE" --out "$RUN" "${resume[@]}"

echo ">> [3/3] evaluating on test_base"
python -m smgraph.evaluate "$RUN" --data "$DATA" --split test_base --steps 10 \
    --device "$DEVICE" --json "$RESULTS/sup-nri-rnn_test_base.json" --plots --plots-dir "$RESULTS/plots"

echo
echo "done. datasets:   $DATA"
echo "      model:      $RUN"
echo "      metrics:    $RESULTS/sup-nri-rnn_test_base.json"
echo "      plots:      $RESULTS/plots"
