# Model card: maskrcnn-demo (models/maskrcnn-demo.pt), the demo detector of `supbench masks`
description: >-
  torchvision's MaskRCNN class with a light backbone built in-house (five stride-2 stages of 3x3
  convolutions with GroupNorm, 16-32-64-96-128 channels, a 64-channel FPN over strides 4-32 plus
  max-pooling), a 256-wide two-layer box head and a two-conv 64-channel mask head; 1.6 M
  parameters; classes car, truck, person (the embedded world's kinds that have COCO names). It runs
  on the world's 800x450 images as they are (min_size 450, max_size 800). For the synthetic world
  only: it has never seen a real image.
architecture: maskrcnn_demo  # supnerf_bench/segmentation/architectures.py: DemoDetectorConfig defaults
initialisation: random (torch.manual_seed(0)); no pretrained backbone
training:
  command: supbench train-masks --dataroot <world>/nuscenes --out data/maskrcnn-demo --threads 1
  data: >-
    the embedded world's nuScenes-synth mini train split (scene-0061 and scene-1077, the latter at
    night): 96 images, their exact instance masks (instance_masks_gt.jsonl: every car, truck and
    pedestrian with at least 40 visible pixels)
  steps: 700
  batch_size: 2
  crop: [512, 320]  # random crop per image, half of them flipped, brightness x U(0.6, 1.4)
  optimiser: AdamW, lr 2e-3 peak, 100 warm-up steps, cosine decay to 5 %, weight decay 1e-4, grad clip 10
  seconds: 2096  # 35 min, read from detector.pt's training record
  machine: 2-core Intel Xeon 2.0 GHz (AVX512), one torch thread, shared with other jobs (load 4-8)
