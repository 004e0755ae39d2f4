"""Self-describing result rows: one ``ResultRow`` for both protocols, the reported columns filled by
the protocol, parts written before those columns read (and resumed) as they were, the checkpoint
read once per run."""

from __future__ import annotations

import json
import math
from dataclasses import fields
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from supnerf_bench.bench.run_folder import (
    RESULTS_SCHEMA,
    ResultRow,
    read_result_parts,
    record_part_checksum,
    release_reported,
    result_parts,
)

# The columns parts had before the reported ones (toolkit 1.x up to the one driver).
OLD_COLUMNS = RESULTS_SCHEMA.names[: RESULTS_SCHEMA.names.index("metric_convention")]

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
    assert row.metric_convention == "release"
    assert (row.reported_iteration, row.reported_psnr, row.reported_depth_error_sum) == expected
    assert row.psnr == 20.0 and row.iteration == steps  # the toolkit's columns stay as they were


def _write_old_part(path: Path, rows: list[dict]) -> None:
    schema = pa.schema([RESULTS_SCHEMA.field(n) for n in OLD_COLUMNS])
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), path)


def test_parts_without_the_reported_columns_get_them_by_the_same_rule(tmp_path):
    toolkit = {**BASE, "iteration": 20, "protocol": "toolkit"}
    release = {
        **BASE,
        "object_id": "o2",
        "iteration": 46,
        "protocol": "release",
        "release_iteration": 50,
        "psnr_release": -1.0,
        "depth_error_release": 0.25,
    }
    _write_old_part(tmp_path / "part-000000.parquet", [toolkit, release])
    # The oldest parts: no protocol column at all (only the toolkit wrote parts then).
    oldest = pa.Table.from_pylist([{**BASE, "iteration": 0}])
    pq.write_table(oldest, tmp_path / "part-000001.parquet")
    table = read_result_parts(sorted(tmp_path.glob("part-*.parquet")))
    assert table.schema.names == RESULTS_SCHEMA.names
    rows = {(r["object_id"], r["iteration"]): r for r in table.to_pylist()}
    t, r, o = rows[("o1", 20)], rows[("o2", 46)], rows[("o1", 0)]
    assert (t["metric_convention"], t["reported_iteration"], t["reported_psnr"]) == ("toolkit", 20, 20.0)
    assert (r["metric_convention"], r["reported_iteration"], r["reported_psnr"]) == ("release", 50, 0.0)
    assert r["reported_depth_error_sum"] == 1.0 and release_reported(release)["reported_depth_error_sum"] == 1.0
    assert (o["protocol"], o["metric_convention"], o["reported_iteration"]) == ("toolkit", "toolkit", 0)


def test_a_part_that_is_no_results_part_names_its_file(tmp_path):
    bad = tmp_path / "part-000000.parquet"
    pq.write_table(pa.table({"object_id": ["a"]}), bad)
    with pytest.raises(ValueError, match=r"part-000000\.parquet: not a results part"):
        read_result_parts([bad])
    (tmp_path / "part-000001.parquet").write_bytes(b"PAR1 cut")
    with pytest.raises(ValueError, match=r"part-000001\.parquet: not a readable Parquet file"):
        read_result_parts([tmp_path / "part-000001.parquet"])


def _run(data, ckpt, out, **kw):
    from supnerf_bench.bench.runner import run_benchmark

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


def test_a_folder_written_before_the_reported_columns_resumes_and_reports_the_same(nuscenes_table, tiny_ckpt, tmp_path):
    """A run folder of the previous version (parts without the reported columns) resumes: its parts
    are kept, the missing objects are added in the new schema, and the summary is the one of an
    uninterrupted run."""
    from supnerf_bench.report.collect import load_result_folder

    whole = tmp_path / "whole"
    expected = _run(nuscenes_table, tiny_ckpt, whole)
    old = tmp_path / "old"
    _run(nuscenes_table, tiny_ckpt, old)
    parts = result_parts(old)
    assert len(parts) == 2
    # As the previous version wrote it: its parts in the old schema (with the run's fingerprint),
    # and the last part not written yet (killed).
    for part in parts:
        table = pq.read_table(part)
        meta = table.schema.metadata
        table = table.select(OLD_COLUMNS).replace_schema_metadata(meta)
        pq.write_table(table, part)
        record_part_checksum(part)
    parts[-1].unlink()
    (parts[-1].parent / f"_{parts[-1].name}.checksum.json").unlink()
    (old / "run.json").unlink()
    resumed = _run(nuscenes_table, tiny_ckpt, old)
    assert pq.read_schema(parts[0]).names == list(OLD_COLUMNS)  # kept as it was
    assert pq.read_schema(parts[-1]).names == RESULTS_SCHEMA.names  # the new part: the new schema
    for k, m in expected["summary"].items():
        for key, value in m.items():
            if key != "seconds":
                assert resumed["summary"][k][key] == pytest.approx(value, rel=1e-12, nan_ok=True), (k, key)
    a, b = load_result_folder(whole), load_result_folder(old)
    cols = ["object_id", "iteration", "psnr", "depth_error_sum", "rot_error_deg", "metric_convention"]
    left = a.results[cols].sort_values(["object_id", "iteration"]).reset_index(drop=True)
    right = b.results[cols].sort_values(["object_id", "iteration"]).reset_index(drop=True)
    assert left.equals(right)


def test_the_checkpoint_is_read_once_per_run(nuscenes_table, tiny_ckpt, tmp_path, monkeypatch):
    import torch

    import supnerf_bench.fileio as fileio

    loads, hashed = [], []
    real_load, real_hash = torch.load, fileio.sha256_file
    monkeypatch.setattr(torch, "load", lambda *a, **k: loads.append(1) or real_load(*a, **k))

    def counting_hash(path):
        hashed.append(Path(path))
        return real_hash(path)

    import supnerf_bench.bench.detections as detections
    import supnerf_bench.bench.runner as runner

    for module in (fileio, detections, runner):
        if hasattr(module, "sha256_file"):
            monkeypatch.setattr(module, "sha256_file", counting_hash)
    result = _run(nuscenes_table, tiny_ckpt, tmp_path / "run")
    assert len(loads) == 1
    assert Path(tiny_ckpt) not in hashed
    assert result["checkpoint_sha256"] == real_hash(tiny_ckpt)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["checkpoint_sha256"] == real_hash(tiny_ckpt)
