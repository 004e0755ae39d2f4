# Model card for claim 4 of benchmarks/claims.py (the cross-task shortcut): the demo configuration of
# models/supnerf.yaml with a schedule short enough for this 2-core CPU (600 steps instead of 3000, the
# cosine schedule over those 600) and the box support from the start (so `--sampling box` is exact at
# test time, as for the demo checkpoint after its fine-tuning). Trained twice, on the same data with the
# same seed: as is, and with `supbench train --no-shortcut`.
demo:
  pose_module: refiner
  init: random
  encoder: {depth: 18, code_dim: 128, shortcut: true, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 64, support: box, support_margin: 0.1}
  loss: {w_occ: 0.1, w_pose: 0.01, pose_loss: disentangled}
  train: {lr: 5.0e-4, batch_size: 16, steps: 600, checkpoint_every: 100, grad_clip: 5.0, lr_schedule: cosine, seed: 0}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
