# Fine-tuning card of the committed models/supnerf-demo.pt: the demo network, 400 more steps with the box
# support (render.support: box), starting from the weights of the first stage (models/supnerf.yaml at
# render.support: sphere):
#   supbench train --method supnerf --card models/finetune/supnerf-box-support.yaml \
#     --init runs/train-supnerf/checkpoint.pt --data data/curated/nuscenes-train --out runs/finetune-supnerf
demo:
  pose_module: refiner
  init: random
  encoder: {depth: 18, code_dim: 128, shortcut: true, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 64, support: box, support_margin: 0.1}
  loss: {w_occ: 0.1, w_pose: 0.01, pose_loss: disentangled}
  train: {lr: 2.0e-4, batch_size: 16, steps: 400, checkpoint_every: 100, grad_clip: 5.0, lr_schedule: cosine, seed: 1}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
