"""The vectorised camera boxes of nuScenes curation against hand-computed answers and the devkit.

``camera_boxes`` must give the devkit's ``get_sample_data(..., BoxVisibility.ANY, selected_anntokens)``
boxes and ``box_in_image(..., BoxVisibility.ALL)`` flags, bit for bit (the object table is byte-identical).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from supnerf_bench.curation import nuscenes_boxes as nb
from supnerf_bench.datasets.nuscenes import import_devkit, open_nuscenes

# Ego at (100, 200, 0) turned 90 degrees left (ego x = global +y, ego y = global -x); the camera
# 1 m ahead and 1.5 m up, looking along ego x (camera z = ego x, camera x = -ego y, camera y = -ego z).
# So a global offset (dx, dy, dz) from the camera at (100, 201, 1.5) is (dx, -dz, dy) in the camera.
S = math.sqrt(0.5)
POSE = {"token": "ep", "translation": [100.0, 200.0, 0.0], "rotation": [S, 0.0, 0.0, S]}
CS = {
    "token": "cs",
    "sensor_token": "cam",
    "translation": [1.0, 0.0, 1.5],
    "rotation": [0.5, -0.5, 0.5, -0.5],
    "camera_intrinsic": [[1000.0, 0.0, 800.0], [0.0, 1000.0, 450.0], [0.0, 0.0, 1.0]],
}
SD = {
    "token": "sd",
    "calibrated_sensor_token": "cs",
    "ego_pose_token": "ep",
    "width": 1600,
    "height": 900,
    "filename": "samples/CAM_FRONT/x.jpg",
    "channel": "CAM_FRONT",
}
K = np.array(CS["camera_intrinsic"])
HW = (900, 1600)
WLH = [2.0, 4.0, 1.5]


def _global(cam_xyz) -> list[float]:
    """Global centre of a camera-frame point of the pose above."""
    x, y, z = cam_xyz
    return [100.0 + x, 201.0 + z, 1.5 - y]


class _World:
    """The tables ``camera_boxes`` reads, with the devkit's own ``get_box``/``get_sample_data`` on them."""

    def __init__(self, anns: list[dict], pose=POSE, cs=CS, sd=SD, modality="camera"):
        self.tables = {
            "ego_pose": {pose["token"]: pose},
            "calibrated_sensor": {cs["token"]: cs},
            "sensor": {"cam": {"token": "cam", "modality": modality, "channel": "CAM_FRONT"}},
            "sample_data": {sd["token"]: sd},
            "sample_annotation": {a["token"]: a for a in anns},
        }

    def get(self, table: str, token: str) -> dict:
        return self.tables[table][token]

    def get_sample_data_path(self, token: str) -> str:
        return str(Path("/nonexistent") / self.get("sample_data", token)["filename"])

    def get_box(self, token: str):
        import_devkit()
        from nuscenes.nuscenes import NuScenes

        return NuScenes.get_box(self, token)

    def get_sample_data(self, token: str, **kwargs):
        import_devkit()
        from nuscenes.nuscenes import NuScenes

        return NuScenes.get_sample_data(self, token, **kwargs)


def _ann(token: str, center, rotation=(1.0, 0.0, 0.0, 0.0), wlh=WLH) -> dict:
    return {
        "token": token,
        "translation": [float(c) for c in center],
        "rotation": list(rotation),
        "size": list(wlh),
        "category_name": "vehicle.car",
    }


def _both(world: _World, tokens: list[str], sd=SD, hw=HW) -> tuple[nb.CameraBoxes, nb.CameraBoxes]:
    arrays = nb.annotation_arrays(world, tokens)
    return nb.camera_boxes(world, sd, arrays, K, hw), nb.devkit_camera_boxes(world, sd, tokens, K, hw)


def _assert_same(a: nb.CameraBoxes, b: nb.CameraBoxes) -> None:
    assert a.tokens == b.tokens
    for field in ("R_o2c", "T_o2c", "wlh", "fully_in_image"):
        x, y = getattr(a, field), getattr(b, field)
        assert (x.dtype, x.shape) == (y.dtype, y.shape), field
        assert x.tobytes() == y.tobytes(), field


# ---------------------------------------------------------------------------------------------
# Known answers.


