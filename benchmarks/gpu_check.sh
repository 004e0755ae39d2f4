#!/usr/bin/env bash
# GPU check: run time at the paper configuration on synthetic inputs, on CUDA; installs nothing.
#
#   bash benchmarks/gpu_check.sh OUT_DIR
#
# Writes OUT_DIR/runtime.csv and OUT_DIR/runtime.json (benchmarks/runtime.py; TF32 matmuls, CUDA
# synchronised timing) and prints the table and the batched/sequential ratios. Sized to finish in
# under 5 minutes on one H100: sequential (the paper's protocol) on 4 objects, the fast path at
# B = 1, 8, 32, 128 (at most 4 batches each, 128 objects). PRECISION=bfloat16: bf16 autocast of the
# decoder. Exits 3 with "no CUDA device: ..." when there is none. Without a GPU, a dry run:
#   DEVICE=cpu OBJECTS=2 BATCHES=1,2 SEQUENTIAL_OBJECTS=1 ITERS=1,2 METHODS=supnerf bash benchmarks/gpu_check.sh DIR
set -euo pipefail
OUT="${1:?usage: benchmarks/gpu_check.sh OUT_DIR}"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
PY="${PYTHON:-$HERE/../.venv/bin/python}"
[ -x "$PY" ] || PY=python3
exec "$PY" "$HERE/runtime.py" --out "$OUT" --config paper --methods "${METHODS:-supnerf,autorf-fcos}" \
  --device "${DEVICE:-cuda}" --batches "${BATCHES:-1,8,32,128}" --objects "${OBJECTS:-128}" \
  --sequential-objects "${SEQUENTIAL_OBJECTS:-4}" --precision "${PRECISION:-float32}" --min-weight 1e-4 \
  --iters "${ITERS:-20,50}"
