# Ablation of SUP-NeRF's fifth stage, on the world of version 2 (the cars' lamps show), not adopted: the
# ROI-jitter card (models/finetune/supnerf-roi-jitter.yaml: its ROI jitter, rate and step seed, which made
# the committed fifth stage) with the geodesic rotation
# term added to every refiner iteration's corner loss (loss.w_rotation, pixels of the encoder's input per
# radian; models.pose_ops.geodesic_angle). Why: the corner distance under a yaw error a grows as the chord
# 2 r sin(a / 2), whose slope fades at a = 180 deg, so a front/back-flipped pose hardly feels the corner
# loss; the rotation angle's slope does not fade. The stage-4 model flipped 13 % of the views of its own
# training table, the same views from every random start: what it read, not where it started. Run side
# by side with the committed stage it changed the flips by one view at most, and the cross-dataset rule
# kept the stage without it (docs/models-and-training.md, "The lamps (world version 2)").
#   supbench train --method supnerf --card models/finetune/supnerf-flip-aware.yaml \
#     --init stage4.pt --data data/lamps/train/curated/nuscenes-train \
#     --out data/lamps/train/runs/supnerf-flip-aware    (stage4.pt: git show 67d3d91:models/supnerf-demo.pt)
demo:
  pose_module: refiner
  init: random
  encoder: {depth: 18, code_dim: 128, shortcut: true, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 64, support: box, support_margin: 0.1}
  loss: {w_occ: 0.1, w_pose: 0.01, pose_loss: disentangled, w_rotation: 10.0}
  train: {lr: 1.0e-4, batch_size: 16, steps: 2000, checkpoint_every: 100, grad_clip: 2.0, lr_schedule: cosine,
          seed: 3, roi_scale: [0.9, 1.4], roi_shift: 5.0}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