def test_a_box_at_a_hand_computed_pose_projects_to_its_hand_computed_corners():
    ann = _ann("a", _global((0.5, 0.2, 10.0)))
    center, R, _ = nb.boxes_in_camera(np.array([ann["translation"]]), np.array([ann["rotation"]]), POSE, CS)
    np.testing.assert_allclose(center[0], [0.5, 0.2, 10.0], atol=1e-12)
    # Box x (length) = camera x, box y (width) = camera z, box z (height) = camera -y.
    np.testing.assert_allclose(R[0], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    corners = nb.box_corners(center, R, np.array([WLH]))
    expected_xyz = [
        (2.5, -0.55, 11),
        (2.5, -0.55, 9),
        (2.5, 0.95, 9),
        (2.5, 0.95, 11),
        (-1.5, -0.55, 11),
        (-1.5, -0.55, 9),
        (-1.5, 0.95, 9),
        (-1.5, 0.95, 11),
    ]
    np.testing.assert_allclose(corners[0].T, expected_xyz, atol=1e-12)
    uv, w = nb.project_corners(corners, K)
    expected_uv = [
        (800 + 2500 / 11, 450 - 550 / 11),
        (800 + 2500 / 9, 450 - 550 / 9),
        (800 + 2500 / 9, 450 + 950 / 9),
        (800 + 2500 / 11, 450 + 950 / 11),
        (800 - 1500 / 11, 450 - 550 / 11),
        (800 - 1500 / 9, 450 - 550 / 9),
        (800 - 1500 / 9, 450 + 950 / 9),
        (800 - 1500 / 11, 450 + 950 / 11),
    ]
    np.testing.assert_allclose(uv[0].T, expected_uv, atol=1e-9)
    np.testing.assert_allclose(w[0], [11, 9, 9, 11, 11, 9, 9, 11], atol=1e-12)
    # Inside the image: kept (ANY) and fully in the image (ALL), as the devkit says.
    kept, devkit = _both(_World([ann]), ["a"])
    _assert_same(kept, devkit)
    assert kept.tokens == ["a"] and kept.fully_in_image.tolist() == [True]
    np.testing.assert_allclose(kept.T_o2c[0], [0.5, 0.2, 10.0], atol=1e-12)


@pytest.mark.parametrize(
    "name, cam_center, any_, all_",
    [
        # Corners at camera x = 10 (u = 800 + 10000/9 > 1600) and x = 6 (u = 800 + 6000/11 inside).
        ("straddles the right edge", (8.0, 0.2, 10.0), True, False),
        ("behind the camera", (0.5, 0.2, -10.0), False, False),
        # Corner 0 at (0.5, -0.55, 1.95) is in the image, but the far side is at z = -0.05: the
        # devkit's depth test (every corner 0.1 m in front) refuses the box.
        ("across the camera plane", (-1.5, 0.2, 0.95), False, False),
        ("far left, in front", (-40.0, 0.2, 10.0), False, False),
    ],
)
def test_visibility_rules_of_box_in_image(name, cam_center, any_, all_):
    ann = _ann("a", _global(cam_center))
    center, R, scale = nb.boxes_in_camera(np.array([ann["translation"]]), np.array([ann["rotation"]]), POSE, CS)
    corners = nb.box_corners(center, R, np.array([WLH]))
    for level, want in (("any", any_), ("all", all_)):
        sure_true, sure_false = nb.box_visibility(corners, K, (1600, 900), scale + 7.5, level)
        assert (bool(sure_true[0]), bool(sure_false[0])) == (want, not want), (name, level)
    kept, devkit = _both(_World([ann]), ["a"])
    _assert_same(kept, devkit)
    assert kept.tokens == (["a"] if any_ else [])
    assert kept.fully_in_image.tolist() == ([all_] if any_ else [])


def test_a_corner_on_a_threshold_is_left_to_the_devkit():
    # An identity camera (the global frame): box A's near corners at z = 1 exactly (the devkit's
    # visible rule is z > 1), its far ones surely visible: ANY surely, ALL on a threshold. Box B:
    # its only candidates at z = 1 exactly, the others at z = 0.5: ANY on a threshold, ALL surely not.
    K0 = [[100.0, 0.0, 50.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]]
    centers, wlh = np.array([[0.0, 0.0, 1.5], [0.0, 0.0, 0.75]]), np.array([[1.0, 1.0, 1.0], [0.5, 0.5, 0.5]])
    corners = nb.box_corners(centers, np.repeat(np.eye(3)[None], 2, axis=0), wlh)
    assert corners[:, 2].min(axis=1).tolist() == [1.0, 0.5]
    any_true, any_false = nb.box_visibility(corners, np.array(K0), (100, 100), np.full(2, 3.0), "any")
    all_true, all_false = nb.box_visibility(corners, np.array(K0), (100, 100), np.full(2, 3.0), "all")
    assert (any_true.tolist(), any_false.tolist()) == ([True, False], [False, False])
    assert (all_true.tolist(), all_false.tolist()) == ([False, False], [False, True])
    # The devkit then decides: A kept, not fully in the image; B not kept.
    pose = {"token": "ep", "translation": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]}
    cs = {**CS, "translation": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0], "camera_intrinsic": K0}
    sd = {**SD, "width": 100, "height": 100}
    world = _World([_ann("A", centers[0], wlh=wlh[0]), _ann("B", centers[1], wlh=wlh[1])], pose, cs, sd)
    arrays = nb.annotation_arrays(world, ["A", "B"])
    kept = nb.camera_boxes(world, sd, arrays, np.array(K0), (100, 100))
    _assert_same(kept, nb.devkit_camera_boxes(world, sd, ["A", "B"], np.array(K0), (100, 100)))
    assert kept.tokens == ["A"] and kept.fully_in_image.tolist() == [False]
    # NaN (a zero quaternion's rotation) is never sure either.
    nan = np.full((1, 3, 8), np.nan)
    sure_true, sure_false = nb.box_visibility(nan, np.array(K0), (100, 100), np.ones(1), "any")
    assert not sure_true[0] and not sure_false[0]


