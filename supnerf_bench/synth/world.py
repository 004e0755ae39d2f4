"""Procedural street scenes: a road, parked and moving cars, clutter, an ego vehicle.

A scene is laid out in a *road frame* (s along the road, l to its left, z up)
and placed in the world by a heading and an offset, so ego poses look like the
global poses of a real log. Everything about a scene follows from its seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from supnerf_bench.geometry import make_transform, rotation_about_z
from supnerf_bench.synth.raycast import PlacedActor
from supnerf_bench.synth.shapes import (
    Primitives,
    build_block,
    build_car,
    build_pedestrian,
    build_tree,
    build_truck,
    sample_car_size,
)

LANE_CENTRE = 1.75  # metres from the road centre line
PARKING_L = 5.1  # centre of the parking strip
ROAD_HALF_WIDTH = 6.5
SIDEWALK_OUTER = 9.0
LABELLED_KINDS = ("car", "truck", "pedestrian")
# Annotation boxes are the actor's tight box grown by this much on every side (metres), as
# real annotators leave a little slack. Without it the actor's surfaces lie exactly on the
# box faces, so whether a lidar return on them counts as "in the box" is decided by float
# rounding (float32 files against float64 readers). 4 cm keeps every return on the actor
# centimetres inside the box even after KITTI rounds its label fields to 0.01 (a 0.005 rad
# yaw error moves a car's corner by about 1.2 cm).
ANNOTATION_MARGIN = 0.04


@dataclass
class Actor:
    """Something in the scene, moving at constant velocity along its heading.

    ``start_xy`` and ``yaw`` are world-frame; ``wlh`` is its tight box (the geometry);
    :attr:`label_wlh` the annotation box around it, with the same centre.
    """

    actor_id: int
    kind: str
    wlh: np.ndarray
    primitives: Primitives
    start_xy: np.ndarray
    yaw: float
    speed: float = 0.0

    def world_from_object(self, t: float) -> np.ndarray:
        heading = np.array([np.cos(self.yaw), np.sin(self.yaw)])
        xy = self.start_xy + self.speed * t * heading
        return make_transform(rotation_about_z(self.yaw), [xy[0], xy[1], self.wlh[2] / 2.0])

    @property
    def label_wlh(self) -> np.ndarray:
        """``[3]`` size of the annotation box: the tight box plus :data:`ANNOTATION_MARGIN` per side.

        The box keeps the centre of :meth:`world_from_object`, so its bottom face lies the
        margin below the ground and ground returns are inside it by that much, never on it.
        """
        return self.wlh + 2.0 * ANNOTATION_MARGIN

    def velocity(self) -> np.ndarray:
        return self.speed * np.array([np.cos(self.yaw), np.sin(self.yaw), 0.0])


@dataclass
class Scene:
    """One drive: the actors, the lighting, and the ego trajectory."""

    index: int
    seed: int
    night: bool
    heading: float
    offset: np.ndarray  # [2] world position of the road frame origin
    ego_speed: float
    ego_l: float
    sun_dir: np.ndarray  # [3] unit vector towards the light
    ground_texture: np.ndarray  # [T, T] float32 noise in [-1, 1]
    actors: list[Actor] = field(default_factory=list)

    def road_to_world(self, s: np.ndarray, l: np.ndarray) -> np.ndarray:
        c, si = np.cos(self.heading), np.sin(self.heading)
        return np.stack([self.offset[0] + c * s - si * l, self.offset[1] + si * s + c * l], axis=-1)

    def world_to_road(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, si = np.cos(self.heading), np.sin(self.heading)
        dx = xy[..., 0] - self.offset[0]
        dy = xy[..., 1] - self.offset[1]
        return c * dx + si * dy, -si * dx + c * dy

    def world_from_ego(self, t: float) -> np.ndarray:
        """``[4, 4]`` ego pose at time ``t`` seconds; the ego frame is at ground level."""
        s = self.ego_speed * t
        # A gentle lateral sway gives the ego a slowly varying yaw, as real drives have.
        omega, phase = 2 * np.pi / 60.0, float(self.seed % 7)
        l = self.ego_l + 0.3 * np.sin(omega * s + phase)
        dl_ds = 0.3 * omega * np.cos(omega * s + phase)
        xy = self.road_to_world(np.array(s), np.array(l))
        yaw = self.heading + float(np.arctan(dl_ds))
        return make_transform(rotation_about_z(yaw), [float(xy[0]), float(xy[1]), 0.0])

    def placed(self, t: float) -> list[PlacedActor]:
        return [PlacedActor(a.actor_id, a.primitives, a.world_from_object(t)) for a in self.actors]

    def ground_albedo(self, xy: np.ndarray) -> np.ndarray:
        """``[N, 3]`` ground colour at world points ``[N, 2]``: asphalt, markings, sidewalk, verge."""
        s, l = self.world_to_road(xy)
        tex = self.ground_texture
        size = tex.shape[0]
        noise = tex[(np.floor(s * 4).astype(np.int64) % size), (np.floor(l * 4).astype(np.int64) % size)]
        fine = tex[(np.floor(s * 23).astype(np.int64) % size), (np.floor(l * 29).astype(np.int64) % size)]
        al = np.abs(l)
        rgb = np.empty((len(s), 3))
        asphalt = al <= ROAD_HALF_WIDTH
        rgb[:] = np.array([0.30, 0.36, 0.20])  # verge
        rgb[asphalt] = 0.26
        side = (al > ROAD_HALF_WIDTH) & (al <= SIDEWALK_OUTER)
        slab_joint = (np.abs(np.mod(s, 1.5) - 0.75) > 0.72) | (np.abs(al - 7.75) > 1.2)
        rgb[side] = np.array([0.58, 0.57, 0.55])
        rgb[side & slab_joint] = 0.42
        kerb = (al > ROAD_HALF_WIDTH) & (al < ROAD_HALF_WIDTH + 0.2)
        rgb[kerb] = 0.72
        centre_dash = (al < 0.08) & (np.mod(s, 6.0) < 3.0)
        edge = np.abs(al - 3.55) < 0.07
        rgb[centre_dash | edge] = np.array([0.85, 0.85, 0.80])
        rgb *= (1.0 + 0.12 * noise + 0.06 * fine)[:, None]
        return np.clip(rgb, 0.0, 1.0)


def _ground_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    noise = rng.standard_normal((size, size))
    # Smooth by averaging shifted copies: cheap value noise that tiles.
    acc = np.zeros_like(noise)
    for dx in range(-2, 3):
        for dy in range(-2, 3):
            acc += np.roll(np.roll(noise, dx, axis=0), dy, axis=1)
    acc /= np.abs(acc).max()
    return acc.astype(np.float32)


@dataclass
class _Layout:
    """A scene being filled with actors: its random stream, the stretch of road ``[s_min, s_max)``
    the ego sees (road-frame metres) and the id the next actor gets."""

    scene: Scene
    rng: np.random.Generator
    s_min: float
    s_max: float
    next_id: int = 0

    def add(self, kind: str, wlh, prim, s: float, l: float, yaw_road: float, speed_: float = 0.0) -> None:
        """Place one actor at road coordinates ``(s, l)``, heading ``yaw_road`` from the road's."""
        scene = self.scene
        xy = scene.road_to_world(np.array(s), np.array(l))
        scene.actors.append(
            Actor(
                actor_id=self.next_id,
                kind=kind,
                wlh=np.asarray(wlh, dtype=np.float64),
                primitives=prim,
                start_xy=np.asarray(xy, dtype=np.float64),
                yaw=float(np.mod(scene.heading + yaw_road + np.pi, 2 * np.pi) - np.pi),
                speed=speed_,
            )
        )
        self.next_id += 1

    def car_or_truck(self, truck_p: float) -> tuple[str, np.ndarray, Primitives]:
        """A truck with probability ``truck_p``, else a car: ``(kind, wlh [3], primitives)``."""
        rng = self.rng
        if rng.random() < truck_p:
            wlh = np.array([rng.uniform(2.3, 2.6), rng.uniform(6.5, 8.5), rng.uniform(2.8, 3.4)])
            return "truck", wlh, build_truck(wlh, rng)
        wlh = sample_car_size(rng)
        return "car", wlh, build_car(wlh, rng)


