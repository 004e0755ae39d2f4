"""Curation of nuScenes-synth: kept rows equal the generator's truth; tables are deterministic and resumable."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from supnerf_bench.cli import main as cli_main
from supnerf_bench.curation.api import curate
from supnerf_bench.curation.schema import OBJECT_SCHEMA
from supnerf_bench.curation.table import read_object_table
from supnerf_bench.curation.views import CurationError

from .nuscenes_files import kept_sweep


def _curate(root: Path, out: Path, **kw) -> dict:
    return curate("nuscenes", dataroot=root, split="all", out=out, workers=1, progress=False, log=lambda _m: None, **kw)


@pytest.fixture(scope="module")
def curated(nuscenes_root, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("curated") / "nusc"
    return out, _curate(nuscenes_root, out)


def test_kept_rows_equal_the_generator_truth(curated, nuscenes_root):
    out, manifest = curated
    truth = {}
    with open(nuscenes_root / "synth_truth.jsonl") as fh:
        for line in fh:
            r = json.loads(line)
            truth[(r["image"], r["ann_token"])] = r
    df = read_object_table(out).to_pandas()
    assert len(df) == manifest["counts"]["rows"] >= 20
    for row in df.itertuples():
        t = truth[(row.image_path, row.ann_token)]
        assert t["kind"] == "car"
        np.testing.assert_allclose(row.R_o2c, t["R_o2c"], atol=1e-6)
        np.testing.assert_allclose(row.T_o2c, t["T_o2c"], atol=1e-6)
        np.testing.assert_allclose(row.K, t["K"], atol=1e-9)
        np.testing.assert_allclose(row.wlh, t["wlh"], atol=1e-9)
        np.testing.assert_allclose(row.box2d_gt, t["box2d_corners"], atol=1e-4)
        assert row.mask_iou >= 0.5 and row.mask_fill >= 0.5 and row.distance <= 40
        assert row.num_lidar_in_mask >= 5 and len(row.lidar_uvz) == 3 * row.num_lidar_in_mask
        x0, y0, x1, y1 = row.crop_box
        assert x1 - x0 == y1 - y0  # square ROI


def test_night_scene_is_removed_by_the_daytime_rule(curated):
    out, manifest = curated
    assert manifest["counts"]["removed_by_rule"]["daytime"] > 0
    df = read_object_table(out, ["image_path"]).to_pandas()
    assert not any("-19-" in p or "-20-" in p or "-21-" in p for p in df.image_path)


def test_manifest_counts_add_up_and_shards_have_checksums(curated):
    out, m = curated
    c = m["counts"]
    assert c["views"] == c["rows"] + sum(c["removed_by_rule"].values())
    assert sum(s["rows"] for s in m["shards"]) == c["rows"]
    for s in m["shards"]:
        assert (out / s["file"]).exists() and len(s["sha256"]) == 64
    assert m["recipe"]["min_roi_pixels"] == 2500 and m["recipe"]["min_lidar_in_mask"] == 5


def test_table_loads_in_pandas_and_duckdb_with_one_schema(curated):
    duckdb = pytest.importorskip("duckdb")
    out, m = curated
    table = read_object_table(out)
    assert table.schema.equals(OBJECT_SCHEMA, check_metadata=False)
    df = pd.read_parquet(out / "data")
    assert len(df) == m["counts"]["rows"] and df.object_id.is_unique
    n = duckdb.sql(f"SELECT count(*) FROM read_parquet('{out}/**/*.parquet') WHERE distance < 40").fetchone()[0]
    assert n == m["counts"]["rows"]


def test_same_input_gives_byte_identical_shards(curated, nuscenes_root, tmp_path):
    out, m = curated
    again = _curate(nuscenes_root, tmp_path / "again")
    assert [s["sha256"] for s in again["shards"]] == [s["sha256"] for s in m["shards"]]
    two = curate(
        "nuscenes",
        dataroot=nuscenes_root,
        split="all",
        out=tmp_path / "two",
        workers=2,
        progress=False,
        log=lambda _m: None,
    )
    assert [s["sha256"] for s in two["shards"]] == [s["sha256"] for s in m["shards"]]


def test_limit_keeps_n_random_objects_deterministically(nuscenes_root, tmp_path):
    a = _curate(nuscenes_root, tmp_path / "a", limit=7, seed=3)
    _curate(nuscenes_root, tmp_path / "b", limit=7, seed=3)
    assert a["counts"]["rows"] == 7 and a["counts"]["removed_by_limit"] > 0
    ids_a = sorted(read_object_table(tmp_path / "a", ["object_id"]).column("object_id").to_pylist())
    ids_b = sorted(read_object_table(tmp_path / "b", ["object_id"]).column("object_id").to_pylist())
    assert ids_a == ids_b


def test_a_world_written_by_synth_is_recorded_as_synthetic(curated, nuscenes_root, tmp_path):
    # The fixture writes the dataset alone (no synth_manifest.json above it): a plain dataroot.
    assert curated[1]["source"]["synthetic"] is False
    world = tmp_path / "world"
    world.mkdir()
    (world / "nuscenes").symlink_to(nuscenes_root, target_is_directory=True)
    (world / "synth_manifest.json").write_text(json.dumps({"datasets": {"nuscenes": {}}}))
    assert _curate(world / "nuscenes", tmp_path / "t", limit=2)["source"]["synthetic"] is True
    # The manifest alone (another dataset's folder, no generator truth in it) is not enough.
    (world / "kitti").mkdir()
    from supnerf_bench.synth.cache import is_synthetic_dataroot

    assert not is_synthetic_dataroot(world / "kitti", "kitti")
    assert not is_synthetic_dataroot(nuscenes_root, "nuscenes")


def test_killed_run_resumes_to_the_uninterrupted_table(curated, nuscenes_root, tmp_path):
    out, m = curated
    target = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "supnerf_bench.cli",
        "curate",
        "nuscenes",
        "--dataroot",
        str(nuscenes_root),
        "--split",
        "all",
        "--out",
        str(target),
        "--workers",
        "1",
        "--quiet",
    ]
    # Killed at the commit point after its first shard: a poll for the file raced the faster curation
    # (the tiny world's shards can all land before the poll's kill does).
    env = {**os.environ, "SUPBENCH_KILL_AT": "curate.shard_done:1"}
    assert subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode == -9
    done = list((target / "data").glob("part-*.parquet"))
    assert not (target / "manifest.json").exists()
    assert 1 <= len(done) < len(m["shards"])
    resumed = _curate(nuscenes_root, target)
    assert resumed["_resumed_shards"] == len(done)
    assert [s["sha256"] for s in resumed["shards"]] == [s["sha256"] for s in m["shards"]]


def test_pred_instance_layout_gives_the_same_table(curated, nuscenes_root, tmp_path):
    from supnerf_bench.masks import read_masks_table, write_pred_instance_layout

    out, m = curated
    root = tmp_path / "root"
    shutil.copytree(nuscenes_root, root)
    (root / "masks.jsonl").unlink()
    write_pred_instance_layout(read_masks_table(nuscenes_root / "masks.jsonl"), root)
    alt = _curate(root, tmp_path / "alt", masks=root / "pred_instance")
    assert alt["counts"]["rows"] == m["counts"]["rows"]
    a = read_object_table(out, ["object_id", "box2d_mask"]).to_pandas().sort_values("object_id")
    b = read_object_table(tmp_path / "alt", ["object_id", "box2d_mask"]).to_pandas().sort_values("object_id")
    assert list(a.object_id) == list(b.object_id)


def test_cli_curate_and_inspect_end_to_end(nuscenes_root, tmp_path, capsys):
    out = tmp_path / "cli"
    assert (
        cli_main(
            ["curate", "nuscenes", "--dataroot", str(nuscenes_root), "--split", "all", "--out", str(out), "--quiet"]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "rows written" in text and "removed by rule" in text and str(out) in text
    png = tmp_path / "obj.png"
    assert cli_main(["inspect", str(out), "--png", str(png)]) == 0
    assert png.exists() and "object views" in capsys.readouterr().out
    assert cli_main(["inspect", str(out), "--object", "nope"]) == 2


# ---------------------------------------------------------------------------------------------------
# Bad input: one clear message naming the file and the record; skip mode counts instead.


def _broken_copy(nuscenes_root: Path, tmp_path: Path) -> Path:
    root = tmp_path / "broken"
    shutil.copytree(nuscenes_root, root)
    return root


def _first_kept_image(curated) -> str:
    out, _ = curated
    return read_object_table(out, ["image_path"]).column("image_path").to_pylist()[0]


def test_missing_dataroot_and_table(tmp_path, nuscenes_root):
    with pytest.raises(CurationError, match="dataroot not found"):
        _curate(tmp_path / "nope", tmp_path / "o")
    root = _broken_copy(nuscenes_root, tmp_path)
    version = next(p for p in root.glob("v1.0-*"))
    (version / "sample_annotation.json").unlink()
    with pytest.raises(CurationError, match=r"sample_annotation\.json.*table missing"):
        _curate(root, tmp_path / "o")


def test_malformed_json_table(tmp_path, nuscenes_root):
    root = _broken_copy(nuscenes_root, tmp_path)
    version = next(p for p in root.glob("v1.0-*"))
    (version / "sample.json").write_text('[{"token": "x",')
    with pytest.raises(CurationError, match=r"sample\.json \[line 1 column \d+\]: malformed JSON"):
        _curate(root, tmp_path / "o")


def test_corrupt_and_missing_images_stop_or_are_skipped(curated, tmp_path, nuscenes_root):
    image = _first_kept_image(curated)
    root = _broken_copy(nuscenes_root, tmp_path)
    data = (root / image).read_bytes()
    (root / image).write_bytes(data[: len(data) // 3])
    with pytest.raises(CurationError) as err:
        _curate(root, tmp_path / "o1")
    assert image.split("/")[-1] in str(err.value) and "corrupt image" in str(err.value)
    assert not (tmp_path / "o1" / "manifest.json").exists()
    m = _curate(root, tmp_path / "o2", on_error="skip")
    assert m["counts"]["skipped_records"] == 1 and image.split("/")[-1] in m["skipped"][0]
    (root / image).unlink()
    with pytest.raises(CurationError, match="image file not found"):
        _curate(root, tmp_path / "o3")


def test_missing_lidar_file(tmp_path, nuscenes_root, nuscenes_table):
    root = _broken_copy(nuscenes_root, tmp_path)
    pcd = kept_sweep(root, nuscenes_table)
    pcd.unlink()
    with pytest.raises(CurationError, match=rf"{re.escape(pcd.name)}.*lidar file not found"):
        _curate(root, tmp_path / "o")


def test_rle_of_the_wrong_size_and_rows_for_unknown_images(tmp_path, nuscenes_root):
    root = _broken_copy(nuscenes_root, tmp_path)
    lines = (root / "masks.jsonl").read_text().splitlines()
    rec = json.loads(lines[0])
    rec["height"] = rec["height"] - 10
    bad = root / "bad_size.jsonl"
    bad.write_text("\n".join([json.dumps(rec)] + lines[1:]) + "\n")
    with pytest.raises(CurationError, match=r"bad_size\.jsonl.*mask size"):
        _curate(root, tmp_path / "o1", masks=bad)
    rec = json.loads(lines[0])
    rec["image"] = "samples/CAM_FRONT/not_there.jpg"
    unknown = root / "unknown.jsonl"
    unknown.write_text("\n".join(lines + [json.dumps(rec)]) + "\n")
    with pytest.raises(CurationError, match=r"not_there\.jpg"):
        _curate(root, tmp_path / "o2", masks=unknown)
    malformed = root / "malformed.jsonl"
    malformed.write_text(lines[0] + "\n{oops\n")
    with pytest.raises(CurationError, match=r"malformed\.jsonl:2: malformed JSON"):
        _curate(root, tmp_path / "o3", masks=malformed)
    with pytest.raises(CurationError, match="unknown masks format"):
        _curate(root, tmp_path / "o4", masks=root / "masks.txt")


def test_nan_pose_names_the_annotation(tmp_path, nuscenes_root, curated):
    root = _broken_copy(nuscenes_root, tmp_path)
    version = next(p for p in root.glob("v1.0-*"))
    anns = json.loads((version / "sample_annotation.json").read_text())
    out, _ = curated
    token = read_object_table(out, ["ann_token"]).column("ann_token").to_pylist()[0]
    for a in anns:
        if a["token"] == token:
            a["translation"][0] = float("nan")
    (version / "sample_annotation.json").write_text(json.dumps(anns))
    with pytest.raises(CurationError, match=rf"sample_annotation\.json \[{token}\].*not finite"):
        _curate(root, tmp_path / "o")


def test_ray_engine_gives_the_identical_table(curated, nuscenes_root, tmp_path):
    # Ray removed its single-process local mode; a local Ray instance on this machine stands in.
    pytest.importorskip("ray")
    out, m = curated
    # The Ray driver runs in its own process, as a user runs it (Ray's leftover gRPC threads must
    # not share the test process's exit).
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "supnerf_bench.cli",
            "curate",
            "nuscenes",
            "--dataroot",
            str(nuscenes_root),
            "--split",
            "all",
            "--out",
            str(tmp_path / "ray"),
            "--workers",
            "2",
            "--engine",
            "ray",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    ray_m = json.loads((tmp_path / "ray" / "manifest.json").read_text())
    assert [s["sha256"] for s in ray_m["shards"]] == [s["sha256"] for s in m["shards"]]
