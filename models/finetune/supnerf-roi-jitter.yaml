# Fourth stage of SUP-NeRF on the varied world (benchmarks/train_demo_models.sh): the third stage's
# network and rate, with the ROI jitter of the encoder's input (train.roi_scale, train.roi_shift;
# models.train.jittered_rois). The recipes crop 5 pixels around the mask's box on nuScenes and 15 on KITTI
# and Waymo, so a KITTI car fills 1.1-1.4x less of the encoder's input than a nuScenes one; with the
# nuScenes-trained stages, FF RE on KITTI-synth val fell from a median of 27.6 deg to 3.8 when the same
# views were cropped at 5 pixels (docs/models-and-training.md, "The crop margin"). The side's scale
# covers 0.9-1.4x; the shift is the authors' (their aug_box2d: 0.9-1.1x, +-5 pixels).
#   supbench train --method supnerf --card models/finetune/supnerf-roi-jitter.yaml \
#     --init data/demo-models-v2/runs/supnerf-long --data data/demo-models-v2/curated/nuscenes-train \
#     --out data/demo-models-v2/runs/supnerf-jitter
# The same card, run again from the stage-4 model on the varied world of WORLD_VERSION 2 (the cars' lamps
# show), made the committed fifth stage (models/supnerf.yaml; JITTER_FROM in benchmarks/train_demo_models.sh).
demo:
  pose_module: refiner
  init: random
  encoder: {depth: 18, code_dim: 128, shortcut: true, width_multiplier: 0.5, input_size: 64}
  decoder: {width: 128, code_dim: 128, xyz_freqs: 10, dir_freqs: 4}
  refiner: {code_dim: 128, hidden: 128, iterations: 3}
  render: {grid: 16, samples: 32, margin: 5.0, train_rays: 64, support: box, support_margin: 0.1}
  loss: {w_occ: 0.1, w_pose: 0.01, pose_loss: disentangled}
  train: {lr: 1.0e-4, batch_size: 16, steps: 2000, checkpoint_every: 100, grad_clip: 2.0, lr_schedule: cosine,
          seed: 3, roi_scale: [0.9, 1.4], roi_shift: 5.0}
  test_time: {iters: 50, lr_code: 0.02, lr_pose: 0.01, record: [0, 20, 50]}
