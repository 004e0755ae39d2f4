"""Rays and volume rendering of the release pipeline (FORMAT.md sec. 6), and its loss.

Rays of several objects are decoded together with a per-ray code index; the decoder's MLP is
row-wise, so this is the release's computation per object (see :mod:`.pipeline` on bit-exact
batching).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch

from supnerf_bench.models.release.network import ReleaseModel


def _rays_from_pixels(
    K: torch.Tensor, c2o: torch.Tensor, i: torch.Tensor, j: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pixels ``i (x), j (y) [N]`` of one camera -> origin ``[3]``, unit object-frame directions
    ``[N, 3]`` and ``1 / ||d_cam||`` ``[N]`` (the camera-z of a unit ray, for z-depth)."""
    dirs = torch.stack([(i - K[0, 2]) / K[0, 0], (j - K[1, 2]) / K[1, 1], torch.ones_like(i)], -1)
    # The release's sum(dirs[..., None, :] * R, -1), i.e. R @ d.
    d = torch.sum(dirs[..., None, :] * c2o[:3, :3], -1)
    return c2o[:3, 3], d / torch.norm(d, dim=-1, keepdim=True), 1.0 / torch.norm(dirs, dim=-1)


def grid_pixels(
    roi: np.ndarray, n: int = 32, device: torch.device | str | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """``n x n`` pixel grid over ``roi``: ``u = linspace(x0, x1 - 1, n)``, ``v = linspace(y0, y1 - 1,
    n)``, row-major (v slow, u fast): ``x [n*n]``, ``y [n*n]``, float32 on ``device`` (default CPU)."""
    x0, y0, x1, y1 = (float(v) for v in roi)
    u = torch.linspace(x0, x1 - 1, n, device=device)
    v = torch.linspace(y0, y1 - 1, n, device=device)
    return u.repeat(n), v.repeat_interleave(n)


def grid_rays(
    K: torch.Tensor, c2o: torch.Tensor, roi: np.ndarray, n: int = 32
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``get_rays`` with ``uv_steps = [n, n]`` for one object: origin ``[3]``, directions
    ``[n*n, 3]``, ``1/||d_cam|| [n*n]``."""
    x, y = grid_pixels(roi, n)
    return _rays_from_pixels(K, c2o, x, y)


def pixel_rays(
    K: torch.Tensor, c2o: torch.Tensor, x: np.ndarray | torch.Tensor, y: np.ndarray | torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``get_rays_specified`` at integer full-image pixels ``x, y [P]`` (int64 tensors on ``K``'s
    device, or arrays, copied there)."""
    return _rays_from_pixels(K, c2o, _long_pixels(x, K.device), _long_pixels(y, K.device))


def _long_pixels(v: np.ndarray | torch.Tensor, device: torch.device) -> torch.Tensor:
    if isinstance(v, torch.Tensor):
        return v.to(device=device, dtype=torch.int64)
    return torch.from_numpy(np.asarray(v, dtype=np.int64)).to(device)


def near_far(c2o: torch.Tensor, diag: float) -> tuple[float, float]:
    """``||t_c2o|| -+ diag / 2`` in float64 (python floats: no gradient flows through them)."""
    dist = float(np.linalg.norm(np.asarray(c2o[:3, 3].detach().cpu().tolist(), dtype=np.float64)))
    half = float(np.float32(diag)) / 2
    return dist - half, dist + half


def stratified_depths(near: float, far: float, u: torch.Tensor) -> torch.Tensor:
    """``z_k = linspace(near + d, far - d, N)_k + u_k d`` with ``d = (far - near) / (2N)``, ``u [N]``
    in [0, 1): the release's ``sample_from_rays``, ``[N]`` float32."""
    n = u.shape[0]
    d = (far - near) / (2 * n)
    return torch.linspace(near + d, far - d, n) + u * ((far - near) / (2 * n))


def stratified_depths_batched(c2o: torch.Tensor, diag: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """:func:`near_far` and :func:`stratified_depths` of ``B`` renders at once, on ``c2o``'s device
    with no host read: ``c2o [B, 3, 4]``, ``diag [B]`` float32, ``u [B, N]`` in [0, 1) -> ``[B, N]``
    float32.

    The same arithmetic (near / far in float64, then torch's float32 ``linspace``: ``start + step k``
    for the first half of the samples, ``end - step (N - 1 - k)`` for the rest); only the float64
    norm is torch's rather than numpy's, which can move ``near`` by one float64 ulp. The CPU keeps
    the host path (:func:`sample_depths`), bit for bit the release's.
    """
    n = u.shape[-1]
    dist = torch.linalg.vector_norm(c2o[:, :3, 3].detach().double(), dim=-1)
    half = diag.detach().to(torch.float32).double() / 2
    near, far = dist - half, dist + half
    d = (far - near) / (2 * n)
    start, end = (near + d).to(torch.float32), (far - d).to(torch.float32)
    k = torch.arange(n, device=u.device, dtype=torch.float32)
    if n == 1:
        lin = start[:, None].expand(-1, 1)
    else:
        step = ((end - start) / (n - 1))[:, None]
        lin = torch.where(k < n // 2, start[:, None] + step * k, end[:, None] - step * (n - 1 - k))
    return lin + u * d.to(torch.float32)[:, None]


def object_generators(seeds: list[int], device: torch.device | str) -> list[torch.Generator]:
    """One ``torch.Generator`` per object on ``device``, seeded with its seed (the jitter of
    :func:`sample_depths`). The meta device (shape-only runs, the device tests) has no generator of
    its own; torch accepts a CPU one there."""
    device = torch.device(device)
    gen_device = torch.device("cpu") if device.type == "meta" else device
    return [torch.Generator(device=gen_device).manual_seed(int(s)) for s in seeds]


PRECISION_MODES = ("float32", "tf32", "bfloat16")


@contextmanager
def decoder_precision(precision: str, device: torch.device) -> Iterator[None]:
    """The decoder's arithmetic: ``float32`` (exact), ``bfloat16`` (autocast, CPU or GPU), or
    ``tf32`` (nothing here: TensorFloat-32 matmuls are switched on for the whole run by
    :func:`matmul_precision`)."""
    if precision not in PRECISION_MODES:
        raise ValueError(f"precision {precision!r}: one of {', '.join(PRECISION_MODES)}")
    if precision == "bfloat16":
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16):
            yield
    else:
        yield


@contextmanager
def matmul_precision(precision: str, device: torch.device) -> Iterator[None]:
    """CUDA's TensorFloat-32 switches for the duration of a run (restored after): on for ``tf32``,
    off otherwise (torch lets cuDNN convolutions use TF32 by default; ``float32`` means float32).
    ``tf32`` is refused on any device but CUDA (on a CPU use float32 or bfloat16)."""
    if precision == "tf32" and device.type not in ("cuda", "meta"):
        raise ValueError(
            f"precision tf32: TensorFloat-32 is a CUDA matmul mode, not available on {device.type} "
            "(use float32 or bfloat16 there)"
        )
    if device.type != "cuda":
        yield
        return
    saved = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = precision == "tf32"
    try:
        yield
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = saved


def to_decoder_frame(x: torch.Tensor, diag: float | None = None) -> torch.Tensor:
    """Object-frame ``[..., 3]`` -> decoder frame ``(-y, x, z)`` (divided by ``diag`` if given)."""
    if diag is not None:
        x = x / np.float32(diag)
    return torch.stack([-x[..., 1], x[..., 0], x[..., 2]], dim=-1)


def volume_rendering2(
    sigma: torch.Tensor, rgb: torch.Tensor, z: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The release's ``volume_rendering2``: ``sigma [R, S, 1]``, ``rgb [R, S, 3]``, ``z [R, S]``
    (ray distances) -> ``rgb [R, 3]``, ``depth [R]`` (expected ray distance), ``acc_trans [R]``
    (transmittance in front of the last sample).

    ``delta = [z_{k+1} - z_k, 1e10]``, ``alpha = 1 - exp(-relu(sigma) delta)``,
    ``T_k = prod_{j<k} (1 - alpha_j + 1e-10)``, ``w = alpha T``; no background compositing.
    """
    deltas = torch.cat([z[..., 1:] - z[..., :-1], torch.full_like(z[..., :1], 1e10)], -1)
    alphas = 1 - torch.exp(-torch.relu(sigma).squeeze(-1) * deltas)
    trans = torch.cat([torch.ones_like(alphas[..., :1]), 1 - alphas + 1e-10], -1)
    acc = torch.cumprod(trans, -1)[..., :-1]
    w = alphas * acc
    return torch.sum(w.unsqueeze(-1) * rgb, -2), torch.sum(w * z, -1), acc[..., -1]


def render_rays(
    model: ReleaseModel,
    origin: torch.Tensor,
    dirs: torch.Tensor,
    z: torch.Tensor,
    diag: torch.Tensor,
    shape_code: torch.Tensor,
    texture_code: torch.Tensor,
    owner: torch.Tensor,
    precision: str = "float32",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Render rays of several objects at once.

    Args:
        origin: ``[R, 3]`` ray origins (object frame, metres); dirs ``[R, 3]`` unit directions.
        z: ``[R, S]`` sample distances along each ray (the release: one ``[S]`` row per render).
        diag: ``[R]`` the owning object's ``||wlh||``.
        shape_code, texture_code: ``[B, 256]``; owner ``[R]`` long, each ray's object.
        precision: the decoder's (:func:`decoder_precision`); the compositing stays float32.

    Returns:
        ``rgb [R, 3]``, ``depth [R]``, ``acc_trans [R]`` (:func:`volume_rendering2`).
    """
    xyz = origin.unsqueeze(-2) + dirs.unsqueeze(-2) * z.unsqueeze(-1)
    xyz = xyz / diag.view(-1, 1, 1)
    vd = dirs.unsqueeze(-2).expand(xyz.shape)
    with decoder_precision(precision, xyz.device):
        out = model.decode(to_decoder_frame(xyz), to_decoder_frame(vd), shape_code, texture_code, owner)
    return volume_rendering2(out.sigma.to(torch.float32), out.rgb.to(torch.float32), z)


# --------------------------------------------------------------------------- one iteration's renders


def release_loss(
    rgb: torch.Tensor, rgb_tgt: torch.Tensor, occ: torch.Tensor, acc_trans: torch.Tensor, occ_coef: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The release's loss per object: ``rgb, rgb_tgt [B, R, 3]``, ``occ, acc_trans [B, R]`` ->
    ``(L, L_rgb, L_occ)`` each ``[B]``.

    ``L_rgb = sum((rgb - tgt)^2 |occ|) / (sum |occ| + 1e-9)`` (channels summed, divided by the
    pixel count; unknown pixels excluded), ``L_occ = sum(exp(-occ (0.5 - acc_trans)) |occ|) /
    (sum |occ| + 1e-9)``, ``L = L_rgb + occ_coef L_occ``.
    """
    a = occ.abs().unsqueeze(-1)
    n = a.sum((-2, -1)) + 1e-9
    l_rgb = ((rgb - rgb_tgt) ** 2 * a).sum((-2, -1)) / n
    l_occ = (torch.exp(-occ.unsqueeze(-1) * (0.5 - acc_trans.unsqueeze(-1))) * a).sum((-2, -1)) / n
    return l_rgb + occ_coef * l_occ, l_rgb, l_occ


def sample_depths(
    c2o: torch.Tensor,
    diag: list[float],
    gens: list[torch.Generator],
    n: int,
    recorded: torch.Tensor | None = None,
    diag_t: torch.Tensor | None = None,
) -> torch.Tensor:
    """One jitter per render and object: ``[B, n]`` sample distances for the poses ``c2o [B, 3, 4]``.

    Each object draws ``rand(n)`` from its own generator (on ``c2o``'s device) even where
    ``recorded [B, n]`` (e.g. a reference's draws) replaces the result, so the later draws do not
    depend on it. On the CPU the distances come from :func:`near_far` / :func:`stratified_depths`
    (the release's host arithmetic, bit for bit); elsewhere from :func:`stratified_depths_batched`
    (``diag_t [B]`` on the device, default ``diag`` copied there), with no host read.
    """
    dev = c2o.device
    if dev.type == "cpu":
        zs = []
        for b in range(c2o.shape[0]):
            near, far = near_far(c2o[b], diag[b])
            u = torch.rand(n, generator=gens[b])
            zs.append(recorded[b].to(torch.float32) if recorded is not None else stratified_depths(near, far, u))
        return torch.stack(zs)
    u = torch.stack([torch.rand(n, generator=g, device=dev) for g in gens])
    if recorded is not None:
        return recorded.to(device=dev, dtype=torch.float32)
    if diag_t is None:
        diag_t = torch.tensor(diag, dtype=torch.float32, device=dev)
    return stratified_depths_batched(c2o, diag_t, u)


def render_grid(
    model: ReleaseModel,
    K: torch.Tensor,
    c2o: torch.Tensor,
    grid: list[tuple[torch.Tensor, torch.Tensor]],
    z: torch.Tensor,
    diag: torch.Tensor,
    shape_code: torch.Tensor,
    texture_code: torch.Tensor,
    precision: str = "float32",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ROI grids of ``n`` objects in one decoder call (differentiable in ``c2o`` and the codes).

    Args:
        K: ``[n, 3, 3]``; c2o ``[n, 3, 4]``; grid: ``n`` pixel grids ``(x [R], y [R])``.
        z: ``[n, S]`` each object's sample distances; diag ``[n]``; codes ``[n, 256]``; all on one
            device. precision: the decoder's (:func:`render_rays`).

    Returns:
        ``rgb [n, R, 3]``, ``depth [n, R]`` (ray distance), ``acc_trans [n, R]``.
    """
    n, R = c2o.shape[0], grid[0][0].shape[0]
    origins, dirs = [], []
    for b in range(n):
        o, d, _ = _rays_from_pixels(K[b], c2o[b], *grid[b])
        origins.append(o.expand(R, 3))
        dirs.append(d)
    owner = torch.arange(n, device=c2o.device).repeat_interleave(R)
    rgb, depth, acc = render_rays(
        model,
        torch.cat(origins),
        torch.cat(dirs),
        z.repeat_interleave(R, dim=0),
        diag[owner],
        shape_code,
        texture_code,
        owner,
        precision,
    )
    return rgb.view(n, R, 3), depth.view(n, R), acc.view(n, R)


def render_lidar_depth(
    model: ReleaseModel,
    K: torch.Tensor,
    c2o: torch.Tensor,
    pixels: list[tuple[torch.Tensor, torch.Tensor]],
    z: torch.Tensor,
    diag: torch.Tensor,
    shape_code: torch.Tensor,
    texture_code: torch.Tensor,
    precision: str = "float32",
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Rendered depth at the lidar pixels of ``B`` objects (no gradients), for the depth metrics.

    Args:
        K: ``[B, 3, 3]``; c2o ``[B, 3, 4]``; pixels: ``B`` pairs ``(x [P_b], y [P_b])`` of int64
            full-image pixels on the device (:attr:`~.preprocess.PreparedObjects.lidar_px`).
        z: ``[B, S]`` sample distances; diag ``[B]``; codes ``[B, 256]``.

    Returns:
        ``B`` float32 tensors ``[P_b]`` (on the device) each of the expected ray distance and of
        the camera z-depth (ray distance times ``1 / ||d_cam||``). The split uses the host's point
        counts (the pixels' shapes), so nothing is read back from the device.
    """
    S = z.shape[1]
    counts = [int(x.shape[0]) for x, _ in pixels]
    with torch.no_grad():
        o_l, d_l, z_l, inv_l, own_l = [], [], [], [], []
        for b, (xv, yv) in enumerate(pixels):
            if counts[b]:
                o, d, inv = _rays_from_pixels(K[b], c2o[b], xv, yv)
                o_l.append(o.expand(counts[b], 3))
                d_l.append(d)
                inv_l.append(inv)
                z_l.append(z[b].expand(counts[b], S))
                own_l.append(torch.full((counts[b],), b, dtype=torch.long, device=c2o.device))
        if not o_l:
            empty = [c2o.new_zeros(0) for _ in pixels]
            return empty, list(empty)
        own = torch.cat(own_l)
        _, dpred, _ = render_rays(
            model, torch.cat(o_l), torch.cat(d_l), torch.cat(z_l), diag[own], shape_code, texture_code, own, precision
        )
        zdepth = dpred * torch.cat(inv_l)
    return list(torch.split(dpred, counts)), list(torch.split(zdepth, counts))