# ---------------------------------------------------------------------------------------------
# Equality with the devkit.


def _random_anns(n: int, seed: int) -> list[dict]:
    """Boxes all around the camera and many near the image's edges and the depth thresholds."""
    rng = np.random.default_rng(seed)
    cam = np.column_stack([rng.uniform(-25, 25, n), rng.uniform(-5, 5, n), rng.uniform(-5, 30, n)])
    q = rng.normal(size=(n, 4)) * rng.choice([1.0, 0.9, 1.1], size=(n, 1))  # not all unit
    wlh = rng.uniform(0.3, 6.0, size=(n, 3))
    # A third small and close, their corners about the depth tests' 0.1 m and 1 m.
    near = slice(0, n // 3)
    cam[near] = np.column_stack([rng.uniform(-1, 1, n // 3), rng.uniform(-0.5, 0.5, n // 3), rng.uniform(0, 2, n // 3)])
    wlh[near] = rng.uniform(0.05, 2.5, size=(n // 3, 3))
    return [_ann(f"t{i:05d}", _global(cam[i]), q[i].tolist(), wlh[i].tolist()) for i in range(n)]


@pytest.mark.parametrize("tol", [nb.TOL, 0.0, 1e3])
def test_random_boxes_give_the_devkits_boxes_bit_for_bit(tol, monkeypatch):
    # TOL 0: the vectorised decisions alone; 1e3: every box decided by the devkit's box_in_image.
    monkeypatch.setattr(nb, "TOL", tol)
    anns = _random_anns(1500, seed=3)
    kept, devkit = _both(_World(anns), [a["token"] for a in anns])
    _assert_same(kept, devkit)
    assert 50 < len(kept.tokens) < 1400 and 0 < kept.fully_in_image.sum() < len(kept.tokens)


def test_records_the_vectorised_route_leaves_to_the_devkit():
    good = _ann("a", _global((0.5, 0.2, 10.0)))
    odd = {**_ann("b", _global((1.0, 0.0, 12.0))), "rotation": [1, 0, 0, 0]}  # ints: not plain floats
    zero = _ann("z", _global((-1.0, 0.0, 12.0)), rotation=(0.0, 0.0, 0.0, 0.0))  # the devkit: corners at the centre
    for world, tokens in ((_World([good, odd]), ["a", "b"]), (_World([good, zero]), ["a", "z"])):
        kept, devkit = _both(world, tokens)
        _assert_same(kept, devkit)
        assert kept.tokens == tokens
    # A sensor that is not a camera: the devkit keeps every box.
    behind = _ann("c", _global((0.5, 0.2, -10.0)))
    kept, devkit = _both(_World([good, behind], modality="lidar"), ["a", "c"])
    _assert_same(kept, devkit)
    assert kept.tokens == ["a", "c"]
    # A zero ego rotation: the devkit's error.
    world = _World([good], pose={**POSE, "rotation": [0.0, 0.0, 0.0, 0.0]})
    with pytest.raises(ZeroDivisionError):
        nb.camera_boxes(world, SD, nb.annotation_arrays(world, ["a"]), K, HW)
    # No annotations at all.
    kept, devkit = _both(_World([]), [])
    _assert_same(kept, devkit)
    assert kept.R_o2c.shape == (0, 3, 3)


def test_every_camera_of_the_tiny_world_gives_the_devkits_boxes_bit_for_bit(nuscenes_root, monkeypatch):
    version = next(nuscenes_root.glob("v1.0-*")).name
    nusc = open_nuscenes(str(nuscenes_root), version)
    cameras = kept = full = 0
    for sample in nusc.sample:
        arrays = nb.annotation_arrays(nusc, sample["anns"])
        for channel in sorted(c for c in sample["data"] if c.startswith("CAM")):
            sd = nusc.get("sample_data", sample["data"][channel])
            cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
            K_cam = np.asarray(cs["camera_intrinsic"], dtype=np.float64)
            hw = (int(sd["height"]), int(sd["width"]))
            with monkeypatch.context() as m:  # the vectorised route, not the devkit's, for every camera
                m.setattr(nb, "devkit_camera_boxes", None)
                fast = nb.camera_boxes(nusc, sd, arrays, K_cam, hw)
            _assert_same(fast, nb.devkit_camera_boxes(nusc, sd, sample["anns"], K_cam, hw))
            cameras += 1
            kept += len(fast.tokens)
            full += int(fast.fully_in_image.sum())
    assert cameras >= 6 and 0 < full < kept
