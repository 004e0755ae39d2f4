# Fifth stage of SUP-NeRF on the varied world: the fourth stage (models/finetune/supnerf-roi-jitter.yaml)
# continued for 4000 steps with a fresh cosine schedule from 1e-4 and another step seed:
#   supbench train --method supnerf --card models/finetune/supnerf-roi-jitter-long.yaml \
#     --init data/demo-models-v2/runs/supnerf-jitter --data data/demo-models-v2/curated/nuscenes-train \
#     --out data/demo-models-v2/runs/supnerf-jitter2
demo:
  pose_module: refiner
  init: random
  encoder: {depth: 18, code_dim: 128, shortcut: true, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 64, support: box, support_margin: 0.1}
  loss: {w_occ: 0.1, w_pose: 0.01, pose_loss: disentangled}
  train: {lr: 1.0e-4, batch_size: 16, steps: 4000, checkpoint_every: 100, grad_clip: 2.0, lr_schedule: cosine,
          seed: 4, roi_scale: [0.9, 1.4], roi_shift: 5.0}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
