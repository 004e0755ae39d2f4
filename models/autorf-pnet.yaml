# Model card: autorf-pnet
description: >-
  AutoRF (E + D) + PNet (E + P), the SUP-NeRF paper's ablation: AutoRF's network (autorf) started from the FF pose of a separately trained pose network (pnet, --pose-network) instead of a random pose, then codes and pose refined by NeRF gradients. Same network and checkpoint as autorf.
# The published configuration (the authors' release: ResNet-34 layout, 49.8 M parameters for SUP-NeRF).
paper:
  pose_module: none
  init: pose-network
  encoder: {depth: 34, code_dim: 256, shortcut: false, pose_branch: false, width_multiplier: 1.0, input_size: 128}
  decoder: {width: 256, code_dim: 256, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 256, hidden: 256, iterations: 3}
  render: {grid: 32, samples: 64, margin: 5.0, train_rays: 1024}
  loss: {w_occ: 0.1, w_pose: 0.01}
  train: {lr: 1.0e-4, batch_size: 48, steps: 40000}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
# A configuration that trains on a laptop CPU (sized from measurement, see the README).
demo:
  pose_module: none
  init: pose-network
  encoder: {depth: 18, code_dim: 128, shortcut: false, pose_branch: false, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 128}
  loss: {w_occ: 0.1, w_pose: 0.01}
  train: {lr: 5.0e-4, batch_size: 16, steps: 1200, checkpoint_every: 100}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
