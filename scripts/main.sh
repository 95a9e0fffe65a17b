#!/usr/bin/env bash
# The main job from nothing: environment + install, then the datasets (all
# seven splits), the headline model (supervised NRI-rnn), and its evaluation
# on test_base. Every step is resumable: rerun it after an interruption and it
# continues where it stopped.
#
#   SMGRAPH_WORK    output folder (default ./work-output): data/, runs/, results/
#   SMGRAPH_DEVICE  cpu | cuda | auto (default auto: CUDA when there is a GPU)
#   SMGRAPH_SCALE   paper | small (default: paper on a GPU, small on the CPU).
#                   paper = the paper's protocol (2824 hands, 11 068 finger
#                   trials) and 30 epochs; small = 2 configurations x 2
#                   elasticities x 1 draw (about 100 hands), 10 epochs, which
#                   finishes in well under an hour on a 2-core CPU.
#   SMGRAPH_EPOCHS  training epochs (overrides the scale's default)
#   SMGRAPH_SEED    seed of data and training (default 0)
# Extra arguments go to `python -m softsim.generate`.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"

WORK="${SMGRAPH_WORK:-$ROOT/work-output}"
DEVICE="${SMGRAPH_DEVICE:-auto}"
SEED="${SMGRAPH_SEED:-0}"
if [ "$DEVICE" = "auto" ]; then
    DEVICE=$(python -c 'import torch; print("cuda" if torch.cuda.is_available() else "cpu")')
fi
SCALE="${SMGRAPH_SCALE:-$([ "$DEVICE" = "cuda" ] && echo paper || echo small)}"
case "$SCALE" in
    paper) gen_scale=(); train_scale=(); EPOCHS="${SMGRAPH_EPOCHS:-30}" ;;
    small) gen_scale=(--configs 2 --elasticities 2 --draws 1)
           train_scale=(--train-stride 5); EPOCHS="${SMGRAPH_EPOCHS:-10}" ;;
    *) echo "error: SMGRAPH_SCALE must be paper or small, got '$SCALE'" >&2; exit 2 ;;
esac
DATA="$WORK/data-$SCALE"
RUN="$WORK/runs/sup-nri-rnn-$SCALE"
RESULTS="$WORK/results-$SCALE"
mkdir -p "$DATA" "$RESULTS"
echo ">> device $DEVICE, scale $SCALE, outputs under $WORK"

echo ">> [1/3] datasets -> $DATA"
python -m softsim.generate --out "$DATA" --seed "$SEED" --device "$DEVICE" \
    "${gen_scale[@]}" --report "$RESULTS/generation.json" "$@"

echo ">> [2/3] training supervised NRI-rnn -> $RUN"
if [ -f "$RUN/last.pt" ]; then
    python -m smgraph.train --out "$RUN" --resume --epochs "$EPOCHS" --device "$DEVICE"
else
    python -m smgraph.train --data "$DATA" --model nri-rnn --edges supervised \
        --epochs "$EPOCHS" --seed "$SEED" --device "$DEVICE" "${train_scale[@]}" --out "$RUN"
fi

echo ">> [3/3] evaluating on test_base"
python -m smgraph.evaluate "$RUN" --data "$DATA" --split test_base --steps 10 \
    --device "$DEVICE" --json "$RESULTS/sup-nri-rnn_test_base.json" \
    --plots --plots-dir "$RESULTS/plots"

echo
echo "done. datasets:   $DATA"
echo "      model:      $RUN"
echo "      metrics:    $RESULTS/sup-nri-rnn_test_base.json"
echo "      plots:      $RESULTS/plots"
