# Model card: supnerf
description: >-
  SUP-NeRF (Guo et al., ECCV 2024): encoder with separate shape/texture/pose layer-4 branches and the cross-task shortcut, an iterative pose refiner (3 iterations from a random pose), CodeNeRF decoder; trained jointly.
# The published configuration (the authors' release: ResNet-34 layout, 49.8 M parameters for SUP-NeRF).
paper:
  pose_module: refiner
  init: random
  encoder: {depth: 34, code_dim: 256, shortcut: true, width_multiplier: 1.0, input_size: 128}
  decoder: {width: 256, code_dim: 256, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 256, hidden: 256, iterations: 3}
  render: {grid: 32, samples: 64, margin: 5.0, train_rays: 1024}
  loss: {w_occ: 0.1, w_pose: 0.01}
  train: {lr: 1.0e-4, batch_size: 48, steps: 40000}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
# A configuration that trains on a laptop CPU (sized from measurement, see the README).
demo:
  pose_module: refiner
  init: random
  encoder: {depth: 18, code_dim: 128, shortcut: true, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 64}
  loss: {w_occ: 0.1, w_pose: 0.01, pose_loss: disentangled}
  train: {lr: 5.0e-4, batch_size: 16, steps: 3000, checkpoint_every: 100, grad_clip: 5.0, lr_schedule: cosine}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
# Demo checkpoint (models/supnerf-demo.pt): this demo configuration for 3000 steps of 16 objects on
# nuScenes-synth train (1685 s on one thread of this 2-core CPU), then 400 steps of fine-tuning with the box
# support (models/finetune/supnerf-box-support.yaml, 244 s), which makes `--sampling box` exact. Feed-forward
# pose on all 329 nuScenes-synth val views, from the random initial pose (RE 84.0 deg, TE 6.00 m): RE mean
# 12.4 / median 3.7 deg, TE mean 0.66 / median 0.38 m (before the fine-tuning: 14.5 / 4.0 deg, 0.64 / 0.39 m).
# Departures from the paper's training, for a short CPU run (the paper preset keeps the paper's choices):
# - loss.pose_loss: disentangled. With the plain corner loss the refiner learns to push boxes away (a box
#   shrunk to the ROI centre lowers the loss while the rotation is unknown; val depth 20 m -> 60-260 m).
# - render.train_rays: 64 (twice the steps per hour), train.grad_clip: 5.0, train.lr_schedule: cosine (a
#   5000-step constant-lr run diverged after step 4550).
