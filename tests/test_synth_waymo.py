"""Known-answer tests of the synthetic Waymo v2 writer and the Waymo v2 format helpers.

One small tree (1 segment, 2 frames, the FRONT and SIDE_LEFT cameras: both image
sizes) is written once per module; the determinism test writes a smaller one twice.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from supnerf_bench.formats import waymo_v2 as W
from supnerf_bench.geometry import (
    invert_transform,
    project_points,
    rotation_about_z,
    transform_points,
)
from supnerf_bench.masks import decode_rle, read_masks_table
from supnerf_bench.synth import waymo_writer as ww
from supnerf_bench.synth.raycast import cast_rays
from supnerf_bench.synth.render import CameraRender
from supnerf_bench.synth.scales import SynthScale, get_scale
from supnerf_bench.synth.world import ANNOTATION_MARGIN

COLUMNS_FILE = Path(__file__).parent / "data" / "waymo_v2_columns.txt"
SEED = 3
CAMERAS = (int(W.CameraName.FRONT), int(W.CameraName.SIDE_LEFT))
WRITTEN = {
    "camera_image",
    "camera_box",
    "camera_calibration",
    "camera_to_lidar_box_association",
    "lidar",
    "lidar_box",
    "lidar_calibration",
    "projected_lidar_box",
    "stats",
    "vehicle_pose",
}


def _expected_columns() -> dict[str, list[tuple[str, str]]]:
    """``component -> [(column name, Arrow type string)]`` parsed from the column list."""
    out: dict[str, list[tuple[str, str]]] = {}
    current = None
    for line in COLUMNS_FILE.read_text().splitlines():
        if line.startswith("## "):
            current = line.split()[1]
            out[current] = []
        elif line.strip():
            name, typ = line.strip().split(" ", 1)
            out[current].append((name, typ))
    return out


def _tiny_scale(frames: int) -> SynthScale:
    return dataclasses.replace(get_scale("mini"), waymo_segments=1, waymo_frames_per_segment=frames)


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("waymo")
    scale = _tiny_scale(2)
    summary = ww.write_waymo(root, SEED, scale, workers=2, cameras=CAMERAS, progress=False)
    plan = ww.plan_segments(SEED, scale, CAMERAS)[0]
    return {"root": root, "scale": scale, "summary": summary, "plan": plan}


def _read(tree: dict, component: str) -> list[dict]:
    split = tree["scale"].waymo_split
    return W.read_component(tree["root"], split, component, tree["plan"].name).to_pylist()


@pytest.fixture(scope="module")
def front_view(tree: dict) -> CameraRender:
    """The exact render behind FRONT frame 0 (instance map and depth are not written)."""
    return ww.render_view(tree["plan"], 0, int(W.CameraName.FRONT))


def _camera(tree: dict, camera: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    rows = [r for r in _read(tree, "camera_calibration") if r["key.camera_name"] == camera]
    assert len(rows) == 1
    return W.camera_from_calibration_row(rows[0])


def _decoded_points(tree: dict, frame: int) -> np.ndarray:
    """``[N, 3]`` vehicle-frame points of the frame's return-1 range image."""
    ts = tree["plan"].timestamps[frame]
    (lidar,) = [r for r in _read(tree, "lidar") if r["key.frame_timestamp_micros"] == ts]
    p = "[LiDARComponent]."
    ri = W.range_image_from_columns(lidar[p + "range_image_return1.values"], lidar[p + "range_image_return1.shape"])
    (cal,) = _read(tree, "lidar_calibration")
    q = "[LiDARCalibrationComponent]."
    extrinsic = W.transform_from_list(cal[q + "extrinsic.transform"])
    return W.range_image_to_points(ri, extrinsic, np.array(cal[q + "beam_inclination.values"]))


# --------------------------------------------------------------------------- schemas


def test_module_schemas_match_column_list() -> None:
    expected = _expected_columns()
    for component, schema in W.SCHEMAS.items():
        got = [(f.name, str(f.type)) for f in schema]
        assert got == expected[component], component


