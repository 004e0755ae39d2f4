"""A toolkit model's radiance field at a run's codes, for the exports (meshes, turntables)."""

from __future__ import annotations

import numpy as np

from supnerf_bench.protocols.base import ObjectField

# Rays per decoder call of a turntable render (bounds memory at any view size).
RAY_CHUNK = 2048


def in_ball(points: np.ndarray, radius: float) -> np.ndarray:
    return np.linalg.norm(points, axis=-1) <= radius


def toolkit_field(
    model, shape_code: np.ndarray, texture_code: np.ndarray, wlh: np.ndarray, sampling: str
) -> ObjectField:
    """The field of a toolkit model (:class:`~supnerf_bench.models.model.ObjectReconstructor`) at codes ``[C]``.

    ``sampling``: the run's ``render.sampling``; with ``box`` the renderer never sampled outside the box.
    """
    import torch

    from supnerf_bench.models.decoder import normalise_points
    from supnerf_bench.models.rendering import box_support_window

    cfg = model.cfg.render
    wlh_t = torch.as_tensor(np.asarray(wlh, dtype=np.float32))[None]  # [1, 3]
    shape = torch.as_tensor(np.asarray(shape_code, dtype=np.float32))[None]
    texture = torch.as_tensor(np.asarray(texture_code, dtype=np.float32))[None]
    radius = 0.5 * float(np.linalg.norm(wlh))
    lwh = np.array([wlh[1], wlh[0], wlh[2]], dtype=np.float64) / 2.0  # half extents along x, y, z
    if cfg.support == "box":
        half, region = lwh * (1.0 + cfg.support_margin), f"box x (1 + {cfg.support_margin}) with the support window"
    elif sampling == "box":
        half, region = lwh, "box (--sampling box)"
    else:
        half, region = np.full(3, radius), f"ball of radius |wlh|/2 = {radius:.3f} m (--sampling {sampling})"

    def inside(p: np.ndarray) -> np.ndarray:
        keep = in_ball(p, radius) if sampling != "box" else np.all(np.abs(p) <= lwh, axis=-1)
        return keep if cfg.support != "box" else np.all(np.abs(p) <= half, axis=-1)

    @torch.no_grad()
    def density(p: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(p, dtype=torch.float32)[None]  # [1, P, 3]
        sigma, _ = model.decoder.density(normalise_points(x, wlh_t), shape)
        if cfg.support == "box":
            sigma = sigma * box_support_window(x, wlh_t, cfg.support_margin)
        return sigma[0].double().numpy() * inside(p)

    @torch.no_grad()
    def colour(p: np.ndarray, view: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(p, dtype=torch.float32)[None]
        d = torch.as_tensor(view, dtype=torch.float32)[None]
        _, rgb = model.decoder(normalise_points(x, wlh_t), d, shape, texture)
        return rgb[0].double().numpy()

    return ObjectField(density, colour, half, region)


def render_toolkit_views(
    model, shape_code, texture_code, wlh, R: np.ndarray, T: np.ndarray, K: np.ndarray, size: int, sampling: str
) -> np.ndarray:
    """``[n, size, size, 3]`` float in [0, 1]: a toolkit model's renders at the poses ``R [n, 3, 3]``, ``T [n, 3]``."""
    import torch

    from supnerf_bench.models.rendering import roi_pixel_grid

    uv = roi_pixel_grid(torch.tensor([[0.0, 0.0, size, size]]), size)  # [1, G*G, 2] pixel centres
    shape = torch.as_tensor(np.asarray(shape_code, dtype=np.float32))[None]
    texture = torch.as_tensor(np.asarray(texture_code, dtype=np.float32))[None]
    K_t = torch.as_tensor(K, dtype=torch.float32)[None]
    wlh_t = torch.as_tensor(np.asarray(wlh, dtype=np.float32))[None]
    views = []
    with torch.no_grad():
        for k in range(len(R)):
            R_t = torch.as_tensor(R[k], dtype=torch.float32)[None]
            T_t = torch.as_tensor(T[k], dtype=torch.float32)[None]
            rgb = [
                model.render_rays(shape, texture, R_t, T_t, K_t, uv[:, i : i + RAY_CHUNK], wlh_t, sampling=sampling)[
                    "rgb"
                ][0]
                for i in range(0, uv.shape[1], RAY_CHUNK)
            ]
            views.append(torch.cat(rgb).reshape(size, size, 3).numpy())
    return np.clip(np.stack(views), 0.0, 1.0)
