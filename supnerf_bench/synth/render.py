"""Camera images, depth, instance maps and lidar sweeps of a scene at one instant."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from supnerf_bench.synth.raycast import GROUND_ID, SKY_ID, RayHits, cast_rays
from supnerf_bench.synth.world import Scene

_TILE = 10
MAX_RENDER_DISTANCE = 150.0


def _tile_order(width: int, height: int, tile: int) -> np.ndarray:
    """Pixel indices (row-major image) visited tile by tile; image sides must be multiples of ``tile``."""
    if width % tile or height % tile:
        raise ValueError(f"image size {width}x{height} is not a multiple of the {tile}-pixel tile")
    idx = np.arange(width * height).reshape(height // tile, tile, width // tile, tile)
    return idx.transpose(0, 2, 1, 3).ravel()


def _reorder(hits: RayHits, index: np.ndarray) -> RayHits:
    return RayHits(
        t=hits.t[index],
        actor=hits.actor[index],
        normal=hits.normal[index],
        albedo=hits.albedo[index],
        emissive=hits.emissive[index],
        alone_counts=hits.alone_counts,
    )


@dataclass
class CameraRender:
    """One rendered image.

    Attributes:
        rgb: ``[H, W, 3]`` uint8.
        depth: ``[H, W]`` float32 camera z-depth in metres, 0 where the ray hit the sky.
        instance: ``[H, W]`` int32 actor id, ``GROUND_ID`` or ``SKY_ID``.
        alone_counts: ``{actor_id: pixels it would cover with nothing in front}``.
    """

    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray
    alone_counts: dict[int, int]


def shade(scene: Scene, hits, dirs: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """``[N, 3]`` linear colour in [0, 1] of ray hits under the scene's light."""
    n = len(hits.t)
    rgb = np.zeros((n, 3))
    ground = hits.actor == GROUND_ID
    albedo = hits.albedo.copy()
    if ground.any():
        p = origin[None, :2] + hits.t[ground, None] * dirs[ground, :2]
        albedo[ground] = scene.ground_albedo(p)
    if scene.night:
        ambient, diffuse, sky_top, sky_horizon = 0.07, 0.10, np.array([0.01, 0.01, 0.03]), np.array([0.06, 0.05, 0.07])
    else:
        ambient, diffuse, sky_top, sky_horizon = 0.38, 0.75, np.array([0.35, 0.55, 0.85]), np.array([0.75, 0.82, 0.90])
    lambert = np.clip(hits.normal @ scene.sun_dir, 0.0, None)
    solid = hits.actor != SKY_ID
    rgb[solid] = albedo[solid] * (ambient + diffuse * lambert[solid, None])
    if not scene.night:
        # Headlamps read lighter than the body even by day; glass gets a faint sky reflection.
        rgb[hits.emissive] = np.maximum(rgb[hits.emissive], albedo[hits.emissive] * 0.95)
    else:
        rgb[hits.emissive] = albedo[hits.emissive]
    sky = ~solid
    elev = np.clip(dirs[sky, 2], 0.0, 1.0)[:, None]
    rgb[sky] = sky_horizon * (1 - elev) + sky_top * elev
    if scene.night:
        # Street lighting falls off with distance so far things fade into the dark.
        fall = 1.0 / (1.0 + (np.where(solid, hits.t, 0.0) / 25.0) ** 2)
        rgb[solid] *= (0.4 + 0.6 * fall[solid])[:, None]
    return np.clip(rgb, 0.0, 1.0)


