"""``supbench run`` under bad options, bad detections, a full disk, edited parts, a second writer and kills.

Known answers: every refusal is one line naming the option or the file, exit 2, nothing written;
a run killed at any commit point and rerun gives the rows, cross-view pairs and renders of an
uninterrupted run; a part edited after it was written is refused by ``run``, ``report`` and
``export``, naming it; a folder of parts without checksum records (an older toolkit) still resumes
and reports.
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from supnerf_bench.cli import main as cli_main
from supnerf_bench.fileio import KILL_ENV, output_lock
from supnerf_bench.run import driver as runner
from supnerf_bench.run.driver import run_benchmark
from supnerf_bench.run.folder import (
    PART_FINGERPRINT,
    RUN_SETTINGS,
    part_record_path,
    settings_fingerprint,
)

# The kill tests' run: two batches of two objects, FF and two iterations (all four objects rendered).
OPTS = dict(iters=2, record=(0, 2), limit=4, batch_size=2)
CLI_OPTS = ["--iters", "2", "--record", "0,2", "--limit", "4", "--batch-size", "2", "--quiet"]


def _quiet(_m: str) -> None:
    pass


@pytest.fixture(scope="module")
def reference(nuscenes_table, tiny_ckpt, tmp_path_factory) -> Path:
    """The uninterrupted run every kill test compares with."""
    out = tmp_path_factory.mktemp("ref") / "run"
    run_benchmark("supnerf", nuscenes_table, tiny_ckpt, out, progress=False, log=_quiet, **OPTS)
    return out


def _cli(capsys, *argv: str) -> tuple[int, str]:
    code = cli_main(list(argv))
    return code, capsys.readouterr().err


def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _run_argv(table: Path, ckpt: Path, out: Path, *extra: str) -> list[str]:
    return ["run", "--method", "supnerf", "--data", str(table), "--checkpoint", str(ckpt), "--out", str(out), *extra]


def _rows(out: Path):
    """The results rows of a run folder, without the timings (they differ between runs)."""
    t = pq.ParquetDataset(str(out / "results")).read().to_pandas().drop(columns=["seconds"])
    return t.sort_values(["object_id", "iteration"]).reset_index(drop=True)


def _assert_same_rows(a, b) -> None:
    assert list(a.columns) == list(b.columns) and len(a) == len(b) > 0
    for col in a.columns:
        x, y = a[col].tolist(), b[col].tolist()
        if isinstance(x[0], float):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9, err_msg=col)
        elif isinstance(x[0], (list, np.ndarray)):
            np.testing.assert_allclose(np.stack(x), np.stack(y), rtol=0, atol=1e-6, err_msg=col)
        else:
            assert x == y, col


def _strict_json(path: Path) -> dict:
    """``path`` read by a strict JSON parser: a bare NaN or Infinity is an error."""

    def reject(token: str):
        raise ValueError(f"{path}: non-standard JSON constant {token}")

    return json.loads(path.read_text(), parse_constant=reject)


def _assert_same_as_reference(out: Path, ref: Path) -> None:
    _assert_same_rows(_rows(out), _rows(ref))
    a = (
        pq.read_table(out / "cross_view.parquet")
        .to_pandas()
        .sort_values(["source_object_id", "target_object_id", "iteration"])
    )
    b = (
        pq.read_table(ref / "cross_view.parquet")
        .to_pandas()
        .sort_values(["source_object_id", "target_object_id", "iteration"])
    )
    assert len(a) == len(b)
    np.testing.assert_allclose(a.psnr.to_numpy(), b.psnr.to_numpy(), rtol=0, atol=1e-9)
    assert sorted(p.name for p in (out / "renders").glob("*.png")) == sorted(
        p.name for p in (ref / "renders").glob("*.png")
    )
    assert not list(out.rglob(".*.tmp"))
    run = _strict_json(out / "run.json")
    assert run["summary"]["0"]["objects"] == 4
    parts = sorted((out / "results").glob("part-*.parquet"))
    assert parts and all(part_record_path(p).is_file() for p in parts)


# --- options: range-checked before anything is loaded or written ---------------------------------


@pytest.mark.parametrize(
    "extra,expect",
    [
        (["--min-weight", "nan"], "--min-weight nan: must be a finite number, 0 or more (e.g. 1e-4)"),
        (["--min-weight", "-1"], "--min-weight -1.0: must be a finite number, 0 or more (e.g. 1e-4)"),
        (["--min-weight", "inf"], "--min-weight inf: must be a finite number, 0 or more (e.g. 1e-4)"),
        (["--refiner-iterations", "-1"], "--refiner-iterations -1: must be 0 or more (0: the initial pose is kept)"),
        (["--seed", "-1"], "--seed -1: must be 0 or more"),
        (["--iters", "-1"], "--iters -1: must be 0 or more"),
        (["--workers", "0"], "--workers 0: must be at least 1"),
        (["--batch-size", "0"], "--batch-size 0: must be at least 1"),
        (["--limit", "-2"], "--limit -2: must be at least 1"),
        (["--init", "gt", "--init-rotation-deg", "nan"], "--init-rotation-deg nan: must lie in 0..180"),
        (["--init", "gt", "--init-depth-ratio", "0"], "--init-depth-ratio 0.0: must be a positive number"),
        (["--init", "gt", "--init-depth-ratio", "inf"], "--init-depth-ratio inf: must be a positive number"),
        (["--intrinsics-scale", "nan"], "--intrinsics-scale nan: must lie in 0.05..20"),
        (["--intrinsics-scale", "-1"], "--intrinsics-scale -1.0: must lie in 0.05..20"),
    ],
)
def test_numeric_options_are_range_checked_and_nothing_is_written(
    nuscenes_table, tiny_ckpt, tmp_path, capsys, extra, expect
):
    out = tmp_path / "run"
    code, err = _cli(capsys, *_run_argv(nuscenes_table, tiny_ckpt, out, "--quiet", *extra))
    assert code == 2 and _one_line(err) == f"supbench run: error: {expect}"
    assert not out.exists()


def test_out_inside_the_object_table_is_refused(nuscenes_table, tiny_ckpt, capsys):
    out = nuscenes_table / "runs" / "a"
    code, err = _cli(capsys, *_run_argv(nuscenes_table, tiny_ckpt, out, "--quiet"))
    assert code == 2 and _one_line(err) == (
        f"supbench run: error: {out} [--out]: lies inside the command's input "
        f"--data {nuscenes_table}: choose an output outside it"
    )
    assert not (nuscenes_table / "runs").exists()


def test_zero_refiner_iterations_keep_the_initial_pose(nuscenes_table, tiny_ckpt, tmp_path):
    # 0 is an ablation, not a default: from the true pose with no refiner step and no optimisation,
    # FF is the true pose exactly.
    run = run_benchmark(
        "supnerf",
        nuscenes_table,
        tiny_ckpt,
        tmp_path / "k0",
        iters=0,
        record=(0,),
        limit=2,
        init="gt",
        refiner_iterations=0,
        progress=False,
        log=_quiet,
    )
    assert run["refiner_iterations"] == 0
    t = _rows(tmp_path / "k0")
    assert len(t) == 2 and (t.trans_error_m < 1e-6).all() and (t.rot_error_deg < 0.05).all()


def test_run_json_and_settings_are_strict_json(nuscenes_table, tiny_ckpt, tmp_path, monkeypatch):
    # A metric that is NaN (e.g. DE of objects without lidar points) is written as null.
    real = runner.summarise

    def with_nan(out):
        s = real(out)
        s[0]["depth_error"] = float("nan")
        return s

    monkeypatch.setattr(runner, "summarise", with_nan)
    out = tmp_path / "run"
    run = run_benchmark(
        "supnerf", nuscenes_table, tiny_ckpt, out, iters=0, record=(0,), limit=1, progress=False, log=_quiet
    )
    assert math.isnan(run["summary"][0]["depth_error"])
    assert _strict_json(out / "run.json")["summary"]["0"]["depth_error"] is None
    settings = _strict_json(out / RUN_SETTINGS)
    # Byte for byte what json.dumps wrote before (so the fingerprint of existing folders is unchanged).
    assert (out / RUN_SETTINGS).read_text() == json.dumps(settings, indent=2)
    part = next((out / "results").glob("part-*.parquet"))
    assert pq.read_schema(part).metadata[PART_FINGERPRINT] == settings_fingerprint(settings).encode()


# --- detections: checked whole before the first write ---------------------------------------------


@pytest.mark.parametrize(
    "content,expect",
    [
        ({"results": []}, "'results' is a list, not an object of sample token (or image path) -> list of detections"),
        (
            {"results": {}},
            "'results' holds no detection: --init detections would start every object from the random pose",
        ),
        ({"results": {"s1": {"translation": [0, 0, 0]}}}, "results['s1'] is a dict, not a list of detections"),
        (
            {"results": {"s1": [{"detection_name": "car", "translation": [1.0, 2.0], "rotation": [1, 0, 0, 0]}]}},
            "results['s1'][0]: translation must be 3 finite numbers, got [1.0, 2.0]",
        ),
        (
            {
                "results": {
                    "s1": [{"detection_name": "car", "translation": [1.0, float("nan"), 3.0], "rotation": [1, 0, 0, 0]}]
                }
            },
            "results['s1'][0]: translation must be 3 finite numbers, got [1.0, nan, 3.0]",
        ),
        (
            {"results": {"s1": [{"detection_name": "car", "translation": [1, 2, 3], "rotation": [0, 0, 0, 0]}]}},
            "results['s1'][0]: rotation [0, 0, 0, 0] is not a unit quaternion (w, x, y, z)",
        ),
        (
            {"results": {"s1": [{"translation": [1, 2, 3], "rotation": [1, 0, 0, 0]}]}},
            "results['s1'][0]: detection_name None is not a class name",
        ),
    ],
)
def test_unusable_detections_are_refused_and_the_fixed_rerun_runs(
    nuscenes_root, nuscenes_table, tiny_ckpt, tmp_path, capsys, content, expect
):
    bad = tmp_path / "dets.json"
    bad.write_text(json.dumps(content))
    out = tmp_path / "run"
    argv = _run_argv(
        nuscenes_table,
        tiny_ckpt,
        out,
        "--init",
        "detections",
        "--iters",
        "0",
        "--record",
        "0",
        "--limit",
        "2",
        "--quiet",
    )
    code, err = _cli(capsys, *argv, "--detections", str(bad))
    assert code == 2 and _one_line(err) == f"supbench run: error: {bad}: {expect}"
    assert not out.exists()
    good = nuscenes_root / "detections" / "fcos3d_simulated.json"
    code, err = _cli(capsys, *argv, "--detections", str(good))
    assert code == 0, err
    assert _strict_json(out / "run.json")["detections"] == str(good)


def test_a_settings_file_left_without_any_part_does_not_block_the_rerun(nuscenes_table, tiny_ckpt, tmp_path, capsys):
    # What an older toolkit left after a refusal: run_settings.json of other settings, no part.
    out = tmp_path / "run"
    (out / "results").mkdir(parents=True)
    (out / RUN_SETTINGS).write_text(json.dumps({"method": "supnerf", "detections_sha256": "0" * 64}))
    code, err = _cli(
        capsys, *_run_argv(nuscenes_table, tiny_ckpt, out, "--iters", "0", "--record", "0", "--limit", "1", "--quiet")
    )
    assert code == 0, err
    assert _strict_json(out / RUN_SETTINGS)["detections_sha256"] is None


# --- a full disk at a render ----------------------------------------------------------------------


def test_a_render_that_cannot_be_written_fails_the_run_and_the_rerun_writes_it(
    nuscenes_table, tiny_ckpt, reference, tmp_path, capsys, monkeypatch
):
    real_fsync = os.fsync
    pngs = []

    def fsync(fd: int) -> None:
        # A full disk shows when buffered data is flushed: the fifth render (the second batch's first).
        if os.readlink(f"/proc/self/fd/{fd}").endswith(".png.tmp"):
            pngs.append(fd)
            if len(pngs) == 5:
                raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    out = tmp_path / "run"
    code, err = _cli(capsys, *_run_argv(nuscenes_table, tiny_ckpt, out, *CLI_OPTS))
    line = _one_line(err)
    assert code == 2
    assert re.fullmatch(
        rf"supbench run: error: {re.escape(str(out / 'renders'))}/\S+_it000\.png No space left on "
        r"device \(--debug shows the traceback\)",
        line,
    ), line
    failed = Path(line.split("error: ")[1].split(" No space")[0])
    assert not failed.exists() and not list((out / "renders").glob(".*.tmp"))
    # The first batch is complete (renders, then its part); the second has no part: the rerun computes it.
    assert len(list((out / "results").glob("part-*.parquet"))) == 1 and not (out / "run.json").exists()
    monkeypatch.setattr(os, "fsync", real_fsync)
    code, err = _cli(capsys, *_run_argv(nuscenes_table, tiny_ckpt, out, *CLI_OPTS))
    assert code == 0, err
    assert failed.is_file()
    _assert_same_as_reference(out, reference)


# --- parts carry their checksum -------------------------------------------------------------------


def _edit_part(part: Path) -> None:
    """Change one value of a part, keeping it a valid Parquet file with its run's fingerprint."""
    t = pq.read_table(part)
    psnr = pa.array([v + 1.0 for v in t.column("psnr").to_pylist()], type=pa.float64())
    t = t.set_column(t.schema.get_field_index("psnr"), t.schema.field("psnr"), psnr)
    pq.write_table(t.replace_schema_metadata(pq.read_schema(part).metadata), part)