def generate_scene(
    seed: int,
    index: int,
    duration_s: float,
    night: bool = False,
    ego_speed: float | None = None,
) -> Scene:
    """Lay out one scene deterministically from ``(seed, index)``.

    Args:
        seed: world seed.
        index: scene index within the dataset (distinct scenes share no randomness).
        duration_s: how long the ego drives; actors are placed along the stretch it sees.
        night: a dark scene (low ambient light, lamps still bright).
    """
    rng = np.random.default_rng([seed, index, 1009])
    speed = float(ego_speed if ego_speed is not None else rng.uniform(3.0, 6.5))
    sun_el = rng.uniform(np.radians(25), np.radians(60)) if not night else np.radians(70)
    sun_az = rng.uniform(-np.pi, np.pi)
    sun = np.array([np.cos(sun_el) * np.cos(sun_az), np.cos(sun_el) * np.sin(sun_az), np.sin(sun_el)])
    scene = Scene(
        index=index,
        seed=seed,
        night=night,
        heading=float(rng.uniform(-np.pi, np.pi)),
        offset=np.array([rng.uniform(300, 2000), rng.uniform(300, 2000)]),
        ego_speed=speed,
        ego_l=-LANE_CENTRE,
        sun_dir=sun,
        ground_texture=_ground_texture(rng),
    )
    # The order of these steps is the order of the draws from ``rng``: changing it changes every scene.
    layout = _Layout(scene, rng, -45.0, speed * duration_s + 60.0)
    _add_parked_cars(layout)
    _add_lot_cars(layout)
    _add_traffic(layout, speed)
    _add_pedestrians(layout)
    _add_clutter(layout)
    return scene


