"""Functional ray-casting and volume-rendering primitives (torch, batched, no loops over rays).

Conventions follow :mod:`supnerf_bench.geometry`: camera frame OpenCV (x right, y down,
z forward), object frame x forward / y left / z up with the origin at the box centre,
poses object-to-camera ``p_cam = R_o2c @ p_obj + T_o2c``.

Ray parametrisation used throughout: a ray is ``origin + t * dir`` with ``dir = K^-1 [u, v, 1]``
left *unnormalised*, so its camera-frame z component is 1 and ``t`` is the camera z-depth of the
sample (in metres). Rotating into the object frame preserves this, so every ``near``/``far``/``t``
here is a camera z-depth; the metric distance along the ray is ``t * |dir|`` (``ray_norm``).

Shapes: ``B`` objects, ``N`` rays per object, ``S`` samples per ray, ``G`` grid side.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Interval assigned to the last sample, as in the authors' release: it makes every ray saturate.
LAST_DELTA = 1e10
# Below this occupancy the weighted depth is meaningless; such rays report ``far``.
_OCC_EPS = 1e-6


def roi_pixel_grid(crop_box: Tensor, grid: int, margin: float = 0.0) -> Tensor:
    """Pixel coordinates of a ``grid x grid`` lattice over an ROI, shrunk by ``margin`` pixels per side.

    ``u_i = x0 + margin + (i + 0.5) * (x1 - x0 - 2 margin) / G`` and likewise ``v_j`` with ``y0, y1``.

    Args:
        crop_box: ``[B, 4]`` ROI ``x0, y0, x1, y1`` in pixels (square in practice, not required).
        grid: ``G``, samples per side.
        margin: pixels removed from each side before laying out the grid.

    Returns:
        ``uv [B, G*G, 2]`` float32, row-major: index ``j * G + i`` holds ``(u_i, v_j)``.
    """
    box = crop_box.to(torch.float32)
    x0, y0, x1, y1 = box.unbind(-1)  # each [B]
    steps = (torch.arange(grid, dtype=torch.float32, device=box.device) + 0.5) / grid  # [G]
    u = (x0 + margin)[:, None] + steps[None, :] * (x1 - x0 - 2.0 * margin)[:, None]  # [B, G]
    v = (y0 + margin)[:, None] + steps[None, :] * (y1 - y0 - 2.0 * margin)[:, None]  # [B, G]
    uu = u[:, None, :].expand(-1, grid, -1)  # [B, G(v), G(u)]
    vv = v[:, :, None].expand(-1, -1, grid)  # [B, G(v), G(u)]
    return torch.stack([uu, vv], dim=-1).reshape(box.shape[0], grid * grid, 2)


def camera_rays(uv: Tensor, K: Tensor) -> Tensor:
    """Camera-frame ray directions through pixels.

    Args:
        uv: ``[B, N, 2]`` pixel coordinates.
        K: ``[B, 3, 3]`` intrinsics (upper triangular, ``K[2] = (0, 0, 1)``).

    Returns:
        ``dirs_cam [B, N, 3]`` = ``K^-1 [u, v, 1]``, *not* normalised: ``z = 1`` so that the ray
        parameter ``t`` equals the camera z-depth of the point ``t * dirs_cam``.
    """
    uv = uv.to(torch.float32)
    hom = torch.cat([uv, torch.ones_like(uv[..., :1])], dim=-1)  # [B, N, 3]
    # Intrinsics are upper triangular: back substitution is exact for round numbers, unlike inv(K).
    dirs = torch.linalg.solve_triangular(K.to(torch.float32), hom.transpose(-1, -2), upper=True)
    dirs = dirs.transpose(-1, -2)  # [B, N, 3]
    # The last row of K is (0, 0, 1) in exact arithmetic; pin z so t is exactly the z-depth.
    return torch.cat([dirs[..., :2], torch.ones_like(dirs[..., 2:])], dim=-1)


def rays_to_object(dirs_cam: Tensor, R_o2c: Tensor, T_o2c: Tensor) -> tuple[Tensor, Tensor]:
    """Express camera rays (from the camera centre) in the object frame.

    Args:
        dirs_cam: ``[B, N, 3]`` camera-frame directions (any scale; kept as is).
        R_o2c: ``[B, 3, 3]`` object-to-camera rotation.
        T_o2c: ``[B, 3]`` box centre in the camera frame (metres).

    Returns:
        ``origins_obj [B, 1, 3]`` (the camera centre ``-R^T T``, broadcastable over rays) and
        ``dirs_obj [B, N, 3]`` (``R^T d``, same norm as ``dirs_cam``, so ``t`` is still the z-depth).
    """
    R = R_o2c.to(torch.float32)
    origins = -(R.transpose(-1, -2) @ T_o2c.to(torch.float32)[..., None])[..., 0]  # [B, 3]
    # Row vectors: (R^T d)^T = d^T R.
    dirs_obj = dirs_cam.to(torch.float32) @ R  # [B, N, 3]
    return origins[:, None, :], dirs_obj


def sphere_near_far(origins: Tensor, dirs: Tensor, radius: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Intersect rays with the sphere of ``radius`` centred at the object origin.

    The paper's protocol uses the sphere circumscribing the box: ``radius = |wlh| / 2``.
    Solves ``|o + t d|^2 = r^2`` in the ray parametrisation of ``dirs`` (z-depth for camera rays).

    Args:
        origins: ``[B, N, 3]`` or ``[B, 1, 3]`` ray origins in the object frame.
        dirs: ``[B, N, 3]`` ray directions (unnormalised).
        radius: ``[B]`` sphere radius (same units as ``origins``).

    Returns:
        ``near [B, N]``, ``far [B, N]`` (``0 <= near <= far``; ``near`` clamped to 0 when the origin
        is inside the sphere) and ``hit [B, N]`` bool. For missed rays ``near = far`` = the
        parameter of the closest approach (clamped to >= 0), so samples stay finite.
    """
    o = origins.expand_as(dirs)
    a = (dirs * dirs).sum(-1)  # [B, N]
    half_b = (o * dirs).sum(-1)  # [B, N]
    c = (o * o).sum(-1) - radius.to(torch.float32)[:, None] ** 2  # [B, N]
    disc = half_b * half_b - a * c
    hit = (disc > 0) & (a > 0)
    # The floor keeps sqrt's gradient finite for missed rays (0 * inf would poison pose gradients).
    root = torch.sqrt(disc.clamp_min(1e-12))
    a_safe = a.clamp_min(1e-12)
    t_mid = -half_b / a_safe
    near = (-half_b - root) / a_safe
    far = (-half_b + root) / a_safe
    hit = hit & (far > 0)
    near = near.clamp_min(0.0)
    t_miss = t_mid.clamp_min(0.0)
    return torch.where(hit, near, t_miss), torch.where(hit, far, t_miss), hit


