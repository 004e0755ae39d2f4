"""The networks of the authors' release (SUP-NeRF and AutoRF-mix), module for module.

Module names and registration order are those of the release, so ``load_state_dict`` of a
released ``model_params`` is strict (``release_keys_*.tsv``: 350 / 290 entries). Layout
(FORMAT.md sec. 3, paper configuration):

* ``img_encoder``: torchvision ``BasicBlock`` ResNet-34 layout ([3, 4, 6, 3]) on a 3-channel
  ``[B, 3, 128, 128]`` input: stem (7x7 conv, BN, ReLU, 3x3 max-pool) and layers 1-3 shared;
  separate ``layer4_shape``, ``layer4_texture`` (SUP-NeRF also ``layer4_pose``); global average
  pool; ``fc_*`` 512 -> 256. SUP-NeRF: cross-task shortcut (shape and texture layer-4 maps minus
  the pose map, before pooling) and ``fc_uv`` 256 -> 16 on the pose code.
* CodeNeRF decoder, registered on the model itself (the release's keys have no prefix):
  ``encoding_xyz``, 3 x (``shape_latent_layer_j``, ``shape_layer_j``), ``encoding_shape``,
  ``sigma``, ``encoding_viewdir``, 1 x (``texture_latent_layer_j``, ``texture_layer_j``), ``rgb``.
* SUP-NeRF pose refiner: ``pose_layer_0..2`` (16 -> 256 -> 256 -> 256), ``regress_layer_0..2``
  (512 -> 256 -> 256 -> 256) on ``[pose_code, box_code]``, ``out_delta_layer`` 256 -> 6.

BatchNorm: the release never calls ``.eval()``, so each test image is normalised with its own
statistics (batch of one). :class:`ReleaseBatchNorm2d` reproduces that for a batch of ``B``
independent objects (``"per_sample"``, the default): per-sample, per-channel statistics over the
spatial positions, which for one image is exactly what training-mode BatchNorm computes, and
running statistics are neither used nor updated (the release updates them in place, which has no
effect on any output; here they stay as loaded). ``"running"`` normalises with the loaded running
statistics (eval mode; used only to check that they were loaded), ``"batch"`` is plain
``nn.BatchNorm2d`` behaviour (batch statistics across the batch, for training).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from supnerf_bench.models.resnet import BasicBlock

BNMode = Literal["per_sample", "running", "batch"]
ARCHS = ("supnerf", "autorfmix")


# --------------------------------------------------------------------------- BatchNorm


class ReleaseBatchNorm2d(nn.BatchNorm2d):
    """``nn.BatchNorm2d`` (same parameters and buffers) with a selectable statistics mode.

    ``mode`` (see the module docstring) is set by :meth:`ReleaseEncoder.bn_mode`.
    ``"per_sample"``: ``x [B, C, H, W]`` is normalised with the mean and biased variance of each
    sample's ``[H, W]`` plane per channel, i.e. what training-mode BatchNorm does to a batch of
    one, for every sample independently.
    """

    mode: BNMode = "per_sample"

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102 - see class docstring
        if self.mode == "per_sample":
            # instance_norm without running statistics = batch-of-one training-mode BatchNorm.
            return F.instance_norm(x, None, None, self.weight, self.bias, True, 0.0, self.eps)
        if self.mode == "running":
            return F.batch_norm(x, self.running_mean, self.running_var, self.weight, self.bias, False, 0.0, self.eps)
        return super().forward(x)


# --------------------------------------------------------------------------- encoder


@dataclass(frozen=True)
class ReleaseEncoderConfig:
    """Configuration of :class:`ReleaseEncoder` (paper values by default).

    Attributes:
        layers: BasicBlocks per stage (ResNet-34 layout).
        latent_dim: size of each code (``fc_*`` outputs).
        pose_branch: build ``layer4_pose``, ``fc_pose`` and ``fc_uv`` (SUP-NeRF).
        pose_shortcut: subtract the pose layer-4 map from the shape and texture maps (SUP-NeRF,
            ``pose_shortcut`` = 1 in the release's config; needs ``pose_branch``).
        n_uv: outputs of the direct corner head (8 corners x 2).
    """

    layers: tuple[int, int, int, int] = (3, 4, 6, 3)
    latent_dim: int = 256
    pose_branch: bool = True
    pose_shortcut: bool = True
    n_uv: int = 16


class EncoderOutput(NamedTuple):
    """Codes of :meth:`ReleaseEncoder.forward`, each ``[B, latent_dim]`` (``uv [B, 16]``, ``None``
    for AutoRF-mix, laid out ``[u0..u7, v0..v7]``)."""

    shape: torch.Tensor
    texture: torch.Tensor
    pose: torch.Tensor | None
    uv: torch.Tensor | None


class ReleaseEncoder(nn.Module):
    """The release's ``ImgEncoder``: ``[B, 3, H, W]`` image (values in [0, 1], no normalisation)
    -> :class:`EncoderOutput`."""

    def __init__(self, cfg: ReleaseEncoderConfig) -> None:
        super().__init__()
        if cfg.pose_shortcut and not cfg.pose_branch:
            raise ValueError("pose_shortcut needs the pose branch")
        self.cfg = cfg
        self._inplanes = 64
        self.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = ReleaseBatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = self._stage(64, cfg.layers[0], 1)
        self.layer2 = self._stage(128, cfg.layers[1], 2)
        self.layer3 = self._stage(256, cfg.layers[2], 2)
        # Each layer-4 branch starts again from layer 3's 256 channels.
        self._inplanes = 256
        self.layer4_shape = self._stage(512, cfg.layers[3], 2)
        self._inplanes = 256
        self.layer4_texture = self._stage(512, cfg.layers[3], 2)
        if cfg.pose_branch:
            self._inplanes = 256
            self.layer4_pose = self._stage(512, cfg.layers[3], 2)
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.fc_shape = nn.Linear(512, cfg.latent_dim)
        self.fc_texture = nn.Linear(512, cfg.latent_dim)
        if cfg.pose_branch:
            self.fc_pose = nn.Linear(512, cfg.latent_dim)
            self.fc_uv = nn.Linear(cfg.latent_dim, cfg.n_uv)

    def _stage(self, planes: int, blocks: int, stride: int) -> nn.Sequential:
        """One ResNet stage of ``blocks`` BasicBlocks, as torchvision's ``_make_layer`` builds it."""
        downsample = None
        if stride != 1 or self._inplanes != planes:
            downsample = nn.Sequential(
                nn.Conv2d(self._inplanes, planes, kernel_size=1, stride=stride, bias=False),
                ReleaseBatchNorm2d(planes),
            )
        layers = [BasicBlock(self._inplanes, planes, stride, downsample, norm_layer=ReleaseBatchNorm2d)]
        self._inplanes = planes
        layers += [BasicBlock(planes, planes, norm_layer=ReleaseBatchNorm2d) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    @contextlib.contextmanager
    def bn_mode(self, mode: BNMode) -> Iterator[None]:
        """Within the block, every BatchNorm of the encoder uses statistics ``mode``."""
        if mode not in ("per_sample", "running", "batch"):
            raise ValueError(f"bn mode {mode!r}: per_sample, running or batch")
        bns = [m for m in self.modules() if isinstance(m, ReleaseBatchNorm2d)]
        before = [m.mode for m in bns]
        for m in bns:
            m.mode = mode
        try:
            yield
        finally:
            for m, b in zip(bns, before):
                m.mode = b

    def _pool(self, x: torch.Tensor, fc: nn.Linear) -> torch.Tensor:
        return fc(torch.flatten(self.avgpool(x), 1))

    def forward(self, img: torch.Tensor) -> EncoderOutput:
        """``img [B, 3, H, W]`` -> codes (BatchNorm statistics as set by :meth:`bn_mode`)."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(img))))
        x = self.layer3(self.layer2(self.layer1(x)))
        x_shape = self.layer4_shape(x)
        x_texture = self.layer4_texture(x)
        pose = uv = None
        if self.cfg.pose_branch:
            x_pose = self.layer4_pose(x)
            if self.cfg.pose_shortcut:
                # Removes the pose-dependent part from the shape and texture features.
                x_shape = x_shape - x_pose
                x_texture = x_texture - x_pose
            pose = self._pool(x_pose, self.fc_pose)
            uv = self.fc_uv(pose)
        return EncoderOutput(self._pool(x_shape, self.fc_shape), self._pool(x_texture, self.fc_texture), pose, uv)


# --------------------------------------------------------------------------- decoder


@dataclass(frozen=True)
class ReleaseDecoderConfig:
    """Configuration of the CodeNeRF decoder (paper values by default).

    Attributes:
        latent_dim: code size; also the MLP width (the release uses ``W = latent_dim``).
        shape_blocks: shape-conditioned blocks (3 in the release's paper config).
        texture_blocks: texture-conditioned blocks (1).
        num_xyz_freq: positional-encoding frequencies of the point (63-d encoding).
        num_dir_freq: frequencies of the view direction (27-d).
    """

    latent_dim: int = 256
    shape_blocks: int = 3
    texture_blocks: int = 1
    num_xyz_freq: int = 10
    num_dir_freq: int = 4


def positional_encoding(x: torch.Tensor, n_freq: int) -> torch.Tensor:
    """``[..., 3] -> [..., 3 + 6 n_freq]``: ``[x, sin(2^0 x) .. sin(2^(L-1) x), cos(...)]`` (no pi),
    the sines (then cosines) grouped by frequency, 3 coordinates each."""
    y = torch.cat([(2.0**i) * x for i in range(n_freq)], dim=-1)
    return torch.cat([x, torch.sin(y), torch.cos(y)], dim=-1)


class DecoderOutput(NamedTuple):
    """``sigma [R, S, 1]`` (softplus density) and ``rgb [R, S, 3]`` (no output activation)."""

    sigma: torch.Tensor
    rgb: torch.Tensor


@dataclass(frozen=True)
class ReleaseRefinerConfig:
    """Configuration of SUP-NeRF's pose refiner MLPs.

    Attributes:
        pose_dim: size of the box input (8 projected corners x 2).
        width: hidden width (the release's ``W`` = ``latent_dim``).
        pose_blocks: layers of the box-code MLP (16 -> 256 -> 256 -> 256).
        regress_blocks: layers of the regressor on ``[pose_code, box_code]``.
        n_out: outputs (axis-angle update, image shift, depth ratio).
    """

    pose_dim: int = 16
    width: int = 256
    pose_blocks: int = 3
    regress_blocks: int = 3
    n_out: int = 6


@dataclass(frozen=True)
class ReleaseModelConfig:
    """A whole release network: ``arch`` (``"supnerf"`` / ``"autorfmix"``) and its parts."""

    arch: str = "supnerf"
    encoder: ReleaseEncoderConfig = field(default_factory=ReleaseEncoderConfig)
    decoder: ReleaseDecoderConfig = field(default_factory=ReleaseDecoderConfig)
    refiner: ReleaseRefinerConfig | None = field(default_factory=ReleaseRefinerConfig)

    @classmethod
    def paper(cls, arch: str) -> ReleaseModelConfig:
        """The configuration of the released checkpoints (``jsonfiles/<arch>.nusc.vehicle.car.json``)."""
        if arch == "supnerf":
            return cls(
                arch,
                ReleaseEncoderConfig(pose_branch=True, pose_shortcut=True),
                ReleaseDecoderConfig(),
                ReleaseRefinerConfig(),
            )
        if arch == "autorfmix":
            return cls(arch, ReleaseEncoderConfig(pose_branch=False, pose_shortcut=False), ReleaseDecoderConfig(), None)
        raise ValueError(f"release arch {arch!r}: one of {', '.join(ARCHS)}")


def _mlp_layer(n_in: int, n_out: int) -> nn.Sequential:
    """``Linear`` + ``ReLU`` as a ``Sequential`` (keys ``<name>.0.weight``, as in the release)."""
    return nn.Sequential(nn.Linear(n_in, n_out), nn.ReLU())


def _per_row(layer: nn.Module, codes: torch.Tensor) -> torch.Tensor:
    """``layer`` applied to each row of ``codes [B, D]`` separately: a one-row product can round
    differently from the same row inside a B-row product, and the codes are few."""
    if codes.shape[0] == 1:
        return layer(codes)
    return torch.cat([layer(codes[i : i + 1]) for i in range(codes.shape[0])])


class ReleaseModel(nn.Module):
    """Encoder + CodeNeRF decoder (AutoRF-mix); :class:`ReleaseSupNeRF` adds the pose refiner.

    Use :func:`build_release_model` to get the right class for an arch.
    """

    def __init__(self, cfg: ReleaseModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.img_encoder = ReleaseEncoder(cfg.encoder)
        d = cfg.decoder
        w = d.latent_dim
        d_xyz, d_dir = 3 + 6 * d.num_xyz_freq, 3 + 6 * d.num_dir_freq
        # Registration order = the release's state_dict order.
        self.encoding_xyz = _mlp_layer(d_xyz, w)
        for j in range(1, d.shape_blocks + 1):
            setattr(self, f"shape_latent_layer_{j}", _mlp_layer(d.latent_dim, w))
            setattr(self, f"shape_layer_{j}", _mlp_layer(w, w))
        self.encoding_shape = nn.Linear(w, w)
        self.sigma = nn.Sequential(nn.Linear(w, 1), nn.Softplus())
        self.encoding_viewdir = _mlp_layer(w + d_dir, w)
        for j in range(1, d.texture_blocks + 1):
            setattr(self, f"texture_latent_layer_{j}", _mlp_layer(d.latent_dim, w))
            setattr(self, f"texture_layer_{j}", _mlp_layer(w, w))
        self.rgb = nn.Sequential(nn.Linear(w, w // 2), nn.ReLU(), nn.Linear(w // 2, 3))

    # ------------------------------------------------------------------ encoder

    def encode(self, img: torch.Tensor, bn_mode: BNMode = "per_sample") -> EncoderOutput:
        """``img [B, 3, 128, 128]`` -> codes; ``bn_mode`` as in :class:`ReleaseBatchNorm2d`."""
        with self.img_encoder.bn_mode(bn_mode):
            return self.img_encoder(img)

    # ------------------------------------------------------------------ decoder

    def decode(
        self,
        xyz: torch.Tensor,
        viewdir: torch.Tensor,
        shape_code: torch.Tensor,
        texture_code: torch.Tensor,
        ray_owner: torch.Tensor | None = None,
    ) -> DecoderOutput:
        """Density and colour at decoder-frame points.

        Args:
            xyz: ``[R, S, 3]`` points, already in the decoder frame (``(-y, x, z) / ||wlh||``).
            viewdir: ``[R, S, 3]`` unit view directions in the decoder frame.
            shape_code, texture_code: ``[B, latent_dim]``.
            ray_owner: ``[R]`` long, the code row of each ray. ``None``: the release's layout,
                consecutive blocks of ``R / B`` rays per code.

        Returns:
            :class:`DecoderOutput` with ``sigma [R, S, 1]``, ``rgb [R, S, 3]``.
        """
        d = self.cfg.decoder
        n_codes = shape_code.shape[0]
        if ray_owner is None:
            if xyz.shape[0] % n_codes:
                raise ValueError(f"{xyz.shape[0]} rays do not split into {n_codes} equal blocks")
            ray_owner = torch.arange(n_codes, device=xyz.device).repeat_interleave(xyz.shape[0] // n_codes)
        y = self.encoding_xyz(positional_encoding(xyz, d.num_xyz_freq))
        for j in range(1, d.shape_blocks + 1):
            # The latent layer runs once per code; each ray then adds its code's row.
            z = _per_row(getattr(self, f"shape_latent_layer_{j}"), shape_code)[ray_owner].unsqueeze(1)
            y = getattr(self, f"shape_layer_{j}")(y + z)
        y = self.encoding_shape(y)
        sigma = self.sigma(y)
        y = self.encoding_viewdir(torch.cat([y, positional_encoding(viewdir, d.num_dir_freq)], dim=-1))
        for j in range(1, d.texture_blocks + 1):
            z = _per_row(getattr(self, f"texture_latent_layer_{j}"), texture_code)[ray_owner].unsqueeze(1)
            y = getattr(self, f"texture_layer_{j}")(y + z)
        return DecoderOutput(sigma, self.rgb(y))

    def forward(
        self, xyz: torch.Tensor, viewdir: torch.Tensor, shape_code: torch.Tensor, texture_code: torch.Tensor
    ) -> DecoderOutput:
        """The release's ``model(xyz, viewdir, shape, texture)`` (see :meth:`decode`)."""
        return self.decode(xyz, viewdir, shape_code, texture_code)


class ReleaseSupNeRF(ReleaseModel):
    """SUP-NeRF: :class:`ReleaseModel` plus the pose refiner MLPs (:meth:`pose_update`)."""

    def __init__(self, cfg: ReleaseModelConfig) -> None:
        super().__init__(cfg)
        r = cfg.refiner
        if r is None:
            raise ValueError("SUP-NeRF needs a refiner config")
        self.pose_layer_0 = _mlp_layer(r.pose_dim, r.width)
        for j in range(1, r.pose_blocks):
            setattr(self, f"pose_layer_{j}", _mlp_layer(r.width, r.width))
        self.regress_layer_0 = _mlp_layer(cfg.encoder.latent_dim + r.width, r.width)
        for j in range(1, r.regress_blocks):
            setattr(self, f"regress_layer_{j}", _mlp_layer(r.width, r.width))
        self.out_delta_layer = nn.Linear(r.width, r.n_out)

    def pose_update(self, pose_code: torch.Tensor, box_uv: torch.Tensor) -> torch.Tensor:
        """Raw pose update ``[B, 6]`` (before scaling) from ``pose_code [B, 256]`` and the
        ROI-normalised projected corners ``box_uv [B, 16]`` (``[u0..u7, v0..v7]``)."""
        r = self.cfg.refiner
        assert r is not None
        f = box_uv
        for j in range(r.pose_blocks):
            f = getattr(self, f"pose_layer_{j}")(f)
        g = torch.cat([pose_code, f], dim=-1)
        for j in range(r.regress_blocks):
            g = getattr(self, f"regress_layer_{j}")(g)
        return self.out_delta_layer(g)


def build_release_model(arch: str, cfg: ReleaseModelConfig | None = None) -> ReleaseModel:
    """A randomly initialised release network of ``arch`` (paper configuration unless ``cfg``)."""
    cfg = cfg or ReleaseModelConfig.paper(arch)
    if cfg.arch != arch:
        raise ValueError(f"config is for {cfg.arch!r}, asked for {arch!r}")
    return ReleaseSupNeRF(cfg) if arch == "supnerf" else ReleaseModel(cfg)