def test_an_edited_part_is_refused_by_run_report_and_export(nuscenes_table, tiny_ckpt, tmp_path, capsys):
    out = tmp_path / "run"
    argv = _run_argv(
        nuscenes_table, tiny_ckpt, out, "--iters", "0", "--record", "0", "--limit", "2", "--batch-size", "1", "--quiet"
    )
    assert _cli(capsys, *argv)[0] == 0
    part = sorted((out / "results").glob("part-*.parquet"))[-1]
    original = part.read_bytes()
    _edit_part(part)
    why = (
        f"{part}: changed since supbench run wrote it (its size or SHA-256 differs from "
        f"{part_record_path(part).name}): delete it and rerun supbench run with the same --out to compute it again"
    )
    code, err = _cli(capsys, "report", "--results", str(out), "--out", str(tmp_path / "rep"), "--format", "md")
    assert code == 2 and _one_line(err) == f"supbench report: error: {why}"
    code, err = _cli(capsys, "export", "--run", str(out), "--out", str(tmp_path / "boxes.json"))
    assert code == 2 and _one_line(err) == f"supbench export: error: {why}"
    code, err = _cli(capsys, *argv)
    assert code == 2 and _one_line(err) == f"supbench run: error: {why}"
    assert not (tmp_path / "rep" / "README.md").exists() and not (tmp_path / "boxes.json").exists()
    part.write_bytes(original)
    assert _cli(capsys, "export", "--run", str(out), "--out", str(tmp_path / "boxes.json"))[0] == 0