def test_written_files_have_exact_columns_and_types(tree: dict) -> None:
    expected = _expected_columns()
    split_dir = tree["root"] / tree["scale"].waymo_split
    components = {p.name for p in split_dir.iterdir()}
    assert components == WRITTEN
    for path in sorted(split_dir.glob("*/*.parquet")):
        schema = pq.read_schema(path)
        got = [(f.name, str(f.type)) for f in schema]
        assert got == expected[path.parent.name], path
        assert path.stem == tree["plan"].name


def test_summary_and_segment_names(tree: dict) -> None:
    s = tree["summary"]
    assert s["frames"] == 2 and s["images"] == 2 * len(CAMERAS)
    assert s["segments"] == 1 and s["segment_names"] == [tree["plan"].name]
    assert s["split"] == "validation" and s["masks"] > 0
    assert re.fullmatch(r"\d{19}_\d{1,4}_\d{3}_\d{1,4}_\d{3}", tree["plan"].name)
    on_disk = sum(p.stat().st_size for p in tree["root"].rglob("*") if p.is_file())
    assert s["bytes"] == on_disk


def test_read_component_missing_file_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError) as err:
        W.read_component(tmp_path, "validation", "lidar_box", "no_such_segment")
    expected = str(tmp_path / "validation" / "lidar_box" / "no_such_segment.parquet")
    assert expected in str(err.value)


# --------------------------------------------------------------------------- range images


def test_hand_built_range_image_decodes_to_hand_computed_points() -> None:
    # 2 rows x 4 columns; the lidar sits at (1, 0, 2) turned 90 deg to the left.
    # Row 0 is the highest beam: inclinations ascending (-0.1, 0.2) give rows 0.2, -0.1.
    # Vehicle azimuth of column c: ((4 - c - 0.5) / 4 * 2 - 1) * pi = 3pi/4, pi/4, -pi/4, -3pi/4.
    # az_correction = atan2(1, 0) = pi/2 is subtracted in the lidar frame and the
    # extrinsic's rotation adds it back, so the vehicle-frame direction is
    # (cos e cos az, cos e sin az, sin e) at the vehicle azimuth.
    extrinsic = np.eye(4)
    extrinsic[:3, :3] = rotation_about_z(np.pi / 2)
    extrinsic[:3, 3] = [1.0, 0.0, 2.0]
    ranges = np.full((2, 4), -1.0)
    ranges[0, 1] = 10.0  # e = 0.2, az = pi/4
    ranges[1, 3] = 4.0  # e = -0.1, az = -3pi/4
    ranges[1, 0] = 0.0  # not a return either
    ri = W.encode_range_image(ranges, intensity=np.full((2, 4), 0.5))
    assert ri.shape == (2, 4, 4) and ri.dtype == np.float32
    pts = W.range_image_to_points(ri, extrinsic, np.array([-0.1, 0.2]))
    # cos 0.2 = 0.9800666, sin 0.2 = 0.1986693, cos pi/4 = 0.7071068:
    #   10 * 0.9800666 * 0.7071068 = 6.930117 -> (1 + 6.930117, 6.930117, 2 + 1.986693)
    # cos 0.1 = 0.9950042, sin 0.1 = 0.0998334, cos 3pi/4 = -0.7071068:
    #   4 * 0.9950042 * 0.7071068 = 2.814298 -> (1 - 2.814298, -2.814298, 2 - 0.399334)
    expected = np.array(
        [
            [7.930117, 6.930117, 3.986693],
            [-1.814298, -2.814298, 1.600666],
        ]
    )
    np.testing.assert_allclose(pts, expected, atol=2e-6)


def test_encoder_marks_missing_returns_and_round_trips() -> None:
    ranges = np.array([[5.0, 0.0], [-1.0, 7.5]])
    ri = W.encode_range_image(ranges, in_nlz=np.array([[True, False], [False, False]]))
    np.testing.assert_array_equal(ri[0, 1], [-1, -1, -1, -1])
    np.testing.assert_array_equal(ri[1, 0], [-1, -1, -1, -1])
    assert ri[0, 0, 3] == 1.0 and ri[1, 1, 3] == -1.0
    cols = W.range_image_columns(ri, ri.shape)
    np.testing.assert_array_equal(W.range_image_from_columns(cols["values"], cols["shape"]), ri)


