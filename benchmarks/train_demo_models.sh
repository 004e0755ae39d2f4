#!/usr/bin/env bash
# The demo models of models/, trained the way the paper trains: the instance masks of the object
# table come from the same detector at training time as at test time (`make demo` curates its val
# split from the demo detector's masks).
#
#   bash benchmarks/train_demo_models.sh [WORK]        (default WORK = data/demo-models)
#   EXPORT=1 bash benchmarks/train_demo_models.sh      (also writes models/*.pt at the end)
#   JITTER_FROM=stage4.pt DETECTOR=models/maskrcnn-demo.pt bash benchmarks/train_demo_models.sh data/lamps/train
#                                                      (the committed SUP-NeRF: its last stage alone, below)
#
# 1. WORK/world: the synthetic world's nuScenes at the `varied` scale, seed 1 (96 train scenes of 4
#    keyframes, 2304 images; a third of the scenes each on nuScenes', KITTI's and Waymo's cameras, so
#    that the models keep their poses across datasets). Seed 1, because a world's scenes follow from
#    (seed, scene index) alone: at seed 0 the first scenes would lay out the same cars as the mini
#    world's val scenes that `make demo` and the model selection evaluate on.
# 2. WORK/maskrcnn: the demo detector trained on that split's exact instance masks
#    (supbench train-masks, DETECTOR_STEPS steps of 2 images, 2 threads).
# 3. WORK/masks/train.parquet: that detector's masks over the split; WORK/curated: the split
#    curated from them (the release's rules, as make demo).
# 4. WORK/runs/<method> then WORK/runs/<method>-box: SUP-NeRF and AutoRF, the demo card
#    (models/<method>.yaml) then the box-support fine-tuning (models/finetune/), side by side on one
#    thread each; then SUP-NeRF's later stages, each from the last: WORK/runs/supnerf-long
#    (models/finetune/supnerf-box-long.yaml), WORK/runs/supnerf-jitter (supnerf-roi-jitter.yaml: the ROI
#    jitter that keeps the pose across the datasets' crop margins) and WORK/runs/supnerf-jitter2
#    (supnerf-roi-jitter-long.yaml).
# 5. WORK/runs/pnet and WORK/runs/codenerf: the networks of the paper's framework ablation (PNet = E + P
#    trained alone on the pose loss; CodeNeRF = the decoder alone), their demo cards, side by side on one
#    thread each. MODELS=ablations runs this step alone, MODELS=main steps 1-4 alone; DETECTOR=models/maskrcnn-demo.pt takes the
#    committed detector instead of training one; TABLE_MASKS=simulated curates the table from the world's
#    simulated masks instead (the committed PNet and CodeNeRF:
#    MODELS=ablations TABLE_MASKS=simulated EXPORT=1 bash benchmarks/train_demo_models.sh).
# 6. With EXPORT=1: models/maskrcnn-demo.pt, models/supnerf-demo.pt, models/autorf-demo.pt (and
#    models/pnet-demo.pt, models/codenerf-demo.pt).
#
# Every step resumes: a rerun skips what is finished and goes on with what was interrupted (the
# trainings from their last checkpoint, the masks from their last shard), so it can run in several
# sittings. Measured times are in the model cards.
set -euo pipefail
WORK="${1:-data/demo-models}"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$HERE/.."
BIN="${BIN:-$ROOT/.venv/bin}"
DETECTOR_STEPS="${DETECTOR_STEPS:-3000}"
WORLD_SCALE="${WORLD_SCALE:-varied}"
WORLD_SEED="${WORLD_SEED:-1}"
MODELS="${MODELS:-all}"  # all, main (SUP-NeRF and AutoRF only), or ablations (PNet and CodeNeRF only)
mkdir -p "$WORK"
world="$WORK/world"
if [ ! -f "$world/synth_manifest.json" ]; then
  "$BIN/supbench" synth --out "$world" --scale "$WORLD_SCALE" --seed "$WORLD_SEED" --datasets nuscenes --quiet
fi
detector="${DETECTOR:-$WORK/maskrcnn/detector.pt}"
# TABLE_MASKS=simulated: the table curated from the world's simulated masks (no detector, no masks run;
# how the committed PNet and CodeNeRF were trained, for time), else from the detector's masks.
if [ "${TABLE_MASKS:-detector}" = simulated ]; then
  table="$WORK/curated/nuscenes-train-simulated"
  "$BIN/supbench" curate nuscenes --dataroot "$world/nuscenes" --split train --out "$table"
else
  table="$WORK/curated/nuscenes-train"
  if [ -z "${DETECTOR:-}" ]; then
    "$BIN/supbench" train-masks --dataroot "$world/nuscenes" --split train --out "$WORK/maskrcnn" \
      --steps "$DETECTOR_STEPS" --batch-size 2 --threads 2 --quiet
  fi
  "$BIN/supbench" masks nuscenes --dataroot "$world/nuscenes" --split train --classes all \
    --weights "$detector" --out "$WORK/masks/train.parquet"
  "$BIN/supbench" curate nuscenes --dataroot "$world/nuscenes" --split train \
    --masks "$WORK/masks/train.parquet" --out "$table"
