# Fine-tuning card of the committed models/autorf-demo.pt: the demo network, 400 more steps with the box
# support (render.support: box), starting from the weights of the first stage (models/autorf.yaml at
# render.support: sphere):
#   supbench train --method autorf --card models/finetune/autorf-box-support.yaml \
#     --init runs/train-autorf/checkpoint.pt --data data/curated/nuscenes-train --out runs/finetune-autorf
demo:
  pose_module: none
  init: random
  encoder: {depth: 18, code_dim: 128, shortcut: false, pose_branch: false, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 128, support: box, support_margin: 0.1}
  loss: {w_occ: 0.1, w_pose: 0.01}
  train: {lr: 2.0e-4, batch_size: 16, steps: 400, checkpoint_every: 100, grad_clip: 5.0, lr_schedule: cosine, seed: 1}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
