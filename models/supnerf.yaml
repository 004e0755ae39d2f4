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
# Demo checkpoint (models/supnerf-demo.pt): 1200 steps on nuScenes-synth train (2028 s on this CPU).
# Its refiner has not left the basin where boxes move away (FF TE 11.1 m on nuScenes-synth val against
# 5.6 m for the random pose): the pipeline runs end to end, the pose module needs longer training.
