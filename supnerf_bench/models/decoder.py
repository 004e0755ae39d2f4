"""CodeNeRF-style conditional NeRF decoder (SPEC 5), as used by AutoRF and SUP-NeRF.

Layout (CodeNeRF / the authors' release; each "block" injects a code once):

* shape trunk: ``PE(x)`` (63-d) -> Linear+ReLU -> ``num_shape_blocks`` x [``y += ReLU(Linear(z_shape))``,
  ``layers_per_block`` x (Linear+ReLU)] -> Linear (no activation) = shape feature;
* density head: shape feature -> Linear -> softplus;
* colour branch: [shape feature, ``PE(dir)`` (27-d)] -> Linear+ReLU -> ``num_texture_blocks`` x
  [``y += ReLU(Linear(z_tex))``, ``layers_per_block`` x (Linear+ReLU)] -> Linear(W, W/2)+ReLU ->
  Linear(W/2, 3) -> sigmoid.

Points are given in the *normalised* object space (object-frame metres divided by the box diagonal,
so the box lies inside the ball of radius 0.5); see :func:`normalise_points`.

The decoder runs in the dtype of its weights (float32, or bfloat16 at test time, see
``ObjectReconstructor.set_decoder_precision``): the positional encodings are computed in float32
first (``2^9 x`` would lose its phase in bfloat16), and ``sigma`` and ``rgb`` come back in float32.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn


def positional_encoding(x: Tensor, n_freq: int) -> Tensor:
    """NeRF positional encoding as in the release: identity, then ``sin(2^i x)``, then ``cos(2^i x)``.

    No factor of pi. The output is ``[x, sin(2^0 x), ..., sin(2^{F-1} x), cos(2^0 x), ..., cos(2^{F-1} x)]``
    where each entry is ``D`` wide.

    Args:
        x: ``[..., D]``.
        n_freq: ``F``, number of octaves (10 for xyz -> 63-d, 4 for the view direction -> 27-d).

    Returns:
        ``[..., D * (1 + 2 F)]``.
    """
    if n_freq == 0:
        return x
    freqs = 2.0 ** torch.arange(n_freq, dtype=x.dtype, device=x.device)  # [F]
    scaled = (x[..., None, :] * freqs[:, None]).flatten(-2)  # [..., F*D], frequency-major
    return torch.cat([x, torch.sin(scaled), torch.cos(scaled)], dim=-1)


def normalise_points(p_obj: Tensor, wlh: Tensor) -> Tensor:
    """Object-frame points divided by the box diagonal (the decoder's input space).

    Args:
        p_obj: ``[B, ..., 3]`` points in the object frame (metres).
        wlh: ``[B, 3]`` box width, length, height (metres).

    Returns:
        ``[B, ..., 3]``; points inside the box have norm ``<= 0.5``.
    """
    diag = torch.linalg.norm(wlh.to(p_obj.dtype), dim=-1)  # [B]
    return p_obj / diag.reshape(-1, *([1] * (p_obj.dim() - 1)))


@dataclass
class DecoderConfig:
    """Hyper-parameters of :class:`CodeNeRFDecoder`; the defaults reproduce CodeNeRF's decoder."""

    width: int = 256
    code_dim: int = 256
    num_shape_blocks: int = 2
    num_texture_blocks: int = 1
    # CodeNeRF has a single Linear+ReLU after each code injection.
    layers_per_block: int = 1
    xyz_freqs: int = 10
    dir_freqs: int = 4


class _CodeBlock(nn.Module):
    """``y <- MLP(y + ReLU(Linear(code)))``: one code injection followed by ``depth`` Linear+ReLU."""

    def __init__(self, width: int, code_dim: int, depth: int) -> None:
        super().__init__()
        self.inject = nn.Sequential(nn.Linear(code_dim, width), nn.ReLU())
        layers: list[nn.Module] = []
        for _ in range(depth):
            layers += [nn.Linear(width, width), nn.ReLU()]
        self.mlp = nn.Sequential(*layers)

    def forward(self, y: Tensor, code: Tensor, index: Tensor | None = None) -> Tensor:
        """``y [B, P, W]``, ``code [B, 1, C]`` (broadcast over points) -> ``[B, P, W]``.

        Packed points: ``y [P, W]``, ``code [B, C]`` and ``index [P]`` (the object of each point):
        the code is injected once per object, then gathered per point.
        """
        inj = self.inject(code)
        if index is not None:
            inj = inj.index_select(0, index)
        return self.mlp(y + inj)


class CodeNeRFDecoder(nn.Module):
    """Conditional NeRF: density from (point, shape code); colour from (shape feature, view, texture code)."""

    def __init__(self, config: DecoderConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or DecoderConfig()
        W = cfg.width
        d_xyz = 3 * (1 + 2 * cfg.xyz_freqs)
        d_dir = 3 * (1 + 2 * cfg.dir_freqs)
        self.encoding_xyz = nn.Sequential(nn.Linear(d_xyz, W), nn.ReLU())
        self.shape_blocks = nn.ModuleList(
            [_CodeBlock(W, cfg.code_dim, cfg.layers_per_block) for _ in range(cfg.num_shape_blocks)]
        )
        self.encoding_shape = nn.Linear(W, W)
        self.sigma_head = nn.Sequential(nn.Linear(W, 1), nn.Softplus())
        self.encoding_viewdir = nn.Sequential(nn.Linear(W + d_dir, W), nn.ReLU())
        self.texture_blocks = nn.ModuleList(
            [_CodeBlock(W, cfg.code_dim, cfg.layers_per_block) for _ in range(cfg.num_texture_blocks)]
        )
        self.rgb_head = nn.Sequential(nn.Linear(W, W // 2), nn.ReLU(), nn.Linear(W // 2, 3), nn.Sigmoid())

    @property
    def dtype(self) -> torch.dtype:
        """The dtype of the weights, which the decoder runs in."""
        return self.encoding_xyz[0].weight.dtype

    def forward(
        self, x_norm: Tensor, dirs: Tensor, shape_code: Tensor, texture_code: Tensor, index: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """Evaluate the field.

        Args:
            x_norm: ``[B, P, 3]`` points in the normalised object space (see :func:`normalise_points`),
                or ``[P, 3]`` packed points of several objects when ``index`` is given.
            dirs: ``[B, P, 3]`` (or ``[P, 3]``) unit viewing directions in the object frame.
            shape_code: ``[B, C]``.
            texture_code: ``[B, C]``.
            index: optional ``[P]`` int64, the object (row of the codes) of each packed point.

        Returns:
            ``sigma [B, P]`` (or ``[P]``) >= 0 (per metre when used with metric intervals) and
            ``rgb [B, P, 3]`` (or ``[P, 3]``) in ``[0, 1]``.
        """
        sigma, feature = self.density(x_norm, shape_code, index)
        return sigma, self.colour(feature, dirs, texture_code, index)

    def density(self, x_norm: Tensor, shape_code: Tensor, index: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """The shape trunk: ``sigma`` and the shape feature ``[..., W]`` that :meth:`colour` takes."""
        cfg = self.config
        dtype = self.dtype
        y = self.encoding_xyz(positional_encoding(x_norm.float(), cfg.xyz_freqs).to(dtype))
        # Codes are per object: inject once per block and broadcast (or gather) over the points.
        zs = (shape_code if index is not None else shape_code[:, None, :]).to(dtype)
        for block in self.shape_blocks:
            y = block(y, zs, index)
        y = self.encoding_shape(y)
        return self.sigma_head(y)[..., 0].float(), y

    def colour(self, feature: Tensor, dirs: Tensor, texture_code: Tensor, index: Tensor | None = None) -> Tensor:
        """The colour branch on the shape feature of :meth:`density`."""
        pe_dir = positional_encoding(dirs.float(), self.config.dir_freqs).to(feature.dtype)
        y = self.encoding_viewdir(torch.cat([feature, pe_dir], dim=-1))
        zt = (texture_code if index is not None else texture_code[:, None, :]).to(feature.dtype)
        for block in self.texture_blocks:
            y = block(y, zt, index)
        return self.rgb_head(y).float()


def count_parameters(module: nn.Module) -> int:
    """Number of scalar parameters of ``module`` (trainable or not)."""
    return sum(p.numel() for p in module.parameters())
