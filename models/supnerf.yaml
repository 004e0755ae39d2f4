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
# Demo checkpoint (models/supnerf-demo.pt, 2026-12-25, stage 5): the stage-4 checkpoint (below; commit
# 67d3d91) with the same ROI-jitter card (models/finetune/supnerf-roi-jitter.yaml, 2000 steps, 1330 s on
# one thread of the 2-core AMD EPYC with AVX512-BF16, beside the ablation below) on the varied world of
# WORLD_VERSION 2, where the cars' lamps and grille show (in version 1 the body hid them, so a car seen
# from the front looked as from the back; docs/synthetic-world.md): seed 1, the three datasets' cameras,
# the demo detector's masks over the new images, 3128 views. Loss (mean over steps 1-200, 901-1100,
# 1801-2000): total 0.345, 0.264, 0.253; rgb 0.052, 0.049, 0.051; corners after the 3rd refiner
# iteration 5.06, 3.68, 3.27. Chosen on the FF pose of every held-out view of the three tables of the new
# world (benchmarks/ff_pose.py): RE mean / median / flips, nuScenes-synth val 18.6 / 4.6 / 20 of 293
# (stage 4: 36.6 / 7.0 / 52), KITTI-synth val 25.4 / 4.0 / 27 of 248 (52.2 / 7.1 / 70; random start
# 85.0), Waymo-synth validation 26.3 / 9.8 / 3 of 26 (49.1 / 20.1 / 7); mean over the three 23.4 (46.0).
# The same stage with loss.w_rotation 10 (models/finetune/supnerf-flip-aware.yaml, side by side, the same
# step seed): 18.2 / 4.7 / 19, 24.5 / 4.1 / 27, 28.1 / 8.7 / 3, mean 23.6: not chosen. make demo (20
# objects): FF RE mean 10.2 / median 4.1 deg, 0 of 20 flipped, TE 0.63 / 0.32 m (AutoRF+FCOS3D 12.4 /
# 4.1, 1 flipped). Rerun: JITTER_FROM=<stage 4> DETECTOR=models/maskrcnn-demo.pt bash
# benchmarks/train_demo_models.sh data/lamps/train (stage 4: git show 67d3d91:models/supnerf-demo.pt).
# Its stage 4 (models/supnerf-demo.pt of 67d3d91): the stage-3 checkpoint of 2026-12-22 (below; commit
# d093322) with a fourth stage, the ROI jitter (models/finetune/supnerf-roi-jitter.yaml: ROI side x
# U(0.9, 1.4), shift <= 5 px, lr 1e-4 cosine, clip 2, 2000 steps, 1017 s on two threads of the 2-core AMD
# EPYC with AVX512-BF16) on the varied world's train split (seed 1, the three datasets' cameras, the demo
# detector's masks: 3274 views of 1651 instances; every instance's embedding started at the stage-3 mean).
# Loss (mean over steps 1-200, 901-1100, 1801-2000): total 0.422, 0.342, 0.331; rgb 0.044, 0.039, 0.041;
# corners after the 3rd refiner iteration 6.66, 5.20, 5.00 (jittered crops: higher than stage 3's, which
# saw the stored crops). Chosen on the FF pose of every held-out view of three tables (benchmarks/ff_pose.py,
# docs/models-and-training.md, "The demo checkpoints"): RE mean / median / flips, nuScenes-synth val 28.5 /
# 4.3 / 40 of 307 (stage 3: 26.7 / 4.6 / 39), KITTI-synth val 44.8 / 5.7 / 63 of 264 (60.1 / 27.4 / 81),
# Waymo-synth validation 59.7 / 18.1 / 8 of 25 (66.6 / 23.8 / 9); mean over the three 44.4 (51.1). make
# demo (20 objects): FF RE mean 30.3 / median 8.4 deg, 3 of 20 flipped, TE 0.58 / 0.33 m; PSNR 21.1 dB
# after 50 iterations (stage 3: 21.5). Rerun: JITTER_FROM=<stage 3> DETECTOR=models/maskrcnn-demo.pt bash
# benchmarks/train_demo_models.sh data/demo-models-v2.
# Its stage 3 (models/supnerf-demo.pt of 2026-12-22): trained as the paper trains, on an object table
# curated from the demo detector's own masks (benchmarks/train_demo_models.sh: the train-scale world's
# nuScenes train split, models/maskrcnn-demo.pt's masks, 4254 views), in three stages on one thread of a
# 2-core AMD EPYC (beside other jobs): this demo configuration for 3000 steps of 16 objects (1959 s),
# 400 steps of fine-tuning with the box support (models/finetune/supnerf-box-support.yaml, 242 s), which
# makes `--sampling box` exact, then 2000 more steps with the box support from lr 1e-4
# (models/finetune/supnerf-box-long.yaml, 1592 s; from 3e-4 the refiner diverged after 600 steps).
# Loss (total / rgb / corners after the 3rd refiner iteration), first stage at steps 100, 1000, 2000,
# 3000: 0.878 / 0.061 / 18.6, 0.510 / 0.032 / 9.1, 0.216 / 0.028 / 2.9, 0.203 / 0.040 / 2.9; third
# stage, mean over steps 1-200, 901-1100, 1801-2000: total 0.248, 0.247, 0.194, corners 3.39, 3.50, 2.46
# (every 10 steps: data/demo-models/runs/supnerf*/metrics.jsonl). FF on all 307 views of the demo's val
# split (the detector's masks): after stage 2 RE mean 30.1 / median 5.7 deg, 45 flipped (14.7 %), TE
# mean 0.86 / median 0.49 m; after stage 3 26.7 / 4.6 deg, 39 flipped (12.7 %), 0.80 / 0.43 m (on the
# train split after stage 2: 6.7 % flipped, so part of the flips is the small training set). make demo
# (20 objects): FF RE mean 36.3 / median 6.6 deg, 4 of 20 flipped, TE mean 0.47 / median 0.31 m.
# On the varied world that benchmarks/train_demo_models.sh now writes, this stage diverged at step 910
# (lr 5e-4, clip 5); the recipe trains SUP-NeRF's first stage there with
# models/finetune/supnerf-varied-from-scratch.yaml (lr 2.5e-4, clip 2; docs/models-and-training.md,
# "A varied, leak-free train world"). The committed checkpoint's first stage ran with this card on the
# train-scale world, whose first scenes share cars with the mini val scenes.
# Departures from the paper's training, for a short CPU run (the paper preset keeps the paper's choices):
# - loss.pose_loss: disentangled. With the plain corner loss the refiner learns to push boxes away (a box
#   shrunk to the ROI centre lowers the loss while the rotation is unknown; val depth 20 m -> 60-260 m).
# - render.train_rays: 64 (twice the steps per hour), train.grad_clip: 5.0, train.lr_schedule: cosine (a
#   5000-step constant-lr run diverged after step 4550).
