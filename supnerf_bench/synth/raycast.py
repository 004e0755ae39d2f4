"""A vectorised ray caster over the synthetic world.

Rays share one origin (a camera centre or a lidar centre), which lets each
actor cull the rays that cannot reach it with one angular test against its
bounding sphere before the exact box and cylinder tests run. Camera images and
lidar sweeps come from the same function, so rendered depth and lidar agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from supnerf_bench.synth.shapes import Primitives

GROUND_ID = -1
SKY_ID = -2
_FAR = np.float32(1e6)


@dataclass
class PlacedActor:
    """An actor at one instant: its geometry and its ``world_from_object`` pose."""

    actor_id: int
    primitives: Primitives
    world_from_object: np.ndarray  # [4, 4]


@dataclass
class RayHits:
    """What each of ``N`` rays hit first.

    Attributes:
        t: ``[N]`` distance along the (unit) ray, ``inf`` for the sky.
        actor: ``[N]`` int32 actor id, ``GROUND_ID`` or ``SKY_ID``.
        normal: ``[N, 3]`` world-frame unit normal at the hit (zero for the sky).
        albedo: ``[N, 3]`` surface colour in [0, 1] (ground colour is filled by the caller).
        emissive: ``[N]`` bool.
        alone_counts: ``{actor_id: rays that would hit it if it were alone}``.
    """

    t: np.ndarray
    actor: np.ndarray
    normal: np.ndarray
    albedo: np.ndarray
    emissive: np.ndarray
    alone_counts: dict[int, int]


def _slabs(lo: np.ndarray, hi: np.ndarray, o: np.ndarray, inv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slab test of ``[n]`` rays against ``[M]`` boxes: entry ``t [n, M]``, exit ``t``, entry axis."""
    t_near = t_far = axis = None
    for k in range(3):
        t1 = (lo[None, :, k] - o[k]) * inv[:, k : k + 1]
        t2 = (hi[None, :, k] - o[k]) * inv[:, k : k + 1]
        near_k, far_k = np.minimum(t1, t2), np.maximum(t1, t2)
        if t_near is None:
            t_near, t_far = near_k, far_k
            axis = np.zeros(near_k.shape, dtype=np.int8)
        else:
            later = near_k > t_near
            axis[later] = k
            t_near = np.where(later, near_k, t_near)
            t_far = np.minimum(t_far, far_k)
    return t_near, t_far, axis


