#!/usr/bin/env bash
# Rebuild the shipped checkpoints from scratch with one command (seed 0 everywhere), printing the wall
# time of every stage:
#   1. collect: expert episodes of both simulators (splits by seed: train 100-129, val 130-134, test =
#      the suite's seeds), and DART episodes (the expert's controls perturbed) on the training seeds of
#      both simulators (on SUMO our planner labels them: SUMO's driver plans nothing we can read);
#   2. train a first SparseAD `small` on them (a shorter schedule: it only has to drive stage 3);
#   3. DAgger: that model drives the training seeds of both simulators, the expert labels every state it
#      visits (our planner on SUMO);
#   4. train SparseAD `small` from scratch on expert + DART + DAgger (the base model);
#   5. DAgger fine-tune, round 1: a fresh dataset of expert, DART and DAgger episodes where the base model
#      drives, and 700 steps from the base model on it;
#   6. round 2: the round-1 model drives the training seeds (DAgger, tagged round2, into the same dataset),
#      and 700 steps from the round-1 model on all of it;
#   7. 700 more steps from the round-2 model on the same data with the plan loss's lateral term weighted
#      4x (`plan_lateral_weight`);
#   8. that model drives the training seeds (a fresh dataset of expert, DART and DAgger episodes), and its
#      planner alone (perception frozen) is fine-tuned 700 steps with the plan map cue switched on
#      (`plan_map_geometry`);
#   9. the map-cue model drives the training seeds (DAgger, tagged round4, into the same dataset), and its
#      planner alone is fine-tuned 700 steps on all of it with the lane snap switched on
#      (`plan_lane_snap`): the shipped SparseAD `small`;
#  10. the raster model (`sparsead-raster`): the shipped SparseAD drives the training seeds (a fresh dataset
#      of expert, DART and DAgger episodes), and a SparseAD with the raster token source is trained on it,
#      warm-started from the shipped checkpoint (its config and every weight the two share; the CNN and
#      the decoders' sampling start fresh; the rasters drawn on the fly from the stored scenes). Its CNN
#      stops at stride 4 (32 x 32 cells of 3.2 m: two cars side by side in adjacent lanes fall in one 6.4 m
#      cell of the default stride 8), and a cell within 2.5 m of an object may propose it (a 3.2 m cell's
#      centre lies up to 2.26 m from a point in it);
#  11. train the ego-status MLP on the expert and DART frames of stage 1.
# Same seeds, code and thread count -> the same validation numbers. On 2 cores, stage 5 took 33 min of
# collection and 31 min of training, stage 6 20 and 38 min, stage 7 37 min, stage 8 37 and 30 min, stage 9's
# training 38 min (measured), on top of stages 1-4.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/rebuild}
DATA_FT=${DATA_FT:-data/rebuild-finetune}
DATA_MAP=${DATA_MAP:-data/rebuild-map}
DATA_RASTER=${DATA_RASTER:-data/rebuild-raster}
RASTER_STEPS=${RASTER_STEPS:-640}
OUT=${OUT:-runs/rebuild}
ROUND1_STEPS=${ROUND1_STEPS:-600}
FINAL_STEPS=${FINAL_STEPS:-}  # empty: TrainConfig's default schedule
FINETUNE_STEPS=${FINETUNE_STEPS:-700}
FINETUNE_LR=${FINETUNE_LR:-7.5e-4}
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
BASE="$OUT/sparsead-small/sparsead_small.safetensors"
ROUND1="$OUT/finetune-1/sparsead_small.safetensors"
ROUND2="$OUT/finetune-2/sparsead_small.safetensors"
LATERAL="$OUT/finetune-lateral/sparsead_small.safetensors"
MAP="$OUT/finetune-map/sparsead_small.safetensors"
stage train $SPARSEAD train --config small --data "$DATA" --sources expert,dart,dagger ${FINAL_STEPS:+--steps "$FINAL_STEPS"} \
    --threads 2 --seed 0 --out "$OUT/sparsead-small" --checkpoint "$BASE"
stage collect-finetune $SPARSEAD collect --suite default --train-seeds 100-129 --val-seeds 130-134 \
    --sources expert,dart,dagger --driver sparsead --driver-checkpoint "$BASE" --planner-labels-on-sumo --out "$DATA_FT"
