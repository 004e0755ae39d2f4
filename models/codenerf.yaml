# Model card: codenerf
description: >-
  CodeNeRF (Jang and Agapito, ICCV 2021) as the SUP-NeRF paper ablates it ("Impact of object NeRF framework", CodeNeRF (D)): the NeRF decoder alone, an auto-decoder with a shape and a texture code per training instance; at test time every object starts from the mean codes and a random pose (or a pose network's, codenerf-pnet), and NeRF gradients refine codes and pose.
# The published configuration: SUP-NeRF's decoder (the paper: "identical subnetwork modules across all
# configurations"); the encoder section only fixes the crop size the table is read at (nothing is encoded).
paper:
  pose_module: none
  init: random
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
  init: random
  codes: embedding
  encoder: {depth: 18, code_dim: 128, shortcut: false, pose_branch: false, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 64, support: box, support_margin: 0.1}
  loss: {w_occ: 0.1, w_pose: 0.01}
  train: {lr: 5.0e-4, batch_size: 16, steps: 1200, checkpoint_every: 100, grad_clip: 5.0, lr_schedule: cosine}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
# Demo checkpoint (models/codenerf-demo.pt, 2026-12-24): this demo configuration, 1200 steps of 16 objects in
# 1069 s of one thread of a 2-core AMD EPYC (beside the PNet training and other jobs), on the train-scale world's
# nuScenes train split curated from the world's simulated masks (4168 views, 1 embedding pair per instance;
# MODELS=ablations TABLE_MASKS=simulated bash benchmarks/train_demo_models.sh). Loss (total / rgb / occupancy) at
# steps 100, 400, 800, 1200: 0.068 / 0.061 / 0.061, 0.043 / 0.038 / 0.048, 0.032 / 0.029 / 0.031, 0.043 / 0.039 /
# 0.034 (one batch each; every 10 steps: data/demo-models/runs/codenerf/metrics.jsonl). codenerf-pnet uses this
# network started from models/pnet-demo.pt (make demo-ablations).
