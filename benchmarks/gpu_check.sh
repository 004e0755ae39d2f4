#!/usr/bin/env bash
# GPU check: the release protocol and the toolkit's run time on CUDA; installs nothing.
#
#   bash benchmarks/gpu_check.sh OUT_DIR          (make gpu-check: OUT_DIR = reports/gpu-check)
#
# 1. benchmarks/gpu_check.py: the release protocol on CUDA - parity of both architectures with the
#    CPU references of ../shared/release (max deviation per array), then seconds per object of FF
#    and FF + 50 AdamW steps at B = 1, 8, 32, 128 in float32, tf32 and bfloat16 (SUP-NeRF; ARCHS=
#    supnerf,autorfmix for both): OUT_DIR/release_parity.csv, release_runtime.csv.
# 2. benchmarks/runtime.py: the toolkit at the paper configuration, sequential (the paper's
#    protocol) on 4 objects and the fast path at B = 1, 8, 32, 128: OUT_DIR/runtime.csv, runtime.json
#    (TF32 matmuls, CUDA synchronised timing). PRECISION=bfloat16: bf16 autocast of its decoder.
# Then OUT_DIR/README.md holds the three tables side by side. Sized to finish in under 5 minutes on
# one H100. Exits 3 with "no CUDA device: ..." when there is none. Without a GPU, the dry run
# (CPU, toy sizes; what CI runs):
#   DRY_RUN=1 bash benchmarks/gpu_check.sh DIR
set -euo pipefail
OUT="${1:?usage: benchmarks/gpu_check.sh OUT_DIR}"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
PY="${PYTHON:-$HERE/../.venv/bin/python}"
[ -x "$PY" ] || PY=python3
if [ -n "${DRY_RUN:-}" ]; then
  DEVICE=cpu OBJECTS=2 BATCHES=1,2 SEQUENTIAL_OBJECTS=1 ITERS=1,2 METHODS=supnerf
  RELEASE_FLAGS=(--dry-run)
else
  RELEASE_FLAGS=(--device "${DEVICE:-cuda}" --batches "${BATCHES:-1,8,32,128}")
fi
mkdir -p "$OUT"
# The toolkit's table first, so that the release's README.md shows it beside its own.
"$PY" "$HERE/runtime.py" --out "$OUT" --config paper --methods "${METHODS:-supnerf,autorf-fcos}" \
  --device "${DEVICE:-cuda}" --batches "${BATCHES:-1,8,32,128}" --objects "${OBJECTS:-128}" \
  --sequential-objects "${SEQUENTIAL_OBJECTS:-4}" --precision "${PRECISION:-float32}" --min-weight 1e-4 \
  --iters "${ITERS:-20,50}"
exec "$PY" "$HERE/gpu_check.py" --out "$OUT" --archs "${ARCHS:-supnerf}" "${RELEASE_FLAGS[@]}"