def camera_ray_directions(
    K: np.ndarray, width: int, height: int, world_from_cam: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Unit world-frame directions through pixel centres.

    Returns ``dirs [H*W, 3]`` (row-major over pixels) and ``z_per_t [H*W]``, the
    camera z-depth per unit of ray distance.
    """
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    d_cam = pix @ np.linalg.inv(K).T
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    return d_cam @ world_from_cam[:3, :3].T, d_cam[:, 2]


def render_camera(
    scene: Scene,
    t: float,
    K: np.ndarray,
    width: int,
    height: int,
    world_from_cam: np.ndarray,
    noise_rng: np.random.Generator | None = None,
) -> CameraRender:
    """Render what a pinhole camera at ``world_from_cam`` sees at time ``t``."""
    origin = world_from_cam[:3, 3]
    dirs, z_per_t = camera_ray_directions(K, width, height, world_from_cam)
    order = _tile_order(width, height, _TILE)
    hits = cast_rays(scene.placed(t), origin, dirs[order], group=_TILE * _TILE, max_distance=MAX_RENDER_DISTANCE)
    inverse = np.empty_like(order)
    inverse[order] = np.arange(order.size)
    hits = _reorder(hits, inverse)
    rgb = shade(scene, hits, dirs, origin)
    # Display gamma, then sensor noise: images look like photographs and compress like them.
    img = np.power(rgb, 1 / 2.2) * 255.0
    if noise_rng is not None:
        img += noise_rng.normal(0.0, 2.0, size=img.shape)
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8).reshape(height, width, 3)
    depth = np.where(np.isfinite(hits.t), hits.t * z_per_t, 0.0).astype(np.float32).reshape(height, width)
    return CameraRender(
        rgb=img,
        depth=depth,
        instance=hits.actor.reshape(height, width),
        alone_counts=hits.alone_counts,
    )


@dataclass
class LidarSweep:
    """One lidar sweep, in the lidar frame.

    Attributes:
        points: ``[N, 3]`` metres.
        intensity: ``[N]`` in [0, 255].
        ring: ``[N]`` beam index.
        actor: ``[N]`` id of what each point hit.
        ranges: ``[N]`` ray distance, metres.
        valid: ``[B, A]`` bool returns grid (beams x azimuths) before dropping misses.
        range_image: ``[B, A]`` range (0 where no return).
        intensity_image: ``[B, A]``.
    """

    points: np.ndarray
    intensity: np.ndarray
    ring: np.ndarray
    actor: np.ndarray
    ranges: np.ndarray
    range_image: np.ndarray
    intensity_image: np.ndarray


def cast_lidar(
    scene: Scene,
    t: float,
    world_from_lidar: np.ndarray,
    elevations: np.ndarray,
    azimuths: np.ndarray,
    max_range: float = 75.0,
) -> LidarSweep:
    """A spinning lidar: one ray per (elevation, azimuth), angles in radians in the lidar frame.

    Direction of a beam: ``(cos e cos a, cos e sin a, sin e)``.
    """
    e, a = np.meshgrid(elevations, azimuths, indexing="ij")  # [B, A]
    d_l = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
    R = world_from_lidar[:3, :3]
    origin = world_from_lidar[:3, 3]
    # Azimuth-major order makes runs of ``len(elevations)`` rays compact bundles.
    d_w = d_l @ R.T
    nb, na = e.shape
    col_major = np.arange(nb * na).reshape(nb, na).T.ravel()
    hits = cast_rays(scene.placed(t), origin, d_w[col_major], group=nb, max_distance=max_range)
    inverse = np.empty_like(col_major)
    inverse[col_major] = np.arange(col_major.size)
    hits = _reorder(hits, inverse)
    albedo = hits.albedo.copy()
    ground = hits.actor == GROUND_ID
    if ground.any():
        p = origin[None, :2] + hits.t[ground, None] * d_w[ground, :2]
        albedo[ground] = scene.ground_albedo(p)
    ok = np.isfinite(hits.t) & (hits.t <= max_range) & (hits.t > 0.5)
    rng_img = np.where(ok, hits.t, 0.0).reshape(e.shape)
    inten = np.clip(albedo.mean(axis=1) * 255.0, 0, 255)
    inten[hits.emissive] = 255.0
    inten_img = np.where(ok, inten, 0.0).reshape(e.shape)
    ring = np.repeat(np.arange(len(elevations)), len(azimuths))
    return LidarSweep(
        points=d_l[ok] * hits.t[ok, None],
        intensity=inten[ok],
        ring=ring[ok],
        actor=hits.actor[ok],
        ranges=hits.t[ok],
        range_image=rng_img,
        intensity_image=inten_img,
    )
