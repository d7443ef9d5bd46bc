#!/usr/bin/env bash
# Rebuild the shipped checkpoints from scratch with one command (seed 0 everywhere), printing the wall
# time of every stage:
#   1. collect: expert episodes of both simulators (splits by seed: train 100-129, val 130-134, test =
#      the suite's seeds), and DART episodes (the expert's controls perturbed) on the training seeds of
#      both simulators (on SUMO our planner labels them: SUMO's driver plans nothing we can read);
#   2. train a first SparseAD `small` on them (a shorter schedule: it only has to drive stage 3);
#   3. DAgger: that model drives the training seeds of both simulators, the expert labels every state it
#      visits (our planner on SUMO);
#   4. train the shipped SparseAD `small` from scratch on expert + DART + DAgger;
#   5. train the ego-status MLP on the same frames.
# Same seeds, code and thread count -> the same validation numbers.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/rebuild}
OUT=${OUT:-runs/rebuild}
ROUND1_STEPS=${ROUND1_STEPS:-600}
FINAL_STEPS=${FINAL_STEPS:-}  # empty: TrainConfig's default schedule
SPARSEAD=.venv/bin/sparsead

stage() {  # stage NAME COMMAND...: run it, then print its wall time
    local name=$1 start=$SECONDS
    shift
    echo "== stage ${name}: $*"
    "$@"
    echo "== stage ${name} took $(( (SECONDS - start) / 60 )) min $(( (SECONDS - start) % 60 )) s"
}

stage collect $SPARSEAD collect --suite default --train-seeds 100-129 --val-seeds 130-134 --sources expert,dart \
    --planner-labels-on-sumo --out "$DATA"
stage train-round1 $SPARSEAD train --config small --data "$DATA" --sources expert,dart --steps "$ROUND1_STEPS" \
    --threads 2 --seed 0 --out "$OUT/round1" --checkpoint "$OUT/round1/sparsead_small.safetensors"
stage dagger $SPARSEAD collect --suite default --train-seeds 100-129 --val-seeds 130-134 --sources dagger \
    --driver sparsead --driver-checkpoint "$OUT/round1/sparsead_small.safetensors" --planner-labels-on-sumo \
    --out "$DATA"
stage train $SPARSEAD train --config small --data "$DATA" --sources expert,dart,dagger ${FINAL_STEPS:+--steps "$FINAL_STEPS"} \
    --threads 2 --seed 0 --out "$OUT/sparsead-small" --checkpoint sparsead/checkpoints/sparsead_small.safetensors
stage train-ego-mlp env OMP_NUM_THREADS=1 $SPARSEAD train --model ego-mlp --data "$DATA" --sources expert,dart \
    --epochs 60 --seed 0 --out "$OUT/ego-mlp" --checkpoint sparsead/checkpoints/ego_mlp.safetensors
echo "== rebuild took $(( SECONDS / 60 )) min $(( SECONDS % 60 )) s"
