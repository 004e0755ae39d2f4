# Model card: codenerf-pnet
description: >-
  CodeNeRF (D) + PNet (E + P), the SUP-NeRF paper's ablation: the CodeNeRF network (codenerf) started from the FF pose of a separately trained pose network (pnet, --pose-network), then codes and pose refined by NeRF gradients. Same network and checkpoint as codenerf.
# The published configuration: SUP-NeRF's decoder (the paper: "identical subnetwork modules across all
# configurations"); the encoder section only fixes the crop size the table is read at (nothing is encoded).
paper:
  pose_module: none
  init: pose-network
  codes: embedding
  encoder: {depth: 34, code_dim: 256, shortcut: false, pose_branch: false, width_multiplier: 1.0, input_size: 128}
  decoder: {width: 256, code_dim: 256, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 256, hidden: 256, iterations: 3}
  render: {grid: 32, samples: 64, margin: 5.0, train_rays: 1024}
  loss: {w_occ: 0.1, w_pose: 0.01}
  train: {lr: 1.0e-4, batch_size: 48, steps: 40000}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
# A configuration that trains on a laptop CPU: the demo AutoRF's decoder, SUP-NeRF's 64 rays, with the box support from
# the first step (the AutoRF and SUP-NeRF demo models got it in a fine-tuning stage), so `--sampling box` is exact.
demo:
  pose_module: none
  init: pose-network
  codes: embedding
  encoder: {depth: 18, code_dim: 128, shortcut: false, pose_branch: false, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 64, support: box, support_margin: 0.1}
  loss: {w_occ: 0.1, w_pose: 0.01}
  train: {lr: 5.0e-4, batch_size: 16, steps: 1200, checkpoint_every: 100, grad_clip: 5.0, lr_schedule: cosine}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
