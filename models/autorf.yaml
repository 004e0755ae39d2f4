# Model card: autorf
description: >-
  AutoRF (Mueller et al., CVPR 2022): ResNet encoder + CodeNeRF decoder. The initial pose is random (SPEC 5 sampler); only NeRF gradients refine it at test time.
# The published configuration (the authors' release: ResNet-34 layout, 49.8 M parameters for SUP-NeRF).
paper:
  pose_module: none
  init: random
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
  init: random
  encoder: {depth: 18, code_dim: 128, shortcut: false, pose_branch: false, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 128}
  loss: {w_occ: 0.1, w_pose: 0.01}
  train: {lr: 5.0e-4, batch_size: 16, steps: 1200, checkpoint_every: 100}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
# Demo checkpoint (models/autorf-demo.pt, 2026-12-22): trained as the paper trains, on the object table
# curated from the demo detector's own masks (benchmarks/train_demo_models.sh: the train-scale world's
# nuScenes train split, models/maskrcnn-demo.pt's masks, 4254 views), this demo configuration for 1200
# steps of 16 objects (2115 s of one thread of a 2-core AMD EPYC, beside the SUP-NeRF training), then 400
# steps of fine-tuning with the box support (models/finetune/autorf-box-support.yaml, 696 s), which makes
# `--sampling box` exact. Loss (total, mean of the 20 logged values around the step) at steps 110, 310,
# 610, 910, 1110: 0.089, 0.055, 0.049, 0.044, 0.043; fine-tuning 0.035-0.040 (every 10 steps:
# data/demo-models/runs/autorf/metrics.jsonl). The previous checkpoint was trained on the world's
# simulated masks. AutoRF+FCOS3D uses this network; its FF pose is the detection.
