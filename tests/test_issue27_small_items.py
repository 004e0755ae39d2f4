"""Issue 27's smaller items: evaluate-detections detects --version and lists the valid --eval-set
names, the "needs --detections" error points to the world's files, a missing weights file names
its download URL. (A masks table covering a fraction of the split: tests/test_reliability_curate.py,
test_masks_coverage_is_recorded_warned_and_strict.)"""

from __future__ import annotations

import json

import pytest

from supnerf_bench.cli import main as cli_main

VERSION = "v1.0-synth-mini"


def _results(nuscenes_root):
    return nuscenes_root / "detections" / "fcos3d_simulated.json"


def test_evaluate_detections_detects_the_version_as_curate_does(nuscenes_root, tmp_path, capsys):
    from supnerf_bench.datasets.registry import get_source
    from supnerf_bench.export.detection_eval import evaluate_detections

    assert get_source("nuscenes").detect_version(nuscenes_root) == VERSION
    given = evaluate_detections(_results(nuscenes_root), nuscenes_root, VERSION, "mini_val", out=tmp_path / "g.json")
    found = evaluate_detections(_results(nuscenes_root), nuscenes_root, None, "mini_val", out=tmp_path / "f.json")
    assert given["car"] == found["car"] and given["car"]["ground_truth_boxes"] > 0
    assert json.loads((tmp_path / "g.json").read_text())["car"] == json.loads((tmp_path / "f.json").read_text())["car"]
    argv = ["evaluate-detections", "--detections", str(_results(nuscenes_root)), "--dataroot", str(nuscenes_root)]
    assert cli_main([*argv, "--eval-set", "mini_val", "--out", str(tmp_path / "c.json")]) == 0
    assert json.loads((tmp_path / "c.json").read_text())["car"] == given["car"]
    capsys.readouterr()
    # A dataroot without a version folder: one line saying so.
    (tmp_path / "empty").mkdir()
    assert (
        cli_main(
            ["evaluate-detections", "--detections", str(_results(nuscenes_root)), "--dataroot"]
            + [str(tmp_path / "empty"), "--eval-set", "mini_val", "--out", str(tmp_path / "e.json")]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no v1.0-* version folder" in err and "--version" in err


def test_a_wrong_eval_set_lists_the_valid_ones(nuscenes_root, tmp_path):
    from supnerf_bench.export.detection_eval import DetectionEvalError, evaluate_detections

    with pytest.raises(DetectionEvalError) as err:
        evaluate_detections(_results(nuscenes_root), nuscenes_root, VERSION, "mini-val", out=tmp_path / "m.json")
    msg = str(err.value)
    assert msg.startswith("--eval-set mini-val: not a split of v1.0-synth-mini; choose from mini_train, mini_val")
    assert "splits.json" in msg and not (tmp_path / "m.json").exists()


def test_the_needs_detections_error_points_to_the_world_files():
    from supnerf_bench.protocols.base import resolve_init
    from supnerf_bench.run.config import RunConfig

    cfg = RunConfig.from_flat(method="autorf-fcos", data="t", checkpoint="c", init="detections")
    with pytest.raises(ValueError) as err:
        resolve_init(cfg, "detections")
    msg = str(err.value)
    assert "--detections PATH" in msg and "detections/fcos3d_simulated.json" in msg
    assert "pred_det3d/<CHANNEL>/<image>.json" in msg and "\n" not in msg


def test_a_missing_weights_file_names_the_download_urls(nuscenes_root, tmp_path, capsys):
    argv = ["masks", "nuscenes", "--dataroot", str(nuscenes_root), "--weights", str(tmp_path / "absent.pth")]
    assert cli_main([*argv, "--out", str(tmp_path / "m.parquet")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "absent.pth not found" in err
    for url in (
        "https://download.pytorch.org/models/maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth",
        "https://download.pytorch.org/models/maskrcnn_resnet50_fpn_v2_coco-73cbd019.pth",
    ):
        assert url in err
    assert not (tmp_path / "m.parquet").exists()
