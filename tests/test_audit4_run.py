"""The fourth audit's findings in the run stage and the exports (issue 34: items 2, 14, 16, 17, 18, 20)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pandas as pd
import pytest

from supnerf_bench.cli import main as cli_main
from supnerf_bench.cli import run_notes
from supnerf_bench.evaluation.starts import detections_sha256, load_detections
from supnerf_bench.evaluation.summary import summarise_results
from supnerf_bench.export.detections import ExportError, read_run
from supnerf_bench.formats.pred_det3d import PredDet3dError, load_pred_det3d
from supnerf_bench.run.driver import run_benchmark


def _row(oid: str, k: int, psnr: float, re: float, te: float, de_sum: float, points: int) -> dict:
    return {
        "object_id": oid,
        "iteration": k,
        "psnr": psnr,
        "rot_error_deg": re,
        "trans_error_m": te,
        "depth_error_sum": de_sum,
        "depth_points": points,
        "seconds": 1.0,
    }


def test_a_diverged_object_is_counted_and_left_out_of_every_mean():
    """Item 17: three objects, one with NaN metrics. Before, the summary said 3 objects, averaged 2 and
    counted the NaN object's 10 lidar points as zero error (DE 6 / 14 m instead of 6 / 4 m)."""
    rows = pd.DataFrame(
        [
            _row("a", 0, 20.0, 10.0, 1.0, 2.0, 2),
            _row("b", 0, 10.0, 30.0, 3.0, 4.0, 2),
            _row("c", 0, math.nan, math.nan, math.nan, math.nan, 10),
        ]
    )
    m = summarise_results(rows)[0]
    assert (m["objects"], m["failed"]) == (3, 1)
    assert (m["psnr"], m["rot_error_deg"], m["trans_error_m"]) == (15.0, 20.0, 2.0)
    assert m["depth_error"] == pytest.approx(6.0 / 4)
    notes = run_notes({"summary": {0: m}, "unmatched_objects": 0})
    assert notes == [
        "note: iteration 0: 1 of 3 object(s) diverged (non-finite metrics or pose): the means are over the other 2"
    ]


def test_an_unmatched_detection_is_said_on_the_command_line():
    """Item 2: the CLI's run summary says how many objects started without their detection, and how to widen it."""
    run = {
        "summary": {0: {"objects": 4, "failed": 0}},
        "unmatched_objects": 1,
        "config": {"common": {"match_radius": 2.0}},
    }
    (note,) = run_notes(run)
    assert note.startswith("note: 1 object(s) had no detection within 2 m") and "--match-radius" in note


def _write_image(folder, channel: str, stem: str, record: dict) -> None:
    (folder / channel).mkdir(parents=True, exist_ok=True)
    (folder / channel / f"{stem}.json").write_text(json.dumps(record))


EMPTY = {"classes": [], "corners_3d": [], "boxes_center": [], "boxes_yaw": []}
ONE = {
    "classes": ["car"],
    "corners_3d": [[[0.0, 0.0, 10.0]] * 8],
    "boxes_center": [[0.0, 0.0, 10.0]],
    "boxes_yaw": [0.0],
}


def test_a_pred_det3d_image_without_boxes_is_an_image_without_detections(tmp_path):
    """Item 16: a detector that found nothing in an image writes empty lists: that refused the whole run."""
    folder = tmp_path / "pred_det3d"
    _write_image(folder, "CAM_FRONT", "a", EMPTY)
    _write_image(folder, "CAM_FRONT", "b", ONE)
    dets = load_pred_det3d(folder)
    assert dets.images[("CAM_FRONT", "a")]["corners_3d"].shape == (0, 8, 3)
    assert dets.images[("CAM_FRONT", "b")]["boxes_center"].shape == (1, 3)


def test_centres_beyond_float32_are_refused_by_name(tmp_path):
    """Item 16: finite in JSON, infinite in the models' float32: rows of inf and NaN with exit 0 before."""
    folder = tmp_path / "pred_det3d"
    _write_image(folder, "CAM_FRONT", "a", {**ONE, "boxes_center": [[0.0, 0.0, 1e39]]})
    with pytest.raises(PredDet3dError, match=r"a\.json: boxes_center holds 1e\+39, beyond float32's range"):
        load_pred_det3d(folder)
    results = tmp_path / "results.json"
    box = {"detection_name": "car", "translation": [1e39, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]}
    results.write_text(json.dumps({"results": {"s": [box]}}))
    with pytest.raises(ValueError, match=r"results\['s'\]\[0\]: translation .* beyond float32's range"):
        load_detections(results)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no named pipes on this system")
def test_a_named_pipe_among_the_detections_is_skipped_not_read(tmp_path):
    """Item 16: the fingerprint read every file of the folder, a FIFO included, and hung forever."""
    folder = tmp_path / "pred_det3d"
    _write_image(folder, "CAM_FRONT", "a", ONE)
    os.mkfifo(folder / "CAM_FRONT" / "b.json")
    assert len(detections_sha256(folder)) == 64
    assert list(load_pred_det3d(folder).images) == [("CAM_FRONT", "a")]


