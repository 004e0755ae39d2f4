"""``supbench run --workers N``: the batches in N processes of one thread each, the same parts as one
worker, for both protocols; ``--engine ray`` for the release protocol."""

from __future__ import annotations

import json
import subprocess
import sys

import pyarrow.parquet as pq
import pytest

from supnerf_bench.run.driver import run_benchmark

from .release_support import release_checkpoint


def _rows(out) -> list[dict]:
    rows = [r for p in sorted((out / "results").glob("part-*.parquet")) for r in pq.read_table(p).to_pylist()]
    for r in rows:
        r.pop("seconds")  # wall time: the one value that differs between two runs
    return sorted(rows, key=lambda r: (r["object_id"], r["iteration"]))


def _run(data, ckpt, out, **kw):
    return run_benchmark(
        "supnerf", data, ckpt, out, iters=1, record=(0, 1), limit=3, progress=False, log=lambda _m: None, **kw
    )


@pytest.mark.slow
def test_two_release_workers_write_the_rows_of_one(nuscenes_table, tmp_path):
    import torch

    ckpt = release_checkpoint("supnerf")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as each worker runs: the release's convolutions depend on the thread count
    try:
        _run(nuscenes_table, ckpt, tmp_path / "one", batch_size=1, workers=1)
    finally:
        torch.set_num_threads(threads)
    _run(nuscenes_table, ckpt, tmp_path / "two", batch_size=8, workers=2)
    # The release on a CPU with workers: one object per batch (batching gains nothing there), so
    # parts and the progress bar advance object by object.
    parts = sorted(p.name for p in (tmp_path / "two" / "results").glob("part-*.parquet"))
    assert len(parts) == 3
    run = json.loads((tmp_path / "two" / "run.json").read_text())
    assert run["batch_size"] == 1
    assert _rows(tmp_path / "one") == _rows(tmp_path / "two")  # bit for bit: one thread each, any batch


def test_two_toolkit_workers_write_the_rows_of_one(nuscenes_table, tiny_ckpt, tmp_path):
    _run(nuscenes_table, tiny_ckpt, tmp_path / "one", batch_size=2, workers=1)
    _run(nuscenes_table, tiny_ckpt, tmp_path / "two", batch_size=2, workers=2)
    a, b = _rows(tmp_path / "one"), _rows(tmp_path / "two")
    assert [(r["object_id"], r["iteration"]) for r in a] == [(r["object_id"], r["iteration"]) for r in b]
    for x, y in zip(a, b):
        for key in ("psnr", "rot_error_deg", "trans_error_m", "depth_error_sum"):
            assert x[key] == pytest.approx(y[key], rel=1e-5, abs=1e-6), key


@pytest.mark.slow
def test_the_release_protocol_runs_on_ray_with_the_local_engines_parts(nuscenes_table, tmp_path):
    pytest.importorskip("ray")
    ckpt = release_checkpoint("autorfmix")
    common = ["--data", str(nuscenes_table), "--checkpoint", str(ckpt), "--limit", "2", "--iters", "1"]
    common += ["--record", "0,1", "--batch-size", "1", "--quiet"]
    run_benchmark(
        "autorf",
        nuscenes_table,
        ckpt,
        tmp_path / "local",
        iters=1,
        record=(0, 1),
        limit=2,
        batch_size=1,
        progress=False,
        log=lambda _m: None,
    )
    # In its own process, as the toolkit's Ray test runs it (Ray's threads must not share the test's exit).
    argv = [sys.executable, "-m", "supnerf_bench.cli", "run", "--method", "autorf", *common]
    argv += ["--out", str(tmp_path / "ray"), "--engine", "ray", "--workers", "1"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads((tmp_path / "ray" / "run.json").read_text())["engine"] == "ray"
    assert _rows(tmp_path / "local") == _rows(tmp_path / "ray")


@pytest.mark.slow
def test_workers_start_after_the_parent_ran_multithreaded_torch(nuscenes_table, tmp_path):
    """A fork of a process whose OpenMP (libgomp) threads had run waits forever in its first parallel
    region: the run's workers are fresh interpreters. Here the parent multiplies with 2 threads just
    before the run, as the CLI does when it curates and loads first."""
    ckpt = release_checkpoint("autorfmix")
    script = (
        "import sys, torch\n"
        "from supnerf_bench.run.driver import run_benchmark\n"
        "torch.set_num_threads(2)\n"
        "x = torch.rand(4_000_000)\n"
        "for _ in range(20): x = x * 1.0001\n"
        "run_benchmark('autorf', sys.argv[1], sys.argv[2], sys.argv[3], iters=1, record=(0, 1), limit=2,\n"
        "              workers=2, progress=False, log=lambda _m: None)\n"
    )
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-c", script, str(nuscenes_table), str(ckpt), str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(list((out / "results").glob("part-*.parquet"))) == 2
