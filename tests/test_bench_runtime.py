"""``benchmarks/runtime.py``: the run-time table the report reads, on tiny CPU sizes."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import pytest
import torch

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "runtime.py"


@pytest.fixture(scope="module")
def runtime():
    spec = importlib.util.spec_from_file_location("runtime_benchmark", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_tiny_cpu_run_writes_the_report_contract(runtime, tmp_path, capsys):
    torch.set_num_threads(1)
    code = runtime.main(
        [
            "--out",
            str(tmp_path),
            "--config",
            "demo",
            "--methods",
            "supnerf",
            "--batches",
            "1,2",
            "--objects",
            "2",
            "--sequential-objects",
            "1",
            "--iters",
            "1,2",
            "--threads",
            "1",
        ]
    )
    assert code == 0
    with open(tmp_path / "runtime.csv") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
    assert reader.fieldnames == [
        "method",
        "config",
        "device",
        "mode",
        "batch",
        "params_m",
        "ff_s",
        "ff20_s",
        "ff50_s",
        "peak_rss_mb",
        "peak_gpu_mb",
    ]
    assert [(r["mode"], r["batch"]) for r in rows] == [("sequential", "1"), ("batched", "1"), ("batched", "2")]
    for r in rows:
        assert r["config"] == "demo" and r["device"] == "cpu" and r["peak_gpu_mb"] == ""
        assert 0 < float(r["ff_s"]) < float(r["ff20_s"]) < float(r["ff50_s"]) and float(r["peak_rss_mb"]) > 0
        assert float(r["params_m"]) > 1
    info = json.loads((tmp_path / "runtime.json").read_text())
    assert info["cores"] >= 1 and info["torch"] == torch.__version__ and info["iterations_measured"] == [1, 2]
    assert "ratios measured in this run" in capsys.readouterr().out


def test_synthetic_objects_have_labels_and_rois_that_see_the_box(runtime):
    objs = runtime.SyntheticObjects(4, input_size=32, seed=0)
    batch = objs.batch([0, 1, 2, 3])
    from supnerf_bench.models.rendering import roi_pixel_grid

    uv = roi_pixel_grid(batch.roi, 16, 5.0)
    rgb, occ, fg = objs.pixel_targets([0, 1, 2, 3], uv)
    assert rgb.shape == (4, 256, 3) and fg.float().mean() > 0.2 and (occ == 2).any() and (occ == 0).any()
    assert torch.all(batch.T_o2c[:, 2] > 5)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message given without a GPU")
def test_cuda_request_without_a_gpu_fails_clearly(runtime, tmp_path, capsys):
    assert runtime.main(["--out", str(tmp_path), "--device", "cuda"]) == 3
    assert "no CUDA device" in capsys.readouterr().err
    assert not (tmp_path / "runtime.csv").exists()


def test_accuracy_mode_compares_the_fast_path_and_the_noise_floor(runtime, nuscenes_table, tmp_path, capsys):
    from supnerf_bench.models.train import export_checkpoint, train
    from tests.test_models_train import tiny

    torch.set_num_threads(1)
    cfg = tiny("supnerf")
    cfg.render.support = "box"
    train(cfg, nuscenes_table, tmp_path / "train", steps=1, progress=False, log=lambda _m: None)
    export_checkpoint(tmp_path / "train", tmp_path / "ckpts" / "supnerf-demo.pt")
    code = runtime.main(
        [
            "--accuracy",
            "--data",
            str(nuscenes_table),
            "--limit",
            "2",
            "--methods",
            "supnerf",
            "--batches",
            "2",
            "--checkpoints",
            str(tmp_path / "ckpts"),
            "--noise-floor",
            "--out",
            str(tmp_path / "acc"),
        ]
    )
    assert code == 0
    report = json.loads((tmp_path / "acc" / "accuracy.json").read_text())["methods"]["supnerf"]
    assert set(report["iterations"]) == {"paper", "fast", "paper-batched"}
    # FF does not depend on the sampling for a box-supported field, nor on the batch.
    for name in ("fast", "paper-batched"):
        ff = report["iterations"][name]["0"]
        assert abs(ff["dpsnr_mean"]) < 1e-3 and ff["dre_abs_max"] < 1e-3
    assert "noise floor" in capsys.readouterr().out