fi
# The stages after the box-support fine-tuning, in order, each "CARD-SUFFIX:RUN-SUFFIX": a method runs those
# whose card models/finetune/<method>-<CARD-SUFFIX>.yaml exists (SUP-NeRF: all three), each from the last.
LATER_STAGES="box-long:long roi-jitter:jitter roi-jitter-long:jitter2"
last_stage() {  # the folder of a method's final stage
  local last="$WORK/runs/$1-box" stage
  for stage in $LATER_STAGES; do
    [ -f "$ROOT/models/finetune/$1-${stage%%:*}.yaml" ] && last="$WORK/runs/$1-${stage##*:}"
  done
  echo "$last"
}
train() {  # method: the card's demo stage, the box-support fine-tuning, then its later stages
  local m="$1"
  # On the varied world SUP-NeRF's first stage takes its own card (the demo card's rate diverged there).
  local first=("--card" "$ROOT/models/$m.yaml")
  if [ "$WORLD_SCALE" = varied ] && [ -f "$ROOT/models/finetune/$m-varied-from-scratch.yaml" ]; then
    first=("--card" "$ROOT/models/finetune/$m-varied-from-scratch.yaml")
  fi
  OMP_NUM_THREADS=1 "$BIN/supbench" train --method "$m" "${first[@]}" --data "$table" \
    --out "$WORK/runs/$m" --quiet
  OMP_NUM_THREADS=1 "$BIN/supbench" train --method "$m" --card "$ROOT/models/finetune/$m-box-support.yaml" \
    --init "$WORK/runs/$m/checkpoint.pt" --data "$table" --out "$WORK/runs/$m-box" --quiet
  local previous="$WORK/runs/$m-box" stage card
  for stage in $LATER_STAGES; do
    card="$ROOT/models/finetune/$m-${stage%%:*}.yaml"
    [ -f "$card" ] || continue
    OMP_NUM_THREADS=1 "$BIN/supbench" train --method "$m" --card "$card" \
      --init "$previous/checkpoint.pt" --data "$table" --out "$WORK/runs/$m-${stage##*:}" --quiet
    previous="$WORK/runs/$m-${stage##*:}"
  done
}
train_card() {  # method: its demo card alone (the ablation networks have one stage)
  OMP_NUM_THREADS=1 "$BIN/supbench" train --method "$1" --data "$table" --out "$WORK/runs/$1" --quiet
}
side_by_side() {  # two "function method" jobs on one thread each
  "$1" "$2" > "$WORK/train-$2.log" 2>&1 &
  local a=$!
  "$3" "$4" > "$WORK/train-$4.log" 2>&1 &
  local b=$!
  wait "$a" || { echo "$2 training failed: $WORK/train-$2.log" >&2; exit 1; }
  wait "$b" || { echo "$4 training failed: $WORK/train-$4.log" >&2; exit 1; }
}
export_to() {  # run folder, models/<name>-demo.pt
  "$BIN/python" -c "from supnerf_bench.models.train import export_checkpoint as e; e('$1', '$ROOT/models/$2-demo.pt')"
}
# JITTER_FROM=CHECKPOINT: SUP-NeRF's ROI-jitter stage alone, from that checkpoint, into
# WORK/runs/supnerf-committed-jitter. The committed stage 5 of 2026-12-25: the stage-4 model of commit
# 67d3d91 (`git show 67d3d91:models/supnerf-demo.pt`) on the varied world of WORLD_VERSION 2 (WORK =
# data/lamps/train); stage 4 was the stage-3 model of commit d093322 on the same world of version 1.
# STAGE_CARD=NAME (with JITTER_FROM): that card of models/finetune/ instead, into WORK/runs/NAME (the
# rotation-loss ablation beside stage 5, not adopted: STAGE_CARD=supnerf-flip-aware).
if [ -n "${JITTER_FROM:-}" ]; then
  card="${STAGE_CARD:-supnerf-roi-jitter}"
  run="$WORK/runs/$([ -n "${STAGE_CARD:-}" ] && echo "$card" || echo supnerf-committed-jitter)"
  OMP_NUM_THREADS="${THREADS:-2}" "$BIN/supbench" train --method supnerf --card "$ROOT/models/finetune/$card.yaml" \
    --init "$JITTER_FROM" --data "$table" --out "$run" --quiet
  if [ -n "${EXPORT:-}" ]; then export_to "$run" supnerf; fi
  echo "trained in $run"
  exit 0
fi
main=$([ "$MODELS" != ablations ] && echo 1 || true)
ablations=$([ "$MODELS" != main ] && echo 1 || true)
if [ -n "$main" ]; then
  side_by_side train supnerf train autorf
fi
if [ -n "$ablations" ]; then
  side_by_side train_card pnet train_card codenerf
fi
if [ -n "${EXPORT:-}" ]; then
  if [ -n "$main" ]; then
    # The committed detector is exported only when this run trained one.
    [ "$(realpath "$detector")" = "$(realpath "$ROOT/models/maskrcnn-demo.pt")" ] || cp "$detector" "$ROOT/models/maskrcnn-demo.pt"
    for m in supnerf autorf; do export_to "$(last_stage $m)" "$m"; done
  fi
  if [ -n "$ablations" ]; then
    for m in pnet codenerf; do export_to "$WORK/runs/$m" "$m"; done
  fi
fi
echo "trained in $WORK/runs: $([ -n "$main" ] && echo "$(last_stage supnerf) $(last_stage autorf) ")$([ -n "$ablations" ] && echo "pnet codenerf")"
