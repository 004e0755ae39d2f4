"""SUP-NeRF image encoder: ResNet trunk with shape / texture / pose branches (paper appendix "Encoder Details").

Input: ``image [B, 4, H, W]`` (``H = W = input_size``, 128 by default) = 3 channels of masked RGB in
``[0, 1]`` (everything outside the object's foreground mask set to 0) followed by 1 channel of the
foreground mask (1 on the object, 0 elsewhere). The paper feeds "the masked image and its occlusion
mask"; the mask channel tells the network which zeros are background and which are a black car.
The crop is the ROI padded to a square and resized (SPEC section 5); the network itself is fully
convolutional with adaptive pooling, so other sizes run too.

Layout: a shared stem and layers 1-3, then three separate layer-4 branches (shape, texture, pose).
With the cross-task shortcut, the shape and texture layer-4 feature maps have the pose feature map
subtracted (before pooling), which removes their dependence on pose. Each branch is average-pooled and
projected to ``code_dim``. A linear head on the pose code regresses the 8 projected corners in
normalised ROI units (the layout of :func:`supnerf_bench.models.pose_ops.normalised_box_code`); an
optional linear head on the concatenated shape and texture codes regresses ``wlh``.

Built from ResNet blocks (:mod:`supnerf_bench.models.resnet`, under torchvision's names) the way
torchvision builds its ResNets; weights are randomly initialised (as in the authors' release) or
read from a local file, never downloaded.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from supnerf_bench.models.resnet import BasicBlock, Bottleneck

# Blocks per stage of the standard ResNet layouts.
_LAYOUTS: dict[int, tuple[type[BasicBlock] | type[Bottleneck], tuple[int, int, int, int]]] = {
    18: (BasicBlock, (2, 2, 2, 2)),
    34: (BasicBlock, (3, 4, 6, 3)),
    50: (Bottleneck, (3, 4, 6, 3)),
}

# The dimension head starts at a typical nuScenes car (w, l, h) so an untrained model yields usable boxes.
_MEAN_CAR_WLH = (1.95, 4.62, 1.73)

IN_CHANNELS = 4  # masked RGB + foreground mask


@dataclass
class EncoderConfig:
    """Configuration of :class:`ImageEncoder`.

    Attributes:
        depth: ResNet layout, 18, 34 (the authors' release) or 50 (what the paper says).
        code_dim: size of each of the shape, texture and pose codes.
        shortcut: cross-task shortcut (shape / texture layer-4 features minus pose layer-4 features).
        predict_dimensions: add the head regressing ``wlh`` from the shape and texture codes.
        width_multiplier: scales every ResNet channel count (1.0 = standard widths; e.g. 0.25 for a
            CPU demo).
        input_size: side of the square crop the data pipeline feeds.
        weights_path: local state-dict file to load after construction (``None`` = random init).
        pose_branch: build the pose layer-4 branch and the corner head (AutoRF has no pose
            module, so its encoder does without them; the shortcut then has nothing to subtract).
        code_branches: build the shape and texture layer-4 branches and their projections (a pose
            network alone, the paper's PNet = E + P, does without them: its codes are ``None``).
    """

    depth: int = 34
    code_dim: int = 256
    shortcut: bool = True
    predict_dimensions: bool = False
    width_multiplier: float = 1.0
    input_size: int = 128
    weights_path: str | None = None
    pose_branch: bool = True
    code_branches: bool = True


class ImageEncoder(nn.Module):
    """Image -> shape, texture and pose codes, direct corner regression and optional dimensions."""

    def __init__(self, config: EncoderConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or EncoderConfig()
        if config.depth not in _LAYOUTS:
            raise ValueError(f"depth must be one of {sorted(_LAYOUTS)}, got {config.depth}")
        if not (config.code_branches or config.pose_branch):
            raise ValueError("an encoder needs its code branches, its pose branch or both")
        block, counts = _LAYOUTS[config.depth]
        widths = [max(8, round(w * config.width_multiplier)) for w in (64, 128, 256, 512)]

        self._block = block
        self._inplanes = widths[0]
        self.stem = nn.Sequential(
            nn.Conv2d(IN_CHANNELS, widths[0], kernel_size=7, stride=2, padding=3, bias=False),
            nn.BatchNorm2d(widths[0]),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(kernel_size=3, stride=2, padding=1),
        )
        self.layer1 = self._make_layer(widths[0], counts[0], stride=1)
        self.layer2 = self._make_layer(widths[1], counts[1], stride=2)
        self.layer3 = self._make_layer(widths[2], counts[2], stride=2)
        trunk_planes = self._inplanes
        # Three independent layer-4 branches all start from the shared layer-3 output.
        branches = {}
        names = (("shape", "texture") if config.code_branches else ()) + (("pose",) if config.pose_branch else ())
        for name in names:
            self._inplanes = trunk_planes
            branches[name] = self._make_layer(widths[3], counts[3], stride=2)
        self.layer4 = nn.ModuleDict(branches)
        feat_dim = widths[3] * block.expansion

        self.pool = nn.AdaptiveAvgPool2d(1)
        self.shape_fc = nn.Linear(feat_dim, config.code_dim) if config.code_branches else None
        self.texture_fc = nn.Linear(feat_dim, config.code_dim) if config.code_branches else None
        self.pose_fc = nn.Linear(feat_dim, config.code_dim) if config.pose_branch else None
        self.corner_head = nn.Linear(config.code_dim, 16) if config.pose_branch else None
        if config.predict_dimensions and not config.code_branches:
            raise ValueError("predict_dimensions regresses wlh from the shape and texture codes: needs code_branches")
        self.dimension_head = nn.Linear(2 * config.code_dim, 3) if config.predict_dimensions else None

        self._init_weights()
        if config.weights_path is not None:
            self.load_weights(config.weights_path)

    def _make_layer(self, planes: int, blocks: int, stride: int) -> nn.Sequential:
        """One ResNet stage, as ``torchvision.models.ResNet._make_layer`` builds it."""
        block = self._block
        downsample = None
        if stride != 1 or self._inplanes != planes * block.expansion:
            downsample = nn.Sequential(
                nn.Conv2d(self._inplanes, planes * block.expansion, kernel_size=1, stride=stride, bias=False),
                nn.BatchNorm2d(planes * block.expansion),
            )
        # Bottleneck's base_width=64 fixes its inner width to ``planes``, whatever the multiplier.
        layers: list[nn.Module] = [block(self._inplanes, planes, stride, downsample)]
        self._inplanes = planes * block.expansion
        layers += [block(self._inplanes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def _init_weights(self) -> None:
        """torchvision's ResNet initialisation; the dimension head starts at a mean car."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        if self.dimension_head is not None:
            with torch.no_grad():
                self.dimension_head.weight.mul_(0.01)
                self.dimension_head.bias.copy_(torch.tensor(_MEAN_CAR_WLH))

    def load_weights(self, path: str | Path) -> None:
        """Load a state dict saved with ``torch.save(encoder.state_dict(), path)`` (strict)."""
        state = torch.load(Path(path), map_location="cpu", weights_only=True)
        if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
            state = state["state_dict"]
        self.load_state_dict(state)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor | None]:
        """Encode ``image [B, 4, H, W]`` (masked RGB + foreground mask).

        Returns:
            ``shape_code``, ``texture_code``, ``pose_code`` ``[B, code_dim]`` (``None`` for a branch the
            encoder does not have); ``corners`` ``[B, 16]``
            (projected corners in normalised ROI units, ``u0, v0, u1, v1, ...``); ``wlh`` ``[B, 3]``
            in metres, or ``None`` without the dimension head.
        """
        if image.dim() != 4 or image.shape[1] != IN_CHANNELS:
            raise ValueError(f"expected image [B, {IN_CHANNELS}, H, W], got {tuple(image.shape)}")
        x = self.layer3(self.layer2(self.layer1(self.stem(image))))
        pose_feat = self.layer4["pose"](x) if self.config.pose_branch else None
        shape_code = texture_code = None
        if self.config.code_branches:
            shape_feat = self.layer4["shape"](x)
            texture_feat = self.layer4["texture"](x)
            if self.config.shortcut and pose_feat is not None:
                shape_feat = shape_feat - pose_feat
                texture_feat = texture_feat - pose_feat
            shape_code = self.shape_fc(self.pool(shape_feat).flatten(1))
            texture_code = self.texture_fc(self.pool(texture_feat).flatten(1))
        pose_code = self.pose_fc(self.pool(pose_feat).flatten(1)) if pose_feat is not None else None
        wlh = None
        if self.dimension_head is not None:
            wlh = self.dimension_head(torch.cat([shape_code, texture_code], dim=-1))
        return {
            "shape_code": shape_code,
            "texture_code": texture_code,
            "pose_code": pose_code,
            "corners": self.corner_head(pose_code) if pose_code is not None else None,
            "wlh": wlh,
        }
