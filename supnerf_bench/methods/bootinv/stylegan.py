"""The StyleGAN2 mapping and synthesis networks that BootInv's triplane generator is built on.

Only what the generator needs at the SUP-NeRF fork's evaluation configuration is here: the
equalised-learning-rate linear layer, the latent mapping network, weight-modulated convolutions
(with the 2x upsampling variant and the ``[1, 3, 3, 1]`` low-pass filter) and the synthesis network
whose last block emits the triplane features instead of an image. Discriminator parts, the class
embedding of the mapping network and per-pixel noise injection are not ported: the fork's
generator runs with ``disable_stylegan_noise=True``, which turns noise off, and noise layers keep
their ``noise_const`` / ``noise_strength`` entries only so that the authors' checkpoints load.

Parameter and buffer names (``fc0``, ``b64.conv0.affine.weight``, ``torgb``, ...) are the ones the
authors' checkpoints use; they are the state dict's contract and must not be renamed.

Shapes: ``B`` batch, ``C`` channels, ``R`` resolution, ``L`` number of per-layer latents (``num_ws``).
Every convolution here is float32 NCHW.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# StyleGAN2 scales leaky-ReLU outputs by sqrt(2) so that activations keep unit variance.
ACTIVATION_GAIN = math.sqrt(2.0)
LEAKY_RELU_SLOPE = 0.2
# Keeps the demodulation's reciprocal square root finite for an all-zero style.
DEMODULATION_EPS = 1e-8
LATENT_NORM_EPS = 1e-8


def binomial_lowpass_filter() -> Tensor:
    """The separable ``[1, 3, 3, 1]`` low-pass filter used around every 2x upsampling.

    Returns:
        ``kernel [4, 4]`` float32, the outer product of ``[1, 3, 3, 1]`` with itself divided by 64,
        so it sums to 1 (all entries are exact in float32).
    """
    taps = torch.tensor([1.0, 3.0, 3.0, 1.0], dtype=torch.float32)
    kernel = taps[:, None] * taps[None, :]
    return kernel / kernel.sum()


class _FixedKernelResample(torch.autograd.Function):
    """Single-channel convolution (or its transpose) with a constant kernel.

    Autograd's own convolution backward would also compute a gradient for the kernel; the kernel
    here is a fixed filter, so the backward pass is just the adjoint operation (a convolution and a
    transposed convolution are each other's adjoint for the same kernel, padding and stride). The
    authors' generator computes its filters this way, and keeping the same backward keeps the
    gradients of an inversion equal to theirs to the last bit. The backward calls ``apply`` again,
    so double backward works too.
    """

    @staticmethod
    def forward(ctx: Any, image: Tensor, kernel: Tensor, padding: int, stride: int, transposed: bool) -> Tensor:
        if transposed:
            out = F.conv_transpose2d(image, kernel, padding=padding, stride=stride)
        else:
            out = F.conv2d(image, kernel, padding=padding, stride=stride)
        ctx.save_for_backward(kernel)
        ctx.padding = padding
        ctx.stride = stride
        ctx.transposed = transposed
        return out

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor | None, None, None, None, None]:
        if ctx.needs_input_grad[1]:
            raise RuntimeError("the resampling filter is a constant; no gradient is defined for it")
        (kernel,) = ctx.saved_tensors
        grad_image = None
        if ctx.needs_input_grad[0]:
            grad_image = _FixedKernelResample.apply(grad_out, kernel, ctx.padding, ctx.stride, not ctx.transposed)
        return grad_image, None, None, None, None


def lowpass_2d(images: Tensor, kernel: Tensor, gain: float = 1.0) -> Tensor:
    """Filter every channel with ``kernel * gain``, zero padding 1 (a 4x4 kernel shrinks R by 1).

    Args:
        images: ``[B, C, R, R]``.
        kernel: ``[4, 4]`` filter, e.g. :func:`binomial_lowpass_filter`.
        gain: multiplies the kernel (4 after a stride-2 transposed conv, which spreads each input
            over 4 outputs).

    Returns:
        ``[B, C, R - 1, R - 1]``.
    """
    batch, channels = images.shape[:2]
    if gain != 1:
        kernel = kernel * gain
    out = _FixedKernelResample.apply(images.flatten(0, 1).unsqueeze(1), kernel[None, None, ...], 1, 1, False)
    return out.view(batch, channels, out.shape[2], out.shape[3])


def upsample_2x(images: Tensor, kernel: Tensor) -> Tensor:
    """2x upsampling by zero insertion and low-pass filtering (StyleGAN2's skip-image path).

    Args:
        images: ``[B, C, R, R]``.
        kernel: ``[4, 4]`` filter summing to 1; it is scaled by 4 so that a constant image stays
            constant away from the borders.

    Returns:
        ``[B, C, 2R, 2R]``.
    """
    batch, channels = images.shape[:2]
    out = _FixedKernelResample.apply(images.flatten(0, 1).unsqueeze(1), kernel[None, None, ...] * 4, 1, 2, True)
    return out.view(batch, channels, out.shape[2], out.shape[3])


def modulated_conv2d(
    x: Tensor,
    weight: Tensor,
    styles: Tensor,
    *,
    demodulate: bool = True,
    upsample: bool = False,
    padding: int = 0,
    resample_kernel: Tensor | None = None,
) -> Tensor:
    """Weight-modulated convolution, implemented by scaling activations instead of weights.

    Modulating the input channels by ``styles`` and then convolving with the shared weight is the
    same as convolving with a per-sample weight ``weight * styles``; demodulation then divides each
    output channel by the norm that per-sample weight would have.

    Args:
        x: ``[B, C_in, R, R]`` activations.
        weight: ``[C_out, C_in, k, k]`` shared convolution weight.
        styles: ``[B, C_in]`` per-sample input-channel scales.
        demodulate: normalise each output channel to unit expected variance.
        upsample: 2x transposed conv followed by the low-pass filter (then ``padding`` must be 1, the
            only layout the synthesis network uses, and ``resample_kernel`` is required).
        padding: zero padding of the plain convolution.
        resample_kernel: ``[4, 4]`` filter for ``upsample``.

    Returns:
        ``[B, C_out, R', R']`` with ``R' = 2R`` when upsampling, else ``R + 2 padding - k + 1``.
    """
    batch = x.shape[0]
    demod_coefs = None
    if demodulate:
        per_sample_weight = weight.unsqueeze(0) * styles.reshape(batch, 1, -1, 1, 1)
        demod_coefs = (per_sample_weight.square().sum(dim=[2, 3, 4]) + DEMODULATION_EPS).rsqrt()  # [B, C_out]

    x = x * styles.reshape(batch, -1, 1, 1)
    if upsample:
        if padding != 1 or resample_kernel is None:
            raise ValueError("an upsampling modulated conv needs padding=1 and a resample kernel")
        x = F.conv_transpose2d(x, weight.transpose(0, 1), stride=2)  # [B, C_out, 2R + 1, 2R + 1]
        x = lowpass_2d(x, resample_kernel, gain=4)
    else:
        x = F.conv2d(x, weight, padding=padding)

    if demod_coefs is not None:
        x = x * demod_coefs.reshape(batch, -1, 1, 1)
    return x


class EqualizedLinear(nn.Module):
    """Linear layer with StyleGAN's equalised learning rate.

    The stored weight is ``N(0, 1) / lr_multiplier`` and is scaled at run time by
    ``lr_multiplier / sqrt(in_features)`` (the bias by ``lr_multiplier``), so that every layer sees
    the same effective learning rate under Adam.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        *,
        bias: bool = True,
        activate: bool = False,
        lr_multiplier: float = 1.0,
        bias_init: float = 0.0,
    ) -> None:
        super().__init__()
        self.in_features = in_features
        self.out_features = out_features
        self.activate = activate
        self.weight = nn.Parameter(torch.randn([out_features, in_features]) / lr_multiplier)
        if bias:
            self.bias = nn.Parameter(torch.full([out_features], float(bias_init)))
        else:
            self.register_parameter("bias", None)
        self.weight_gain = lr_multiplier / math.sqrt(in_features)
        self.bias_gain = lr_multiplier

    def forward(self, x: Tensor) -> Tensor:
        """``x [..., in_features]`` -> ``[..., out_features]`` (leaky ReLU times sqrt(2) if ``activate``)."""
        weight = self.weight * self.weight_gain
        bias = self.bias * self.bias_gain if self.bias is not None else None
        x = F.linear(x, weight, bias)
        if self.activate:
            x = F.leaky_relu(x * ACTIVATION_GAIN, LEAKY_RELU_SLOPE)
        return x


@dataclass
class MappingConfig:
    """Shape of :class:`MappingNetwork` (BootInv: 2 layers, 512-d, 15 latents, lr multiplier 0.01)."""

    z_dim: int = 512
    w_dim: int = 512
    num_ws: int = 15
    num_layers: int = 2
    lr_multiplier: float = 0.01


class MappingNetwork(nn.Module):
    """MLP from a Gaussian latent ``z`` to the intermediate latent ``w``, repeated per layer.

    Unconditional only (the authors' class-conditional input is not ported). Submodules are named
    ``fc0 .. fc{num_layers - 1}``.
    """

    def __init__(self, config: MappingConfig) -> None:
        super().__init__()
        self.config = config
        self.z_dim = config.z_dim
        self.w_dim = config.w_dim
        self.num_ws = config.num_ws
        self.num_layers = config.num_layers
        widths = [config.z_dim] + [config.w_dim] * config.num_layers
        for idx in range(config.num_layers):
            layer = EqualizedLinear(widths[idx], widths[idx + 1], activate=True, lr_multiplier=config.lr_multiplier)
            setattr(self, f"fc{idx}", layer)

    @staticmethod
    def normalize_latent(z: Tensor) -> Tensor:
        """Scale each row of ``z [B, D]`` to unit mean square (StyleGAN's pixel norm on the latent)."""
        return z * (z.square().mean(dim=1, keepdim=True) + LATENT_NORM_EPS).rsqrt()

    def forward(self, z: Tensor) -> Tensor:
        """``z [B, z_dim]`` (any scale, it is normalised) -> ``ws [B, num_ws, w_dim]`` (one w repeated)."""
        if z.ndim != 2:
            raise ValueError(f"the mapping network takes z of shape [B, {self.z_dim}], got {tuple(z.shape)}")
        x = MappingNetwork.normalize_latent(z)
        for idx in range(self.num_layers):
            x = getattr(self, f"fc{idx}")(x)
        return x.unsqueeze(1).repeat([1, self.num_ws, 1])


class ModulatedConvLayer(nn.Module):
    """One StyleGAN2 synthesis convolution: affine style, modulated conv, bias, leaky ReLU.

    ``noise_const`` (a buffer) and ``noise_strength`` exist only for checkpoint compatibility:
    per-pixel noise is disabled in the configuration this port supports (``use_noise`` stays False).
    Note the weight has no equalised-lr gain: demodulation makes its scale irrelevant.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        w_dim: int,
        resolution: int,
        *,
        kernel_size: int = 3,
        upsample: bool = False,
    ) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.resolution = resolution
        self.upsample = upsample
        self.use_noise = False
        self.padding = kernel_size // 2
        # Registration order mirrors the checkpoints' key order.
        self.register_buffer("resample_filter", binomial_lowpass_filter())
        self.affine = EqualizedLinear(w_dim, in_channels, bias_init=1.0)
        self.weight = nn.Parameter(torch.randn([out_channels, in_channels, kernel_size, kernel_size]))
        self.register_buffer("noise_const", torch.randn([resolution, resolution]))
        self.noise_strength = nn.Parameter(torch.zeros([]))
        self.bias = nn.Parameter(torch.zeros([out_channels]))

    def forward(self, x: Tensor, w: Tensor) -> Tensor:
        """``x [B, C_in, R', R']`` (``R' = R/2`` if upsampling, else R), ``w [B, w_dim]`` -> ``[B, C_out, R, R]``."""
        styles = self.affine(w)
        x = modulated_conv2d(
            x,
            self.weight,
            styles,
            upsample=self.upsample,
            padding=self.padding,
            resample_kernel=self.resample_filter,
        )
        x = x + self.bias.view(1, -1, 1, 1)
        x = x * ACTIVATION_GAIN
        return F.leaky_relu(x, LEAKY_RELU_SLOPE)


class FeatureOutputLayer(nn.Module):
    """StyleGAN2's ``toRGB``: a modulated 1x1 conv without demodulation, to the output channels.

    In BootInv the "image" is the 96-channel triplane, so the outputs are plane features.
    """

    def __init__(self, in_channels: int, out_channels: int, w_dim: int, kernel_size: int = 1) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.affine = EqualizedLinear(w_dim, in_channels, bias_init=1.0)
        self.weight = nn.Parameter(torch.randn([out_channels, in_channels, kernel_size, kernel_size]))
        self.bias = nn.Parameter(torch.zeros([out_channels]))
        # Without demodulation the equalised-lr gain has to be applied, here through the styles.
        self.weight_gain = 1 / math.sqrt(in_channels * kernel_size**2)

    def forward(self, x: Tensor, w: Tensor) -> Tensor:
        """``x [B, C_in, R, R]``, ``w [B, w_dim]`` -> ``[B, C_out, R, R]`` (unbounded features)."""
        styles = self.affine(w) * self.weight_gain
        x = modulated_conv2d(x, self.weight, styles, demodulate=False)
        return x + self.bias.view(1, -1, 1, 1)


class SynthesisBlock(nn.Module):
    """One resolution level: (upsampling conv0), conv1, and the skip output ``torgb``.

    The first block (``in_channels == 0``) starts from a learned constant ``const [C, 4, 4]``
    instead of ``conv0``. The block consumes ``num_conv + 1`` latents; its last one (for
    ``torgb``) is shared with the next block's first conv, as in StyleGAN2.
    """

    def __init__(
        self, in_channels: int, out_channels: int, w_dim: int, resolution: int, out_image_channels: int
    ) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.resolution = resolution
        self.register_buffer("resample_filter", binomial_lowpass_filter())
        self.num_conv = 0
        self.num_torgb = 1
        if in_channels == 0:
            self.const = nn.Parameter(torch.randn([out_channels, resolution, resolution]))
        else:
            self.conv0 = ModulatedConvLayer(in_channels, out_channels, w_dim, resolution, upsample=True)
            self.num_conv += 1
        self.conv1 = ModulatedConvLayer(out_channels, out_channels, w_dim, resolution)
        self.num_conv += 1
        self.torgb = FeatureOutputLayer(out_channels, out_image_channels, w_dim)

    def forward(self, x: Tensor | None, image: Tensor | None, ws: Tensor) -> tuple[Tensor, Tensor]:
        """Advance one level.

        Args:
            x: ``[B, C_in, R/2, R/2]`` activations of the previous block (None for the first).
            image: ``[B, C_img, R/2, R/2]`` running skip output (None for the first).
            ws: ``[B, num_conv + 1, w_dim]`` this block's latents.

        Returns:
            ``x [B, C_out, R, R]`` and ``image [B, C_img, R, R]``.
        """
        w_per_layer = iter(ws.unbind(dim=1))
        if self.in_channels == 0:
            x = self.const.unsqueeze(0).repeat([ws.shape[0], 1, 1, 1])
        else:
            x = self.conv0(x, next(w_per_layer))
        x = self.conv1(x, next(w_per_layer))
        if image is not None:
            image = upsample_2x(image, self.resample_filter)
        skip = self.torgb(x, next(w_per_layer))
        image = image + skip if image is not None else skip
        return x, image


@dataclass
class SynthesisConfig:
    """Shape of :class:`SynthesisNetwork` (BootInv: 256x256 output, 96 = 3 planes x 32 channels)."""

    w_dim: int = 512
    resolution: int = 256
    out_channels: int = 96
    channel_base: int = 32768
    channel_max: int = 512


class SynthesisNetwork(nn.Module):
    """StyleGAN2 synthesis network (skip architecture) from 4x4 up to ``resolution``.

    Blocks are ``b4, b8, ..., b{resolution}`` with ``min(channel_base // R, channel_max)`` channels
    (512 up to 64x64, then 256, 128). ``num_ws`` = 2 per block minus one for the first plus one for
    the last ``torgb`` (14 at 256x256).
    """

    @staticmethod
    def ws_count(config: SynthesisConfig) -> int:
        """The ``num_ws`` a network of ``config`` takes: two per block, one less for the 4x4 block, one
        more for the last ``torgb`` (14 at 256 x 256)."""
        return 2 * int(math.log2(config.resolution)) - 2

    def __init__(self, config: SynthesisConfig) -> None:
        super().__init__()
        self.config = config
        self.w_dim = config.w_dim
        self.resolution = config.resolution
        levels = int(math.log2(config.resolution))
        if 2**levels != config.resolution or levels < 2:
            raise ValueError(f"synthesis resolution must be a power of two >= 4, got {config.resolution}")
        self.block_resolutions = [2**i for i in range(2, levels + 1)]
        channels = {res: min(config.channel_base // res, config.channel_max) for res in self.block_resolutions}
        self.num_ws = 0
        for res in self.block_resolutions:
            in_channels = channels[res // 2] if res > 4 else 0
            block = SynthesisBlock(in_channels, channels[res], config.w_dim, res, config.out_channels)
            self.num_ws += block.num_conv
            setattr(self, f"b{res}", block)
        self.num_ws += 1  # the last block's torgb
        if self.num_ws != self.ws_count(config):
            raise AssertionError("synthesis network layout changed")

    def forward(self, ws: Tensor) -> Tensor:
        """``ws [B, num_ws, w_dim]`` -> ``[B, out_channels, resolution, resolution]`` (unbounded)."""
        if ws.ndim != 3 or ws.shape[1] != self.num_ws:
            raise ValueError(f"synthesis needs ws of shape [B, {self.num_ws}, {self.w_dim}], got {tuple(ws.shape)}")
        block_ws = []
        first = 0
        for res in self.block_resolutions:
            block = getattr(self, f"b{res}")
            block_ws.append(ws.narrow(1, first, block.num_conv + block.num_torgb))
            first += block.num_conv
        x = image = None
        for res, ws_of_block in zip(self.block_resolutions, block_ws):
            x, image = getattr(self, f"b{res}")(x, image, ws_of_block)
        return image