def box_near_far(origins: Tensor, dirs: Tensor, wlh: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Slab test of rays against the object box (tighter than the sphere, for fewer wasted samples).

    Args:
        origins: ``[B, N, 3]`` or ``[B, 1, 3]`` ray origins in the object frame (metres).
        dirs: ``[B, N, 3]`` ray directions (unnormalised).
        wlh: ``[B, 3]`` box width, length, height; the box spans ``|x| <= l/2, |y| <= w/2, |z| <= h/2``.

    Returns:
        ``near [B, N]``, ``far [B, N]``, ``hit [B, N]`` bool, with the same conventions as
        :func:`sphere_near_far` (``near`` clamped to 0; missed rays get ``near = far`` finite).
    """
    wlh = wlh.to(torch.float32)
    half = torch.stack([wlh[:, 1], wlh[:, 0], wlh[:, 2]], dim=-1)[:, None, :] / 2.0  # [B, 1, 3] (l, w, h)
    o = origins.expand_as(dirs)
    # Axis-parallel components would give 0/0 when the origin sits on a slab plane.
    tiny = torch.full_like(dirs, 1e-12)
    d_safe = torch.where(dirs.abs() < 1e-12, torch.where(dirs < 0, -tiny, tiny), dirs)
    t1 = (-half - o) / d_safe
    t2 = (half - o) / d_safe
    t_lo = torch.minimum(t1, t2).amax(-1)  # [B, N]
    t_hi = torch.maximum(t1, t2).amin(-1)  # [B, N]
    hit = (t_hi > t_lo) & (t_hi > 0)
    near = t_lo.clamp_min(0.0)
    far = t_hi.clamp_min(0.0)
    return torch.where(hit, near, far.clamp_max(near)), torch.where(hit, far, far.clamp_max(near)), hit


def samples_in_interval(t: Tensor, near: Tensor, far: Tensor, hit: Tensor) -> Tensor:
    """Which samples lie within a per-ray interval (the box's, from :func:`box_near_far`).

    Args:
        t: ``[B, N, S]`` sample parameters.
        near, far: ``[B, N]`` the interval.
        hit: ``[B, N]`` bool; rays that miss have no sample inside.

    Returns:
        ``[B, N, S]`` bool, ``hit & near <= t <= far``.
    """
    return hit[..., None] & (t >= near[..., None]) & (t <= far[..., None])


def box_support_window(p_obj: Tensor, wlh: Tensor, margin: float) -> Tensor:
    """A density window that is 1 inside the box and falls linearly to 0 over ``margin`` beyond it.

    Per axis ``a`` with half extent ``h_a``: ``w_a = clamp(((1 + margin) h_a - |p_a|) / (margin h_a), 0, 1)``;
    the window is ``prod_a w_a``. It is exactly 0 outside the box scaled by ``1 + margin``, so a field
    multiplied by it can skip those samples without changing a value, and its ramp still passes
    pose gradient across the box faces.

    Args:
        p_obj: ``[B, ..., 3]`` object-frame points (metres; x along the length, y the width, z up).
        wlh: ``[B, 3]`` box width, length, height.
        margin: ramp width as a fraction of each half extent (> 0).

    Returns:
        ``[B, ...]`` in ``[0, 1]``.
    """
    if margin <= 0:
        raise ValueError(f"box support margin {margin}: must be > 0")
    wlh = wlh.to(p_obj.dtype)
    half = torch.stack([wlh[:, 1], wlh[:, 0], wlh[:, 2]], dim=-1) / 2.0  # [B, 3] (l, w, h)
    half = half.reshape(half.shape[0], *([1] * (p_obj.dim() - 2)), 3)
    per_axis = (((1.0 + margin) * half - p_obj.abs()) / (margin * half)).clamp(0.0, 1.0)
    return per_axis.prod(-1)


def stratified_samples(
    near: Tensor,
    far: Tensor,
    n_samples: int,
    generator: torch.Generator | None = None,
    perturb: bool = True,
) -> Tensor:
    """Stratified sample parameters: ``S`` equal bins between ``near`` and ``far``, one sample per bin.

    Args:
        near: ``[B, N]`` start of the interval.
        far: ``[B, N]`` end of the interval (``>= near``).
        n_samples: ``S``.
        generator: source of the jitter; a seeded one makes the samples reproducible.
        perturb: jitter uniformly within each bin; otherwise take the bin centres.

    Returns:
        ``t [B, N, S]`` float32, non-decreasing along ``S``, within ``[near, far]``.
    """
    near = near.to(torch.float32)
    far = far.to(torch.float32)
    shape = (*near.shape, n_samples)
    idx = torch.arange(n_samples, dtype=torch.float32, device=near.device)
    if perturb:
        offset = torch.rand(shape, generator=generator, dtype=torch.float32, device=near.device)
    else:
        offset = torch.full(shape, 0.5, dtype=torch.float32, device=near.device)
    frac = (idx + offset) / n_samples  # [B, N, S] in [0, 1)
    return near[..., None] + frac * (far - near)[..., None]


def compositing_weights(sigma: Tensor, t: Tensor, ray_norm: Tensor) -> Tensor:
    """The weights ``w_i = T_i alpha_i`` of :func:`volume_render` (0 for the last sample), ``[B, N, S]``."""
    sigma = torch.relu(sigma.to(torch.float32))
    tau = sigma[..., :-1] * (t[..., 1:] - t[..., :-1]) * ray_norm[..., None]
    w = torch.exp(-(torch.cumsum(tau, dim=-1) - tau)) * (1.0 - torch.exp(-tau))
    return torch.cat([w, torch.zeros_like(w[..., :1])], dim=-1)


def volume_render(
    sigma: Tensor,
    rgb: Tensor,
    t: Tensor,
    ray_norm: Tensor,
    background: Tensor,
    valid: Tensor | None = None,
    far: Tensor | None = None,
) -> dict[str, Tensor]:
    """Alpha-composite samples along rays with the semantics of the authors' release (SPEC 5).

    With metric intervals ``delta_i = (t_{i+1} - t_i) * ray_norm`` for ``i < S-1`` and
    ``delta_{S-1} = 1e10``, ``alpha_i = 1 - exp(-sigma_i delta_i)`` and transmittance
    ``T_i = prod_{j<i} (1 - alpha_j)``:

    * ``occupancy = 1 - T_{S-1}``: the opacity accumulated over the first ``S-1`` samples, i.e. one
      minus the transmittance *before* the last sample (the quantity the occupancy loss uses). The
      infinite last interval would otherwise saturate every ray.
    * ``rgb = sum_{i<S-1} w_i c_i + (1 - occupancy) * background`` with ``w_i = T_i alpha_i``: the
      light that reaches the last sample is given the background colour instead of ``c_{S-1}``.
    * ``depth = sum_{i<S-1} w_i t_i / occupancy`` (camera z-depth), or ``far`` where
      ``occupancy < 1e-6``; ``distance = depth * ray_norm`` (metric distance along the ray).

    Args:
        sigma: ``[B, N, S]`` densities (>= 0; negative values are clamped), per metre.
        rgb: ``[B, N, S, 3]`` colours in ``[0, 1]``.
        t: ``[B, N, S]`` sorted sample parameters (camera z-depths).
        ray_norm: ``[B, N]`` length of each ray's direction vector (metres per unit of ``t``).
        background: ``[3]`` or ``[B, N, 3]`` background colour in ``[0, 1]``.
        valid: optional ``[B, N]`` bool; ``False`` rays (missed the sphere/box) get zero density,
            hence occupancy 0 and the background colour.
        far: optional ``[B, N]`` depth reported for empty rays; defaults to the last sample ``t``.

    Returns:
        dict with ``rgb [B, N, 3]``, ``occupancy [B, N]`` in ``[0, 1]``, ``depth [B, N]``,
        ``distance [B, N]`` and ``weights [B, N, S]`` (``w_i`` for ``i < S-1``, 0 for the last sample,
        so ``weights.sum(-1) == occupancy``).
    """
    sigma = torch.relu(sigma.to(torch.float32))
    if valid is not None:
        sigma = sigma * valid[..., None].to(sigma.dtype)
    dt = (t[..., 1:] - t[..., :-1]) * ray_norm[..., None]  # [B, N, S-1] metric
    # Only the first S-1 samples contribute; the last one's infinite interval is the background.
    tau = sigma[..., :-1] * dt  # [B, N, S-1] optical depth per interval
    # Exclusive cumulative sum in log space: stable, and avoids cumprod's division in backward.
    tau_before = torch.cumsum(tau, dim=-1) - tau
    trans = torch.exp(-tau_before)  # T_i, [B, N, S-1]
    alpha = 1.0 - torch.exp(-tau)
    w = trans * alpha  # [B, N, S-1]
    occupancy = (1.0 - torch.exp(-tau.sum(-1))).clamp(0.0, 1.0)  # [B, N] = 1 - T_{S-1}

    bg = background.to(torch.float32)
    if bg.dim() == 1:
        bg = bg.expand(*occupancy.shape, 3)
    color = (w[..., None] * rgb[..., :-1, :]).sum(-2) + (1.0 - occupancy)[..., None] * bg

    far_t = t[..., -1] if far is None else far.to(torch.float32)
    occ_safe = occupancy.clamp_min(_OCC_EPS)
    depth = torch.where(occupancy > _OCC_EPS, (w * t[..., :-1]).sum(-1) / occ_safe, far_t)
    weights = torch.cat([w, torch.zeros_like(w[..., :1])], dim=-1)
    return {
        "rgb": color,
        "occupancy": occupancy,
        "depth": depth,
        "distance": depth * ray_norm,
        "weights": weights,
    }
