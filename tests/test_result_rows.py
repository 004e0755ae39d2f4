"""Self-describing result rows: one ``ResultRow`` for every protocol, the reported columns filled by
the evaluator, run folders of another format refused by name, the checkpoint read once per run."""

from __future__ import annotations

import json
import math
from dataclasses import fields
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from supnerf_bench.evaluation.rows import RESULTS_SCHEMA, ResultRow
from supnerf_bench.run.folder import read_result_parts, result_parts

BASE = dict(
    method="supnerf",
    dataset="nuscenes",
    split="val",
    object_id="o1",
    instance_id="i1",
    psnr=20.0,
    depth_error=0.5,
    depth_error_sum=2.0,
    depth_points=4,
    rot_error_deg=3.0,
    trans_error_m=0.2,
    R_o2c=[1.0, 0, 0, 0, 1, 0, 0, 0, 1],
    T_o2c=[0.0, 0.0, 10.0],
    seconds=1.0,
    init_matched=True,
    shape_code=[0.0],
    texture_code=[0.0],
)


def test_the_row_is_the_schema():
    assert sorted(f.name for f in fields(ResultRow)) == sorted(RESULTS_SCHEMA.names)


def test_toolkit_rows_report_their_own_columns():
    row = ResultRow.reported_as_toolkit(**BASE, iteration=20, protocol="toolkit")
    assert row.metric_convention == "toolkit"
    assert (row.reported_iteration, row.reported_psnr, row.reported_depth_error_sum) == (20, 20.0, 2.0)
    assert row.release_iteration is None and row.psnr_release is None


@pytest.mark.parametrize(
    ("steps", "loop", "psnr_release", "de_release", "points", "expected"),
    [
        (0, 3, 15.0, 0.25, 4, (0, 15.0, 1.0)),  # FF stays 0, DE = mean x points
        (46, 50, 15.5, 0.5, 4, (50, 15.5, 2.0)),  # the paper's "50it" is loop index 50
        (46, 50, -2.0, 0.5, 4, (50, 0.0, 2.0)),  # a negative PSNR counts 0 (collect_eval_results)
        (46, 50, math.inf, 0.5, 4, (50, 0.0, 2.0)),  # so does an infinite one
        (46, 50, 15.5, math.nan, 0, (50, 15.5, 0.0)),  # no lidar point: nothing summed
    ],
)
def test_release_rows_report_the_papers_conventions(steps, loop, psnr_release, de_release, points, expected):
    values = {**BASE, "depth_points": points}
    row = ResultRow.reported_as_release(
        **values,
        iteration=steps,
        protocol="release",
        release_iteration=loop,
        psnr_release=psnr_release,
        depth_error_release=de_release,
    )
    assert row.metric_convention == "paper"
    assert (row.reported_iteration, row.reported_psnr, row.reported_depth_error_sum) == expected
    assert row.psnr == 20.0 and row.iteration == steps  # the toolkit's columns stay as they were


def test_a_part_that_is_no_results_part_names_its_file(tmp_path):
    bad = tmp_path / "part-000000.parquet"
    pq.write_table(pa.table({"object_id": ["a"]}), bad)
    with pytest.raises(ValueError, match=r"part-000000\.parquet: not a results part"):
        read_result_parts([bad])
    (tmp_path / "part-000001.parquet").write_bytes(b"PAR1 cut")
    with pytest.raises(ValueError, match=r"part-000001\.parquet: not a readable Parquet file"):
        read_result_parts([tmp_path / "part-000001.parquet"])


def _run(data, ckpt, out, **kw):
    from supnerf_bench.run.driver import run_benchmark

    return run_benchmark(
        "supnerf",
        data,
        ckpt,
        out,
        iters=2,
        record=(0, 2),
        limit=3,
        batch_size=2,
        progress=False,
        log=lambda _m: None,
        **kw,
    )


def test_a_folder_of_another_format_is_refused_with_the_command_that_reruns_it(nuscenes_table, tiny_ckpt, tmp_path):
    """A run folder of format 1 (its run_settings.json has no format_version) is neither resumed nor read
    through a compatibility layer: resume, the report's reader and the exports refuse it, naming the
    command that runs it again from its own run.json."""
    from supnerf_bench.cli import main as cli_main
    from supnerf_bench.export.detections import ExportError, read_run

    old = tmp_path / "old"
    _run(nuscenes_table, tiny_ckpt, old)
    settings = json.loads((old / "run_settings.json").read_text())
    del settings["format_version"]
    (old / "run_settings.json").write_text(json.dumps(settings))
    want = rf"{old}: a run folder of format 1 \(this supnerf-bench reads format 2\)"
    with pytest.raises(ValueError, match=want):
        result_parts(old)
    with pytest.raises(ValueError, match=want):
        _run(nuscenes_table, tiny_ckpt, old)
    with pytest.raises(ExportError, match=want):
        read_run(old)
    # The command it names works: the options of the old run, from its run.json, into a fresh folder.
    fresh = tmp_path / "fresh"
    assert cli_main(["run", "--config", str(old / "run.json"), "--out", str(fresh), "--quiet"]) == 0
    assert json.loads((fresh / "run_settings.json").read_text())["format_version"] == 2


def test_the_checkpoint_is_read_once_per_run(nuscenes_table, tiny_ckpt, tmp_path, monkeypatch):
    import torch

    import supnerf_bench.fileio as fileio

    loads, hashed = [], []
    real_load, real_hash = torch.load, fileio.sha256_file
    monkeypatch.setattr(torch, "load", lambda *a, **k: loads.append(1) or real_load(*a, **k))

    def counting_hash(path):
        hashed.append(Path(path))
        return real_hash(path)

    import supnerf_bench.evaluation.starts as detections
    import supnerf_bench.run.driver as runner

    for module in (fileio, detections, runner):
        if hasattr(module, "sha256_file"):
            monkeypatch.setattr(module, "sha256_file", counting_hash)
    result = _run(nuscenes_table, tiny_ckpt, tmp_path / "run")
    assert len(loads) == 1
    assert Path(tiny_ckpt) not in hashed
    assert result["checkpoint_sha256"] == real_hash(tiny_ckpt)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["checkpoint_sha256"] == real_hash(tiny_ckpt)
