#!/usr/bin/env bash
# The main job from nothing: environment + install, the datasets, three models
# trained on them (the headline supervised NRI-rnn, the MLP baseline and the
# last-position reference), their evaluation on test_base (unseen hands and
# motions, the stored node order) and test_shuffle (node order permuted: only a
# model that infers the graph can tell which node is which), figures, and a
# closing summary table (printed, and written as results-SCALE/summary.md and
# summary.json beside the evaluation JSONs). Every step is resumable: rerun the
# script after an interruption and it continues where it stopped.
#
#   SMGRAPH_WORK    output folder (default ./work-output): data-SCALE/,
#                   runs/*-SCALE/, results-SCALE/ (evaluation JSONs, summary, plots/)
#   SMGRAPH_DEVICE  cpu | cuda | auto (default auto: CUDA when there is a GPU)
#   SMGRAPH_SCALE   paper | small | tiny (default: paper on a GPU, small on the CPU)
#   SMGRAPH_EPOCHS  NRI-rnn training epochs (overrides the scale's default)
#   SMGRAPH_SEED    seed of data and training (default 0)
# Extra arguments go to `python -m softsim.generate`.
#
# Scales (what they simulate and train):
#   paper  the paper's protocol, all seven splits (2824 hands, 11 068 finger
#          trials); NRI-rnn at the default sizes (encoder 256, decoder 400
#          hidden units, lr 5e-4, batch 32) for 30 epochs, the MLP (256 hidden)
#          for 30 epochs. Meant for a GPU.
#   small  30 training configurations x 1 elasticity x 1 draw, the four splits
#          the job uses (train 90, valid 30, test_base 52, test_shuffle 90
#          hands); NRI-rnn with 64 hidden units (encoder and decoder), lr 2e-3,
#          batch 16, every 5th training window, 15 epochs; the MLP (256 hidden,
#          lr 1e-3) on every 2nd window for 15 epochs; one torch thread each, the
#          baselines trained beside the NRI-rnn on the second core. Chosen from
#          measurements (docs/training.md, "The main job's small scale"):
#          fewer training configurations leave the encoder unsure about fingers
#          on neighbouring slots of the unseen test hands. Measured from a
#          fresh clone on the 2-core AMD EPYC VM while other jobs loaded it
#          (load average 5.6-11): the job 8 min 31 s (datasets 3 min 25 s,
#          training 4 min 34 s, evaluation and summary 32 s) after 3 min 01 s
#          of environment set-up (again with it in place: 9 min 52 s at load
#          average up to 29); NRI-rnn MSEn_10 0.249 with edge accuracy
#          0.994 on test_base, 0.193 and 0.999 on test_shuffle; the MLP
#          0.105 and 4.97; the README has the table.
#   tiny   a smoke test of every step (1 configuration, 70 frames, 2 training
#          batches): about 2 min of CPU, most of it starting Python eleven
#          times (tests/test_main_job.py runs the same steps in one process).
#          Its numbers mean nothing.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"

WORK="${SMGRAPH_WORK:-$ROOT/work-output}"
DEVICE="${SMGRAPH_DEVICE:-auto}"
SEED="${SMGRAPH_SEED:-0}"
if [ "$DEVICE" = "auto" ]; then
    # torch is asked only where a GPU driver exists (importing torch costs seconds)
    if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then
        DEVICE=$(python -c 'import torch; print("cuda" if torch.cuda.is_available() else "cpu")')
    else
        DEVICE=cpu
    fi
fi
case "$DEVICE" in
    cpu|cuda) ;;
    *) echo "error: SMGRAPH_DEVICE must be cpu, cuda or auto, got '$DEVICE'" >&2; exit 2 ;;
esac
SCALE="${SMGRAPH_SCALE:-$([ "$DEVICE" = "cuda" ] && echo paper || echo small)}"
threads=()
[ "$DEVICE" = "cpu" ] && threads=(--threads 1)
case "$SCALE" in
    paper)
        gen_scale=()
        nri_train=()
        mlp_train=()
        EPOCHS="${SMGRAPH_EPOCHS:-30}"; MLP_EPOCHS=30 ;;
    small)
        gen_scale=(--configs 30 --elasticities 1 --draws 1
                   --splits train valid test_base test_shuffle)
        nri_train=(--encoder-hidden 64 --decoder-hidden 64 --lr 2e-3 --batch-size 16
                   --train-stride 5)
        mlp_train=(--lr 1e-3 --train-stride 2)
        EPOCHS="${SMGRAPH_EPOCHS:-15}"; MLP_EPOCHS=15 ;;
    tiny)
        gen_scale=(--configs 1 --elasticities 1 --draws 1 --frames 70
                   --splits train valid test_base test_shuffle)
        nri_train=(--encoder-hidden 8 --decoder-hidden 8 --batch-size 4
                   --max-train-batches 2)
        mlp_train=(--extra '{"baseline_hidden": 8}' --batch-size 4 --max-train-batches 2)
        EPOCHS="${SMGRAPH_EPOCHS:-1}"; MLP_EPOCHS=1 ;;
    *) echo "error: SMGRAPH_SCALE must be paper, small or tiny, got '$SCALE'" >&2; exit 2 ;;