def _add_parked_cars(layout: _Layout) -> None:
    """Parking strips on both sides: rows of cars that occlude each other."""
    rng, add, s_min, s_max = layout.rng, layout.add, layout.s_min, layout.s_max
    for side in (-1.0, 1.0):
        s = s_min + rng.uniform(0, 6)
        while s < s_max:
            if rng.random() < 0.22:
                s += rng.uniform(4, 9)
                continue
            kind, wlh, prim = layout.car_or_truck(0.06)
            length = wlh[1]
            yaw = (0.0 if rng.random() < 0.7 else np.pi) + rng.normal(0, 0.06)
            add(kind, wlh, prim, s + length / 2, side * (PARKING_L + rng.normal(0, 0.15)), yaw)
            s += length + rng.uniform(0.9, 4.0)


def _add_lot_cars(layout: _Layout) -> None:
    """Open lots behind the sidewalk: cars at any yaw, for orientation diversity."""
    rng, add, s_min, s_max = layout.rng, layout.add, layout.s_min, layout.s_max
    for side in (-1.0, 1.0):
        for s in np.arange(s_min, s_max, 6.2):
            for l_abs in (12.5, 18.5):
                if rng.random() < 0.45:
                    wlh = sample_car_size(rng)
                    add(
                        "car",
                        wlh,
                        build_car(wlh, rng),
                        s + rng.normal(0, 0.5),
                        side * (l_abs + rng.normal(0, 0.4)),
                        rng.uniform(-np.pi, np.pi),
                    )


def _add_traffic(layout: _Layout, speed: float) -> None:
    """Moving traffic around the ego (driving at ``speed`` m/s): one speed per lane so cars in a
    lane never collide."""
    rng, add, s_min, s_max = layout.rng, layout.add, layout.s_min, layout.s_max
    lane_speeds = {-LANE_CENTRE: speed + rng.uniform(0.5, 2.0), LANE_CENTRE: -rng.uniform(5.0, 9.0)}
    for l, v in lane_speeds.items():
        s = s_min + rng.uniform(0, 10)
        while s < s_max + 40:
            # Keep the ego's own lane clear around the ego's start position.
            if l < 0 and -10 < s < 18:
                s += 18
                continue
            kind, wlh, prim = layout.car_or_truck(0.08)
            yaw = 0.0 if v > 0 else np.pi
            add(kind, wlh, prim, s, l + rng.normal(0, 0.1), yaw, abs(v))
            s += wlh[1] + rng.uniform(10, 28)


def _add_pedestrians(layout: _Layout) -> None:
    """Pedestrians standing on the sidewalks."""
    rng, add, s_min, s_max = layout.rng, layout.add, layout.s_min, layout.s_max
    for _ in range(int(rng.integers(4, 10))):
        wlh = np.array([rng.uniform(0.5, 0.7), rng.uniform(0.4, 0.6), rng.uniform(1.55, 1.9)])
        add(
            "pedestrian",
            wlh,
            build_pedestrian(wlh, rng),
            rng.uniform(s_min, s_max),
            rng.choice([-1, 1]) * rng.uniform(7.0, 8.6),
            rng.uniform(-np.pi, np.pi),
            0.0,
        )


def _add_clutter(layout: _Layout) -> None:
    """Clutter: poles, trees, bins at the kerb; buildings behind the lots."""
    rng, add, s_min, s_max = layout.rng, layout.add, layout.s_min, layout.s_max
    for side in (-1.0, 1.0):
        for s in np.arange(s_min, s_max, 17.0):
            add(
                "pole",
                [0.18, 0.18, 6.0],
                build_block(np.array([0.18, 0.18, 6.0]), np.array([0.35, 0.35, 0.38])),
                s + rng.uniform(-3, 3),
                side * 6.9,
                0.0,
            )
        for s in np.arange(s_min, s_max, 11.0):
            if rng.random() < 0.6:
                h = rng.uniform(3.5, 6.5)
                wlh = np.array([rng.uniform(2.0, 3.2), rng.uniform(2.0, 3.2), h])
                add("tree", wlh, build_tree(wlh, rng), s + rng.uniform(-2, 2), side * rng.uniform(8.0, 8.8), 0.0)
        s = s_min - 10
        while s < s_max + 20:
            length = rng.uniform(8, 22)
            h = rng.uniform(5, 16)
            rgb = rng.uniform(0.3, 0.75) * np.array([1.0, rng.uniform(0.85, 1.0), rng.uniform(0.7, 1.0)])
            wlh = np.array([rng.uniform(8, 14), length, h])
            add("building", wlh, build_block(wlh, rgb), s + length / 2, side * (24 + wlh[0] / 2), 0.0)
            s += length + rng.uniform(0.5, 6)
