"""Known-answer tests of the KITTI codec and the synthetic KITTI tree."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from supnerf_bench.formats.kitti import (
    KittiCalib,
    KittiLabel,
    alpha_from_rotation_y,
    camera_offset,
    label_to_pose,
    pose_to_label_fields,
    read_calib,
    read_labels,
    read_velodyne,
    write_calib,
    write_labels,
)
from supnerf_bench.geometry import box_corners, project_points, projected_box_extent
from supnerf_bench.masks import read_masks_table
from supnerf_bench.synth.kitti_writer import FOCAL, IMAGE_H, IMAGE_W, write_kitti
from supnerf_bench.synth.scales import get_scale
from supnerf_bench.synth.world import ANNOTATION_MARGIN

N_FRAMES = 6
SEED = 3


@pytest.fixture(scope="module")
def scale():
    return dataclasses.replace(get_scale("mini"), kitti_frames=N_FRAMES)


@pytest.fixture(scope="module")
def tree(tmp_path_factory, scale) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("kitti")
    summary = write_kitti(root, SEED, scale, workers=2, progress=False)
    return root, summary


def _frames(root: Path) -> list[str]:
    return sorted(p.stem for p in (root / "training" / "label_2").glob("*.txt"))


def _truth(root: Path) -> list[dict]:
    return [json.loads(line) for line in (root / "synth_truth.jsonl").read_text().splitlines()]


def _project_rect(P: np.ndarray, points_rect: np.ndarray) -> np.ndarray:
    """``[N, 2]`` pixels of rect points through the 3x4 projection, as KITTI tools do it."""
    hom = np.hstack([points_rect, np.ones((len(points_rect), 1))]) @ P.T
    return hom[:, :2] / hom[:, 2:3]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / area


def _clean_cars(root: Path) -> list[tuple[str, KittiLabel, dict]]:
    """Cars with nothing in front of them (truth) and wholly in the image (label)."""
    out = []
    for row in _truth(root):
        frame = Path(row["image"]).stem
        label = read_labels(root / "training" / "label_2" / f"{frame}.txt")[row["label_index"]]
        if row["kind"] != "car" or label.truncated != 0 or label.occluded != 0:
            continue
        if row["visible_pixels"] < 0.995 * row["unoccluded_pixels"]:
            continue
        out.append((frame, label, row))
    return out


# --- codec ---------------------------------------------------------------------------------


def _hand_calib() -> KittiCalib:
    """A simple calib: f = 700, principal point (600, 180), image 2 offset by 35/700 = 5 cm."""
    P2 = np.array([[700.0, 0.0, 600.0, 35.0], [0.0, 700.0, 180.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    P0 = P2.copy()
    P0[:, 3] = 0.0
    Tr = np.array([[0.0, -1.0, 0.0, 0.01], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]])
    return KittiCalib(
        P0=P0,
        P1=P0 - np.array([[0, 0, 0, 380.0], [0, 0, 0, 0], [0, 0, 0, 0]]),
        P2=P2,
        P3=P2 * 1.0000001,
        R0_rect=np.eye(3),
        Tr_velo_to_cam=Tr,
        Tr_imu_to_velo=np.hstack([np.eye(3), [[-0.81], [0.32], [-0.8]]]),
    )


def test_calib_round_trip(tmp_path: Path, tree: tuple[Path, dict]) -> None:
    calib = _hand_calib()
    path = tmp_path / "calib.txt"
    write_calib(path, calib)
    back = read_calib(path)
    for key in ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"):
        np.testing.assert_allclose(getattr(back, key), getattr(calib, key), rtol=1e-11, atol=0)
    assert path.read_text().startswith("P0: 7.000000000000e+02 0.000000000000e+00 ")
    # A generated file reads and rewrites to the same bytes.
    root, _ = tree
    src = root / "training" / "calib" / f"{_frames(root)[0]}.txt"
    write_calib(tmp_path / "again.txt", read_calib(src))
    assert (tmp_path / "again.txt").read_bytes() == src.read_bytes()
    assert [line.split(":")[0] for line in src.read_text().splitlines() if line] == [
        "P0",
        "P1",
        "P2",
        "P3",
        "R0_rect",
        "Tr_velo_to_cam",
        "Tr_imu_to_velo",
    ]


def test_label_round_trip(tmp_path: Path, tree: tuple[Path, dict]) -> None:
    labels = [
        KittiLabel("Car", 0.0, 0, -1.58, (587.01, 173.33, 614.12, 200.12), (1.65, 1.67, 3.64),
                   (-0.65, 1.71, 46.7), -1.59),
        KittiLabel("Pedestrian", 0.31, 2, 0.21, (0.0, 12.5, 40.0, 99.0), (1.8, 0.6, 0.5),
                   (-7.25, 1.6, 9.0), -0.46),
    ]  # fmt: skip
    path = tmp_path / "000000.txt"
    write_labels(path, labels)
    assert path.read_text().splitlines()[0] == (
        "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59"
    )
    assert read_labels(path) == labels
    root, _ = tree
    for frame in _frames(root):
        src = root / "training" / "label_2" / f"{frame}.txt"
        write_labels(tmp_path / "again.txt", read_labels(src))
        assert (tmp_path / "again.txt").read_bytes() == src.read_bytes()
        for line in src.read_text().splitlines():
            assert len(line.split()) == 15


def test_hand_label_projects_to_hand_computed_pixel() -> None:
    calib = _hand_calib()
    # A car facing rect +x (rotation_y = 0), bottom centre at (2.0, 1.5, 20.0), h w l = 1.5 1.6 4.
    label = KittiLabel("Car", 0.0, 0, 0.0, (0, 0, 1, 1), (1.5, 1.6, 4.0), (2.0, 1.5, 20.0), 0.0)
    R, T, wlh = label_to_pose(label)
    # Box centre: bottom centre raised by h/2 (rect y points down): (2.0, 1.5 - 0.75, 20.0).
    np.testing.assert_allclose(T, [2.0, 0.75, 20.0])
    np.testing.assert_allclose(wlh, [1.6, 4.0, 1.5])
    # P2 @ [2, 0.75, 20, 1] = (700*2 + 600*20 + 35, 700*0.75 + 180*20, 20) = (13435, 4125, 20),
    # so u = 13435 / 20 = 671.75, v = 4125 / 20 = 206.25.
    np.testing.assert_allclose(_project_rect(calib.P2, T[None]), [[671.75, 206.25]])
    # Corner 0 (front, left, top in the object frame) is (l/2, w/2, h/2) = (2, 0.8, 0.75):
    # forward = rect +x, left = rect +z, up = rect -y, so in rect it is
    # T + (2, 0, 0) + (0, 0, 0.8) + (0, -0.75, 0) = (4.0, 0.0, 20.8), which projects to
    # u = (700*4 + 600*20.8 + 35) / 20.8 = 15315 / 20.8 = 736.298..., v = 180*20.8/20.8 = 180.
    corner = box_corners(wlh, R, T)[0]
    np.testing.assert_allclose(corner, [4.0, 0.0, 20.8], atol=1e-12)
    np.testing.assert_allclose(_project_rect(calib.P2, corner[None]), [[15315 / 20.8, 180.0]])
    # The toolkit's route: camera 2 frame = rect + K^-1 P2[:, 3] = rect + (0.05, 0, 0).
    offset = camera_offset(calib.P2)
    np.testing.assert_allclose(offset, [0.05, 0.0, 0.0])
    uv, _ = project_points(corner[None] + offset, calib.K(2))
    np.testing.assert_allclose(uv, [[15315 / 20.8, 180.0]])
    # Alpha of an object at x = z (45 degrees to the right) facing +x: 0 - atan2(1, 1).
    assert alpha_from_rotation_y(0.0, 5.0, 5.0) == pytest.approx(-math.pi / 4)
    dims, loc, ry, alpha = pose_to_label_fields(R, T, wlh)
    assert dims == pytest.approx((1.5, 1.6, 4.0)) and loc == pytest.approx((2.0, 1.5, 20.0))
    assert ry == pytest.approx(0.0) and alpha == pytest.approx(-math.atan2(2.0, 20.0))


def test_label_pose_inverse() -> None:
    for ry in np.linspace(-3.1, 3.1, 13):
        label = KittiLabel("Car", 0, 0, 0, (0, 0, 1, 1), (1.4, 1.8, 4.4), (-3.0, 1.6, 12.0), ry)
        R, T, wlh = label_to_pose(label)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        dims, loc, ry_back, _ = pose_to_label_fields(R, T, wlh)
        assert dims == pytest.approx((1.4, 1.8, 4.4))
        assert ry_back == pytest.approx(ry) and loc == pytest.approx((-3.0, 1.6, 12.0))


def test_bad_label_line_names_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "000042.txt"
    path.write_text(
        "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n"
        "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70\n"
    )
    with pytest.raises(ValueError, match=r"000042\.txt:2: expected 15 fields.*got 14"):
        read_labels(path)
    path.write_text("Car 0.00 zero -1.58 1 2 3 4 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n")
    with pytest.raises(ValueError, match=r"000042\.txt:1"):
        read_labels(path)
    bad_calib = tmp_path / "calib.txt"
    bad_calib.write_text("P0: 1 2 3\n")
    with pytest.raises(ValueError, match=r"calib\.txt:1: P0 needs 12 numbers, got 3"):
        read_calib(bad_calib)
    bad_velo = tmp_path / "x.bin"
    np.zeros(7, np.float32).tofile(bad_velo)
    with pytest.raises(ValueError, match=r"x\.bin"):
        read_velodyne(bad_velo)


# --- generated tree ------------------------------------------------------------------------


def test_layout_and_rig(tree: tuple[Path, dict]) -> None:
    root, summary = tree
    frames = _frames(root)
    assert frames == [f"{k:06d}" for k in range(N_FRAMES)]
    for sub, ext in (("image_2", "png"), ("calib", "txt"), ("velodyne", "bin")):
        assert sorted(p.stem for p in (root / "training" / sub).glob(f"*.{ext}")) == frames
    assert summary["frames"] == N_FRAMES and summary["bytes"] > 0
    assert summary["labels"].get("Car", 0) > 10
    calib = read_calib(root / "training" / "calib" / "000000.txt")
    np.testing.assert_allclose(
        calib.P2,
        [[721.5377, 0, 609.5593, 44.85728], [0, 721.5377, 172.854, 0.2163791],
         [0, 0, 1, 0.002745884]],
    )  # fmt: skip
    np.testing.assert_allclose(calib.P0[:, 3], 0.0)
    # R0_rect: a rotation of about half a degree.
    angle = math.degrees(math.acos((np.trace(calib.R0_rect) - 1) / 2))
    assert 0.3 < angle < 1.0
    # Tr_velo_to_cam: velodyne (x fwd, y left, z up) to camera (x right, y down, z fwd).
    axes = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=float)
    np.testing.assert_allclose(calib.Tr_velo_to_cam[:, :3], axes, atol=0.02)
    np.testing.assert_allclose(calib.Tr_velo_to_cam[:, 3], [-0.004, -0.076, -0.27], atol=0.01)
    # The rect frame is level: R0_rect @ R_velo_to_cam is the pure axis swap, and camera 0
    # sits 8 cm below the velodyne (1.73 m - 0.08 m = 1.65 m above the ground).
    np.testing.assert_allclose(calib.R0_rect @ calib.Tr_velo_to_cam[:, :3], axes, atol=1e-9)
    R, t = calib.Tr_velo_to_cam[:, :3], calib.Tr_velo_to_cam[:, 3]
    assert (-R.T @ t)[2] == pytest.approx(-0.08, abs=1e-9)
    # Ground truth: objects stand upright in the rect frame (their up axis is rect -y).
    truth = _truth(root)
    assert truth and all(np.allclose(np.reshape(r["R_o2c"], (3, 3))[:, 2], [0, -1, 0]) for r in truth)
    np.testing.assert_allclose(truth[0]["K"], calib.P2[:, :3].ravel())
    from PIL import Image

    with Image.open(root / "training" / "image_2" / "000000.png") as im:
        assert im.size == (IMAGE_W, IMAGE_H) and im.mode == "RGB"


def test_truth_agrees_with_labels(tree: tuple[Path, dict]) -> None:
    root, _ = tree
    calib = read_calib(root / "training" / "calib" / "000000.txt")
    offset = camera_offset(calib.P2)
    kinds = {"car": "Car", "truck": "Truck", "pedestrian": "Pedestrian"}
    counts: dict[str, int] = {}
    for row in _truth(root):
        frame = Path(row["image"]).stem
        counts[frame] = counts.get(frame, 0) + 1
        label = read_labels(root / "training" / "label_2" / f"{frame}.txt")[row["label_index"]]
        assert label.type == kinds[row["kind"]]
        R, T, wlh = label_to_pose(label)
        # synth_truth's T_o2c is in camera 2's frame: rect + K^-1 P2[:, 3].
        np.testing.assert_allclose(T + offset, row["T_o2c"], atol=0.011)
        np.testing.assert_allclose(wlh, row["wlh"], atol=0.0051)
        np.testing.assert_allclose(R, np.reshape(row["R_o2c"], (3, 3)), atol=0.006)
        assert 0 < label.location[2] <= 80.0
        assert label.occluded in (0, 1, 2) and 0.0 <= label.truncated <= 1.0
        x, _, z = label.location
        assert abs(math.remainder(label.alpha - (label.rotation_y - math.atan2(x, z)), 2 * math.pi)) < 0.006
        x1, y1, x2, y2 = label.bbox
        assert 0 <= x1 < x2 <= IMAGE_W and 0 <= y1 < y2 <= IMAGE_H
        assert 1 <= row["visible_pixels"] <= row["unoccluded_pixels"]
    # One truth row per label line.
    for frame in _frames(root):
        n = len(read_labels(root / "training" / "label_2" / f"{frame}.txt"))
        assert counts.get(frame, 0) == n


def test_label_boxes_match_pixels(tree: tuple[Path, dict]) -> None:
    root, _ = tree
    cars = _clean_cars(root)
    assert len(cars) >= 5
    for frame, label, _ in cars:
        calib = read_calib(root / "training" / "calib" / f"{frame}.txt")
        R, T, wlh = label_to_pose(label)
        extent = projected_box_extent(_project_rect(calib.P2, box_corners(wlh, R, T)))
        # The toolkit's projection in camera 2's frame agrees with the P2 chain.
        uv, _ = project_points(box_corners(wlh, R, T + camera_offset(calib.P2)), calib.K(2))
        np.testing.assert_allclose(projected_box_extent(uv), extent, atol=1e-6)
        bbox = np.array(label.bbox)
        where = f"frame {frame} car at z = {label.location[2]}"
        # Vertical box edges are vertical image lines, so left and right are tight up to the
        # annotation margin (projected at the box's nearest corner).
        near = float(box_corners(wlh, R, T)[:, 2].min())
        slack = 3 + FOCAL * 2 * ANNOTATION_MARGIN / near
        assert abs(extent[0] - bbox[0]) <= slack and abs(extent[2] - bbox[2]) <= slack, where
        # The box's ground corners reach below the wheels: the mask sits inside the box.
        assert np.all(bbox[:2] >= extent[:2] - 3) and np.all(bbox[2:] <= extent[2:] + 3), where
        assert _iou(bbox, extent) >= 0.85, where


def test_lidar_on_cars_projects_into_their_boxes(tree: tuple[Path, dict]) -> None:
    root, _ = tree
    checked = 0
    for frame, label, _ in _clean_cars(root):
        calib = read_calib(root / "training" / "calib" / f"{frame}.txt")
        scan = read_velodyne(root / "training" / "velodyne" / f"{frame}.bin")
        assert scan.dtype == np.float32 and scan.shape[1] == 4
        assert scan[:, 3].min() >= 0 and scan[:, 3].max() <= 1
        rect = scan[:, :3].astype(np.float64) @ calib.rect_from_velo()[:3, :3].T
        rect += calib.rect_from_velo()[:3, 3]
        R, T, wlh = label_to_pose(label)
        obj = (rect - T) @ R  # rect to object frame: R^T (p - T), row-wise
        w, l, h = wlh
        margin = 0.03  # the label's 1 cm rounding, and float32 storage
        inside = (
            (np.abs(obj[:, 0]) <= l / 2 + margin)
            & (np.abs(obj[:, 1]) <= w / 2 + margin)
            & (obj[:, 2] <= h / 2 + margin)
            & (obj[:, 2] >= -h / 2 + 0.1)  # ground returns under the car
        )
        if inside.sum() < 10:
            continue
        uv = _project_rect(calib.P2, rect[inside])
        x1, y1, x2, y2 = label.bbox
        tol = 1.0
        ok = (uv[:, 0] >= x1 - tol) & (uv[:, 0] <= x2 + tol)
        ok &= (uv[:, 1] >= y1 - tol) & (uv[:, 1] <= y2 + tol)
        assert ok.mean() >= 0.95, f"frame {frame}: {ok.mean():.3f} of {inside.sum()} points"
        checked += 1
    assert checked >= 3


def test_masks_decode(tree: tuple[Path, dict]) -> None:
    root, _ = tree
    records = read_masks_table(root / "masks.jsonl")
    assert records
    images = {f"training/image_2/{f}.png" for f in _frames(root)}
    for r in records:
        assert r.image in images and (root / r.image).exists()
        assert r.label in {"car", "truck", "person"} and 0.5 <= r.score < 1.0
        m = mask_utils.decode({"size": [r.height, r.width], "counts": r.rle.encode("ascii")})
        assert m.shape == (375, 1242) and m.sum() > 0
    lines = (root / "masks.jsonl").read_text().splitlines()
    assert list(json.loads(lines[0])) == sorted(json.loads(lines[0]))


def test_splits(tree: tuple[Path, dict], scale) -> None:
    root, _ = tree
    train = (root / "ImageSets" / "train.txt").read_text().split()
    val = (root / "ImageSets" / "val.txt").read_text().split()
    assert not set(train) & set(val)
    assert sorted(train + val) == _frames(root)
    assert all(len(x) == 6 and x.isdigit() for x in train + val)
    assert abs(len(val) - scale.kitti_val_fraction * N_FRAMES) <= 3


def _hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_deterministic_across_worker_counts(tree, tmp_path_factory, scale) -> None:
    root, summary = tree
    other = tmp_path_factory.mktemp("kitti_again")
    summary_again = write_kitti(other, SEED, scale, workers=1, progress=False)
    assert _hashes(other) == _hashes(root)
    assert summary_again["bytes"] == summary["bytes"]


def test_no_lidar_return_lies_near_a_label_box_face(tree: tuple[Path, dict]) -> None:
    """Counts in a box are not decided by rounding: every return that a rule could count (inside
    a label box, above its bottom 10 %) is at least 5 mm from every face, although the label
    file rounds its fields to 0.01."""
    root, _ = tree
    checked = 0
    for frame in _frames(root):
        calib = read_calib(root / "training" / "calib" / f"{frame}.txt")
        velo = read_velodyne(root / "training" / "velodyne" / f"{frame}.bin")[:, :3].astype(np.float64)
        rect = (calib.rect_from_velo() @ np.c_[velo, np.ones(len(velo))].T)[:3].T
        for label in read_labels(root / "training" / "label_2" / f"{frame}.txt"):
            R, T, (w, l, h) = label_to_pose(label)
            local = (rect - T) @ R  # object frame: x length, y width, z up
            half = np.array([l, w, h]) / 2
            near = np.all(np.abs(local) < half + 0.005, axis=1) & (local[:, 2] > -h / 2 + 0.1 * h)
            if not near.any():
                continue
            gap = np.abs(half - np.abs(local[near])).min()
            assert gap > 0.005, (frame, label.type, label.location, float(gap))
            checked += 1
    assert checked >= 5
