"""The segmentation stage (``supbench masks``, ``supbench train-masks``): instance masks of a split's images.

It runs before curation and reads datasets through :mod:`supnerf_bench.datasets`, never through curation.

- :mod:`.images`: the images of a split and their pixels (the dataset layer's, named here).
- :mod:`.architectures`: torchvision's COCO Mask R-CNNs and the demo detector.
- :mod:`.weights`: detector weights from a file (COCO files as published, the demo detector's).
- :mod:`.predict`: a detector over the images into the canonical masks table (resumable shards).
- :mod:`.train`: training the demo detector on a split with exact masks.
- :mod:`.evaluate`: mask AP of a masks table against the true instance masks.
"""
