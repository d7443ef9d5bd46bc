#!/usr/bin/env bash
# Rebuild the shipped checkpoints from scratch with one command (seed 0 everywhere): collect the
# expert data of both simulators (splits by seed; DART episodes on highway-env), train SparseAD
# `small` on it and the ego-status MLP on the same frames, into sparsead/checkpoints/.
# On 2 CPU cores: ~20 min of collection, ~26 min of SparseAD training, ~1.5 min for the MLP.
# Same seeds, code and thread count -> the same validation numbers (see the closing note of issue 5).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/rebuild}
OUT=${OUT:-runs/rebuild}
.venv/bin/sparsead collect --suite default --train-seeds 100-129 --val-seeds 130-134 --sources expert,dart --out "$DATA"
.venv/bin/sparsead train --config small --data "$DATA" --sources expert,dart --steps 3600 --threads 2 --seed 0 \
    --out "$OUT/sparsead-small" --checkpoint sparsead/checkpoints/sparsead_small.safetensors
OMP_NUM_THREADS=1 .venv/bin/sparsead train --model ego-mlp --data "$DATA" --sources expert,dart --epochs 60 --seed 0 \
    --out "$OUT/ego-mlp" --checkpoint sparsead/checkpoints/ego_mlp.safetensors
