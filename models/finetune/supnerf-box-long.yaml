# Third stage of the committed models/supnerf-demo.pt: the demo network, 2000 more steps with the box
# support, a fresh cosine schedule from 1e-4 (from 3e-4 the refiner diverged after 600 steps), starting from the box-support fine-tuning
# (models/finetune/supnerf-box-support.yaml); for the front/back flips the first 3400 steps left:
#   supbench train --method supnerf --card models/finetune/supnerf-box-long.yaml \
#     --init runs/finetune-supnerf/checkpoint.pt --data data/curated/nuscenes-train --out runs/supnerf-long
demo:
  pose_module: refiner
  init: random
  encoder: {depth: 18, code_dim: 128, shortcut: true, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 64, support: box, support_margin: 0.1}
  loss: {w_occ: 0.1, w_pose: 0.01, pose_loss: disentangled}
  train: {lr: 1.0e-4, batch_size: 16, steps: 2000, checkpoint_every: 100, grad_clip: 5.0, lr_schedule: cosine, seed: 2}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
