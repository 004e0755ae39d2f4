"""``make gpu-check``'s release part (benchmarks/gpu_check.py): its CPU dry run, and its refusal without a GPU."""

from __future__ import annotations

import csv
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.release_support import release_dir

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _module():
    spec = importlib.util.spec_from_file_location("gpu_check", BENCH / "gpu_check.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["gpu_check"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_dry_run_writes_parity_and_speed_tables(tmp_path, capsys):
    """Both architectures' parity (first loop iteration, the CPU's own references: within the CUDA
    tolerance, which is 10x the CPU's) and one speed row per arch, precision and B."""
    release_dir()
    torch.set_num_threads(2)
    out = tmp_path / "gpu-check"
    rc = _module().main(["--out", str(out), "--dry-run", "--archs", "autorfmix"])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert "parity supnerf:" in printed and "parity autorfmix:" in printed
    parity = list(csv.DictReader((out / "release_parity.csv").open()))
    arrays = {(r["arch"], r["array"]) for r in parity}
    assert {("supnerf", "ref_poses"), ("autorfmix", "rend_rgb"), ("autorfmix", "log_depth_pred")} <= arrays
    assert all(r["ok"] == "True" for r in parity)
    # On the CPU the staged chain reproduces the first render to float32 rounding.
    rgb = next(r for r in parity if r["arch"] == "autorfmix" and r["array"] == "rend_rgb")
    assert float(rgb["max_abs"]) < 1e-5
    speed = list(csv.DictReader((out / "release_runtime.csv").open()))
    assert [(r["precision"], r["batch"]) for r in speed] == [
        ("float32", "1"),
        ("bfloat16", "1"),
        ("float32", "2"),
        ("bfloat16", "2"),
    ]
    # Positive, finite timings; how they compare is the benchmark's to print, not a test's to assert (a loaded
    # machine can time the FF run above the FF + steps run: a flake seen on this project's 2 cores).
    timings = [float(r[k]) for r in speed for k in ("ff_s_per_object", "ff_steps_s_per_object")]
    assert all(0 < t < float("inf") for t in timings)
    page = (out / "README.md").read_text()
    assert "## Parity with the CPU references" in page and "| autorfmix | bfloat16 | 2 |" in page
    assert not list(out.glob("*.pth"))  # the checkpoints it made are removed


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_without_a_gpu_it_says_so_and_exits_3(tmp_path):
    for cmd in (
        [sys.executable, str(BENCH / "gpu_check.py"), "--out", str(tmp_path / "a")],
        ["bash", str(BENCH / "gpu_check.sh"), str(tmp_path / "b")],
    ):
        proc = subprocess.run(cmd, capture_output=True, text=True, env={"PYTHON": sys.executable, "PATH": "/usr/bin"})
        assert proc.returncode == 3, proc.stderr
        assert "no CUDA device" in proc.stderr, proc.stderr
    assert not (tmp_path / "a").exists()