def test_kitti_detections_are_fingerprinted_with_their_calibration(tmp_path):
    """Item 14: KITTI's pred boxes are placed with training/calib: a calibration changed between a kill and
    the rerun must change the fingerprint (it covered only the pred/*.txt listing)."""
    root = tmp_path / "training"
    (root / "pred").mkdir(parents=True)
    (root / "calib").mkdir()
    (root / "pred" / "000001.txt").write_text("Car 0 0 0 10 10 50 50 1.5 1.6 4.0 1.0 1.5 20.0 0.1\n")
    (root / "calib" / "000001.txt").write_text("P2: 700 0 600 45 0 700 180 0 0 0 1 0\n")
    before = detections_sha256(root / "pred")
    (root / "calib" / "000001.txt").write_text("P2: 700 0 600 44 0 700 180 0 0 0 1 0\n")
    assert detections_sha256(root / "pred") != before


@pytest.fixture(scope="module")
def small_run(nuscenes_table, tiny_ckpt, tmp_path_factory):
    out = tmp_path_factory.mktemp("audit4-run") / "run"
    run_benchmark("supnerf", nuscenes_table, tiny_ckpt, out, iters=0, limit=2, progress=False, log=lambda _m: None)
    return out


@pytest.mark.parametrize("name", ["run.json", "run_settings.json"])
def test_json_that_is_not_an_object_is_named_by_export_and_resume(
    small_run, nuscenes_table, tiny_ckpt, tmp_path, name, capsys
):
    """Item 20: valid JSON that is not an object (a list) gave tracebacks in both exports and in a resumed run."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    (run / name).write_text("[1, 2]")
    with pytest.raises(ExportError, match=rf"{name}: not a run"):
        read_run(run)
    for fmt in ("nuscenes-detection", "mesh"):
        args = ["export", "--format", fmt, "--results", str(run), "--out", str(tmp_path / f"out-{fmt}")]
        code = cli_main(args)
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1 and name in err, (fmt, err)
    if name == "run_settings.json":
        with pytest.raises(ValueError, match=r"run_settings\.json: not a run's settings"):
            run_benchmark(
                "supnerf", nuscenes_table, tiny_ckpt, run, iters=0, limit=3, progress=False, log=lambda _m: None
            )


def test_a_worker_reloads_a_checkpoint_retrained_at_the_same_path(nuscenes_table, tiny_ckpt, tmp_path):
    """Item 13: the worker cache (Ray's and the spawned workers') was keyed by the configuration alone: a
    second run with the checkpoint retrained at the same path recorded the new hash and evaluated the old
    weights. Keyed by the checkpoint's content, the second batch is the new model's; a file that changed
    after the run fingerprinted it is refused by name."""
    import shutil

    import torch

    from supnerf_bench.fileio import sha256_file
    from supnerf_bench.models.train import train
    from supnerf_bench.run.config import RunConfig
    from supnerf_bench.run.engines import evaluate_batch_task

    from .test_models_train import tiny

    path = tmp_path / "ckpt.pt"
    shutil.copy(tiny_ckpt, path)
    cfg = RunConfig.from_flat(method="supnerf", data=str(nuscenes_table), checkpoint=str(path), iters=0)
    first, _ = evaluate_batch_task(("toolkit", cfg, sha256_file(path), [0], frozenset()))
    torch.manual_seed(1)
    other = tiny("supnerf")
    other.render.grid = 4
    train(other, nuscenes_table, tmp_path / "retrained", steps=3, progress=False, log=lambda _m: None)
    shutil.copy(tmp_path / "retrained" / "checkpoint.pt", path)
    second, _ = evaluate_batch_task(("toolkit", cfg, sha256_file(path), [0], frozenset()))
    assert first[0].shape_code != second[0].shape_code
    with pytest.raises(ValueError, match=r"ckpt\.pt: changed since this run started"):
        evaluate_batch_task(("toolkit", cfg, "0" * 64, [0], frozenset()))


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find the worker processes")
def test_workers_end_when_their_parent_is_killed(nuscenes_table, tiny_ckpt, tmp_path):
    """Item 15: after ``kill -9`` of ``supbench run --workers 2`` its workers lived on forever (about 1 GB
    each), blocked on the dead parent's pipes. They now end with it."""
    import signal
    import subprocess
    import sys
    import time

    cmd = [sys.executable, "-m", "supnerf_bench.cli", "run", "--method", "supnerf", "--data", str(nuscenes_table)]
    cmd += ["--checkpoint", str(tiny_ckpt), "--iters", "400", "--workers", "2", "--out", str(tmp_path / "r")]
    proc = subprocess.Popen([*cmd, "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline, workers = time.time() + 120, []
    while time.time() < deadline and len(workers) < 2 and proc.poll() is None:
        time.sleep(0.2)
        # The pool's children (the spawn start method adds a resource tracker; the workers import torch).
        workers = [c for c in _children(proc.pid) if "torch" in Path(f"/proc/{c}/maps").read_text(errors="ignore")]
    assert proc.poll() is None and len(workers) >= 2, "the run ended before its workers were seen"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 15
    while time.time() < deadline and any(Path(f"/proc/{w}").exists() for w in workers):
        time.sleep(0.2)
    alive = [w for w in workers if Path(f"/proc/{w}").exists() and "Z" not in Path(f"/proc/{w}/stat").read_text()]
    assert not alive, f"workers {alive} outlived their parent"


def test_more_workers_than_cores_are_capped(nuscenes_table, tiny_ckpt, tmp_path):
    """Item 15: ``--workers 1000000`` started one process per batch with no cap."""
    from supnerf_bench.run.driver import available_cores

    lines: list[str] = []
    run_benchmark(
        "supnerf",
        nuscenes_table,
        tiny_ckpt,
        tmp_path / "r",
        iters=0,
        limit=2,
        workers=1000000,
        progress=False,
        log=lines.append,
    )
    cores = available_cores()
    assert f"--workers 1000000: this process may run on {cores} core(s): {cores} worker processes" in lines


def test_a_diverged_object_is_stated_by_the_report(small_run, tmp_path):
    """Item 17: the report's tables average the evaluated objects and the page says how many failed."""
    import shutil

    import pyarrow.parquet as pq

    from supnerf_bench.report.collect import load_result_folder
    from supnerf_bench.run.folder import PART_FINGERPRINT, part_record_path, write_result_part

    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    part = sorted((run / "results").glob("part-*.parquet"))[0]
    table = pq.read_table(part)
    rows = table.to_pylist()
    rows[0].update(psnr=math.nan, rot_error_deg=math.nan, trans_error_m=math.nan, depth_error_sum=math.nan)
    fingerprint = table.schema.metadata[PART_FINGERPRINT].decode()
    part_record_path(part).unlink()
    write_result_part(part, rows, fingerprint, 8)
    folder = load_result_folder(run)
    assert folder.summary()[0]["failed"] == 1
    assert any(
        n.startswith("diverged objects (a non-finite metric or pose): 1 of 2 at iteration 0") for n in folder.notes
    )


def test_the_run_folder_is_read_under_the_reading_rule(small_run, tmp_path):
    """Item 12's rule for every reader: a run_settings.json or a part linked out of the result folder is refused
    by name (by resume, report and exports alike, which all read through run.folder)."""
    import shutil

    from supnerf_bench.run.folder import result_parts

    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    outside = tmp_path / "elsewhere.json"
    shutil.move(run / "run_settings.json", outside)
    (run / "run_settings.json").symlink_to(outside)
    with pytest.raises(ValueError, match=r"run_settings\.json: a symbolic link out of the folder"):
        result_parts(run)
    (run / "run_settings.json").unlink()
    shutil.move(outside, run / "run_settings.json")
    part = sorted((run / "results").glob("part-*.parquet"))[0]
    shutil.move(part, tmp_path / "part.parquet")
    part.symlink_to(tmp_path / "part.parquet")
    with pytest.raises(ValueError, match=r"part-\d+\.parquet: a symbolic link out of the folder"):
        result_parts(run)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no named pipes on this system")
def test_a_named_pipe_in_a_dataroot_is_named_not_read(tmp_path):
    """The reading rule's 'regular files only' for dataroots too: an image or a lidar sweep that is a named pipe
    blocked curation forever. (Dataroots keep following the links their owner placed, e.g. samples/ on another
    disk, as nuScenes installs do; result folders, which are shared and published, refuse links out.)"""
    from supnerf_bench.curation.nuscenes import load_lidar_points
    from supnerf_bench.curation.views import read_image_bytes
    from supnerf_bench.datasets.base import CurationError

    os.mkfifo(tmp_path / "a.jpg")
    os.mkfifo(tmp_path / "a.pcd.bin")
    with pytest.raises(CurationError, match=r"a\.jpg.*not a regular file"):
        read_image_bytes(tmp_path / "a.jpg", "sample_data/x")
    with pytest.raises(CurationError, match=r"a\.pcd\.bin.*not a regular file"):
        load_lidar_points(tmp_path / "a.pcd.bin", "sample_data/y")


def test_kitti_pred_boxes_beyond_float32_are_refused_by_name(tmp_path):
    """Item 16 in the authors' KITTI layout too: a location of 1e39 m is finite in the text, not in float32."""
    root = tmp_path / "training"
    (root / "pred").mkdir(parents=True)
    (root / "calib").mkdir()
    (root / "pred" / "000001.txt").write_text("Car 0 0 0 10 10 50 50 1.5 1.6 4.0 1e39 1.5 20.0 0.1\n")
    (root / "calib" / "000001.txt").write_text(
        "P0: 700 0 600 0 0 700 180 0 0 0 1 0\nP1: 700 0 600 0 0 700 180 0 0 0 1 0\n"
        "P2: 700 0 600 45 0 700 180 0 0 0 1 0\nP3: 700 0 600 0 0 700 180 0 0 0 1 0\n"
        "R0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 1 0 0 0 0 1 0 0 0 0 1 0\nTr_imu_to_velo: 1 0 0 0 0 1 0 0 0 0 1 0\n"
    )
    with pytest.raises(PredDet3dError, match=r"000001\.txt: line 1: a box beyond float32's range"):
        load_pred_det3d(root / "pred")
