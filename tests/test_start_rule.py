"""One start-pose rule, decided per object: an object without a matched detection starts as under
``--init random``, whatever the other objects of its batch, so rows do not depend on the batch size or
the worker count (before, the release protocol put it at the ROI centre 20 m deep only when another
object of its batch had matched: FF RE up to 80 deg apart between batch 6 and batch 1)."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from supnerf_bench.evaluation.starts import decide_starts
from supnerf_bench.models.data import ObjectTable
from supnerf_bench.run.driver import run_benchmark

from .release_support import release_checkpoint

COLUMNS = ["object_id", "iteration", "rot_error_deg", "trans_error_m", "psnr", "init_matched", "R_o2c", "T_o2c"]


def _half_detections(nuscenes_root, table, tmp_path):
    """The world's simulated detections with those of every other sample removed (keys sorted)."""
    src = json.loads((nuscenes_root / "detections" / "fcos3d_simulated.json").read_text())
    frames = sorted({r["frame_id"] for r in ObjectTable(table).rows})
    drop = set(frames[::2])
    src["results"] = {k: ([] if k in drop else v) for k, v in src["results"].items()}
    path = tmp_path / "half.json"
    path.write_text(json.dumps(src))
    return path


def test_an_unmatched_object_starts_from_its_random_start():
    rows = [{"frame_id": "s", "world_from_camera": None, "image_path": "a.jpg", "T_o2c": [0, 0, 10]}]
    (start,) = decide_starts(rows, "detections", {"a.jpg": []})
    assert start.source == "random" and start.R is None and not start.matched
    (start,) = decide_starts(rows, "random", None)
    assert start.source == "random" and start.matched


def test_match_radius_decides_which_detection_matches():
    """A detection 3 m from the object's centre: no match within nuScenes' 2 m, a match within 4 m."""
    row = {"frame_id": "s", "world_from_camera": None, "image_path": "a.jpg", "T_o2c": [0.0, 0.0, 30.0]}
    det = {"detection_name": "car", "translation": [3.0, 0.0, 30.0], "rotation": [1.0, 0.0, 0.0, 0.0]}
    (near,) = decide_starts([row], "detections", {"a.jpg": [det]})
    (far,) = decide_starts([row], "detections", {"a.jpg": [det]}, match_radius=4.0)
    assert not near.matched and near.R is None
    assert far.matched and far.source == "detection" and np.allclose(far.T, [3.0, 0.0, 30.0])


def _rows(out):
    t = pq.read_table(sorted((out / "results").glob("part-*.parquet")), columns=COLUMNS).to_pandas()
    return t.sort_values(["object_id", "iteration"]).reset_index(drop=True)


@pytest.mark.parametrize("protocol", ["toolkit", "release"])
def test_unmatched_objects_give_the_same_rows_at_any_batch_and_worker_count(
    protocol, nuscenes_root, nuscenes_table, tiny_ckpt, tmp_path
):
    dets = _half_detections(nuscenes_root, nuscenes_table, tmp_path)
    if protocol == "toolkit":
        method, ckpt, kw = "autorf-fcos", tiny_ckpt, {"iters": 2, "record": (0, 2)}
        method = "supnerf"  # the tiny checkpoint is a SUP-NeRF model; --init detections gives it the starts
    else:
        method, ckpt, kw = "autorf-fcos", release_checkpoint("autorfmix"), {"iters": 1, "record": (0, 1)}
    common = dict(init="detections", detections=str(dets), limit=6, seed=3, progress=False, log=lambda _m: None, **kw)
    runs = {}
    for name, extra in (("b1", {"batch_size": 1, "workers": 1}), ("b8", {"batch_size": 8, "workers": 1})):
        run_benchmark(method, nuscenes_table, ckpt, tmp_path / name, **common, **extra)
        runs[name] = _rows(tmp_path / name)
    run_benchmark(method, nuscenes_table, ckpt, tmp_path / "w2", **common, batch_size=8, workers=2)
    runs["w2"] = _rows(tmp_path / "w2")
    first = runs["b1"]
    unmatched = (~first.groupby("object_id").init_matched.first()).sum()
    assert 0 < unmatched < first.object_id.nunique(), "the fixture must mix matched and unmatched objects"
    for name in ("b8", "w2"):
        other = runs[name]
        assert list(other.object_id) == list(first.object_id)
        assert list(other.init_matched) == list(first.init_matched)
        for col in ("rot_error_deg", "trans_error_m", "psnr"):
            np.testing.assert_allclose(other[col], first[col], rtol=1e-5, atol=1e-5, err_msg=f"{name} {col}")


def test_the_authors_mask_rule_matches_without_the_true_centre():
    """``--match-rule mask-iou``: the detection whose projected box overlaps the target mask wins, however far
    its centre is from the truth (here 5 m deeper: no match by centre within 2 m)."""
    import cv2

    K = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])
    occ = np.zeros((240, 320), dtype=np.uint8)
    occ[100:140, 130:190] = 1  # the target mask: x 130..189, y 100..139
    ok, png = cv2.imencode(".png", occ)
    row = {
        "frame_id": "s",
        "world_from_camera": None,
        "image_path": "a.jpg",
        "T_o2c": [0.0, 0.0, 10.0],
        "K": K.ravel().tolist(),
        "occ_png": png.tobytes(),
        "crop_box": [0, 0, 320, 240],
    }
    # Boxes at the camera's axis (over the mask) and 6 m to the side (nowhere near it), both 15 m deep.
    on = {"detection_name": "car", "translation": [0.0, 0.0, 15.0], "rotation": [1.0, 0, 0, 0], "size": [1.8, 4.5, 1.5]}
    off = {**on, "translation": [6.0, 0.0, 15.0]}
    (by_centre,) = decide_starts([row], "detections", {"a.jpg": [off, on]})
    (by_mask,) = decide_starts([row], "detections", {"a.jpg": [off, on]}, match_rule="mask-iou")
    assert not by_centre.matched
    assert by_mask.matched and np.allclose(by_mask.T, [0.0, 0.0, 15.0])


def test_unmatched_objects_are_marked_on_every_page(nuscenes_root, nuscenes_table, tiny_ckpt, tmp_path, capsys):
    """Issue 34 item 2: only run.json said an object had started without its detection. The CLI's summary, the
    report's notes, the per-object page (its start column) and the export's meta now say it."""
    from supnerf_bench.cli import main as cli_main

    dets = _half_detections(nuscenes_root, nuscenes_table, tmp_path)
    out = tmp_path / "run"
    args = ["run", "--method", "supnerf", "--data", str(nuscenes_table), "--checkpoint", str(tiny_ckpt)]
    args += ["--init", "detections", "--detections", str(dets), "--iters", "1", "--record", "0,1", "--limit", "6"]
    assert cli_main([*args, "--out", str(out), "--quiet"]) == 0
    unmatched = json.loads((out / "run.json").read_text())["unmatched_objects"]
    assert unmatched > 0 and f"note: {unmatched} object(s) had no detection within 2 m" in capsys.readouterr().out
    report = tmp_path / "report"
    assert cli_main(["report", "--results", str(out), "--out", str(report), "--paper-reference", "off"]) in (0, None)
    index = (report / "README.md").read_text()
    assert f"{unmatched} of 6 object(s) had no matched detection" in index
    pages = list((report / "objects").glob("*.html")) if (report / "objects").is_dir() else list(report.glob("*.html"))
    text = "".join(p.read_text() for p in pages)
    assert text.count("no detection: random start") == unmatched
