# First stage of SUP-NeRF on the varied world (benchmarks/train_demo_models.sh): the demo card
# (models/supnerf.yaml) at half its rate and a tighter clip. At lr 5e-4 / clip 5 the refiner's corner loss
# jumped from 15-20 to 250 at step 910 and the run never recovered (docs/models-and-training.md, "A varied,
# leak-free train world"); at 2.5e-4 / clip 2 it trained without a spike (1672 s on two threads):
#   supbench train --method supnerf --card models/finetune/supnerf-varied-from-scratch.yaml \
#     --data data/demo-models-v2/curated/nuscenes-train --out data/demo-models-v2/runs/supnerf
demo:
  pose_module: refiner
  init: random
  encoder: {depth: 18, code_dim: 128, shortcut: true, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 64}
  loss: {w_occ: 0.1, w_pose: 0.01, pose_loss: disentangled}
  train: {lr: 2.5e-4, batch_size: 16, steps: 3000, checkpoint_every: 100, grad_clip: 2.0, lr_schedule: cosine}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
