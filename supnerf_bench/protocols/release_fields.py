"""A release network's radiance field at a run's codes, for the exports (meshes, turntables)."""

from __future__ import annotations

import numpy as np

from supnerf_bench.protocols.base import ObjectField
from supnerf_bench.protocols.toolkit_fields import in_ball

# Rays per decoder call of a turntable render (bounds memory at any view size).
RAY_CHUNK = 2048


def release_field(model, shape_code: np.ndarray, texture_code: np.ndarray, wlh: np.ndarray) -> ObjectField:
    """The field of a release network (:class:`~supnerf_bench.models.release.ReleaseModel`) at codes ``[256]``."""
    import torch

    from supnerf_bench.models.release.rendering import to_decoder_frame

    diag = float(np.linalg.norm(np.asarray(wlh, dtype=np.float32)))
    shape = torch.as_tensor(np.asarray(shape_code, dtype=np.float32))[None]
    texture = torch.as_tensor(np.asarray(texture_code, dtype=np.float32))[None]
    radius = diag / 2.0

    @torch.no_grad()
    def decode(p: np.ndarray, view: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # [R = P, S = 1, 3]: one sample per "ray", all owned by the one code.
        x = to_decoder_frame(torch.as_tensor(p, dtype=torch.float32), diag)[:, None]
        d = to_decoder_frame(torch.as_tensor(view, dtype=torch.float32))[:, None]
        out = model.decode(x, d, shape, texture, torch.zeros(len(p), dtype=torch.long))
        return torch.relu(out.sigma[:, 0, 0]).double().numpy(), out.rgb[:, 0].double().clamp(0, 1).numpy()

    def density(p: np.ndarray) -> np.ndarray:
        # The density trunk ignores the view; any unit direction will do.
        sigma, _ = decode(p, np.tile([1.0, 0.0, 0.0], (len(p), 1)))
        return sigma * in_ball(p, radius)

    return ObjectField(
        density,
        lambda p, view: decode(p, view)[1],
        np.full(3, radius),
        f"ball of radius |wlh|/2 = {radius:.3f} m (the release's samples)",
    )


def render_release_views(
    model, shape_code, texture_code, wlh, R: np.ndarray, T: np.ndarray, K: np.ndarray, size: int, samples: int = 64
) -> np.ndarray:
    """``[n, size, size, 3]`` in [0, 1]: a release network's renders (its ``render_grid``, bin-centre depths)."""
    import torch

    from supnerf_bench.models.release.rendering import grid_pixels, near_far, render_grid, stratified_depths

    x, y = grid_pixels(np.array([0, 0, size, size]), size)  # [G*G] each, row-major
    shape = torch.as_tensor(np.asarray(shape_code, dtype=np.float32))[None]
    texture = torch.as_tensor(np.asarray(texture_code, dtype=np.float32))[None]
    diag = torch.tensor([float(np.linalg.norm(np.asarray(wlh, dtype=np.float32)))])
    K_t = torch.as_tensor(K, dtype=torch.float32)[None]
    views = []
    with torch.no_grad():
        for k in range(len(R)):
            # The release renders from camera-to-object poses [3, 4].
            c2o = np.concatenate([R[k].T, (-R[k].T @ T[k])[:, None]], axis=1)
            c2o_t = torch.as_tensor(c2o, dtype=torch.float32)[None]
            near, far = near_far(c2o_t[0], float(diag[0]))
            z = stratified_depths(near, far, torch.full((samples,), 0.5))[None]
            rgb = [
                render_grid(model, K_t, c2o_t, [(x[i : i + RAY_CHUNK], y[i : i + RAY_CHUNK])], z, diag, shape, texture)[
                    0
                ][0]
                for i in range(0, len(x), RAY_CHUNK)
            ]
            views.append(torch.cat(rgb).reshape(size, size, 3).numpy())
    return np.clip(np.stack(views), 0.0, 1.0)