def test_lidar_calibration_follows_waymo_conventions(tree: dict) -> None:
    (cal,) = _read(tree, "lidar_calibration")
    q = "[LiDARCalibrationComponent]."
    incl = np.array(cal[q + "beam_inclination.values"])
    assert len(incl) == 64 and np.all(np.diff(incl) > 0)
    assert cal[q + "beam_inclination.min"] == incl[0]
    assert cal[q + "beam_inclination.max"] == incl[-1]
    np.testing.assert_allclose(np.degrees([incl[0], incl[-1]]), [-17.6, 2.4], atol=0.1)
    (lidar,) = [r for r in _read(tree, "lidar") if r["key.frame_timestamp_micros"] == tree["plan"].timestamps[0]]
    p = "[LiDARComponent]."
    assert lidar["key.laser_name"] == W.LaserName.TOP
    assert lidar[p + "range_image_return1.shape"] == [64, 2650, 4]
    assert lidar[p + "range_image_return2.shape"] == [64, 2650, 4]
    assert np.all(np.asarray(lidar[p + "range_image_return2.values"]) == -1)
    ri = np.asarray(lidar[p + "range_image_return1.values"]).reshape(64, 2650, 4)
    # Row 0 is the highest beam (+2.4 deg: far walls, sky), the last row the lowest
    # (-17.6 deg: the ground about 7 m away all around).
    top, bottom = ri[0, :, 0], ri[-1, :, 0]
    assert (bottom > 0).mean() > 0.9 and (top > 0).mean() < (bottom > 0).mean()
    assert np.median(bottom[bottom > 0]) < 10.0 < np.median(top[top > 0])


def test_decoded_points_lie_on_the_ray_cast_surfaces(tree: dict) -> None:
    plan = tree["plan"]
    scene = ww.segment_scene(plan)
    t = plan.times[0]
    world_from_vehicle = scene.world_from_ego(t)
    pts_v = _decoded_points(tree, 0)
    assert len(pts_v) > 100_000
    # Re-cast every decoded point's ray from the lidar centre: the surface it meets
    # must be where the point is (ground truth surface, independent of the codec).
    origin = (world_from_vehicle @ plan.vehicle_from_lidar)[:3, 3]
    pts_w = transform_points(world_from_vehicle, pts_v)
    d = pts_w - origin
    dist = np.linalg.norm(d, axis=1)
    hits = cast_rays(scene.placed(t), origin, d / dist[:, None], max_distance=80.0)
    err = np.abs(hits.t - dist)
    assert np.all(err < 0.05), float(err.max())

    # Points on a labelled actor lie inside its lidar box (5 cm slack), and the box
    # counts them.
    boxes = {
        r["key.laser_object_id"]: r
        for r in _read(tree, "lidar_box")
        if r["key.frame_timestamp_micros"] == plan.timestamps[0]
    }
    checked = 0
    for a in scene.actors:
        lid = ww.laser_object_id(SEED, plan.name, a.actor_id)
        on_actor = hits.actor == a.actor_id
        if a.kind not in ("car", "truck", "pedestrian"):
            continue
        if not on_actor.any():
            assert lid not in boxes
            continue
        row = boxes[lid]
        b = "[LiDARBoxComponent]."
        centre = (row[b + "box.center.x"], row[b + "box.center.y"], row[b + "box.center.z"])
        size = (row[b + "box.size.x"], row[b + "box.size.y"], row[b + "box.size.z"])
        pose = W.lidar_box_pose(*centre, row[b + "box.heading"])
        local = transform_points(invert_transform(pose), pts_v)
        half = np.asarray(size) / 2  # local axes are (length, width, height) = size x, y, z
        # Google's compute_num_points_in_box_3d: decoded points strictly inside the box.
        strictly = np.all(np.abs(local) < half, axis=1)
        n = row[b + "num_lidar_points_in_box"]
        assert n == strictly.sum() == W.count_points_in_box(pts_v, centre, size, row[b + "box.heading"])
        # Every return on the actor is inside (ground returns under it may add to the count) ...
        assert n >= on_actor.sum()
        # ... and none lies within a few millimetres of a face: the annotation box leaves the
        # actor a margin, so no count is decided by float rounding.
        margin = half - np.abs(local)
        near = np.all(margin > -0.05, axis=1)  # points in or just around the box
        assert np.all(np.abs(margin[near & on_actor]).min(axis=1) > 0.02), lid
        checked += 1
    assert checked >= 5


