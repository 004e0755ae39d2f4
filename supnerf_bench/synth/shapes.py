"""Procedural actors of the synthetic world, built from boxes and wheel cylinders.

Every actor lives in the object (box) frame of :mod:`supnerf_bench.geometry`:
origin at the centre of its tight 3D box, x to the front, y to the left, z up.
Its primitives fill that box exactly (the box is the tight annotation box), so
the projected box and the rendered silhouette agree the way real annotations do.

A car is asymmetric front to back on purpose: the cabin sits behind the centre
(long bonnet, short boot), headlamps are light and tail lamps red. A shape that
looks the same from the front and the back would make yaw ambiguous by 180
degrees and rotation error would then measure the world, not the method.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# How far a car's lamps stand out of its body's front and rear faces (metres).
LAMP_DEPTH = 0.01

# COCO-style labels the simulated detector emits for each actor kind.
KIND_TO_COCO_LABEL = {"car": "car", "truck": "truck", "pedestrian": "person"}

CAR_PALETTE = np.array(
    [
        [0.85, 0.85, 0.86],  # white
        [0.08, 0.08, 0.09],  # black
        [0.55, 0.56, 0.58],  # silver
        [0.30, 0.31, 0.33],  # grey
        [0.62, 0.07, 0.06],  # red
        [0.08, 0.16, 0.45],  # blue
        [0.10, 0.30, 0.16],  # green
        [0.72, 0.60, 0.18],  # yellow
        [0.40, 0.22, 0.10],  # brown
        [0.20, 0.45, 0.65],  # light blue
    ]
)


@dataclass
class Primitives:
    """Geometry of one actor in its object frame.

    Attributes:
        box_min, box_max: ``[M, 3]`` corners of axis-aligned boxes.
        box_rgb: ``[M, 3]`` albedo in [0, 1].
        box_emissive: ``[M]`` bool; emissive parts (lamps) ignore the lighting.
        wheel_centre: ``[Q, 3]`` centres of cylinders whose axis is the object y axis.
        wheel_radius, wheel_half_width: ``[Q]``.
        wheel_rgb: ``[Q, 3]``.
    """

    box_min: np.ndarray
    box_max: np.ndarray
    box_rgb: np.ndarray
    box_emissive: np.ndarray
    wheel_centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    wheel_radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wheel_half_width: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wheel_rgb: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def bounding_radius(self) -> float:
        """Radius of a sphere about the origin that holds every primitive."""
        pts = np.concatenate([np.abs(self.box_min), np.abs(self.box_max)], axis=0)
        r = float(np.linalg.norm(pts, axis=1).max()) if len(pts) else 0.0
        if len(self.wheel_centre):
            wr = np.linalg.norm(np.abs(self.wheel_centre) + self.wheel_radius[:, None], axis=1)
            r = max(r, float(wr.max()))
        return r


class _Builder:
    def __init__(self) -> None:
        self.boxes: list[tuple[np.ndarray, np.ndarray, np.ndarray, bool]] = []
        self.wheels: list[tuple[np.ndarray, float, float, np.ndarray]] = []

    def box(self, lo, hi, rgb, emissive: bool = False) -> None:
        self.boxes.append((np.asarray(lo, float), np.asarray(hi, float), np.asarray(rgb, float), emissive))

    def wheel(self, centre, radius: float, half_width: float, rgb) -> None:
        self.wheels.append((np.asarray(centre, float), radius, half_width, np.asarray(rgb, float)))

    def build(self) -> Primitives:
        p = Primitives(
            box_min=np.array([b[0] for b in self.boxes]),
            box_max=np.array([b[1] for b in self.boxes]),
            box_rgb=np.array([b[2] for b in self.boxes]),
            box_emissive=np.array([b[3] for b in self.boxes], dtype=bool),
        )
        if self.wheels:
            p.wheel_centre = np.array([w[0] for w in self.wheels])
            p.wheel_radius = np.array([w[1] for w in self.wheels])
            p.wheel_half_width = np.array([w[2] for w in self.wheels])
            p.wheel_rgb = np.array([w[3] for w in self.wheels])
        return p


def sample_car_size(rng: np.random.Generator) -> np.ndarray:
    """``[3]`` wlh of a car, spread like nuScenes cars (mean about 1.9 x 4.6 x 1.7 m)."""
    length = float(np.clip(rng.normal(4.6, 0.35), 3.6, 5.4))
    width = float(np.clip(rng.normal(1.92, 0.12), 1.6, 2.2))
    height = float(np.clip(rng.normal(1.70, 0.15), 1.4, 2.1))
    return np.array([width, length, height])


def build_car(wlh: np.ndarray, rng: np.random.Generator) -> Primitives:
    """A car whose primitives fill the tight box ``wlh`` exactly."""
    w, l, h = wlh
    hw, hl, hh = w / 2, l / 2, h / 2
    body_rgb = CAR_PALETTE[rng.integers(len(CAR_PALETTE))] * rng.uniform(0.85, 1.1)
    body_rgb = np.clip(body_rgb, 0, 1)
    two_tone = rng.random() < 0.3
    roof_rgb = CAR_PALETTE[rng.integers(len(CAR_PALETTE))] if two_tone else body_rgb
    glass_rgb = np.array([0.10, 0.13, 0.17])
    tyre_rgb = np.array([0.05, 0.05, 0.05])
    bumper_rgb = body_rgb * 0.6

    wheel_r = float(np.clip(0.19 * h + rng.normal(0, 0.01), 0.28, 0.40))
    clearance = 0.55 * wheel_r
    body_top = -hh + rng.uniform(0.50, 0.56) * h
    # Cabin set behind the centre: a long bonnet in front, a short boot behind.
    cabin_len = rng.uniform(0.46, 0.54) * l
    cabin_rear = -hl + rng.uniform(0.10, 0.16) * l
    cabin_front = cabin_rear + cabin_len
    roof_t = 0.06

    b = _Builder()
    # The body stops LAMP_DEPTH short of the box's front and rear faces, so that the lamps and the grille
    # stand out of it. Why: a ray meeting two faces at the same depth takes the first box, and worlds of
    # WORLD_VERSION 1 drew the body out to the faces, so no lamp or grille ever showed and a car seen from
    # the front looked as from the back (docs/models-and-training.md, "The lamps").
    b.box([-hl + LAMP_DEPTH, -hw, -hh + clearance], [hl - LAMP_DEPTH, hw, body_top], body_rgb)
    # Bumpers reach lower than the body, so the box bottom is touched at both ends.
    b.box([hl - 0.25, -hw + 0.05, -hh + 0.45 * clearance], [hl, hw - 0.05, -hh + clearance], bumper_rgb)
    b.box([-hl, -hw + 0.05, -hh + 0.45 * clearance], [-hl + 0.25, hw - 0.05, -hh + clearance], bumper_rgb)
    b.box([cabin_rear, -hw + 0.06, body_top], [cabin_front, hw - 0.06, hh - roof_t], glass_rgb)
    b.box([cabin_rear + 0.05, -hw + 0.08, hh - roof_t], [cabin_front - 0.05, hw - 0.08, hh], roof_rgb)
    # Pillars break the glass so that the side view has texture.
    pillar_x = cabin_rear + cabin_len * rng.uniform(0.42, 0.55)
    b.box([pillar_x - 0.05, -hw + 0.055, body_top], [pillar_x + 0.05, hw - 0.055, hh - roof_t], roof_rgb)
    # Lamps stand LAMP_DEPTH out of the body's front and rear faces, to the tight box's.
    lamp_z0, lamp_z1 = body_top - 0.22, body_top - 0.08
    head_rgb = np.array([1.0, 0.97, 0.85])
    tail_rgb = np.array([0.9, 0.05, 0.03])
    for side in (-1.0, 1.0):
        y0, y1 = sorted([side * (hw - 0.12), side * (hw - 0.42)])
        b.box([hl - LAMP_DEPTH, y0, lamp_z0], [hl, y1, lamp_z1], head_rgb, emissive=True)
        b.box([-hl, y0, lamp_z0], [-hl + LAMP_DEPTH, y1, lamp_z1], tail_rgb, emissive=True)
    # Grille in the middle of the front face, half as proud as the lamps.
    b.box([hl - LAMP_DEPTH, -0.35 * hw, lamp_z0 - 0.08], [hl - LAMP_DEPTH / 2, 0.35 * hw, lamp_z1], body_rgb * 0.3)
    axle = hl - max(0.65, 0.17 * l)
    for x in (axle, -hl + max(0.62, 0.16 * l)):
        for side in (-1.0, 1.0):
            b.wheel([x, side * (hw - 0.14), -hh + wheel_r], wheel_r, 0.12, tyre_rgb)
    return b.build()


def build_truck(wlh: np.ndarray, rng: np.random.Generator) -> Primitives:
    """A box truck: cab in front, a tall cargo box behind."""
    w, l, h = wlh
    hw, hl, hh = w / 2, l / 2, h / 2
    cab_len = 1.9
    wheel_r = 0.48
    clearance = 0.6
    b = _Builder()
    cargo_rgb = np.array([0.9, 0.9, 0.88]) * rng.uniform(0.7, 1.0)
    cab_rgb = CAR_PALETTE[rng.integers(len(CAR_PALETTE))]
    b.box([-hl, -hw, -hh + clearance], [hl - cab_len, hw, hh], cargo_rgb)
    b.box([hl - cab_len, -hw + 0.05, -hh + clearance], [hl, hw - 0.05, hh - 0.9], cab_rgb)
    b.box([hl - cab_len + 0.3, -hw + 0.1, hh - 0.9], [hl - 0.4, hw - 0.1, hh - 0.5], [0.1, 0.13, 0.17])
    for x in (hl - 1.0, -hl + 1.2):
        for side in (-1.0, 1.0):
            b.wheel([x, side * (hw - 0.2), -hh + wheel_r], wheel_r, 0.18, [0.05, 0.05, 0.05])
    return b.build()


def build_pedestrian(wlh: np.ndarray, rng: np.random.Generator) -> Primitives:
    """Legs, torso and head as boxes."""
    w, l, h = wlh
    hw, hl, hh = w / 2, l / 2, h / 2
    shirt = rng.uniform(0.1, 0.9, size=3)
    trousers = rng.uniform(0.05, 0.4, size=3)
    skin = np.array([0.75, 0.58, 0.45]) * rng.uniform(0.5, 1.1)
    b = _Builder()
    b.box([-hl * 0.6, -hw * 0.7, -hh], [hl * 0.6, hw * 0.7, -hh + 0.45 * h], trousers)
    b.box([-hl, -hw, -hh + 0.45 * h], [hl, hw, hh - 0.15 * h], shirt)
    b.box([-hl * 0.5, -hw * 0.45, hh - 0.15 * h], [hl * 0.5, hw * 0.45, hh], np.clip(skin, 0, 1))
    return b.build()


def build_block(wlh: np.ndarray, rgb: np.ndarray) -> Primitives:
    """A single box (building, pole, bin): clutter with no label."""
    w, l, h = wlh
    b = _Builder()
    b.box([-l / 2, -w / 2, -h / 2], [l / 2, w / 2, h / 2], rgb)
    return b.build()


def build_tree(wlh: np.ndarray, rng: np.random.Generator) -> Primitives:
    """A trunk and a crown."""
    w, l, h = wlh
    b = _Builder()
    b.box([-0.15, -0.15, -h / 2], [0.15, 0.15, h / 2 - 0.55 * h], [0.30, 0.20, 0.10])
    crown = np.array([0.12, 0.35, 0.10]) * rng.uniform(0.7, 1.2)
    b.box([-l / 2, -w / 2, h / 2 - 0.6 * h], [l / 2, w / 2, h / 2], np.clip(crown, 0, 1))
    return b.build()
