"""Curation of the synthetic KITTI tree: kept rows equal the generator's truth; bad input is named."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from supnerf_bench.cli import main as cli_main
from supnerf_bench.curation.api import curate
from supnerf_bench.curation.inspect import read_object_table
from supnerf_bench.curation.schema import OBJECT_SCHEMA
from supnerf_bench.curation.views import CurationError
from supnerf_bench.formats.kitti import read_labels
from supnerf_bench.synth.kitti_writer import write_kitti
from supnerf_bench.synth.scales import get_scale

SEED = 0


def _curate(root: Path, out: Path, split: str = "all", **kw) -> dict:
    return curate("kitti", dataroot=root, split=split, out=out, workers=1, progress=False, log=lambda _m: None, **kw)


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("kitti")
    write_kitti(root, SEED, dataclasses.replace(get_scale("mini"), kitti_frames=8), workers=2, progress=False)
    return root


@pytest.fixture(scope="module")
def curated(kitti_root, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("curated") / "kitti"
    return out, _curate(kitti_root, out)


def _linked_copy(root: Path, dest: Path, frame: str) -> Path:
    """A tree of symlinks to ``root``'s files whose split ``val`` holds only ``frame``.

    Tests replace single links by broken files without rewriting 20 MB of data.
    """
    shutil.copytree(root, dest, copy_function=os.symlink)
    val = dest / "ImageSets" / "val.txt"
    val.unlink()
    val.write_text(frame + "\n")
    return dest


def _frame_with_kept_rows(curated) -> str:
    out, _ = curated
    df = read_object_table(out, ["frame_id"]).to_pandas()
    return str(df.frame_id.value_counts().index[0])


def test_kept_rows_equal_the_generator_truth(curated, kitti_root):
    out, manifest = curated
    truth = {}
    with open(kitti_root / "synth_truth.jsonl") as fh:
        for line in fh:
            r = json.loads(line)
            truth[(r["image"], r["label_index"])] = r
    df = read_object_table(out).to_pandas()
    assert len(df) == manifest["counts"]["rows"] > 0
    for row in df.itertuples():
        frame, index = row.object_id.split("_")
        assert row.frame_id == frame and row.instance_id == row.object_id and row.ann_token is None
        assert row.camera == "image_2" and row.image_path == f"training/image_2/{frame}.png"
        t = truth[(row.image_path, int(index))]
        assert t["kind"] == "car"
        # K comes from the calib file (12 significant digits): exact up to the truth's 6 decimals.
        np.testing.assert_allclose(row.K, t["K"], atol=1e-5)
        # The label file keeps 2 decimals of rotation_y, location and dimensions, so the pose
        # read back is off by up to 0.005 rad / 0.005 m (+ half of h's rounding on the centre).
        np.testing.assert_allclose(row.R_o2c, t["R_o2c"], atol=1e-2)
        np.testing.assert_allclose(row.T_o2c, t["T_o2c"], atol=1e-2)
        np.testing.assert_allclose(row.wlh, t["wlh"], atol=1e-2)
        x0, y0, x1, y1 = row.crop_box
        assert x1 - x0 == y1 - y0  # square ROI


def test_box2d_gt_is_the_label_bbox(curated, kitti_root):
    out, _ = curated
    df = read_object_table(out, ["object_id", "box2d_gt"]).to_pandas()
    cache: dict[str, list] = {}
    for row in df.itertuples():
        frame, index = row.object_id.split("_")
        if frame not in cache:
            cache[frame] = read_labels(kitti_root / "training" / "label_2" / f"{frame}.txt")
        np.testing.assert_allclose(row.box2d_gt, cache[frame][int(index)].bbox, atol=1e-9)


def test_every_kept_row_meets_the_kitti_rules(curated):
    out, manifest = curated
    df = read_object_table(out).to_pandas()
    for row in df.itertuples():
        assert row.occlusion <= 2 and row.truncation == 0.0
        assert row.T_o2c[2] > 3.0 and row.distance <= 40.0
        assert row.mask_iou >= 0.5 and row.mask_fill >= 0.5
        x0, y0, x1, y1 = row.box2d_mask
        assert (x1 - x0) * (y1 - y0) >= 1600
        assert row.num_lidar_in_mask >= 10 and len(row.lidar_uvz) == 3 * row.num_lidar_in_mask
    c = manifest["counts"]
    assert c["views"] == c["rows"] + sum(c["removed_by_rule"].values())
    assert c["removed_by_rule"]["category"] > 0  # the tree has trucks and pedestrians
    r = manifest["recipe"]
    assert r["min_roi_pixels"] == 1600 and r["min_depth"] == 3.0 and r["max_truncation"] == 0.0


def test_table_schema_and_units(curated):
    out, manifest = curated
    assert read_object_table(out).schema.equals(OBJECT_SCHEMA, check_metadata=False)
    assert [s["unit"] for s in manifest["shards"]] == ["000000-000049"]


def test_same_input_gives_identical_shards(curated, kitti_root, tmp_path):
    _, first = curated
    again = _curate(kitti_root, tmp_path / "again")
    assert [s["sha256"] for s in again["shards"]] == [s["sha256"] for s in first["shards"]]


def test_malformed_label_line_is_named_or_skipped(curated, kitti_root, tmp_path):
    frame = _frame_with_kept_rows(curated)
    root = _linked_copy(kitti_root, tmp_path / "tree", frame)
    label = root / "training" / "label_2" / f"{frame}.txt"
    lines = label.read_text().splitlines()
    label.unlink()
    lines[1] = " ".join(lines[1].split()[:14])  # drop rotation_y: 14 fields
    label.write_text("\n".join(lines) + "\n")
    with pytest.raises(CurationError, match=rf"{frame}\.txt.*line 2"):
        _curate(root, tmp_path / "err", split="val")
    m = _curate(root, tmp_path / "skip", split="val", on_error="skip")
    assert m["counts"]["skipped_records"] == 1
    assert f"{frame}.txt" in m["skipped"][0] and "line 2" in m["skipped"][0]
    assert m["counts"]["rows"] > 0  # the other lines of the frame are still curated
    ids = read_object_table(tmp_path / "skip", ["object_id"]).to_pandas().object_id
    assert f"{frame}_1" not in set(ids)


def test_missing_velodyne_file_is_named(curated, kitti_root, tmp_path):
    frame = _frame_with_kept_rows(curated)
    root = _linked_copy(kitti_root, tmp_path / "tree", frame)
    (root / "training" / "velodyne" / f"{frame}.bin").unlink()
    with pytest.raises(CurationError, match=rf"velodyne/{frame}\.bin"):
        _curate(root, tmp_path / "err", split="val")
    m = _curate(root, tmp_path / "skip", split="val", on_error="skip")
    assert m["counts"]["skipped_records"] == 1 and m["counts"]["rows"] == 0


def test_unknown_split_is_refused(kitti_root, tmp_path):
    with pytest.raises(ValueError, match="unknown KITTI split"):
        _curate(kitti_root, tmp_path / "x", split="test")


def test_cli_curates_kitti(kitti_root, tmp_path):
    out = tmp_path / "cli"
    args = ["curate", "kitti", "--dataroot", str(kitti_root), "--split", "all", "--out", str(out), "--quiet"]
    assert cli_main(args) == 0
    assert json.loads((out / "manifest.json").read_text())["counts"]["rows"] > 0


def test_lidar_in_camera_2_projects_as_p2_does(kitti_root):
    from supnerf_bench.curation.kitti import _lidar_cam2
    from supnerf_bench.formats.kitti import read_calib, read_velodyne
    from supnerf_bench.geometry import project_points

    calib = read_calib(kitti_root / "training" / "calib" / "000000.txt")
    velo_path = kitti_root / "training" / "velodyne" / "000000.bin"
    pts = _lidar_cam2(velo_path, "000000", calib)
    uv, _ = project_points(pts, calib.K(2))
    # KITTI's own chain: P2 @ R0_rect @ Tr_velo_to_cam on homogeneous velodyne points.
    velo = read_velodyne(velo_path)[:, :3].astype(np.float64)
    rect = (calib.rect_from_velo() @ np.c_[velo, np.ones(len(velo))].T)[:3].T
    in_front = rect[:, 2] + calib.cam_from_rect(2)[2, 3] > 0.1  # the builder's camera-z cut
    assert in_front.sum() == len(pts)
    hom = calib.P2 @ np.c_[rect[in_front], np.ones(int(in_front.sum()))].T
    np.testing.assert_allclose(uv, (hom[:2] / hom[2]).T, atol=1e-6)