def _intersect_primitives(
    prim: Primitives, o: np.ndarray, d: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of ``[n, 3]`` rays ``o + t d`` (object frame) with one actor.

    Returns ``t [n]`` (``_FAR`` where missed), object-frame ``normal [n, 3]``,
    ``albedo [n, 3]``, ``emissive [n]``.
    """
    n = d.shape[0]
    t_best = np.full(n, _FAR, dtype=d.dtype)
    normal = np.zeros((n, 3), dtype=d.dtype)
    albedo = np.zeros((n, 3), dtype=d.dtype)
    emissive = np.zeros(n, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d  # [n, 3]
        # Rays that miss the actor's overall box miss every part: drop them first.
        lo_all = np.minimum(
            prim.box_min.min(axis=0), (prim.wheel_centre - prim.wheel_radius[:, None]).min(axis=0, initial=np.inf)
        )
        hi_all = np.maximum(
            prim.box_max.max(axis=0), (prim.wheel_centre + prim.wheel_radius[:, None]).max(axis=0, initial=-np.inf)
        )
        tn, tf, _ = _slabs(lo_all[None], hi_all[None], o, inv)
        keep = np.nonzero((tn[:, 0] <= tf[:, 0]) & (tf[:, 0] > 1e-4))[0]
        if keep.size == 0:
            return t_best, normal, albedo, emissive
        full_n = n
        d, inv = d[keep], inv[keep]
        n = keep.size
        t_near, t_far, axis_all = _slabs(prim.box_min.astype(d.dtype), prim.box_max.astype(d.dtype), o, inv)
    hit = (t_near <= t_far) & (t_near > 1e-4)
    t_box = np.where(hit, t_near, _FAR)
    best_box = t_box.argmin(axis=1)
    rows = np.arange(n)
    t_sub = t_box[rows, best_box]
    axis = axis_all[rows, best_box]
    n_sub = np.zeros((n, 3), dtype=d.dtype)
    n_sub[rows, axis] = -np.sign(d[rows, axis])
    alb_sub = prim.box_rgb[best_box].astype(d.dtype)
    emi_sub = prim.box_emissive[best_box]
    t_best_full, normal_full, albedo_full, emissive_full = t_best, normal, albedo, emissive
    t_best, normal, albedo, emissive = t_sub, n_sub, alb_sub, emi_sub

    if len(prim.wheel_radius):
        # Only rays through the wheels' joint box can hit a wheel: test those alone.
        lo_w = (prim.wheel_centre - np.stack([prim.wheel_radius, prim.wheel_half_width, prim.wheel_radius], 1)).min(0)
        hi_w = (prim.wheel_centre + np.stack([prim.wheel_radius, prim.wheel_half_width, prim.wheel_radius], 1)).max(0)
        with np.errstate(divide="ignore", invalid="ignore"):
            tn_w, tf_w, _ = _slabs(lo_w[None].astype(d.dtype), hi_w[None].astype(d.dtype), o, inv)
        sub = np.nonzero((tn_w[:, 0] <= tf_w[:, 0]) & (tf_w[:, 0] > 1e-4))[0]
        if sub.size:
            t_w, n_w, alb_w = _intersect_wheels(prim, o, d[sub])
            closer = t_w < t_best[sub]
            idx = sub[closer]
            t_best = t_best.copy()
            t_best[idx] = t_w[closer]
            normal[idx] = n_w[closer]
            albedo = albedo.copy()
            albedo[idx] = alb_w[closer]
            emissive = emissive.copy()
            emissive[idx] = False
    t_best_full[keep] = t_best
    normal_full[keep] = normal
    albedo_full[keep] = albedo
    emissive_full[keep] = emissive
    assert t_best_full.shape[0] == full_n
    return t_best_full, normal_full, albedo_full, emissive_full


def _intersect_wheels(prim: Primitives, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of ``[n, 3]`` rays with the wheels (cylinders along object y: side and two caps).

    Returns ``t [n]`` (``_FAR`` where missed), ``normal [n, 3]`` and ``albedo [n, 3]``.
    """
    n, q = d.shape[0], len(prim.wheel_radius)
    rows = np.arange(n)
    c = prim.wheel_centre  # [Q, 3]
    ox = o[0] - c[:, 0]
    oz = o[2] - c[:, 2]
    dx, dy, dz = d[:, 0:1], d[:, 1:2], d[:, 2:3]
    a = dx * dx + dz * dz  # [n, 1]
    bq = 2 * (dx * ox + dz * oz)  # [n, Q]
    cq = ox * ox + oz * oz - prim.wheel_radius**2  # [Q]
    disc = bq * bq - 4 * a * cq
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-bq - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    y_side = o[1] + t_side * dy
    side_ok = (disc >= 0) & (t_side > 1e-4) & (np.abs(y_side - c[:, 1]) <= prim.wheel_half_width)
    t_side = np.where(side_ok, t_side, _FAR)
    t_cap = np.full((n, q), _FAR, dtype=d.dtype)
    cap_sign = np.zeros((n, q), dtype=d.dtype)
    for s in (-1.0, 1.0):
        yc = c[:, 1] + s * prim.wheel_half_width
        with np.errstate(divide="ignore", invalid="ignore"):
            tc = (yc - o[1]) / dy
        xr = o[0] + tc * dx - c[:, 0]
        zr = o[2] + tc * dz - c[:, 2]
        ok = (tc > 1e-4) & (xr * xr + zr * zr <= prim.wheel_radius**2) & (tc < t_cap)
        t_cap = np.where(ok, tc, t_cap)
        cap_sign = np.where(ok, s, cap_sign)
    t_wheel = np.minimum(t_side, t_cap)
    bw = t_wheel.argmin(axis=1)
    t_w = t_wheel[rows, bw].astype(d.dtype)
    on_cap = t_cap[rows, bw] <= t_side[rows, bw]
    hit = t_w < _FAR
    p = o[None, :] + np.where(hit, t_w, 0.0)[:, None] * d
    radial = p - c[bw]
    radial[:, 1] = 0.0
    radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
    cap_n = np.zeros_like(radial)
    cap_n[:, 1] = cap_sign[rows, bw]
    normal = np.where(on_cap[:, None], cap_n, radial).astype(d.dtype)
    # Hubs: the cap's centre is lighter than the tyre.
    hub = on_cap & (np.linalg.norm(p - c[bw], axis=1) < 0.55 * prim.wheel_radius[bw])
    albedo = prim.wheel_rgb[bw].astype(d.dtype)
    albedo[hub] = 0.55
    return t_w, normal, albedo


def _group_cones(dirs: np.ndarray, group: int) -> tuple[np.ndarray, np.ndarray]:
    """Axis ``[G, 3]`` and cosine of the half-angle ``[G]`` of consecutive ray groups."""
    g = dirs.reshape(-1, group, 3)
    axis = g.mean(axis=1)
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    cos_half = np.einsum("gnk,gk->gn", g, axis).min(axis=1)
    return axis, np.clip(cos_half, -1.0, 1.0)


@dataclass(frozen=True)
class _BundleCones:
    """Cones around the ray bundles of :func:`cast_rays` (``group > 1``).

    Attributes:
        group: rays per bundle.
        axis: ``[G, 3]`` unit axis of each bundle's cone.
        angle: ``[G]`` half-angle of each bundle's cone, radians.
        all_axis: ``[3]`` unit axis of one cone around all the bundles.
        all_angle: half-angle of that cone, radians.
    """

    group: int
    axis: np.ndarray
    angle: np.ndarray
    all_axis: np.ndarray
    all_angle: float


def _bundle_cones(dirs: np.ndarray, group: int) -> _BundleCones:
    """The cones of the bundles of ``group`` consecutive rays of ``dirs [N, 3]``, and one around them all."""
    cone_axis, cone_cos = _group_cones(dirs, group)
    cone_angle = np.arccos(cone_cos)
    # One cone around all bundles rejects actors behind or beside the camera at once.
    all_axis = cone_axis.mean(axis=0)
    all_axis /= max(float(np.linalg.norm(all_axis)), 1e-12)
    all_angle = float((np.arccos(np.clip(cone_axis @ all_axis, -1.0, 1.0)) + cone_angle).max())
    return _BundleCones(group, cone_axis, cone_angle, all_axis, all_angle)


def _candidate_rays(rel: np.ndarray, radius: float, dirs: np.ndarray, cones: _BundleCones | None) -> np.ndarray:
    """Indices ``[M]`` of the rays ``dirs [N, 3]`` that may meet a bounding sphere of ``radius`` whose
    centre is ``rel [3]`` from the rays' origin (all of them when the origin is inside it)."""
    n = dirs.shape[0]
    dist = float(np.linalg.norm(rel))
    if dist > radius:
        half = float(np.arcsin(radius / dist))
        if cones is not None:
            group = cones.group
            if np.arccos(np.clip(cones.all_axis @ (rel / dist), -1.0, 1.0)) > cones.all_angle + half:
                return np.arange(0)
            ang = np.arccos(np.clip(cones.axis @ (rel / dist), -1.0, 1.0))
            groups = np.nonzero(ang <= cones.angle + half + 1e-6)[0]
            if groups.size == 0:
                return np.arange(0)
            cand = (groups[:, None] * group + np.arange(group)[None, :]).ravel()
        else:
            cand = np.arange(n)
        return cand[dirs[cand] @ (rel / dist).astype(np.float32) >= np.cos(half) - 1e-6]
    return np.arange(n)


def _ground_hits(origin: np.ndarray, dirs: np.ndarray) -> RayHits:
    """The hits of rays ``dirs [N, 3]`` (float32) from ``origin [3]`` on the ground plane z = 0 alone
    (the sky elsewhere), as the buffers the actors' hits then overwrite."""
    n = dirs.shape[0]
    t = np.full(n, np.inf, dtype=np.float32)
    actor = np.full(n, SKY_ID, dtype=np.int32)
    normal = np.zeros((n, 3), dtype=np.float32)
    albedo = np.zeros((n, 3), dtype=np.float32)
    emissive = np.zeros(n, dtype=bool)
    down = dirs[:, 2] < -1e-9
    t_ground = np.where(down, np.float32(-origin[2]) / np.where(down, dirs[:, 2], np.float32(-1.0)), np.inf)
    ground = np.isfinite(t_ground) & (t_ground > 0)
    t[ground] = t_ground[ground]
    actor[ground] = GROUND_ID
    normal[ground] = (0.0, 0.0, 1.0)
    return RayHits(t=t, actor=actor, normal=normal, albedo=albedo, emissive=emissive, alone_counts={})


def cast_rays(
    actors: list[PlacedActor],
    origin: np.ndarray,
    dirs: np.ndarray,
    group: int = 1,
    max_distance: float = np.inf,
) -> RayHits:
    """First hit of rays ``origin + t * dirs`` against the ground plane z = 0 and ``actors``.

    Args:
        actors: the world at one instant.
        origin: ``[3]`` world-frame ray origin.
        dirs: ``[N, 3]`` world-frame unit directions. When ``group > 1``, each run of
            ``group`` consecutive rays should be a compact bundle (an image tile):
            actors are culled per bundle before any per-ray test, which is where the
            speed comes from. ``N`` must then be a multiple of ``group``.
        max_distance: actors whose bounding sphere lies beyond this are ignored.
    """
    # float32 halves the memory traffic, which is what the ray caster is bound by;
    # at 100 m it still resolves 10 micrometres.
    dirs = dirs.astype(np.float32)
    origin = np.asarray(origin, dtype=np.float64)
    hits = _ground_hits(origin, dirs)
    t, actor, normal, albedo, emissive = hits.t, hits.actor, hits.normal, hits.albedo, hits.emissive
    cones = _bundle_cones(dirs, group) if group > 1 else None
    alone = hits.alone_counts
    for a in actors:
        alone[a.actor_id] = 0
        centre = a.world_from_object[:3, 3]
        rel = centre - origin
        if float(np.linalg.norm(rel)) - a.primitives.bounding_radius > max_distance:
            continue
        cand = _candidate_rays(rel, a.primitives.bounding_radius, dirs, cones)
        if cand.size == 0:
            continue
        R = a.world_from_object[:3, :3]
        o_obj = (R.T @ (origin - centre)).astype(np.float32)
        d_obj = dirs[cand] @ R.astype(np.float32)
        t_obj, n_obj, alb, emi = _intersect_primitives(a.primitives, o_obj, d_obj)
        hit = t_obj < _FAR
        alone[a.actor_id] = int(hit.sum())
        closer = hit & (t_obj < t[cand])
        idx = cand[closer]
        t[idx] = t_obj[closer]
        actor[idx] = a.actor_id
        normal[idx] = n_obj[closer] @ R.T
        albedo[idx] = alb[closer]
        emissive[idx] = emi[closer]
    return hits
