# Model card: pnet
description: >-
  PNet (E + P), the pose network of the SUP-NeRF paper's ablation "Impact of object NeRF framework": SUP-NeRF's image encoder (its pose branch) and iterative pose refiner, trained alone on the pose loss (no decoder). It renders nothing; it gives autorf-pnet and codenerf-pnet their start (--init pose-network --pose-network CHECKPOINT).
# The published configuration: SUP-NeRF's encoder and refiner without the shape and texture branches.
paper:
  pose_module: refiner
  init: random
  nerf: false
  encoder: {depth: 34, code_dim: 256, shortcut: false, code_branches: false, width_multiplier: 1.0, input_size: 128}
  decoder: {width: 256, code_dim: 256, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 256, hidden: 256, iterations: 3}
  render: {grid: 32, samples: 64, margin: 5.0, train_rays: 1024}
  loss: {w_occ: 0.1, w_pose: 0.01}
  train: {lr: 1.0e-4, batch_size: 48, steps: 40000}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
# A configuration that trains on a laptop CPU: the demo SUP-NeRF's encoder and refiner, its disentangled pose
# loss, gradient clipping and cosine schedule (models/supnerf.yaml says why each).
demo:
  pose_module: refiner
  init: random
  nerf: false
  encoder: {depth: 18, code_dim: 128, shortcut: false, code_branches: false, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 64}
  loss: {w_occ: 0.1, w_pose: 0.01, pose_loss: disentangled}
  train: {lr: 5.0e-4, batch_size: 16, steps: 4000, checkpoint_every: 100, grad_clip: 5.0, lr_schedule: cosine}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
# Demo checkpoint (models/pnet-demo.pt, 2026-12-24): this demo configuration, 4000 steps of 16 objects in 1265 s
# of one thread of a 2-core AMD EPYC (beside the CodeNeRF training and other jobs), on the train-scale world's
# nuScenes train split curated from the world's simulated masks (4168 views; MODELS=ablations
# TABLE_MASKS=simulated bash benchmarks/train_demo_models.sh: the detector's masks of the SUP-NeRF and AutoRF
# demo models would have cost another 25-50 min of masks here). Loss (corners after refiner iterations 1 / 2 / 3,
# the corner head's) at steps 100, 1000, 2000, 3000, 4000: 13.6 / 13.3 / 13.3 / 12.9, 10.5 / 6.0 / 5.3 / 10.8,
# 10.0 / 3.4 / 3.0 / 4.2, 5.3 / 3.5 / 1.8 / 2.6, 5.1 / 2.0 / 1.4 / 2.3 (every 10 steps:
# data/demo-models/runs/pnet/metrics.jsonl). FF on all 307 views of the demo's val split (the detector's masks;
# benchmarks/ff_pose.py): RE mean 44.5 / median 10.3 deg, 68 above 90 deg (22.1 %), TE mean 0.94 / median
# 0.57 m; the demo SUP-NeRF (trained jointly, three stages, on the detector's masks): 26.7 / 4.6 deg, 39
# (12.7 %), 0.80 / 0.43 m.
