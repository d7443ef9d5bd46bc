#!/usr/bin/env bash
# Rebuild the shipped checkpoints from scratch with one command (seed 0 everywhere):
#   1. collect expert data from both simulators (splits by seed; DART on highway-env),
#   2. train a first SparseAD `small` on it (round 1),
#   3. collect the round-1 policy's own states, labelled by the expert (DAgger), plus DART on SUMO,
#      both labelled by our planner where SUMO's driver cannot label (scenarios/suites/train-perturbed.toml),
#   4. train the shipped SparseAD `small` from scratch on everything, and the ego-status MLP on the same data.
# On 2 CPU cores: ~20 min + ~25 min + ~15 min + ~27 min. Same seeds and code -> same validation numbers.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/expert}
OUT=${OUT:-runs/rebuild}
SEEDS=(--train-seeds 100-129 --val-seeds 130-134)
.venv/bin/sparsead collect --suite default "${SEEDS[@]}" --sources expert,dart --out "$DATA"
.venv/bin/sparsead train --config small --data "$DATA" --sources expert,dart --steps 3600 --seed 0 \
    --out "$OUT/round1" --checkpoint "$OUT/round1/sparsead_small.safetensors"
.venv/bin/sparsead collect --suite train-perturbed "${SEEDS[@]}" --sources dart,dagger --planner-labels-on-sumo \
    --driver sparsead --driver-checkpoint "$OUT/round1/sparsead_small.safetensors" --out "$DATA"
.venv/bin/sparsead train --config small --data "$DATA" --sources expert,dart,dagger --steps 3600 --seed 0 \
    --out "$OUT/sparsead-small" --checkpoint sparsead/checkpoints/sparsead_small.safetensors
.venv/bin/sparsead train --model ego-mlp --data "$DATA" --sources expert,dart,dagger --epochs 60 --seed 0 \
    --out "$OUT/ego-mlp" --checkpoint sparsead/checkpoints/ego_mlp.safetensors