def test_lidar_depth_matches_rendered_depth(tree: dict, front_view: CameraRender) -> None:
    K, vehicle_from_cam, width, height = _camera(tree, int(W.CameraName.FRONT))
    pts_c = transform_points(invert_transform(vehicle_from_cam), _decoded_points(tree, 0))
    # What each return hit, as the writer's ray caster saw it (row-major like the decoder).
    ri, actor_image = ww.lidar_sweep_range_image(tree["plan"], 0)
    hit_actor = actor_image[ri[..., 0] > 0]
    assert len(hit_actor) == len(pts_c)
    uv, z = project_points(pts_c, K)
    ok = (z > 1.0) & (uv[:, 0] >= 1) & (uv[:, 0] < width - 1) & (uv[:, 1] >= 1)
    ok &= uv[:, 1] < height - 1
    uv, z, hit_actor = uv[ok], z[ok], hit_actor[ok]
    # Bilinear interpolation of inverse depth between the four nearest pixel centres:
    # 1/z is affine in (u, v) on a plane, so this is exact on flat patches.
    x, y = uv[:, 0] - 0.5, uv[:, 1] - 0.5
    i0, j0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - i0, y - j0
    depth, inst = front_view.depth, front_view.instance
    dd = [depth[j0 + dj, i0 + di] for dj in (0, 1) for di in (0, 1)]
    ii = [inst[j0 + dj, i0 + di] for dj in (0, 1) for di in (0, 1)]
    # Compare where the camera sees what the lidar hit (the two sit apart, so each
    # sees some surfaces the other does not), on one surface across the 2 x 2 patch.
    same = (ii[0] == ii[1]) & (ii[0] == ii[2]) & (ii[0] == ii[3]) & (ii[0] == hit_actor)
    same &= np.min(dd, axis=0) > 0
    dd = [np.where(same, dk, 1.0) for dk in dd]
    w = [(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy]
    inv = sum(wk / dk for wk, dk in zip(w, dd))
    err = np.abs(1.0 / inv[same] - z[same])
    assert same.sum() > 10_000
    assert np.median(err) < 0.01
    assert np.percentile(err, 99) < 0.05
    # Points on cars in particular (where the benchmark counts lidar points).
    car_ids = {a.actor_id for a in ww.segment_scene(tree["plan"]).actors if a.kind == "car"}
    on_car = np.isin(ii[0][same], list(car_ids))
    assert on_car.sum() > 500
    assert np.percentile(err[on_car], 99) < 0.05


# --------------------------------------------------------------------------- cameras and boxes


def test_camera_frames_and_image_sizes(tree: dict) -> None:
    for cam, (w, h) in ((W.CameraName.FRONT, (1920, 1280)), (W.CameraName.SIDE_LEFT, (1920, 886))):
        K, vehicle_from_cam, width, height = _camera(tree, int(cam))
        assert (width, height) == (w, h)
        assert abs(K[0, 0] - 2055) < 30 and abs(K[0, 2] - w / 2) < 20
        # The Waymo extrinsic's x axis is the optical axis: OpenCV z.
        (row,) = [r for r in _read(tree, "camera_calibration") if r["key.camera_name"] == int(cam)]
        ext = W.transform_from_list(row["[CameraCalibrationComponent].extrinsic.transform"])
        np.testing.assert_allclose(ext[:3, 0], vehicle_from_cam[:3, 2], atol=1e-12)
        np.testing.assert_allclose(W.waymo_camera_extrinsic(vehicle_from_cam), ext, atol=1e-12)
        yaw = np.degrees(np.arctan2(ext[1, 0], ext[0, 0]))
        assert abs(yaw - (0.0 if cam == W.CameraName.FRONT else 90.0)) < 2.0
        assert 2.0 < ext[2, 3] < 2.3
    for row in _read(tree, "camera_image"):
        img = cv2.imdecode(np.frombuffer(row["[CameraImageComponent].image"], np.uint8), cv2.IMREAD_COLOR)
        _, _, width, height = _camera(tree, row["key.camera_name"])
        assert img.shape == (height, width, 3)


def test_poses_timestamps_and_stats(tree: dict) -> None:
    plan = tree["plan"]
    stamps = list(plan.timestamps)
    assert all(s % 100_000 == 0 for s in stamps)  # the 10 Hz grid
    assert np.all(np.diff(stamps) == 1_000_000)  # every tenth frame
    poses = {r["key.frame_timestamp_micros"]: r for r in _read(tree, "vehicle_pose")}
    assert sorted(poses) == stamps
    scene = ww.segment_scene(plan)
    for k, ts in enumerate(stamps):
        T = W.transform_from_list(poses[ts]["[VehiclePoseComponent].world_from_vehicle.transform"])
        np.testing.assert_allclose(T, scene.world_from_ego(plan.times[k]), atol=1e-9)
    for row in _read(tree, "camera_image"):
        ts = row["key.frame_timestamp_micros"]
        pose = row["[CameraImageComponent].pose.transform"]
        assert pose == poses[ts]["[VehiclePoseComponent].world_from_vehicle.transform"]
    stats = _read(tree, "stats")
    assert [r["key.frame_timestamp_micros"] for r in stats] == stamps
    s = "[StatsComponent]."
    boxes = _read(tree, "lidar_box")
    for r in stats:
        assert r[s + "time_of_day"] == "Day"
        n = sum(1 for b in boxes if b["key.frame_timestamp_micros"] == r["key.frame_timestamp_micros"])
        assert sum(r[s + "lidar_object_counts.counts"]) == n
        assert int(W.BoxType.TYPE_VEHICLE) in r[s + "lidar_object_counts.types"]


def test_each_scale_has_a_night_segment() -> None:
    mini = get_scale("mini")
    assert [p.night for p in ww.plan_segments(0, mini)] == [False, False, True]
    # The mini scale's day segments are what they were before it had a night one.
    two = ww.plan_segments(0, dataclasses.replace(mini, waymo_segments=2))
    assert [p.name for p in two] == [p.name for p in ww.plan_segments(0, mini)[:2]]
    train_like = dataclasses.replace(
        mini, name="train", waymo_segments=4, waymo_split="training", waymo_night_segments=(3,)
    )
    assert [p.night for p in ww.plan_segments(0, train_like)] == [False, False, False, True]


def test_laser_object_ids_are_stable_across_frames(tree: dict) -> None:
    by_frame: dict[int, set[str]] = {}
    for r in _read(tree, "lidar_box"):
        by_frame.setdefault(r["key.frame_timestamp_micros"], set()).add(r["key.laser_object_id"])
    a, b = (by_frame[t] for t in tree["plan"].timestamps)
    assert len(a & b) >= 0.5 * min(len(a), len(b))
    assert all(len(i) == 22 for i in a | b)


def test_synth_truth_matches_lidar_box_and_calibration(tree: dict) -> None:
    """The box and calibration tables reproduce the exact object-to-camera pose."""
    plan = tree["plan"]
    boxes = {(r["key.frame_timestamp_micros"], r["key.laser_object_id"]): r for r in _read(tree, "lidar_box")}
    b = "[LiDARBoxComponent]."
    checked = 0
    for line in (tree["root"] / "synth_truth.jsonl").read_text().splitlines():
        t = json.loads(line)
        assert list(t) == sorted(t)
        seg, ts, cam = t["image"].split("/")
        assert seg == plan.name
        row = boxes.get((int(ts), t["laser_object_id"]))
        if row is None:
            continue
        K, vehicle_from_cam, _, _ = _camera(tree, int(cam))
        pose = invert_transform(vehicle_from_cam) @ W.lidar_box_pose(
            row[b + "box.center.x"],
            row[b + "box.center.y"],
            row[b + "box.center.z"],
            row[b + "box.heading"],
        )
        np.testing.assert_allclose(np.reshape(t["K"], (3, 3)), K, atol=1e-9)
        np.testing.assert_allclose(np.reshape(t["R_o2c"], (3, 3)), pose[:3, :3], atol=1e-9)
        np.testing.assert_allclose(t["T_o2c"], pose[:3, 3], atol=1e-6)
        wlh = W.lidar_box_wlh(row[b + "box.size.x"], row[b + "box.size.y"], row[b + "box.size.z"])
        np.testing.assert_allclose(t["wlh"], wlh, atol=1e-12)
        assert 0 < t["visible_pixels"] <= t["unoccluded_pixels"]
        checked += 1
    assert checked >= 10


def test_lidar_box_projection_contains_unoccluded_car_masks(tree: dict, front_view: CameraRender) -> None:
    plan = tree["plan"]
    cam = int(W.CameraName.FRONT)
    ts = plan.timestamps[0]
    K, vehicle_from_cam, width, height = _camera(tree, cam)
    cam_from_vehicle = invert_transform(vehicle_from_cam)
    boxes = {r["key.laser_object_id"]: r for r in _read(tree, "lidar_box") if r["key.frame_timestamp_micros"] == ts}
    projected = {
        r["key.laser_object_id"]: r
        for r in _read(tree, "projected_lidar_box")
        if r["key.frame_timestamp_micros"] == ts and r["key.camera_name"] == cam
    }
    p = "[ProjectedLiDARBoxComponent]."
    checked = 0
    for line in (tree["root"] / "synth_truth.jsonl").read_text().splitlines():
        t = json.loads(line)
        if t["image"] != ww.image_key(plan.name, ts, cam) or t["kind"] != "car":
            continue
        if t["visible_pixels"] != t["unoccluded_pixels"] or t["visible_pixels"] < 500:
            continue
        ys, xs = np.nonzero(front_view.instance == t["actor_id"])
        assert len(xs) == t["visible_pixels"]
        mx0, mx1, my0, my1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
        if mx0 == 0 or my0 == 0 or mx1 == width or my1 == height:
            continue  # truncated by the image border
        row = boxes[t["laser_object_id"]]
        corners = transform_points(cam_from_vehicle, W.lidar_box_corners(row))
        uv, _ = project_points(corners, K)
        bx0, by0 = uv.min(axis=0)
        bx1, by1 = uv.max(axis=0)
        assert bx0 <= mx0 + 1 and bx1 >= mx1 - 1 and by0 <= my0 + 1 and by1 >= my1 - 1
        # The annotation box is the tight box plus the margin: at most a few pixels more
        # than the margin's projection (at the box's nearest depth) beyond the mask.
        near = float(corners[:, 2].min())
        slack = 3 + K[0, 0] * 2 * ANNOTATION_MARGIN / near
        assert abs(bx0 - mx0) <= slack and abs(bx1 - mx1) <= slack, t["laser_object_id"]
        # projected_lidar_box is the extent of the same projected corners, clamped to the image.
        cx0, cy0, cx1, cy1 = max(bx0, 0.0), max(by0, 0.0), min(bx1, float(width)), min(by1, float(height))
        pr = projected[t["laser_object_id"]]
        np.testing.assert_allclose(
            [
                pr[p + "box.center.x"],
                pr[p + "box.center.y"],
                pr[p + "box.size.x"],
                pr[p + "box.size.y"],
            ],
            [(cx0 + cx1) / 2, (cy0 + cy1) / 2, cx1 - cx0, cy1 - cy0],
            atol=1e-6,
        )
        checked += 1
    assert checked >= 2


def test_projected_boxes_are_clamped_to_the_image(tree: dict) -> None:
    p = "[ProjectedLiDARBoxComponent]."
    sizes = {int(cam): _camera(tree, int(cam))[2:] for cam in CAMERAS}
    touching = 0
    for r in _read(tree, "projected_lidar_box"):
        width, height = sizes[r["key.camera_name"]]
        x0 = r[p + "box.center.x"] - r[p + "box.size.x"] / 2
        x1 = r[p + "box.center.x"] + r[p + "box.size.x"] / 2
        y0 = r[p + "box.center.y"] - r[p + "box.size.y"] / 2
        y1 = r[p + "box.center.y"] + r[p + "box.size.y"] / 2
        eps = 1e-6
        assert -eps <= x0 < x1 <= width + eps and -eps <= y0 < y1 <= height + eps
        touching += min(x0, y0) < eps or x1 > width - eps or y1 > height - eps
    assert touching > 0  # some boxes reach past the border and were clamped


def test_camera_boxes_and_associations(tree: dict, front_view: CameraRender) -> None:
    cam = int(W.CameraName.FRONT)
    ts = tree["plan"].timestamps[0]
    boxes = [
        r for r in _read(tree, "camera_box") if r["key.frame_timestamp_micros"] == ts and r["key.camera_name"] == cam
    ]
    assoc = {
        r["key.camera_object_id"]: r["key.laser_object_id"]
        for r in _read(tree, "camera_to_lidar_box_association")
        if r["key.frame_timestamp_micros"] == ts and r["key.camera_name"] == cam
    }
    laser_ids = {r["key.laser_object_id"] for r in _read(tree, "lidar_box")}
    assert boxes and set(assoc.values()) <= laser_ids
    by_laser = {
        ww.laser_object_id(SEED, tree["plan"].name, a.actor_id): a.actor_id
        for a in ww.segment_scene(tree["plan"]).actors
    }
    # The real data associates camera and lidar labels for pedestrians only.
    kinds = {a.actor_id: a.kind for a in ww.segment_scene(tree["plan"]).actors}
    all_assoc = _read(tree, "camera_to_lidar_box_association")
    assert all(kinds[by_laser[r["key.laser_object_id"]]] == "pedestrian" for r in all_assoc)
    c = "[CameraBoxComponent]."
    for r in boxes:
        lid = assoc.get(r["key.camera_object_id"])
        if lid is None:
            continue
        ys, xs = np.nonzero(front_view.instance == by_laser[lid])
        assert r[c + "box.size.x"] == xs.max() + 1 - xs.min()
        assert r[c + "box.center.y"] == (ys.min() + ys.max() + 1) / 2


# --------------------------------------------------------------------------- masks, determinism


def test_masks_decode_to_the_image_size(tree: dict) -> None:
    records = read_masks_table(tree["root"] / "masks.jsonl")
    assert records
    images = {
        ww.image_key(tree["plan"].name, r["key.frame_timestamp_micros"], r["key.camera_name"])
        for r in _read(tree, "camera_image")
    }
    labels = set()
    for r in records:
        assert r.image in images
        _, _, width, height = _camera(tree, int(r.image.split("/")[2]))
        assert (r.height, r.width) == (height, width)
        m = decode_rle(r.rle, r.height, r.width)
        assert m.shape == (height, width) and m.any()
        assert r.score >= 0.5
        labels.add(r.label)
    assert "car" in labels


def _hash_tree(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_output_is_byte_identical_across_runs_and_worker_counts(tmp_path: Path) -> None:
    scale = _tiny_scale(1)
    cams = (int(W.CameraName.FRONT),)
    ww.write_waymo(tmp_path / "a", 11, scale, workers=1, cameras=cams, progress=False)
    ww.write_waymo(tmp_path / "b", 11, scale, workers=2, cameras=cams, progress=False)
    ha, hb = _hash_tree(tmp_path / "a"), _hash_tree(tmp_path / "b")
    assert len(ha) == len(WRITTEN) + 3  # components + masks, truth and simulated detections
    assert ha == hb
    # A different seed gives a different world.
    other = ww.plan_segments(12, scale, cams)[0].name
    assert other != ww.plan_segments(11, scale, cams)[0].name