def test_a_part_without_its_checksum_record_is_refused_by_report_and_resume(
    nuscenes_table, tiny_ckpt, tmp_path, capsys
):
    """Every part of this format has its checksum record: one without it cannot be verified, and neither the
    report nor a resumed run reads it (no adoption of unrecorded parts: a folder of another format is
    refused with the command that reruns it)."""
    out = tmp_path / "run"
    argv = _run_argv(
        nuscenes_table, tiny_ckpt, out, "--iters", "0", "--record", "0", "--limit", "2", "--batch-size", "1", "--quiet"
    )
    assert _cli(capsys, *argv)[0] == 0
    parts = sorted((out / "results").glob("part-*.parquet"))
    part_record_path(parts[0]).unlink()
    code, err = _cli(capsys, "report", "--results", str(out), "--out", str(tmp_path / "rep"), "--format", "md")
    assert code == 2 and _one_line(err).startswith(
        f"supbench report: error: {parts[0]}: has no checksum record ({part_record_path(parts[0]).name}), so it"
    )
    code, err = _cli(capsys, *argv)
    assert code == 2 and f"{parts[0]}: has no checksum record" in _one_line(err)


def test_a_second_run_into_the_same_folder_is_refused_by_name(nuscenes_table, tiny_ckpt, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    with output_lock(out, "run"):
        code, err = _cli(
            capsys,
            *_run_argv(nuscenes_table, tiny_ckpt, out, "--iters", "0", "--record", "0", "--limit", "1", "--quiet"),
        )
    line = _one_line(err)
    assert code == 2 and line.startswith(
        f"supbench run: error: {out} [--out]: being written by another supbench "
        f"process (pid {os.getpid()}, supbench run, since "
    )
    assert not (out / RUN_SETTINGS).exists()


# --- kills at every commit point --------------------------------------------------------------------


@pytest.mark.parametrize(
    "point,parts_left",
    [
        ("run-renders:1", 0),  # the first batch's renders written, its part not
        ("run-part-written:2", 1),  # the second part's bytes in a temporary file
        ("run-part-recorded:1", 0),  # the first part's checksum record written, the part not renamed
        ("run-cross-view", 2),  # every part and cross_view.parquet, no run.json
        # (after a part's rename, "run-part": tests/test_bench_runner.py kills there, as soon as a part shows)
    ],
)
def test_a_run_killed_at_a_commit_point_resumes_to_the_uninterrupted_run(
    nuscenes_table, tiny_ckpt, reference, tmp_path, point, parts_left
):
    out = tmp_path / "run"
    env = {**os.environ, KILL_ENV: point, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "supnerf_bench.cli", *_run_argv(nuscenes_table, tiny_ckpt, out, *CLI_OPTS)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == -9, proc.stderr[-2000:]
    parts = sorted((out / "results").glob("part-*.parquet"))
    assert len(parts) == parts_left and not (out / "run.json").exists()
    assert all(part_record_path(p).is_file() for p in parts)
    if point == "run-part-recorded:1":
        assert len(list((out / "results").glob("_part-*.checksum.json"))) == 1  # a record before its part
    run_benchmark("supnerf", nuscenes_table, tiny_ckpt, out, progress=False, log=_quiet, **OPTS)
    _assert_same_as_reference(out, reference)


def test_a_resumed_run_with_objects_left_is_not_complete_until_it_ends(
    nuscenes_table, tiny_ckpt, reference, tmp_path, monkeypatch
):
    # A finished folder that lost a part: run.json goes first, and comes back only when the part does.
    # The process stops right after the part is back (an exception at the commit point, in-process:
    # the folder is what a kill there leaves).
    from supnerf_bench.run import folder as run_folder

    out = tmp_path / "run"
    run_benchmark("supnerf", nuscenes_table, tiny_ckpt, out, progress=False, log=_quiet, **OPTS)
    sorted((out / "results").glob("part-*.parquet"))[-1].unlink()

    class Stop(Exception):
        pass

    def stop_after_part(name: str) -> None:
        if name == "run-part":
            raise Stop

    monkeypatch.setattr(run_folder, "commit_point", stop_after_part)
    with pytest.raises(Stop):
        run_benchmark("supnerf", nuscenes_table, tiny_ckpt, out, progress=False, log=_quiet, **OPTS)
    assert len(list((out / "results").glob("part-*.parquet"))) == 2 and not (out / "run.json").exists()
    monkeypatch.undo()
    run_benchmark("supnerf", nuscenes_table, tiny_ckpt, out, progress=False, log=_quiet, **OPTS)
    _assert_same_as_reference(out, reference)