esac
DATA="$WORK/data-$SCALE"
RUNS="$WORK/runs"
RESULTS="$WORK/results-$SCALE"
LOGS="$RESULTS/logs"
mkdir -p "$DATA" "$RUNS" "$LOGS"
# step N TEXT: a step's header with the time since the script started
step() { printf '>> [%s, %d min %02d s] %s\n' "$1" $((SECONDS / 60)) $((SECONDS % 60)) "$2"; }
echo ">> device $DEVICE, scale $SCALE, outputs under $WORK"

step 1/4 "datasets -> $DATA"
python -m softsim.generate --out "$DATA" --seed "$SEED" --device "$DEVICE" \
    "${gen_scale[@]}" --report "$RESULTS/generation.json" "$@"

# train NAME EPOCHS ARGS...: a fresh run, or the continuation of an interrupted one
progress=()
train() {
    local name="$1" epochs="$2"; shift 2
    local run="$RUNS/$name-$SCALE"
    if [ -f "$run/last.pt" ]; then
        python -m smgraph.train --out "$run" --resume --epochs "$epochs" \
            --device "$DEVICE" "${threads[@]}" "${progress[@]}"
    else
        python -m smgraph.train --data "$DATA" --out "$run" --epochs "$epochs" \
            --seed "$SEED" --device "$DEVICE" "${threads[@]}" "${progress[@]}" "$@"
    fi
}

# evaluate NAME SPLIT [--plots]: metrics JSON (and figures) of one run on one split
evaluate() {
    local name="$1" split="$2"; shift 2
    local plots=()
    [ "${1:-}" = "--plots" ] && plots=(--plots --plots-dir "$RESULTS/plots/${name}_$split")
    python -m smgraph.evaluate "$RUNS/$name-$SCALE" --data "$DATA" --split "$split" \
        --steps 10 --device "$DEVICE" --json "$RESULTS/${name}_$split.json" \
        "${plots[@]}" >/dev/null
    echo "   $name on $split -> $RESULTS/${name}_$split.json"
}

baselines() {
    local progress=(--no-progress)  # a log file, no progress bars
    train last 1 --model last
    train mlp "$MLP_EPOCHS" --model mlp "${mlp_train[@]}"
    for split in test_base test_shuffle; do
        evaluate last "$split"
        evaluate mlp "$split"
    done
}

step 2/4 "training: supervised NRI-rnn -> $RUNS/sup-nri-rnn-$SCALE; the baselines
   (last position, MLP) beside it, log in $LOGS/baselines.log"
baselines >"$LOGS/baselines.log" 2>&1 &
baselines_pid=$!
train sup-nri-rnn "$EPOCHS" --model nri-rnn --edges supervised "${nri_train[@]}"
if ! wait "$baselines_pid"; then
    cat "$LOGS/baselines.log" >&2
    echo "error: training or evaluating the baselines failed (log above)" >&2
    exit 1
fi

step 3/4 "evaluating on test_base and test_shuffle (figures of NRI-rnn)"
grep '^   ' "$LOGS/baselines.log" || true
for split in test_base test_shuffle; do
    evaluate sup-nri-rnn "$split" --plots
done

step 4/4 "summary"
python -m smgraph.summary "$RESULTS"

echo
printf 'done in %d min %02d s. datasets: %s\n' $((SECONDS / 60)) $((SECONDS % 60)) "$DATA"
echo "      models:   $RUNS/{last,mlp,sup-nri-rnn}-$SCALE"
echo "      metrics:  $RESULTS/*_test_base.json, *_test_shuffle.json"
echo "      summary:  $RESULTS/summary.md, summary.json"
echo "      plots:    $RESULTS/plots/sup-nri-rnn_{test_base,test_shuffle}/"