stage finetune-1 $SPARSEAD train --config small --data "$DATA_FT" --sources expert,dart,dagger --init-from "$BASE" \
    --steps "$FINETUNE_STEPS" --lr "$FINETUNE_LR" --threads 2 --seed 0 --out "$OUT/finetune-1" --checkpoint "$ROUND1"
stage dagger-round2 $SPARSEAD collect --suite default --train-seeds 100-129 --val-seeds 130-134 --sources dagger \
    --driver sparsead --driver-checkpoint "$ROUND1" --planner-labels-on-sumo --tag round2 --out "$DATA_FT"
stage finetune-2 $SPARSEAD train --config small --data "$DATA_FT" --sources expert,dart,dagger --init-from "$ROUND1" \
    --steps "$FINETUNE_STEPS" --lr "$FINETUNE_LR" --threads 2 --seed 0 --out "$OUT/finetune-2" --checkpoint "$ROUND2"
stage finetune-lateral $SPARSEAD train --config small --data "$DATA_FT" --sources expert,dart,dagger --init-from "$ROUND2" \
    --model-option plan_lateral_weight=4 --steps "$FINETUNE_STEPS" --lr "$FINETUNE_LR" --threads 2 --seed 0 \
    --out "$OUT/finetune-lateral" --checkpoint "$LATERAL"
stage collect-map $SPARSEAD collect --suite default --train-seeds 100-129 --val-seeds 130-134 \
    --sources expert,dart,dagger --driver sparsead --driver-checkpoint "$LATERAL" --planner-labels-on-sumo --out "$DATA_MAP"
stage finetune-map $SPARSEAD train --config small --data "$DATA_MAP" --sources expert,dart,dagger --init-from "$LATERAL" \
    --model-option plan_map_geometry=true --model-option plan_lateral_weight=4 --planner-fraction 1 \
    --steps "$FINETUNE_STEPS" --lr "$FINETUNE_LR" --threads 2 --seed 0 --out "$OUT/finetune-map" --checkpoint "$MAP"
stage dagger-map $SPARSEAD collect --suite default --train-seeds 100-129 --val-seeds 130-134 --sources dagger \
    --driver sparsead --driver-checkpoint "$MAP" --planner-labels-on-sumo --tag round4 --out "$DATA_MAP"
stage finetune-snap $SPARSEAD train --config small --data "$DATA_MAP" --sources expert,dart,dagger --init-from "$MAP" \
    --model-option plan_map_geometry=true --model-option plan_lateral_weight=4 --model-option plan_lane_snap=true \
    --planner-fraction 1 --steps "$FINETUNE_STEPS" --lr "$FINETUNE_LR" --threads 2 --seed 0 --out "$OUT/finetune-snap" \
    --checkpoint sparsead/checkpoints/sparsead_small.safetensors
stage collect-raster $SPARSEAD collect --suite default --train-seeds 100-129 --val-seeds 130-134 \
    --sources expert,dart,dagger --driver sparsead --driver-checkpoint sparsead/checkpoints/sparsead_small.safetensors \
    --planner-labels-on-sumo --out "$DATA_RASTER"
stage train-raster $SPARSEAD train --data "$DATA_RASTER" --sources expert,dart,dagger \
    --warm-start-from sparsead/checkpoints/sparsead_small.safetensors --model-option token_source=raster \
    --model-option raster_backbone_channels=32 --model-option proposal_gate_m=2.5 \
    --steps "$RASTER_STEPS" --val-every 320 --threads 2 --seed 0 --out "$OUT/raster" \
    --checkpoint sparsead/checkpoints/sparsead_raster_small.safetensors
stage train-ego-mlp env OMP_NUM_THREADS=1 $SPARSEAD train --model ego-mlp --data "$DATA" --sources expert,dart \
    --epochs 60 --seed 0 --out "$OUT/ego-mlp" --checkpoint sparsead/checkpoints/ego_mlp.safetensors
echo "== rebuild took $(( SECONDS / 60 )) min $(( SECONDS % 60 )) s"
