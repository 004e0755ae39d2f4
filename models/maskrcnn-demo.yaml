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
  command: >-
    bash benchmarks/train_demo_models.sh (step 2: supbench train-masks --dataroot
    data/demo-models/world/nuscenes --split train --out data/demo-models/maskrcnn --steps 3000
    --batch-size 2 --threads 2)
  data: >-
    the train-scale synthetic world's nuScenes train split (supbench synth --scale train --datasets
    nuscenes, seed 0: 32 train scenes, one in eight at night, 512 samples, 3072 images), their exact
    instance masks (instance_masks_gt.jsonl: every car, truck and pedestrian with at least 40 visible
    pixels). None of the mini world's val scenes is among them.
  steps: 3000
  batch_size: 2
  crop: [512, 320]  # random crop per image, half of them flipped, brightness x U(0.6, 1.4)
  optimiser: AdamW, lr 2e-3 peak, 100 warm-up steps, cosine decay to 5 %, weight decay 1e-4, grad clip 10
  seconds: 2370  # 40 min, read from detector.pt's training record (plus 40 s reading the images)
  machine: 2-core AMD EPYC, two torch threads, otherwise idle
  loss_curve: "data/demo-models/maskrcnn/metrics.jsonl, every 10 steps; the last losses are in detector.pt"
  previous: >-
    the first demo detector (700 steps on the mini world's 96 train images) had mask AP 0.142 for cars
    on the val split (AP medium 0.187)
quality:  # python benchmarks/masks_quality.py (reports/masks/): COCOeval segm, cars, the mini world's val split
  images: 192
  AP: 0.420
  AP50: 0.624
  AP75: 0.468
  AP_small: 0.134
  AP_medium: 0.582
  AP_large: 0.748
  target_of_issue_26: "AP >= 0.45 and AP medium >= 0.6, not reached (0.420 and 0.582)"
