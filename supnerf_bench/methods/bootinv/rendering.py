"""Volume rendering of BootInv's triplane field, as the SUP-NeRF fork's perspective evaluation does it.

Conventions (the fork's, which differ from :mod:`supnerf_bench.geometry`'s OpenCV camera):

* **Camera frame**: OpenGL-style, "flipped": x right, y up, the camera looks along **-z**. A
  ``cam2world [B, 4, 4]`` maps camera to scene coordinates (rotation columns = camera axes in the
  scene, last column = camera centre). The fork builds it with ``camera_flipped=True``, i.e. an
  OpenCV camera-to-world with its y and z columns negated; only that convention is supported.
* **Intrinsics**: normalised by the square crop's side ``S`` (the fork's ``K_batch``):
  ``focal = fx / S`` (a scalar tensor or ``[B]``; fy is not used) and ``center = (cx - crop_cx) / S
  + 0.5`` per axis (``[B, 2]``, 0.5 when the principal point is at the crop's centre).
* **Ray bundle**: pixel ``(row i, col j)`` of an ``H x W`` render looks along the camera-frame
  direction ``((j / W - center_x) / focal, -(i / H - center_y) / focal, -1)``. The fork writes the
  offset as ``j/W - 0.5 (2 center_x - 1) - 0.5``, which is the same quantity; it is evaluated in that
  order here so that results agree bit for bit. Note ``j / W`` is the pixel's *corner*, not its centre
  (``(j + 0.5) / W``): the rendered image is shifted by half a pixel against the crop, in x and y.
* **Ray parameter**: directions are normalised, so the depth ``t`` along a ray is a Euclidean
  distance from the camera centre, in scene units; :func:`distance_to_z_depth` turns the rendered
  distance into a camera z-depth at the end.
* **Scene box**: ``[-scene_range, scene_range]^3``; samples lie between the ray's entry and exit.

Shapes: ``B`` objects, ``H x W`` pixels, ``S`` samples per ray, ``R = B * H * W`` rays.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from supnerf_bench.methods.bootinv.generator import FieldSamples, TriplaneField, TriplaneGenerator

# Near/far planes are clamped away from the camera centre and kept at least this far apart.
MIN_NEAR = 0.1
MIN_NEAR_FAR_GAP = 1e-3
# Keeps the transmittance product strictly positive (the authors' value).
TRANSMITTANCE_EPS = 1e-10
# Added to the coarse weights before importance sampling (EG3D): every bin keeps some samples.
PDF_WEIGHT_FLOOR = 0.01
PDF_EPS = 1e-5


class NoRayInScene(ValueError):
    """No ray of a render meets the scene's box (the camera looks past the object): the fork's rule for
    the rays that miss has no ray to take its near and far planes from."""


@dataclass
class RenderConfig:
    """Settings of :func:`render`; the defaults are the fork's evaluation (``eval_*_persp.py``).

    The fork renders ``128 x 128`` crops (``arguments.resolution``); the size is :func:`render`'s
    ``height`` / ``width``.

    Attributes:
        depth_samples_per_ray: coarse samples per ray; the fine pass draws as many again (64).
        fine_sampling: second, importance-sampled pass (True in the fork).
        white_background: composite over white (``+ (1 - alpha)``), the fork's datasets' background.
        scene_range: half side of the sampling box; None takes the generator's (the fork uses one
            value, ``dataset_config['scene_range'] = 3.0``, for both).
        camera_flipped: the OpenGL camera convention of the module docstring (True required).
    """

    depth_samples_per_ray: int = 64
    fine_sampling: bool = True
    white_background: bool = True
    scene_range: float | None = None
    camera_flipped: bool = True

    def validate(self) -> None:
        if not self.camera_flipped:
            raise ValueError(
                "RenderConfig.camera_flipped=False is not supported: the fork's renderer always casts rays along -z "
                "with y up; build cam2world with camera_flipped=True (OpenCV y and z columns negated)"
            )
        if self.depth_samples_per_ray < 3:
            raise ValueError(
                f"depth_samples_per_ray must be >= 3 (fine sampling drops 2 bins), got {self.depth_samples_per_ray}"
            )
        if self.scene_range is not None and self.scene_range <= 0:
            raise ValueError(f"scene_range must be positive, got {self.scene_range}")


@dataclass
class RenderOutput:
    """Images rendered by :func:`render`; maps not requested are None.

    Attributes:
        rgb: ``[B, H, W, 3]`` in ``[-1, 1]`` (about; palette colours reach ``±1.002``), composited on
            white (1) when the config says so.
        depth: ``[B, H, W]`` camera z-depth (positive, scene units) of :attr:`ray_distance`. Like the
            fork's, it is the weights' sum ``sum_i w_i t_i`` *not* divided by :attr:`alpha`, so it
            tends to 0 on the background and is pulled towards the camera where alpha < 1, and it
            carries no gradient through the weights (only through the ray directions).
        alpha: ``[B, H, W]`` accumulated opacity in ``[0, 1]``.
        normals: ``[B, H, W, 3]`` composited scene-frame SDF normals (plus ``1 - alpha`` on white),
            detached, or None.
        semantics: ``[B, H, W, attention_values]`` composited palette attention, or None.
        coords: ``[B, H, W, 3]`` composited scene coordinates (the fork's NOCS-like map), or None.
        ray_distance: ``[B, H, W]`` the same expectation as a distance along the ray.
    """

    rgb: Tensor
    depth: Tensor
    alpha: Tensor
    normals: Tensor | None = None
    semantics: Tensor | None = None
    coords: Tensor | None = None
    ray_distance: Tensor | None = None


def ray_bundle(
    height: int,
    width: int,
    focal: Tensor | float,
    cam2world: Tensor,
    center: Tensor | None = None,
    pixels: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Scene-frame rays of every pixel (see the module docstring for the conventions).

    Args:
        height, width: render size in pixels.
        focal: crop-normalised focal length, scalar or ``[B]``.
        cam2world: ``[B, 4, 4]`` flipped-camera-to-scene transform.
        center: ``[B, 2]`` crop-normalised principal point (+0.5), or None for the crop centre.
        pixels: ``[B, H, W, 2]`` crop-normalised positions ``(j / W, i / H)`` to cast the rays through
            instead of the grid's (e.g. lidar points: ``(u - x0 + 0.5) / S``); None for the grid.

    Returns:
        ``origins [B, H, W, 3]`` (the camera centre, expanded) and ``directions [B, H, W, 3]``,
        *unnormalised* (camera-frame z component -1).
    """
    device = cam2world.device
    focal = torch.as_tensor(focal, dtype=cam2world.dtype, device=device)
    if pixels is None:
        cols, rows = torch.meshgrid(
            torch.arange(width, device=device) / width, torch.arange(height, device=device) / height, indexing="xy"
        )  # each [H, W]: cols[i, j] = j / W, rows[i, j] = i / H
        cols, rows = cols.unsqueeze(0), rows.unsqueeze(0)
    else:
        cols, rows = pixels[..., 0].to(cam2world.dtype), pixels[..., 1].to(cam2world.dtype)
    if center is not None:
        x = cols - 0.5 * (2 * center[:, 0, None, None] - 1) - 0.5
        y = rows - 0.5 * (2 * center[:, 1, None, None] - 1) - 0.5
    else:
        x = cols - 0.5
        y = rows - 0.5
    x = x / focal.unsqueeze(-1).unsqueeze(-1)
    y = y / focal.unsqueeze(-1).unsqueeze(-1)
    dirs_cam = torch.stack((x, -y, -torch.ones_like(x)), dim=-1)  # image rows go down, camera y up
    # Rotate by an explicit product-and-sum (not a matmul) to keep the authors' rounding.
    directions = torch.sum(dirs_cam[..., None, :] * cam2world[:, None, None, :3, :3], dim=-1)
    origins = cam2world[:, None, None, :3, -1].expand(directions.shape)
    return origins, directions


def near_far_planes(origins: Tensor, directions: Tensor, scene_range: float) -> tuple[Tensor, Tensor]:
    """Entry and exit distances of rays through the box ``[-scene_range, scene_range]^3`` (slab test).

    Rays that miss the box get the smallest entry and the largest exit of the rays that hit it,
    **over the whole batch** (as in the fork: so a miss in one image depends on the others); their
    samples then fall outside the box, where the density is zero. Both planes are clamped to
    ``>= MIN_NEAR`` and ``far >= near + MIN_NEAR_FAR_GAP``. Not differentiable (inputs detached).

    Args:
        origins, directions: ``[..., 3]``; ``t`` is measured in units of ``|directions|``.
        scene_range: half side of the box.

    Returns:
        ``near [...]``, ``far [...]``.

    Raises:
        NoRayInScene: when no ray hits the box.
    """
    out_shape = origins.shape[:-1]
    origins = origins.detach().reshape(-1, 3)
    directions = directions.detach().reshape(-1, 3)
    box = torch.tensor([[-scene_range] * 3, [scene_range] * 3], dtype=origins.dtype, device=origins.device)
    inv_dir = 1 / directions
    # Per axis the slab is entered through the face the ray points away from.
    entry_face = (inv_dir < 0).long()  # [R, 3]: 1 selects +scene_range
    exit_face = 1 - entry_face
    axes = torch.arange(3, device=origins.device)
    t_entry = (box[entry_face, axes] - origins) * inv_dir  # [R, 3]
    t_exit = (box[exit_face, axes] - origins) * inv_dir

    hit = ~((t_entry[:, 0] > t_exit[:, 1]) | (t_entry[:, 1] > t_exit[:, 0]))
    near = torch.max(t_entry[:, 0], t_entry[:, 1])
    far = torch.min(t_exit[:, 0], t_exit[:, 1])
    hit &= ~((near > t_exit[:, 2]) | (t_entry[:, 2] > far))
    near = torch.max(near, t_entry[:, 2])
    far = torch.min(far, t_exit[:, 2])

    if not bool(hit.any()):
        raise NoRayInScene(f"no ray intersects the scene box [-{scene_range}, {scene_range}]^3")
    near[~hit] = near[hit].min()
    far[~hit] = far[hit].max()
    near.clamp_(min=MIN_NEAR)
    far.clamp_(min=MIN_NEAR)
    too_thin = (far - near) < MIN_NEAR_FAR_GAP
    far[too_thin] = near[too_thin] + MIN_NEAR_FAR_GAP
    return near.reshape(out_shape), far.reshape(out_shape)


def stratified_depths(
    origins: Tensor, directions: Tensor, near: Tensor, far: Tensor, num_samples: int, randomize: bool
) -> tuple[Tensor, Tensor]:
    """Sample depths on ``[near, far)`` in ``num_samples`` equal strata, and the points there.

    Depth ``k`` is ``near + (k + u_k) (far - near) / S`` with ``u_k ~ U[0, 1)`` drawn by one
    ``torch.rand_like`` of shape ``[..., S]`` when ``randomize``, else ``u_k = 0`` (strata starts, so
    the first sample sits on the near plane and none on the far one).

    Args:
        origins, directions: ``[B, H, W, 3]``.
        near, far: ``[B, H, W]``.

    Returns:
        ``points [B, H, W, S, 3]`` and ``depths [B, H, W, S]`` (increasing along S).
    """
    near = near.unsqueeze(-1)
    far = far.unsqueeze(-1)
    depths = torch.lerp(near, far, torch.arange(num_samples, device=origins.device) / num_samples)
    if randomize:
        stratum = (far - near) / num_samples
        depths = depths + torch.rand_like(depths) * stratum
    points = origins[..., None, :] + directions[..., None, :] * depths[..., :, None]
    return points, depths


def _exclusive_cumprod(x: Tensor) -> Tensor:
    """``[..., S]`` -> ``[..., S]`` with entry k the product of entries ``0 .. k-1`` (1 for k = 0)."""
    prod = torch.cumprod(x[..., :-1], dim=-1)
    return torch.cat((torch.ones_like(prod[..., :1]), prod), dim=-1)


def compositing_weights(sigma: Tensor, directions: Tensor, depths: Tensor) -> Tensor:
    """Volume-rendering weights ``w_k = (1 - exp(-sigma_k d_k)) prod_{j<k} (exp(-sigma_j d_j) + 1e-10)``.

    The interval of sample k is ``d_k = (t_{k+1} - t_k) |direction|``, and the **last interval is 0**
    (the fork's choice; many NeRFs use 1e10): the last sample never adds opacity, so rays need not
    saturate and alpha can stay below 1 inside an object that is cut by the far plane.

    Args:
        sigma: ``[..., S]`` densities.
        directions: ``[..., 3]`` ray directions (their norm scales the intervals).
        depths: ``[..., S]`` increasing ray parameters.

    Returns:
        ``weights [..., S]``, each row summing to at most 1.
    """
    zero = torch.zeros((1,), dtype=depths.dtype, device=depths.device)
    intervals = torch.cat((depths[..., 1:] - depths[..., :-1], zero.expand(depths[..., :1].shape)), dim=-1)
    intervals = intervals * directions.norm(p=2, dim=-1, keepdim=True)
    opacity = 1.0 - torch.exp(-sigma * intervals)
    return opacity * _exclusive_cumprod(1.0 - opacity + TRANSMITTANCE_EPS)


@dataclass
class Composite:
    """Per-ray expectations from :func:`composite` (``[...]`` = the rays' shape)."""

    rgb: Tensor  # [..., 3]
    distance: Tensor  # [...], detached
    alpha: Tensor  # [...]
    normals: Tensor | None  # [..., 3]
    semantics: Tensor | None  # [..., K]
    coords: Tensor | None  # [..., 3]


def composite(
    sigma: Tensor,
    rgb: Tensor,
    directions: Tensor,
    depths: Tensor,
    *,
    normals: Tensor | None = None,
    semantics: Tensor | None = None,
    coords: Tensor | None = None,
    white_background: bool = True,
) -> Composite:
    """Alpha-composite samples along rays (weights of :func:`compositing_weights`).

    Args:
        sigma: ``[..., S]``; rgb ``[..., S, 3]``; directions ``[..., 3]``; depths ``[..., S]``.
        normals, semantics, coords: optional ``[..., S, C]`` per-sample attributes.
        white_background: add ``1 - alpha`` to rgb and normals (not to semantics or coords).

    Returns:
        :class:`Composite`. ``distance = sum_k w_k t_k`` uses detached weights and depths and is not
        normalised by alpha; normals are composited with detached weights.
    """
    weights = compositing_weights(sigma, directions, depths)
    rgb_map = (weights[..., None] * rgb).sum(dim=-2)
    distance_map = (weights.detach() * depths.detach()).sum(dim=-1)
    normal_map = (weights[..., None].detach() * normals).sum(dim=-2) if normals is not None else None
    semantic_map = (weights[..., None] * semantics).sum(dim=-2) if semantics is not None else None
    coord_map = (weights[..., None] * coords).sum(dim=-2) if coords is not None else None
    alpha_map = weights.sum(-1)
    if white_background:
        rgb_map = rgb_map + (1.0 - alpha_map[..., None])
        if normal_map is not None:
            normal_map = normal_map + (1.0 - alpha_map[..., None])
    return Composite(rgb_map, distance_map, alpha_map, normal_map, semantic_map, coord_map)


def smooth_weights_eg3d(weights: Tensor) -> Tensor:
    """EG3D's smoothing of coarse weights before importance sampling: max-pool then average-pool.

    ``w'_k = (max(w_{k-1}, w_k) + max(w_k, w_{k+1})) / 2 + 0.01`` (out-of-range neighbours ignored).

    Args:
        weights: ``[R, S]``.

    Returns:
        ``[R, S]``, every entry ``>= 0.01``.
    """
    pooled = F.max_pool1d(weights.unsqueeze(1).float(), 2, 1, padding=1)  # [R, 1, S + 1]
    pooled = F.avg_pool1d(pooled, 2, 1).squeeze(1)  # [R, S]
    return pooled + PDF_WEIGHT_FLOOR


def sample_pdf(bin_edges: Tensor, weights: Tensor, num_samples: int, deterministic: bool = False) -> Tensor:
    """Inverse-transform sampling of the piecewise-constant density ``weights`` on ``bin_edges``.

    ``1e-5`` is added to every weight first. With ``deterministic`` the quantiles are
    ``linspace(0, 1, num_samples)`` (so the first and last samples are the outer edges), else one
    ``torch.rand`` of shape ``[R, num_samples]`` in the weights' dtype.

    Args:
        bin_edges: ``[R, E]`` increasing edges.
        weights: ``[R, E - 1]`` non-negative bin weights.

    Returns:
        ``samples [R, num_samples]`` in ``[bin_edges[:, 0], bin_edges[:, -1]]``, not sorted.
    """
    weights = weights + PDF_EPS
    pdf = weights / weights.sum(dim=-1, keepdim=True)
    cdf = torch.cumsum(pdf, dim=-1)
    cdf = torch.cat((torch.zeros_like(cdf[..., :1]), cdf), dim=-1)  # [R, E]
    if deterministic:
        u = torch.linspace(0.0, 1.0, steps=num_samples, dtype=weights.dtype, device=weights.device)
        u = u.expand(list(cdf.shape[:-1]) + [num_samples])
    else:
        u = torch.rand(list(cdf.shape[:-1]) + [num_samples], dtype=weights.dtype, device=weights.device)
    u = u.contiguous()
    cdf = cdf.contiguous()
    upper = torch.searchsorted(cdf, u, right=True)
    below = torch.clamp(upper - 1, min=0)
    above = torch.clamp(upper, max=cdf.shape[-1] - 1)
    bracket = torch.stack((below, above), dim=-1).flatten(1)  # [R, 2 num_samples]
    cdf_bracket = torch.gather(cdf, 1, bracket).view(*u.shape, 2)
    edges_bracket = torch.gather(bin_edges, 1, bracket).view(*u.shape, 2)
    span = cdf_bracket[..., 1] - cdf_bracket[..., 0]
    span = torch.where(span < PDF_EPS, torch.ones_like(span), span)
    t = (u - cdf_bracket[..., 0]) / span
    return edges_bracket[..., 0] + t * (edges_bracket[..., 1] - edges_bracket[..., 0])


def distance_to_z_depth(distance: Tensor, directions: Tensor, cam2world: Tensor) -> Tensor:
    """Camera z-depth of the point ``distance`` along each (unit) ray, for the flipped camera.

    The ray direction is rotated into the camera frame (by ``R^T / cam2world[3, 3]``, the rotation
    of the authors' matrix inverse) and the point's z, negative in front of a -z-looking camera, is
    negated: for a unit ray at angle theta to the optical axis, ``z = distance cos(theta)``.

    Args:
        distance: ``[B, H, W]``; directions ``[B, H, W, 3]`` unit scene-frame rays; cam2world
            ``[B, 4, 4]``.

    Returns:
        ``[B, H, W]``.
    """
    world_to_cam = cam2world[:, :3, :3].transpose(-2, -1) / cam2world[:, 3:4, 3:4]
    dirs_cam = torch.sum(directions[..., None, :] * world_to_cam[:, None, None, :, :], dim=-1)
    points_cam = dirs_cam * distance.unsqueeze(-1)
    return -points_cam[..., -1]


def _query(field: TriplaneField, points: Tensor, normals: bool, semantics: bool, coords: bool) -> dict[str, Tensor]:
    """Sample the field and reshape every output to ``[B, H, W, S, C]``."""
    samples: FieldSamples = field.sample(points, normals=normals, semantics=semantics, coords=coords)
    shape = points.shape[:-1]
    out = {"sigma": samples.sigma.view(*shape, -1), "rgb": samples.rgb.view(*shape, -1)}
    for name, wanted in (("normals", normals), ("semantics", semantics), ("coords", coords)):
        if wanted:
            out[name] = getattr(samples, name).view(*shape, -1)
    return out


def _fine_pass(
    field: TriplaneField,
    origins: Tensor,
    directions: Tensor,
    depths: Tensor,
    samples: dict[str, Tensor],
    randomize: bool,
    outputs: tuple[bool, bool, bool],
) -> tuple[Tensor, dict[str, Tensor]]:
    """:func:`render`'s importance pass: ``S`` more depths drawn from the smoothed coarse weights (no
    grad), queried, and merged with the coarse ones by sorting the ``2S`` depths ``[B, H, W, 2S]`` and
    gathering every per-sample output in that order. ``outputs``: (normals, semantics, coords)."""
    batch, rows, cols, num_samples = depths.shape
    with torch.no_grad():
        coarse_weights = compositing_weights(samples["sigma"].squeeze(-1), directions, depths).flatten(0, 2)
        smoothed = smooth_weights_eg3d(coarse_weights)  # [R, S]
        midpoints = 0.5 * (depths[..., 1:] + depths[..., :-1])  # [B, H, W, S - 1]
        fine_depths = sample_pdf(
            midpoints.flatten(0, 2), smoothed[..., 1:-1], num_samples, deterministic=not randomize
        ).view(batch, rows, cols, num_samples)
    merged_depths, order = torch.sort(torch.cat((depths, fine_depths), dim=-1), dim=-1)  # [B, H, W, 2S]
    fine_points = origins[..., None, :] + directions[..., None, :] * fine_depths[..., :, None]
    fine = _query(field, fine_points, *outputs)
    merged = {}
    for name, coarse_values in samples.items():
        both = torch.cat((coarse_values, fine[name]), dim=-2)
        merged[name] = both.gather(-2, order.unsqueeze(-1).expand(-1, -1, -1, -1, coarse_values.shape[-1]))
    return merged_depths, merged


def _coarse_samples(
    camera: tuple, scene_range: float, num_samples: int, randomize: bool, detach_camera: bool
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The rays of ``camera`` (:func:`ray_bundle`'s arguments) and their coarse samples in the box
    interval: origins, unit directions ``[B, H, W, 3]``, points ``[B, H, W, S, 3]``, depths ``[B, H, W, S]``;
    with ``detach_camera`` the points, depths and directions carry no gradient (the origins still do)."""
    origins, directions = ray_bundle(*camera)
    directions = F.normalize(directions, dim=-1)
    with torch.no_grad():
        near, far = near_far_planes(origins.detach(), directions.detach(), scene_range)
    points, depths = stratified_depths(origins, directions, near, far, num_samples, randomize)
    if detach_camera:
        points, depths, directions = points.detach(), depths.detach(), directions.detach()
    return origins, directions, points, depths


def render(
    generator: TriplaneGenerator,
    ws: Tensor,
    cam2world: Tensor,
    focal: Tensor | float,
    center: Tensor | None,
    height: int,
    width: int,
    config: RenderConfig | None = None,
    randomize: bool = True,
    compute_normals: bool = False,
    detach_camera: bool = False,
    *,
    compute_semantics: bool = False,
    compute_coords: bool = False,
    pixels: Tensor | None = None,
) -> RenderOutput:
    """Render the generator's field for latents ``ws`` from cameras ``cam2world`` (the fork's ``render``).

    Coarse pass: :func:`stratified_depths` in the rays' box interval. Fine pass (``config.fine_sampling``):
    the coarse weights (no grad) are smoothed as in EG3D (:func:`smooth_weights_eg3d`), the inner
    ``S - 2`` of them drive :func:`sample_pdf` on the ``S - 1`` midpoints of the coarse depths, the
    ``S`` new depths are queried, and coarse and fine samples are merged by sorting the ``2S`` depths
    and gathering every per-sample output in that order before compositing. The rendered distance is
    converted to the camera z-depth at the end (:func:`distance_to_z_depth`).

    Random numbers: with ``randomize`` (the default, True, because the fork's evaluation and
    inversion call their render without the argument, i.e. jittered), exactly two draws from
    torch's default generator, as in the fork: ``rand_like`` of the coarse depths ``[B, H, W, S]``,
    then (fine pass) ``rand [B*H*W, S]``; so after the same ``torch.manual_seed`` both give the
    same images. With ``randomize=False`` nothing is drawn (strata starts, ``linspace`` quantiles)
    and the render is deterministic.

    Args:
        generator: the :class:`TriplaneGenerator`.
        ws: ``[B, 15, 512]`` (or ``[B, 1, 512]`` / ``[B, latent_dim]``, see
            :meth:`TriplaneGenerator.latent_to_ws`).
        cam2world: ``[B, 4, 4]`` flipped camera (module docstring).
        focal: crop-normalised focal, scalar or ``[B]``.
        center: ``[B, 2]`` crop-normalised principal point + 0.5, or None (crop centre).
        height, width: output size (the fork: 128 x 128).
        config: :class:`RenderConfig` (defaults: the fork's).
        randomize: jitter the samples (see above).
        compute_normals: also composite SDF normals; as in the fork this **detaches** rgb, alpha and
            the rest (no gradient), so use it for evaluation renders only.
        detach_camera: stop gradients to the camera through the coarse points, the depths and the
            ray directions (the fork's ``force_no_cam_grad``). As in the fork the fine points are
            built from the *undetached* ray origins, so the camera centre still gets a gradient
            through them.
        compute_semantics: also composite the palette attention ``[B, H, W, attention_values]``.
        compute_coords: also composite the scene coordinates of the samples ``[B, H, W, 3]``.
        pixels: ``[B, H, W, 2]`` positions to render instead of the ``height x width`` grid
            (:func:`ray_bundle`); ``height`` and ``width`` are then ignored.

    Returns:
        :class:`RenderOutput`.
    """
    config = config if config is not None else RenderConfig()
    config.validate()
    scene_range = config.scene_range if config.scene_range is not None else generator.scene_range
    num_samples = config.depth_samples_per_ray

    origins, directions, points, depths = _coarse_samples(
        (height, width, focal, cam2world, center, pixels), scene_range, num_samples, randomize, detach_camera
    )
    field = generator(ws)
    samples = _query(field, points, compute_normals, compute_semantics, compute_coords)

    if config.fine_sampling:
        outputs = (compute_normals, compute_semantics, compute_coords)
        depths, samples = _fine_pass(field, origins, directions, depths, samples, randomize, outputs)

    return _composited(samples, directions, depths, cam2world, config.white_background)


def _composited(
    samples: dict, directions: Tensor, depths: Tensor, cam2world: Tensor, white_background: bool
) -> RenderOutput:
    """The :class:`RenderOutput` of the (merged) samples along ``directions`` at ``depths``: composited
    maps, the rendered distance turned into camera z-depth."""
    maps = composite(
        samples["sigma"].squeeze(-1),
        samples["rgb"],
        directions,
        depths,
        normals=samples.get("normals"),
        semantics=samples.get("semantics"),
        coords=samples.get("coords"),
        white_background=white_background,
    )
    return RenderOutput(
        rgb=maps.rgb,
        depth=distance_to_z_depth(maps.distance, directions, cam2world),
        alpha=maps.alpha,
        normals=maps.normals,
        semantics=maps.semantics,
        coords=maps.coords,
        ray_distance=maps.distance,
    )
