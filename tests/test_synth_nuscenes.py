"""nuScenes-synth loads with the official devkit and its boxes, lidar and masks agree with the pixels."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
from nuscenes.utils.geometry_utils import BoxVisibility, points_in_box, view_points
from nuscenes.utils.splits import create_splits_scenes
from PIL import Image

from supnerf_bench.masks import decode_rle, read_masks_table
from supnerf_bench.synth import nuscenes_writer as nw
from supnerf_bench.synth.world import ANNOTATION_MARGIN

from .conftest import SEED

TABLES = (
    "category",
    "attribute",
    "visibility",
    "instance",
    "sensor",
    "calibrated_sensor",
    "ego_pose",
    "log",
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
    "map",
)


@pytest.fixture(scope="module")
def nusc(nuscenes_root, tiny_scale) -> NuScenes:
    return NuScenes(tiny_scale.nuscenes_version, str(nuscenes_root), verbose=False)


@pytest.fixture(scope="module")
def truth(nuscenes_root) -> list[dict]:
    with open(nuscenes_root / "synth_truth.jsonl") as fh:
        return [json.loads(line) for line in fh]


def _locate(nusc: NuScenes, tiny_scale, sd_token: str) -> tuple[int, int, str]:
    """(scene index, sample index, channel) of a camera sample_data."""
    sd = nusc.get("sample_data", sd_token)
    sample = nusc.get("sample", sd["sample_token"])
    scene = nusc.get("scene", sample["scene_token"])
    names = [s.name for s in tiny_scale.nuscenes_scenes]
    k = 0
    tok = scene["first_sample_token"]
    while tok != sample["token"]:
        tok = nusc.get("sample", tok)["next"]
        k += 1
    return names.index(scene["name"]), k, sd["channel"]


def test_all_thirteen_tables_and_devkit_structure(nusc, nuscenes_root, tiny_scale):
    for name in TABLES:
        assert (nuscenes_root / tiny_scale.nuscenes_version / f"{name}.json").exists()
    assert len(nusc.scene) == 2
    sample = nusc.sample[0]
    assert set(sample["data"]) == {c.channel for c in nw.CAMERAS} | {"LIDAR_TOP"}
    assert len(sample["anns"]) > 0
    # Every map file is a real PNG the devkit can open.
    for m in nusc.map:
        Image.open(nuscenes_root / m["filename"]).load()


def test_scene_names_fall_in_the_devkit_splits(nusc):
    splits = create_splits_scenes(verbose=False)
    names = {s["name"] for s in nusc.scene}
    assert "scene-0103" in names and "scene-0103" in splits["val"] and "scene-0103" in splits["mini_val"]
    assert "scene-1077" in names and "scene-1077" in splits["train"]


def test_night_scene_has_a_night_log_and_description(nusc):
    night = [s for s in nusc.scene if s["name"] == "scene-1077"][0]
    day = [s for s in nusc.scene if s["name"] == "scene-0103"][0]

    def hour(scene: dict) -> int:
        return int(nusc.get("log", scene["log_token"])["logfile"].split("-")[4])

    assert hour(night) >= 18 and "night" in night["description"].lower()
    assert hour(day) < 18 and "night" not in day["description"].lower()


def test_night_images_are_much_darker(nusc, nuscenes_root):
    def mean_brightness(scene_name: str) -> float:
        scene = [s for s in nusc.scene if s["name"] == scene_name][0]
        sample = nusc.get("sample", scene["first_sample_token"])
        path = nuscenes_root / nusc.get("sample_data", sample["data"]["CAM_FRONT"])["filename"]
        return float(np.asarray(Image.open(path)).mean())

    assert mean_brightness("scene-1077") < 0.4 * mean_brightness("scene-0103")


def test_ego_moves_and_cars_are_seen_from_several_views(nusc, truth):
    scene = nusc.scene[0]
    first = nusc.get("sample", scene["first_sample_token"])
    last = nusc.get("sample", scene["last_sample_token"])
    p0 = np.array(nusc.get("ego_pose", first["data"]["LIDAR_TOP"])["translation"])
    p1 = np.array(nusc.get("ego_pose", last["data"]["LIDAR_TOP"])["translation"])
    assert np.linalg.norm(p1 - p0) > 2.0
    views: dict[str, set[str]] = {}
    for row in truth:
        if row["kind"] == "car" and row["visible_pixels"] > 2500:
            views.setdefault(row["instance_token"], set()).add(row["image"])
    assert sum(len(v) >= 2 for v in views.values()) >= 5


def test_projected_boxes_match_rendered_masks_of_unoccluded_cars(nusc, tiny_scale, truth):
    by_view = {(r["image"], r["ann_token"]): r for r in truth}
    checked = 0
    for sample in nusc.sample:
        for cam in nw.CAMERAS:
            sd_token = sample["data"][cam.channel]
            path, boxes, K = nusc.get_sample_data(sd_token, box_vis_level=BoxVisibility.ALL)
            rel = nusc.get("sample_data", sd_token)["filename"]
            render = None
            for box in boxes:
                row = by_view.get((rel, box.token))
                if row is None or row["kind"] != "car" or row["visible_pixels"] != row["unoccluded_pixels"]:
                    continue
                if row["visible_pixels"] < 400:
                    continue
                if render is None:
                    render = nw.render_view(SEED, tiny_scale, *_locate(nusc, tiny_scale, sd_token))
                # The car fills its tight box: the annotation box less its margin on every side.
                tight = box.copy()
                tight.wlh = box.wlh - 2 * ANNOTATION_MARGIN
                uv = view_points(tight.corners(), K, normalize=True)[:2].T
                proj = np.concatenate([uv.min(0), uv.max(0)])
                ys, xs = np.nonzero(render.instance == row["actor_id"])
                mask_box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)
                # Level cameras: a box corner's column depends only on its ground footprint,
                # which the car's body fills, so horizontal extents agree to the pixel.
                assert abs(mask_box[0] - proj[0]) <= 3 and abs(mask_box[2] - proj[2]) <= 3, (rel, row["actor_id"])
                assert mask_box[1] >= proj[1] - 3 and mask_box[3] <= proj[3] + 3
                assert _iou(mask_box, proj) >= 0.85, (rel, row["actor_id"], mask_box, proj)
                checked += 1
    assert checked >= 10


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def test_lidar_points_on_cars_fall_inside_their_instance_masks(nusc, tiny_scale, truth, monkeypatch):
    import nuscenes.nuscenes as nusc_module

    ann_to_actor = {r["ann_token"]: r["actor_id"] for r in truth}
    inside = total = 0
    original = LidarPointCloud.from_file
    for sample in nusc.sample[:3]:
        lidar_token = sample["data"]["LIDAR_TOP"]
        _, lidar_boxes, _ = nusc.get_sample_data(lidar_token)
        cloud = original(nusc.get_sample_data_path(lidar_token))
        for cam in nw.CAMERAS:
            cam_token = sample["data"][cam.channel]
            render = nw.render_view(SEED, tiny_scale, *_locate(nusc, tiny_scale, cam_token))
            for box in lidar_boxes:
                if box.name != "vehicle.car" or box.token not in ann_to_actor:
                    continue
                keep = points_in_box(box, cloud.points[:3], wlh_factor=1.02)
                if keep.sum() < 5:
                    continue
                only_car = LidarPointCloud(cloud.points[:, keep].copy())
                monkeypatch.setattr(nusc_module.LidarPointCloud, "from_file", classmethod(lambda cls, p: only_car))
                pts, _, _ = nusc.explorer.map_pointcloud_to_image(lidar_token, cam_token)
                monkeypatch.setattr(nusc_module.LidarPointCloud, "from_file", original)
                if pts.shape[1] == 0:
                    continue
                u = np.clip(pts[0].astype(int), 0, nw.IMAGE_W - 1)
                v = np.clip(pts[1].astype(int), 0, nw.IMAGE_H - 1)
                hit = render.instance[v, u] == ann_to_actor[box.token]
                visible = render.instance[v, u] >= 0
                # A point the camera cannot see (hidden behind another object from the
                # camera's position) says nothing about the mask: count the visible ones.
                inside += int(hit.sum())
                total += int(visible.sum())
    assert total > 200
    assert inside / total >= 0.95, (inside, total)


def test_masks_decode_to_image_size_and_match_instances(nuscenes_root):
    records = read_masks_table(nuscenes_root / "masks.jsonl")
    assert len(records) > 20
    labels = {r.label for r in records}
    assert "car" in labels
    for r in records[:50]:
        m = decode_rle(r.rle, r.height, r.width)
        assert m.shape == (nw.IMAGE_H, nw.IMAGE_W) and m.any()
        assert (nuscenes_root / r.image).exists()
        assert 0.5 <= r.score <= 1.0


def test_simulated_detections_are_labelled_and_calibrated(nusc, nuscenes_root):
    with open(nuscenes_root / "detections" / "fcos3d_simulated.json") as fh:
        det = json.load(fh)
    assert det["meta"]["simulated"] is True and "SIMULATED" in det["meta"]["description"]
    assert set(det["results"]) == {s["token"] for s in nusc.sample}
    errors = []
    for sample_token, dets in det["results"].items():
        anns = [nusc.get("sample_annotation", a) for a in nusc.get("sample", sample_token)["anns"]]
        for d in dets:
            assert {
                "sample_token",
                "translation",
                "size",
                "rotation",
                "velocity",
                "detection_name",
                "detection_score",
                "attribute_name",
            } <= set(d)
            if d["detection_name"] != "car":
                continue
            dist = [np.linalg.norm(np.subtract(a["translation"], d["translation"])) for a in anns]
            errors.append(min(dist))
    assert len(errors) > 30
    assert 0.3 < float(np.mean(errors)) < 1.5


def test_same_seed_gives_identical_files(tmp_path, tiny_scale, nuscenes_root):
    import dataclasses
    import hashlib

    one_scene = dataclasses.replace(
        tiny_scale, nuscenes_scenes=tiny_scale.nuscenes_scenes[:1], nuscenes_samples_per_scene=2
    )

    def digest(root: Path) -> dict[str, str]:
        return {
            str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file()
        }

    a, b = tmp_path / "a", tmp_path / "b"
    nw.write_nuscenes(a, SEED, one_scene, workers=1, progress=False)
    nw.write_nuscenes(b, SEED, one_scene, workers=2, progress=False)
    assert digest(a) == digest(b)
    c = tmp_path / "c"
    nw.write_nuscenes(c, SEED + 1, one_scene, workers=1, progress=False)
    assert digest(a) != digest(c)


def test_no_lidar_return_lies_near_an_annotation_box_face(nusc):
    """Every return a rule could count (inside a box, above its bottom 10 %) is at least 5 mm from
    every face: the annotation boxes leave their actors a margin, so float32 files and float64
    readers agree on every count."""
    checked = 0
    for sample in nusc.sample:
        lidar_token = sample["data"]["LIDAR_TOP"]
        _, boxes, _ = nusc.get_sample_data(lidar_token)
        pts = LidarPointCloud.from_file(nusc.get_sample_data_path(lidar_token)).points[:3].T.astype(np.float64)
        for box in boxes:
            w, l, h = box.wlh
            local = (pts - box.center) @ box.rotation_matrix  # box frame: x length, y width, z up
            half = np.array([l, w, h]) / 2
            near = np.all(np.abs(local) < half + 0.005, axis=1) & (local[:, 2] > -h / 2 + 0.1 * h)
            if not near.any():
                continue
            gap = np.abs(half - np.abs(local[near])).min()
            assert gap > 0.005, (box.token, box.name, float(gap))
            checked += 1
    assert checked >= 20


def test_one_scene_written_alone_is_the_same_as_in_the_whole_world(tmp_path, tiny_scale, nuscenes_root):
    """The last scene (index 1, the night one) written alone: its files are byte for byte the whole
    world's, and each of its table rows is one of the whole world's (a map lists only its own logs)."""
    import filecmp

    last = tiny_scale.nuscenes_scenes[-1].name
    sub = tmp_path / "sub"
    info = nw.write_nuscenes(sub, SEED, tiny_scale, workers=2, progress=False, scenes={last})
    assert info["scenes"] == 1 and info["samples"] == tiny_scale.nuscenes_samples_per_scene
    files = [p for p in sub.rglob("*") if p.is_file() and p.suffix in (".jpg", ".bin")]
    assert len(files) == 7 * tiny_scale.nuscenes_samples_per_scene
    assert all(filecmp.cmp(p, nuscenes_root / p.relative_to(sub), shallow=False) for p in files)
    version = tiny_scale.nuscenes_version
    for table in TABLES:
        rows = json.loads((sub / version / f"{table}.json").read_text())
        whole = {
            json.dumps(r, sort_keys=True) for r in json.loads((nuscenes_root / version / f"{table}.json").read_text())
        }
        if table == "map":
            rows = [{k: v for k, v in r.items() if k != "log_tokens"} for r in rows]
            whole = {
                json.dumps({k: v for k, v in json.loads(r).items() if k != "log_tokens"}, sort_keys=True) for r in whole
            }
        assert rows and all(json.dumps(r, sort_keys=True) in whole for r in rows), table
    scenes = json.loads((sub / version / "scene.json").read_text())
    assert [s["name"] for s in scenes] == [last]
    for name in ("masks.jsonl", "synth_truth.jsonl"):
        lines = (sub / name).read_text().splitlines()
        assert lines and set(lines) <= set((nuscenes_root / name).read_text().splitlines())


@pytest.mark.parametrize(
    ("datasets", "split", "message"),
    [
        (("nuscenes",), "valid", "unknown nuScenes split 'valid'"),
        (("nuscenes",), "test", "has no nuScenes scene in split 'test'"),
        (("kitti",), "val", "not the nuscenes dataset"),
    ],
)
def test_nuscenes_split_that_cannot_be_written_is_refused(tmp_path, datasets, split, message):
    from supnerf_bench.synth.generate import SynthError, generate_world

    with pytest.raises(SynthError, match=message):
        generate_world(tmp_path / "w", datasets=datasets, nuscenes_split=split, progress=False)
    assert not (tmp_path / "w").exists()
