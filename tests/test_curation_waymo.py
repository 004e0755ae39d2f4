"""Curation of the synthetic Waymo v2 tree: kept rows equal the generator's truth, the rules hold,
bad input names its file, and the table is deterministic.

One tiny tree (1 segment, 1 frame, the FRONT and FRONT_RIGHT cameras) is written once per module;
tests that break the input edit a copy of it.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest

from supnerf_bench.cli import main as cli_main
from supnerf_bench.curation import waymo as builder
from supnerf_bench.curation.api import curate
from supnerf_bench.curation.inspect import read_object_table
from supnerf_bench.curation.recipe import default_recipe
from supnerf_bench.curation.schema import OBJECT_SCHEMA
from supnerf_bench.curation.views import CurationError
from supnerf_bench.formats import waymo_v2 as W
from supnerf_bench.geometry import box_corners, project_points, projected_box_extent

SEED = 0
SPLIT = "validation"
CAMERAS = (int(W.CameraName.FRONT), int(W.CameraName.FRONT_RIGHT))


def _curate(root: Path, out: Path, **kw) -> dict:
    return curate("waymo", dataroot=root, split=SPLIT, out=out, workers=1, progress=False, log=lambda _m: None, **kw)


@pytest.fixture(scope="module")
def waymo_root(tmp_path_factory, tiny_scale) -> Path:
    from supnerf_bench.synth.waymo_writer import write_waymo

    assert tiny_scale.waymo_split == SPLIT and tiny_scale.waymo_segments == 1
    root = tmp_path_factory.mktemp("waymo")
    write_waymo(root, SEED, tiny_scale, workers=2, cameras=CAMERAS, progress=False)
    return root


@pytest.fixture(scope="module")
def curated(waymo_root, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("curated") / "waymo"
    return out, _curate(waymo_root, out)


@pytest.fixture()
def copy_root(waymo_root, tmp_path) -> Path:
    """A private copy of the tree that a test may break."""
    root = tmp_path / "waymo"
    shutil.copytree(waymo_root, root)
    return root


def _segment(root: Path) -> str:
    (segment,) = W.list_segments(root, SPLIT)
    return segment


def test_kept_rows_equal_the_generator_truth(curated, waymo_root):
    out, manifest = curated
    truth = {}
    with open(waymo_root / "synth_truth.jsonl") as fh:
        for line in fh:
            r = json.loads(line)
            truth[(r["image"], r["laser_object_id"])] = r
    df = read_object_table(out).to_pandas()
    assert len(df) == manifest["counts"]["rows"] > 0
    recipe = default_recipe("waymo")
    for row in df.itertuples():
        segment, ts, cam, oid = row.object_id.split("/")
        assert row.image_path == f"{segment}/{ts}/{cam}" and row.frame_id == f"{segment}/{ts}"
        assert row.instance_id == f"{segment}/{oid}" and row.ann_token is None
        assert row.camera == W.CameraName(int(cam)).name and row.dataset == "waymo" and row.split == SPLIT
        t = truth[(row.image_path, oid)]
        assert t["kind"] == "car"  # trucks are TYPE_VEHICLE too, but not car-sized
        np.testing.assert_allclose(row.K, t["K"], atol=1e-6)
        np.testing.assert_allclose(row.R_o2c, t["R_o2c"], atol=1e-6)
        np.testing.assert_allclose(row.T_o2c, t["T_o2c"], atol=1e-6)
        np.testing.assert_allclose(row.wlh, t["wlh"], atol=1e-6)
        # GT 2D box = extent of the projected 3D corners, all inside the image.
        K = np.reshape(t["K"], (3, 3))
        corners = box_corners(np.array(t["wlh"]), np.reshape(t["R_o2c"], (3, 3)), np.array(t["T_o2c"]))
        uv, z = project_points(corners, K)
        np.testing.assert_allclose(row.box2d_gt, projected_box_extent(uv), atol=1e-6)
        h, w = row.image_hw
        assert (z > 0).all() and (uv >= 0).all() and (uv[:, 0] <= w).all() and (uv[:, 1] <= h).all()
        # Every threshold of the Waymo recipe.
        bx = row.box2d_mask
        assert (bx[2] - bx[0]) * (bx[3] - bx[1]) >= recipe.min_roi_pixels == 2500
        assert row.mask_iou >= 0.5 and row.mask_fill >= 0.5 and row.mask_score >= 0.5
        assert row.distance <= 40 and abs(row.distance - np.linalg.norm(t["T_o2c"])) < 1e-6
        assert row.num_lidar_in_mask >= recipe.min_lidar_in_mask == 10
        assert len(row.lidar_uvz) == 3 * row.num_lidar_in_mask
        x0, y0, x1, y1 = row.crop_box
        assert x1 - x0 == y1 - y0  # square ROI


def test_counts_add_up_and_table_has_the_nuscenes_schema(curated):
    out, m = curated
    c = m["counts"]
    assert c["views"] == c["rows"] + sum(c["removed_by_rule"].values())
    assert c["removed_by_rule"]["fully_in_image"] > 0 and c["skipped_records"] == 0
    assert m["recipe"]["dataset"] == "waymo" and m["recipe"]["min_lidar_in_mask"] == 10
    assert m["recipe"]["crop_margin"] == 15 and m["recipe"]["daytime_time_of_day"] == "Day"
    assert read_object_table(out).schema.equals(OBJECT_SCHEMA, check_metadata=False)


def test_same_input_gives_identical_shards(curated, waymo_root, tmp_path):
    _, first = curated
    again = _curate(waymo_root, tmp_path / "again")
    assert [s["sha256"] for s in again["shards"]] == [s["sha256"] for s in first["shards"]]
    assert len(first["shards"]) == 1


def test_not_day_stats_remove_everything_by_the_daytime_rule(copy_root, curated, tmp_path):
    path = W.component_path(copy_root, SPLIT, "stats", _segment(copy_root))
    table = W.read_component(copy_root, SPLIT, "stats", _segment(copy_root))
    col = "[StatsComponent].time_of_day"
    night = pa.array(["Night"] * table.num_rows, type=pa.string())
    W.write_component(table.set_column(table.schema.get_field_index(col), col, night), path)
    m = _curate(copy_root, tmp_path / "night")
    day = curated[1]["counts"]
    assert m["counts"]["rows"] == 0 and m["counts"]["views"] == day["views"]
    # Category goes first in the rule order; every other view falls to the daytime rule.
    assert m["counts"]["removed_by_rule"]["daytime"] == day["views"] - day["removed_by_rule"]["category"]


@pytest.mark.parametrize("component", ["lidar_box", "lidar", "camera_calibration", "stats", "lidar_calibration"])
def test_missing_component_names_the_file(copy_root, tmp_path, component):
    path = W.component_path(copy_root, SPLIT, component, _segment(copy_root))
    path.unlink()
    with pytest.raises(CurationError) as err:
        _curate(copy_root, tmp_path / "out")
    assert str(path) in str(err.value)
    # With --on-error skip the segment is skipped and recorded, not fatal.
    m = _curate(copy_root, tmp_path / "skip", on_error="skip")
    assert m["counts"]["rows"] == 0 and m["counts"]["skipped_records"] == 1


def test_corrupt_jpeg_names_the_parquet_file_and_the_image(copy_root, tmp_path):
    segment = _segment(copy_root)
    path = W.component_path(copy_root, SPLIT, "camera_image", segment)
    table = W.read_component(copy_root, SPLIT, "camera_image", segment)
    col = "[CameraImageComponent].image"
    front = pc.equal(table.column("key.camera_name"), int(W.CameraName.FRONT)).to_pylist()
    data = [b"not a jpeg" if f else v for f, v in zip(front, table.column(col).to_pylist())]
    table = table.set_column(table.schema.get_field_index(col), col, pa.array(data, type=pa.binary()))
    W.write_component(table, path)
    ts = table.column("key.frame_timestamp_micros")[front.index(True)].as_py()
    key = builder.image_key(segment, ts, int(W.CameraName.FRONT))
    # The image is decoded only for a kept view: without the release's fill < 0.7 cap the tiny
    # tree keeps a FRONT view for certain.
    recipe = dataclasses.replace(default_recipe("waymo"), max_mask_fill=None)
    with pytest.raises(CurationError) as err:
        _curate(copy_root, tmp_path / "out", recipe=recipe)
    assert str(path) in str(err.value) and key in str(err.value)
    # Skipping loses only that image: the FRONT_RIGHT rows remain.
    m = _curate(copy_root, tmp_path / "skip", on_error="skip", recipe=recipe)
    assert m["counts"]["skipped_records"] == 1
    df = read_object_table(tmp_path / "skip", ["camera"]).to_pandas()
    assert set(df.camera) <= {"FRONT_RIGHT"}


def test_known_images_are_the_camera_image_keys(waymo_root):
    source = builder.WaymoSource(str(waymo_root), SPLIT, default_recipe("waymo"), None)
    segment = _segment(waymo_root)
    table = W.read_component(waymo_root, SPLIT, "camera_image", segment)
    expected = {
        builder.image_key(segment, ts, cam)
        for ts, cam in zip(
            table.column("key.frame_timestamp_micros").to_pylist(), table.column("key.camera_name").to_pylist()
        )
    }
    assert builder.known_images(source) == expected and len(expected) == len(CAMERAS)
    assert builder.segment_units(source) == [segment]


def test_category_keeps_car_sized_vehicles_only():
    recipe = default_recipe("waymo")
    p = "[LiDARBoxComponent]."

    def box(kind: W.BoxType, length: float, height: float) -> dict:
        return {p + "type": int(kind), p + "box.size.x": length, p + "box.size.z": height}

    assert builder._is_car(box(W.BoxType.TYPE_VEHICLE, 4.6, 1.7), recipe)
    assert not builder._is_car(box(W.BoxType.TYPE_VEHICLE, 7.5, 3.0), recipe)  # a truck
    assert not builder._is_car(box(W.BoxType.TYPE_VEHICLE, 4.6, 2.8), recipe)  # a tall van
    assert not builder._is_car(box(W.BoxType.TYPE_PEDESTRIAN, 0.5, 1.7), recipe)


def test_box_in_camera_behind_outside_partial_and_full():
    K = np.array([[1000.0, 0, 960], [0, 1000, 640], [0, 0, 1]])
    wlh, R = np.array([2.0, 4.0, 1.5]), np.eye(3)
    hw = (1280, 1920)
    assert builder.box_in_camera(box_corners(wlh, R, [0, 0, 20]), K, hw) == (True, True)
    assert builder.box_in_camera(box_corners(wlh, R, [0, 0, -20]), K, hw) == (False, False)  # behind
    assert builder.box_in_camera(box_corners(wlh, R, [100, 0, 20]), K, hw) == (False, False)  # outside
    assert builder.box_in_camera(box_corners(wlh, R, [19, 0, 20]), K, hw) == (True, False)  # cut at the edge
    assert builder.box_in_camera(box_corners(wlh, R, [0, 0, 1.0]), K, hw) == (True, False)  # straddles z = 0


def test_cli_curate_waymo(waymo_root, tmp_path, capsys):
    out = tmp_path / "cli"
    assert (
        cli_main(
            [
                "curate",
                "waymo",
                "--dataroot",
                str(waymo_root),
                "--split",
                SPLIT,
                "--out",
                str(out),
                "--quiet",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    assert (out / "manifest.json").exists() and "rows written" in capsys.readouterr().out
