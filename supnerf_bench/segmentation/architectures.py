"""Instance segmentation networks of ``supbench masks``: torchvision's COCO Mask R-CNNs and the demo detector.

Every network is built with random weights (``weights=None, weights_backbone=None``), so
nothing is ever downloaded; the weights come from a file the user names
(:mod:`supnerf_bench.segmentation.weights`).

The demo detector is torchvision's :class:`~torchvision.models.detection.MaskRCNN` with a light
backbone of our own (:class:`LightBackbone`: five stride-2 stages of 3x3 convolutions with
GroupNorm, since batches of two images make BatchNorm statistics useless, and a 4-level FPN of
64 channels), lighter box and mask heads, and the world's own input size (no resizing of its
800x450 images). It is small enough to train on one CPU thread in about an hour.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import torch
from torch import nn

# COCO's 91 category slots as torchvision's COCO models number them (index = COCO category id;
# "N/A" where COCO skips an id). The same list as torchvision's weights metadata, kept here so
# that the mapping is visible and tested.
COCO_CATEGORIES = (
    "__background__",
    "person",
    "bicycle",
    "car",
    "motorcycle",
    "airplane",
    "bus",
    "train",
    "truck",
    "boat",
    "traffic light",
    "fire hydrant",
    "N/A",
    "stop sign",
    "parking meter",
    "bench",
    "bird",
    "cat",
    "dog",
    "horse",
    "sheep",
    "cow",
    "elephant",
    "bear",
    "zebra",
    "giraffe",
    "N/A",
    "backpack",
    "umbrella",
    "N/A",
    "N/A",
    "handbag",
    "tie",
    "suitcase",
    "frisbee",
    "skis",
    "snowboard",
    "sports ball",
    "kite",
    "baseball bat",
    "baseball glove",
    "skateboard",
    "surfboard",
    "tennis racket",
    "bottle",
    "N/A",
    "wine glass",
    "cup",
    "fork",
    "knife",
    "spoon",
    "bowl",
    "banana",
    "apple",
    "sandwich",
    "orange",
    "broccoli",
    "carrot",
    "hot dog",
    "pizza",
    "donut",
    "cake",
    "chair",
    "couch",
    "potted plant",
    "bed",
    "N/A",
    "dining table",
    "N/A",
    "N/A",
    "toilet",
    "N/A",
    "tv",
    "laptop",
    "mouse",
    "remote",
    "keyboard",
    "cell phone",
    "microwave",
    "oven",
    "toaster",
    "sink",
    "refrigerator",
    "N/A",
    "book",
    "clock",
    "vase",
    "scissors",
    "teddy bear",
    "hair drier",
    "toothbrush",
)
# COCO's "vehicle" supercategory: the default --classes, since the published masks come from a
# COCO model and the curation needs the cars plus the vehicles that may hide them.
COCO_VEHICLE_CLASSES = ("bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat")
# The classes of the embedded world that have a COCO name (synth.shapes.KIND_TO_COCO_LABEL).
DEMO_CLASSES = ("car", "truck", "person")


@dataclass(frozen=True)
class ArchitectureSpec:
    """One architecture of ``--arch``.

    Attributes:
        name: the ``--arch`` value.
        classes: class names by output label index (index 0 is the background).
        published_file: the torchvision file a user downloads for it (None: the demo detector,
            committed in ``models/``).
        published_url: where that file is published.
    """

    name: str
    classes: tuple[str, ...]
    published_file: str | None = None
    published_url: str | None = None


ARCHITECTURES: dict[str, ArchitectureSpec] = {
    "maskrcnn_resnet50_fpn": ArchitectureSpec(
        "maskrcnn_resnet50_fpn",
        COCO_CATEGORIES,
        "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth",
        "https://download.pytorch.org/models/maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth",
    ),
    "maskrcnn_resnet50_fpn_v2": ArchitectureSpec(
        "maskrcnn_resnet50_fpn_v2",
        COCO_CATEGORIES,
        "maskrcnn_resnet50_fpn_v2_coco-73cbd019.pth",
        "https://download.pytorch.org/models/maskrcnn_resnet50_fpn_v2_coco-73cbd019.pth",
    ),
    "maskrcnn_demo": ArchitectureSpec("maskrcnn_demo", ("__background__", *DEMO_CLASSES)),
}


@dataclass
class DemoDetectorConfig:
    """Sizes of the demo detector (stored in its checkpoint, so a file rebuilds its own network).

    Attributes:
        stage_channels: output channels of the five stride-2 backbone stages (strides 2..32).
        fpn_channels: channels of every FPN level (levels at strides 4, 8, 16, 32, plus pooling).
        box_head_dim: width of the two-layer box head.
        mask_head_channels: channels of the mask head's convolutions.
        min_size, max_size: torchvision's resize bounds; 450 / 800 keeps the world's images as they are.
        classes: class names, background first.
    """

    stage_channels: tuple[int, ...] = (16, 32, 64, 96, 128)
    fpn_channels: int = 64
    box_head_dim: int = 256
    mask_head_channels: tuple[int, ...] = (64, 64)
    min_size: int = 450
    max_size: int = 800
    classes: tuple[str, ...] = field(default_factory=lambda: ("__background__", *DEMO_CLASSES))


def _conv_block(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    groups = 8 if c_out % 8 == 0 else 1
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.GroupNorm(groups, c_out),
        nn.ReLU(inplace=True),
    )


class LightBackbone(nn.Module):
    """Five stride-2 stages of 3x3 conv blocks (one in the stem, two after), then an FPN over the last four.

    Input ``[B, 3, H, W]`` normalised images; output an ordered dict of ``[B, C, H/s, W/s]``
    maps for ``s`` in 4, 8, 16, 32 plus a max-pooled level (``"pool"``), ``C = out_channels``,
    the interface torchvision's :class:`MaskRCNN` expects of a backbone.
    """

    def __init__(self, stage_channels: tuple[int, ...], fpn_channels: int) -> None:
        super().__init__()
        from torchvision.ops import FeaturePyramidNetwork
        from torchvision.ops.feature_pyramid_network import LastLevelMaxPool

        stages = []
        c_in = 3
        for i, c in enumerate(stage_channels):
            # The stride-2 stem is one convolution: at half resolution a second one would cost
            # more than all the later stages together.
            blocks = [_conv_block(c_in, c, 2)] + ([_conv_block(c, c, 1)] if i else [])
            stages.append(nn.Sequential(*blocks))
            c_in = c
        self.stages = nn.ModuleList(stages)
        self.fpn = FeaturePyramidNetwork(list(stage_channels[1:]), fpn_channels, extra_blocks=LastLevelMaxPool())
        self.out_channels = fpn_channels

    def forward(self, x: torch.Tensor) -> OrderedDict[str, torch.Tensor]:
        feats: OrderedDict[str, torch.Tensor] = OrderedDict()
        for i, stage in enumerate(self.stages):
            x = stage(x)
            if i >= 1:
                feats[str(i - 1)] = x
        return self.fpn(feats)


def build_demo_detector(cfg: DemoDetectorConfig) -> nn.Module:
    """The demo Mask R-CNN with random weights (``len(cfg.classes)`` outputs, background included)."""
    from torchvision.models.detection import MaskRCNN
    from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
    from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor

    backbone = LightBackbone(tuple(cfg.stage_channels), cfg.fpn_channels)
    n = len(cfg.classes)
    return MaskRCNN(
        backbone,
        num_classes=None,
        min_size=cfg.min_size,
        max_size=cfg.max_size,
        box_head=TwoMLPHead(cfg.fpn_channels * 7 * 7, cfg.box_head_dim),
        box_predictor=FastRCNNPredictor(cfg.box_head_dim, n),
        mask_head=MaskRCNNHeads(cfg.fpn_channels, list(cfg.mask_head_channels), 1),
        mask_predictor=MaskRCNNPredictor(cfg.mask_head_channels[-1], cfg.mask_head_channels[-1], n),
        # Fewer proposals than COCO's defaults: a street scene holds a few dozen objects.
        rpn_pre_nms_top_n_train=1000,
        rpn_post_nms_top_n_train=500,
        rpn_pre_nms_top_n_test=500,
        rpn_post_nms_top_n_test=200,
        box_batch_size_per_image=128,
        box_detections_per_img=50,
    )


def build_network(arch: str, demo_config: DemoDetectorConfig | None = None) -> nn.Module:
    """The network of ``arch`` with random weights; an unknown name raises ``ValueError``."""
    if arch not in ARCHITECTURES:
        raise ValueError(f"unknown --arch {arch!r}: choose from {', '.join(ARCHITECTURES)}")
    if arch == "maskrcnn_demo":
        return build_demo_detector(demo_config or DemoDetectorConfig())
    from torchvision.models import detection

    return getattr(detection, arch)(weights=None, weights_backbone=None, num_classes=91)
