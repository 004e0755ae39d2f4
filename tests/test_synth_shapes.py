"""Known answers of the synthetic world's car: rays straight at its faces see the lamps and the grille
(front light, back red), and its primitives still fill the tight box exactly."""

from __future__ import annotations

import numpy as np
import pytest

from supnerf_bench.synth.raycast import _intersect_primitives
from supnerf_bench.synth.shapes import LAMP_DEPTH, build_car

WLH = np.array([1.9, 4.6, 1.7])


def _cast(prim, origin, direction):
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)[None]
    t, _normal, albedo, emissive = _intersect_primitives(prim, o, d)
    return float(t[0]), albedo[0], bool(emissive[0])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_ray_at_each_lamp_sees_it_at_the_box_face(seed: int) -> None:
    prim = build_car(WLH, np.random.default_rng(seed))
    hl = WLH[1] / 2
    lamps = np.nonzero(prim.box_emissive)[0]
    assert len(lamps) == 4
    for k in lamps:
        centre = (prim.box_min[k] + prim.box_max[k]) / 2
        front = centre[0] > 0
        # From 10 m out along the box's x axis, straight at the lamp's centre.
        sign = 1.0 if front else -1.0
        t, albedo, emissive = _cast(prim, [sign * 10.0, centre[1], centre[2]], [-sign, 0.0, 0.0])
        assert t == pytest.approx(10.0 - hl, abs=1e-9)
        assert emissive
        if front:  # headlamps light, tail lamps red
            assert albedo.min() > 0.8
        else:
            assert albedo[0] > 0.8 and albedo[1] < 0.1 and albedo[2] < 0.1


def test_the_grille_shows_in_front_and_the_body_face_lies_behind_the_lamps() -> None:
    prim = build_car(WLH, np.random.default_rng(0))
    hl = WLH[1] / 2
    lamp = np.nonzero(prim.box_emissive)[0][0]
    z = (prim.box_min[lamp, 2] + prim.box_max[lamp, 2]) / 2
    body_rgb = prim.box_rgb[0]
    t, albedo, emissive = _cast(prim, [10.0, 0.0, z], [-1.0, 0.0, 0.0])
    assert t == pytest.approx(10.0 - (hl - LAMP_DEPTH / 2), abs=1e-9) and not emissive
    np.testing.assert_allclose(albedo, body_rgb * 0.3)
    # From behind, between the tail lamps: the body's rear face, LAMP_DEPTH inside the box.
    t, albedo, _ = _cast(prim, [-10.0, 0.0, z], [1.0, 0.0, 0.0])
    assert t == pytest.approx(10.0 - (hl - LAMP_DEPTH), abs=1e-9)
    np.testing.assert_allclose(albedo, body_rgb)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_car_still_fills_its_tight_box(seed: int) -> None:
    prim = build_car(WLH, np.random.default_rng(seed))
    lo = np.minimum(prim.box_min.min(0), (prim.wheel_centre - prim.wheel_radius[:, None]).min(0))
    hi = np.maximum(prim.box_max.max(0), (prim.wheel_centre + prim.wheel_radius[:, None]).max(0))
    half = np.array([WLH[1], WLH[0], WLH[2]]) / 2  # box x (length), y (width), z (height)
    np.testing.assert_allclose(hi[[0, 2]], half[[0, 2]], atol=1e-12)
    np.testing.assert_allclose(lo[[0, 2]], -half[[0, 2]], atol=1e-12)
    np.testing.assert_allclose(np.abs(prim.box_min[:, 1]).max(), half[1], atol=1e-12)
