"""BootInv's triplane generator: StyleGAN2 triplanes, an SDF density and attention-based colours.

A latent is mapped to 15 per-layer latents ``ws [B, 15, 512]``. The first 14 drive a StyleGAN2
synthesis network whose 96-channel 256x256 output is read as three axis-aligned feature planes
(``xy``, ``xz``, ``yz``, 32 channels each) spanning the cube ``[-scene_range, scene_range]^3``. The
last one drives a colour mapper that produces a small palette of ``attention_values`` RGB colours
per object. At a query point the three planes are sampled bilinearly and averaged, and a two-layer
MLP decodes a signed distance and ``attention_values`` logits; the density is VolSDF's
``sigma = Laplace_CDF(-d; beta) / alpha`` (zero outside the cube) and the colour is the
softmax-weighted mix of the palette (the softmax doubles as a soft part segmentation, the
"semantics").

This is the configuration of the SUP-NeRF authors' perspective evaluation (``eval_*_persp.py``
with ``arguments.py``'s defaults): latent_dim 512, attention_values 10, use_sdf True, no view
direction, no encoder, StyleGAN noise disabled, unconditional. Not ported, and refused by
:meth:`GeneratorConfig.validate`: view-dependent colour (``use_viewdir``), the image encoder
(``use_encoder``), class conditioning (``num_classes``), the plain NeRF density (``use_sdf=False``),
direct RGB decoding (``attention_values=0``), StyleGAN noise, and the training-only outputs (path
length, eikonal, total-variation and entropy losses, palette overrides, the bbox visualisation).

The state dict has the authors' key names, shapes and dtypes (``beta``, ``alpha``,
``mapping_network.backbone.fc0.weight``, ``synthesis_network.b4.const``, ``decoder.net.0.weight``,
``texture_mapper.norm1.fc_gamma.bias``, ...), buffers included, so their checkpoints' ``model_ema``
loads with ``strict=True``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from supnerf_bench.methods.bootinv.stylegan import (
    LEAKY_RELU_SLOPE,
    EqualizedLinear,
    MappingConfig,
    MappingNetwork,
    SynthesisConfig,
    SynthesisNetwork,
)

W_DIM = 512
NUM_PLANES = 3
PLANE_CHANNELS = 32
PLANE_RESOLUTION = 256
DECODER_HIDDEN = 64
COLOUR_MAPPER_HIDDEN = 512
# Initial VolSDF parameters of the authors' model (learned; checkpoints overwrite them).
INITIAL_BETA = 0.1
INITIAL_ALPHA = 1.0
# Samples drawn to estimate the mean latent (as the authors do, on the default torch generator).
AVERAGE_W_SAMPLES = 10000
# Residual branches are summed and scaled by 1/sqrt(2) to keep unit variance.
RESIDUAL_SCALE = math.sqrt(2) / 2
# Indices of the point coordinates that address each plane (grid_sample's x then y).
PLANE_AXES = ((0, 1), (0, 2), (1, 2))


def laplace_cdf(x: Tensor, beta: Tensor) -> Tensor:
    """CDF of a zero-mean Laplace distribution with scale ``beta``, elementwise, in ``[0, 1]``."""
    return 0.5 + 0.5 * torch.sign(x) * (1 - torch.exp(-x.abs() / beta))


def wide_sigmoid(x: Tensor) -> Tensor:
    """Sigmoid rescaled to ``(-1.002, 1.002)`` (MipNeRF's widened sigmoid, in the ``[-1, 1]`` colour range).

    The 0.002 margin lets the colour reach -1 and 1 exactly with finite logits.
    """
    return torch.sigmoid(x) * 2.004 - 1.002


@dataclass
class GeneratorConfig:
    """Configuration of :class:`TriplaneGenerator`; the defaults are the fork's evaluation's.

    Attributes:
        latent_dim: size of the Gaussian latent ``z`` fed to the mapping network.
        scene_range: half side of the cube the triplanes span, in scene units (3.0 for the
            fork's nuScenes / KITTI / Waymo evaluation; density is zero outside).
        attention_values: palette size of the colour mapper (> 0 required).
        use_sdf: VolSDF density from a signed distance (True required).
        use_viewdir, use_encoder: view-dependent colour / image encoder (False required).
        disable_stylegan_noise: no per-pixel noise in the synthesis network (True required).
        num_classes: class-conditional mapping (None required).
        w_dim, plane_resolution, plane_channels, channel_base, channel_max, decoder_hidden,
        colour_hidden: the network's sizes. The defaults are the authors' (w 512, three 32-channel
        256 x 256 planes, StyleGAN2's channel rule, a 64-wide decoder, a 512-wide palette MLP), the
        only ones their checkpoints have; smaller ones are for a GAN trained on a CPU
        (``benchmarks/bootinv_gan_attempt.py``).
    """

    latent_dim: int = 512
    scene_range: float = 3.0
    attention_values: int = 10
    use_sdf: bool = True
    use_viewdir: bool = False
    use_encoder: bool = False
    disable_stylegan_noise: bool = True
    num_classes: int | None = None
    w_dim: int = W_DIM
    plane_resolution: int = PLANE_RESOLUTION
    plane_channels: int = PLANE_CHANNELS
    channel_base: int = 32768
    channel_max: int = 512
    decoder_hidden: int = DECODER_HIDDEN
    colour_hidden: int = COLOUR_MAPPER_HIDDEN

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field for any branch this port does not implement."""
        unsupported = []
        if self.use_viewdir:
            unsupported.append("use_viewdir=True (view-dependent colour)")
        if self.use_encoder:
            unsupported.append("use_encoder=True (image-encoder conditioning)")
        if self.num_classes:
            unsupported.append(f"num_classes={self.num_classes} (class-conditional mapping)")
        if not self.use_sdf:
            unsupported.append("use_sdf=False (plain NeRF density)")
        if self.attention_values <= 0:
            unsupported.append(f"attention_values={self.attention_values} (direct RGB decoding)")
        if not self.disable_stylegan_noise:
            unsupported.append("disable_stylegan_noise=False (StyleGAN per-pixel noise)")
        if unsupported:
            raise ValueError(
                "BootInv generator: not ported: "
                + "; ".join(unsupported)
                + ". Only the SUP-NeRF fork's evaluation configuration is supported (use_sdf=True, "
                "attention_values > 0, no view direction, no encoder, no classes, noise disabled)."
            )
        if self.latent_dim <= 0 or self.scene_range <= 0:
            raise ValueError(f"latent_dim and scene_range must be positive, got {self.latent_dim}, {self.scene_range}")


class ConditionalLayerNorm(nn.Module):
    """Layer norm without own affine whose scale and shift are predicted from a latent.

    ``out = beta(w) + (1 + gamma(w)) * LayerNorm(x)``.
    """

    def __init__(self, channels: int, cond_dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(channels, elementwise_affine=False)
        self.fc_gamma = EqualizedLinear(cond_dim, channels)
        self.fc_beta = EqualizedLinear(cond_dim, channels)

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        """``x [B, C]``, ``cond [B, cond_dim]`` -> ``[B, C]``."""
        x = self.norm(x)
        shift = self.fc_beta(cond)
        scale = self.fc_gamma(cond)
        return torch.addcmul(shift, 1 + scale, x)


class AttentionColourMapper(nn.Module):
    """Per-object colour palette from the last latent: a residual MLP on a learned constant.

    The constant input is modulated by the latent through conditional layer norms. BootInv's
    "attention" colouring then uses these palette entries as the values of an attention whose
    queries are the decoder's per-point logits.
    """

    def __init__(self, w_dim: int, num_values: int, hidden: int = COLOUR_MAPPER_HIDDEN) -> None:
        super().__init__()
        self.num_values = num_values
        self.const = nn.Parameter(torch.randn(1, hidden))
        self.fc1 = EqualizedLinear(hidden, hidden, bias=False)
        self.norm1 = ConditionalLayerNorm(hidden, w_dim)
        self.fc2 = EqualizedLinear(hidden, hidden, bias=False)
        self.norm2 = ConditionalLayerNorm(hidden, w_dim)
        self.fc3 = EqualizedLinear(hidden, hidden, bias=False)
        self.norm3 = ConditionalLayerNorm(hidden, w_dim)
        self.fc4 = EqualizedLinear(hidden, hidden, bias=False)
        self.norm4 = ConditionalLayerNorm(hidden, w_dim)
        self.fc5 = EqualizedLinear(hidden, hidden)
        self.fc_values = EqualizedLinear(hidden, num_values * 3)

    def forward(self, w: Tensor) -> Tensor:
        """``w [B, w_dim]`` -> palette ``[B, num_values, 3]`` RGB in ``(-1.002, 1.002)``."""
        x = self.const.expand(w.shape[0], -1)
        for first, second in ((1, 2), (3, 4)):
            shortcut = x
            x = F.leaky_relu(getattr(self, f"norm{first}")(getattr(self, f"fc{first}")(x), w), LEAKY_RELU_SLOPE)
            x = F.leaky_relu(getattr(self, f"norm{second}")(getattr(self, f"fc{second}")(x), w), LEAKY_RELU_SLOPE)
            x = (x + shortcut) * RESIDUAL_SCALE
        x = F.leaky_relu(self.fc5(x), LEAKY_RELU_SLOPE)
        values = self.fc_values(x).view(-1, self.num_values, 3)
        return wide_sigmoid(values)


class MappingWithAverage(nn.Module):
    """Holds the mapping network as ``backbone`` (the checkpoints' layout) and estimates the mean w."""

    def __init__(self, backbone: MappingNetwork) -> None:
        super().__init__()
        self.backbone = backbone

    @torch.no_grad()
    def get_average_w(self, num_samples: int = AVERAGE_W_SAMPLES) -> Tensor:
        """Monte-Carlo mean of ``ws`` over ``z ~ N(0, I)``: ``[1, num_ws, w_dim]``.

        There is no tracked ``w_avg`` buffer in this model: the mean is re-estimated from
        ``num_samples`` fresh draws of the default torch generator (one ``randn`` call of shape
        ``[num_samples, z_dim]``, exactly as the authors' code draws it), so it depends on the seed
        (about ``1/sqrt(10000)`` of the spread of w).
        """
        device = self.backbone.fc0.weight.device
        z = torch.randn((num_samples, self.backbone.z_dim), device=device)
        return self.backbone(z).mean(dim=0, keepdim=True)

    def forward(self, z: Tensor) -> Tensor:
        """``z [B, z_dim]`` -> ``ws [B, num_ws, w_dim]``."""
        return self.backbone(z)


class TriplaneDecoder(nn.Module):
    """Samples the three planes at a point, averages them and decodes ``1 + num_features`` channels."""

    def __init__(self, plane_channels: int, num_features: int, hidden: int = DECODER_HIDDEN) -> None:
        super().__init__()
        self.plane_channels = plane_channels
        self.net = nn.Sequential(
            EqualizedLinear(plane_channels, hidden),
            nn.Softplus(),
            EqualizedLinear(hidden, 1 + num_features),
        )

    def forward(self, planes: tuple[Tensor, Tensor, Tensor], grid: Tensor) -> tuple[Tensor, Tensor]:
        """Decode at normalised coordinates.

        Args:
            planes: ``xy, xz, yz``, each ``[B, C, Rp, Rp]``; plane ``xy`` is addressed by
                ``(x, y)`` as grid_sample's ``(width, height)`` coordinates, and so on.
            grid: ``[B, N, 1, 3]`` points in ``[-1, 1]^3`` (coordinates outside are clamped to the
                border by the sampling; the caller zeroes their density).

        Returns:
            ``distance [B, N, 1]`` (signed distance in normalised units, positive outside) and
            ``logits [B, N, num_features]``.
        """
        sampled = [
            F.grid_sample(plane, grid[..., list(axes)], mode="bilinear", padding_mode="border", align_corners=True)
            for plane, axes in zip(planes, PLANE_AXES)
        ]  # each [B, C, N, 1]
        x = (sampled[0] + sampled[1] + sampled[2]) / 3
        x = x.view(x.shape[0], self.plane_channels, -1).transpose(-2, -1)  # [B, N, C]
        x = self.net(x)
        return x[..., :1], x[..., 1:]


@dataclass
class FieldSamples:
    """What :meth:`TriplaneField.sample` returns; fields not requested are None. ``N`` points per object.

    Attributes:
        sigma: ``[B, N]`` density >= 0 (per scene unit), 0 outside the cube.
        rgb: ``[B, N, 3]`` colour in ``(-1.002, 1.002)``.
        normals: ``[B, N, 3]`` unit SDF gradient (outward), detached.
        semantics: ``[B, N, attention_values]`` softmax over the palette, rows sum to 1.
        coords: ``[B, N, 3]`` the query points themselves (scene units).
        distance: ``[B, N]`` raw signed distance (normalised units).
    """

    sigma: Tensor | None = None
    rgb: Tensor | None = None
    normals: Tensor | None = None
    semantics: Tensor | None = None
    coords: Tensor | None = None
    distance: Tensor | None = None


class TriplaneField:
    """The radiance field of a batch of latents: its triplanes and palettes, ready to be queried.

    Built by :meth:`TriplaneGenerator.forward`; :meth:`sample` is the authors' ``sampler`` closure.
    """

    def __init__(self, generator: TriplaneGenerator, planes: Tensor, palette: Tensor) -> None:
        self.generator = generator
        self.planes = planes  # [B, 3, 32, 256, 256]
        self.palette = palette  # [B, attention_values, 3]

    def sample(
        self,
        points: Tensor,
        *,
        sigma: bool = True,
        rgb: bool = True,
        normals: bool = False,
        semantics: bool = False,
        coords: bool = False,
        distance: bool = False,
    ) -> FieldSamples:
        """Query the field at points.

        Args:
            points: ``[B, ..., 3]`` scene-unit positions (any trailing layout, e.g. ``[B, H, W, S, 3]``;
                flattened to ``N`` points per object in the outputs).
            sigma, rgb, normals, semantics, coords, distance: which outputs to compute.

        Returns:
            :class:`FieldSamples`. With ``normals`` the SDF is differentiated w.r.t. the points
            (grad mode is switched on for that) and, as in the authors' sampler, every other output
            is then **detached**: such a query is for evaluation, not for optimisation. Normals are
            therefore refused while the generator is in training mode, as theirs are.
        """
        gen = self.generator
        batch = points.shape[0]
        if normals:
            if gen.training:
                raise RuntimeError("normals detach sigma and rgb; query them only with the generator in eval mode")
            points = points.detach().requires_grad_()
        with torch.set_grad_enabled(torch.is_grad_enabled() or normals):
            grid = points.view(batch, -1, 1, 3) / gen.config.scene_range
            with torch.no_grad():
                outside = (grid.abs() > 1).any(dim=-1).float().flatten(1, 2)  # [B, N]
            planes = (self.planes[:, 0], self.planes[:, 1], self.planes[:, 2])
            signed_distance, logits = gen.decoder(planes, grid)  # [B, N, 1], [B, N, K]

        out = FieldSamples()
        if normals:
            (grad,) = torch.autograd.grad(signed_distance[..., -1].sum(), points, create_graph=False)
            out.normals = F.normalize(grad, dim=-1).reshape(batch, -1, 3)
            signed_distance = signed_distance.detach()
            logits = logits.detach()
            points = points.detach()
        if distance:
            out.distance = signed_distance[..., -1]
        if sigma:
            inside_density = laplace_cdf(-signed_distance[..., -1], gen.beta) * (1 - outside)
            out.sigma = (1 / gen.alpha) * inside_density
        if coords:
            out.coords = points.reshape(batch, -1, 3)
        if rgb or semantics:
            # Attention with constant queries: the decoder's logits are the query-key products,
            # the palette the values.
            attention = F.softmax(logits, dim=-1)
            if semantics:
                out.semantics = attention
            if rgb:
                out.rgb = torch.matmul(attention, self.palette)
        return out


class TriplaneGenerator(nn.Module):
    """BootInv's generator (see the module docstring); ``forward(latent)`` gives a :class:`TriplaneField`.

    Attributes (the checkpoints' names): ``beta`` ``[1]`` (Laplace scale of the SDF density),
    ``alpha`` ``[1]`` (its inverse peak density: ``sigma = cdf / alpha``), ``mapping_network``,
    ``synthesis_network``, ``decoder``, ``texture_mapper``.
    """

    def __init__(self, config: GeneratorConfig | None = None) -> None:
        super().__init__()
        config = config if config is not None else GeneratorConfig()
        config.validate()
        self.config = config
        synthesis = SynthesisConfig(
            w_dim=config.w_dim,
            resolution=config.plane_resolution,
            out_channels=NUM_PLANES * config.plane_channels,
            channel_base=config.channel_base,
            channel_max=config.channel_max,
        )
        # The synthesis network's ws, then one more for the palette (15 at the authors' 256 x 256).
        self.synthesis_ws = SynthesisNetwork.ws_count(synthesis)
        self.num_ws = self.synthesis_ws + 1
        # Registration order mirrors the checkpoints' key order (own parameters come first).
        self.mapping_network = MappingWithAverage(
            MappingNetwork(MappingConfig(z_dim=config.latent_dim, w_dim=config.w_dim, num_ws=self.num_ws))
        )
        self.synthesis_network = SynthesisNetwork(synthesis)
        self.decoder = TriplaneDecoder(config.plane_channels, config.attention_values, config.decoder_hidden)
        self.beta = nn.Parameter(torch.tensor([INITIAL_BETA], dtype=torch.float32))
        self.alpha = nn.Parameter(torch.tensor([INITIAL_ALPHA], dtype=torch.float32))
        self.texture_mapper = AttentionColourMapper(config.w_dim, config.attention_values, config.colour_hidden)

    @property
    def scene_range(self) -> float:
        return self.config.scene_range

    def get_average_w(self, num_samples: int = AVERAGE_W_SAMPLES) -> Tensor:
        """Mean latent ``[1, 15, 512]`` (see :meth:`MappingWithAverage.get_average_w`); the inversion's start."""
        return self.mapping_network.get_average_w(num_samples)

    def latent_to_ws(self, latent: Tensor) -> Tensor:
        """Accept the authors' three latent forms and return ``ws [B, 15, 512]``.

        ``[B, latent_dim]``: a ``z``, mapped; ``[B, 1, 512]``: one w broadcast to every layer;
        ``[B, 15, 512]``: per-layer ws, used as given.
        """
        if latent.ndim == 2:
            return self.mapping_network(latent)
        if latent.ndim == 3 and latent.shape[1] == 1:
            return latent.expand(-1, self.num_ws, -1).contiguous()
        if latent.ndim == 3 and latent.shape[1] == self.num_ws:
            return latent
        raise ValueError(
            f"latent must be [B, {self.config.latent_dim}], [B, 1, {self.config.w_dim}] or "
            f"[B, {self.num_ws}, {self.config.w_dim}], "
            f"got {tuple(latent.shape)}"
        )

    def synthesize_planes(self, ws: Tensor) -> Tensor:
        """``ws [B, 15, 512]`` -> triplanes ``[B, 3, 32, 256, 256]`` (planes xy, xz, yz; unbounded features)."""
        planes = self.synthesis_network(ws[:, : self.synthesis_ws])
        return planes.view(ws.shape[0], NUM_PLANES, self.config.plane_channels, planes.shape[-2], planes.shape[-1])

    def forward(self, latent: Tensor) -> TriplaneField:
        """Build the field of ``latent`` (any form :meth:`latent_to_ws` accepts)."""
        ws = self.latent_to_ws(latent)
        palette = self.texture_mapper(ws[:, self.synthesis_ws])
        planes = self.synthesize_planes(ws)
        return TriplaneField(self, planes, palette)


STANDIN_LEVEL = 0.85


def standin_state_dict(seed: int) -> dict[str, torch.Tensor]:
    """Deterministic stand-in weights with a visible object (never a trained model).

    ``torch.manual_seed(seed)`` and the generator's own initialisation, whose SDF is degenerate
    (every decoded distance positive, 0.2 .. 1.1: a faint fog, alpha <= 0.16), edited so that the
    scene holds a rounded blob of radius ~1: channel 0 of each plane a smooth central bump (the 4x4
    constant's 2x2 block passed through ``b4.conv1`` and ``b4.torgb``, every later toRGB row of those
    channels zeroed), the decoded distance ``0.85 - mean(channel 0)``, the colour logits x6 and the
    VolSDF ``alpha = beta = 0.02`` (sharp, opaque). The global RNG is restored afterwards.
    """
    with torch.random.fork_rng(devices=[]):
        return _standin_state_dict(seed)


def _standin_state_dict(seed: int) -> dict[str, torch.Tensor]:
    torch.manual_seed(seed)
    state = {key: value.clone() for key, value in TriplaneGenerator(GeneratorConfig()).state_dict().items()}
    src = 0  # b4 channel carrying the bump
    bump = torch.zeros(4, 4)
    bump[1:3, 1:3] = 1.0
    state["synthesis_network.b4.const"][src] = bump
    conv = state["synthesis_network.b4.conv1.weight"]
    conv[src] = 0.0
    conv[src, src, 1, 1] = 1.0  # demodulated: output = sign(style) * input = input
    state["synthesis_network.b4.conv1.affine.weight"][src] = 0.0
    state["synthesis_network.b4.conv1.affine.bias"][src] = 1.0
    state["synthesis_network.b4.conv1.bias"][src] = 0.0
    state["synthesis_network.b4.torgb.affine.weight"][src] = 0.0
    state["synthesis_network.b4.torgb.affine.bias"][src] = 1.0
    for plane in range(3):
        channel = 32 * plane  # channel 0 of each plane
        for res in (4, 8, 16, 32, 64, 128, 256):
            state[f"synthesis_network.b{res}.torgb.weight"][channel] = 0.0
            state[f"synthesis_network.b{res}.torgb.bias"][channel] = 0.0
        # Undo the layer's 1/sqrt(512) style gain and the sqrt(2) activation gain: plane = bump.
        state["synthesis_network.b4.torgb.weight"][channel, src, 0, 0] = math.sqrt(512) / math.sqrt(2)
    hidden = state["decoder.net.0.weight"]
    hidden[0] = 0.0
    hidden[0, 0] = math.sqrt(32)  # unit 0 = softplus(10 + f0) ~ 10 + f0 (equalised-lr gain 1/sqrt(32))
    state["decoder.net.0.bias"][0] = 10.0
    out = state["decoder.net.2.weight"]
    out[0] = 0.0
    out[0, 0] = -8.0  # distance = -(unit 0) + 10 + level (gain 1/sqrt(64))
    state["decoder.net.2.bias"][0] = 10.0 + STANDIN_LEVEL
    out[1:] *= 6.0
    state["alpha"][:] = 0.02
    state["beta"][:] = 0.02
    return state
