"""Integrity and safety: no stale shards, no code from checkpoints, every bad input one clear line (exit 2)."""

from __future__ import annotations

import errno
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import torch

from supnerf_bench.cli import main as cli_main
from supnerf_bench.curation.api import curate
from supnerf_bench.curation.table import TableError, read_object_table
from supnerf_bench.curation.views import CurationError
from supnerf_bench.fileio import CheckpointError, safe_torch_load
from supnerf_bench.run.driver import run_benchmark

from .nuscenes_files import kept_sweep


def _quiet(_m: str) -> None:
    pass


def _cli(capsys, *argv: str) -> tuple[int, str]:
    code = cli_main(list(argv))
    err = capsys.readouterr().err
    return code, err


def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# 1. Curation never mixes shards of other inputs.


def test_rerun_with_another_split_is_refused_then_rebuilt_cleanly(nuscenes_root, tmp_path):
    out = tmp_path / "t"
    val = curate("nuscenes", dataroot=nuscenes_root, split="mini_val", out=out, workers=1, progress=False, log=_quiet)
    with pytest.raises(CurationError, match=r"split was \"mini_val\", now \"all\""):
        curate("nuscenes", dataroot=nuscenes_root, split="all", out=out, workers=1, progress=False, log=_quiet)
    # The refused rerun left the first table as it was.
    assert read_object_table(out).num_rows == val["counts"]["rows"]
    again = curate(
        "nuscenes", dataroot=nuscenes_root, split="all", out=out, workers=1, progress=False, log=_quiet, overwrite=True
    )
    fresh = curate(
        "nuscenes", dataroot=nuscenes_root, split="all", out=tmp_path / "fresh", workers=1, progress=False, log=_quiet
    )
    assert again["_resumed_shards"] == 0
    assert [s["sha256"] for s in again["shards"]] == [s["sha256"] for s in fresh["shards"]]
    table = read_object_table(out)
    assert table.num_rows == fresh["counts"]["rows"] == again["counts"]["rows"]
    assert set(table.column("split").to_pylist()) == {"all"}
    assert sorted(p.name for p in (out / "data").iterdir()) == sorted(Path(s["file"]).name for s in fresh["shards"])


def test_rerun_with_other_masks_or_dataroot_is_refused(nuscenes_root, tmp_path):
    out = tmp_path / "t"
    curate("nuscenes", dataroot=nuscenes_root, split="all", out=out, workers=1, progress=False, log=_quiet)
    masks = tmp_path / "masks.jsonl"
    lines = (nuscenes_root / "masks.jsonl").read_text().splitlines()
    masks.write_text("\n".join(lines[:-1]) + "\n")  # one mask fewer
    with pytest.raises(CurationError, match="masks_sha256"):
        curate(
            "nuscenes", dataroot=nuscenes_root, split="all", masks=masks, out=out, workers=1, progress=False, log=_quiet
        )
    other = tmp_path / "other-root"
    shutil.copytree(nuscenes_root, other)
    with pytest.raises(CurationError, match="dataroot was"):
        curate("nuscenes", dataroot=other, split="all", out=out, workers=1, progress=False, log=_quiet)
    # The same inputs resume every shard.
    m = curate("nuscenes", dataroot=nuscenes_root, split="all", out=out, workers=1, progress=False, log=_quiet)
    assert m["_resumed_shards"] == len(m["shards"])


def test_a_changed_shard_is_recomputed_and_readers_verify_the_manifest(nuscenes_table, tmp_path):
    out = tmp_path / "t"
    shutil.copytree(nuscenes_table, out)
    manifest = json.loads((out / "manifest.json").read_text())
    first = out / manifest["shards"][0]["file"]
    n = read_object_table(out).num_rows
    # A stray part beside the listed ones is never read.
    shutil.copy(first, out / "data" / "part-99999-stray.parquet")
    assert read_object_table(out).num_rows == n
    # A listed part that changed since it was written is refused by every reader.
    table = pq.read_table(first)
    pq.write_table(table.slice(0, max(0, table.num_rows - 1)), first)
    with pytest.raises(TableError, match=f"{first.name}: .*(SHA-256|bytes)"):
        read_object_table(out)


def test_run_refuses_a_table_whose_part_no_longer_matches_its_manifest(nuscenes_table, tiny_ckpt, tmp_path, capsys):
    data = tmp_path / "t"
    shutil.copytree(nuscenes_table, data)
    first = data / json.loads((data / "manifest.json").read_text())["shards"][0]["file"]
    with open(first, "ab") as fh:
        fh.write(b"\0")
    code, err = _cli(
        capsys,
        "run",
        "--method",
        "supnerf",
        "--data",
        str(data),
        "--checkpoint",
        str(tiny_ckpt),
        "--out",
        str(tmp_path / "run"),
        "--quiet",
    )
    assert code == 2 and first.name in _one_line(err)
    assert not (tmp_path / "run").exists()


# 2. A checkpoint never runs code unless the user says so.


class _WritesAFile:
    """A pickle payload: unpickling it creates ``target`` (standing in for any code)."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self):
        return (open, (str(self.target), "w"))


def test_a_pickle_that_would_write_a_file_is_refused(tiny_ckpt, nuscenes_table, tmp_path, capsys):
    target = tmp_path / "pwned.txt"
    evil = tmp_path / "evil.pt"
    ckpt = torch.load(tiny_ckpt, weights_only=True)
    ckpt["payload"] = _WritesAFile(target)
    torch.save(ckpt, evil)
    code, err = _cli(
        capsys,
        "run",
        "--method",
        "supnerf",
        "--data",
        str(nuscenes_table),
        "--checkpoint",
        str(evil),
        "--out",
        str(tmp_path / "run"),
        "--quiet",
    )
    line = _one_line(err)
    assert code == 2 and str(evil) in line and "--trust-checkpoint" in line
    assert not target.exists() and not (tmp_path / "run").exists()
    # Only the explicit, documented opt-in runs it.
    safe_torch_load(evil, trust=True)
    assert target.exists()


@pytest.mark.parametrize(
    "content,expect",
    [
        (b"", "is empty"),
        (b"\x8f\x12random bytes, not a checkpoint" * 20, "could not be read|not a PyTorch checkpoint"),
        ("truncated", "could not be read"),
        ("listdict", "not a supnerf-bench checkpoint: no 'method' key"),
    ],
)
def test_unusable_checkpoints_give_one_line_naming_the_file(
    tiny_ckpt, nuscenes_table, tmp_path, capsys, content, expect
):
    bad = tmp_path / "bad.pt"
    if content == "truncated":
        data = tiny_ckpt.read_bytes()
        bad.write_bytes(data[: len(data) // 2])
    elif content == "listdict":
        torch.save({"weights": [torch.zeros(2)]}, bad)
    else:
        bad.write_bytes(content)
    with pytest.raises(CheckpointError, match=expect):
        safe_torch_load(bad) if content != "listdict" else _load_toolkit(bad)
    code, err = _cli(
        capsys,
        "run",
        "--method",
        "supnerf",
        "--data",
        str(nuscenes_table),
        "--checkpoint",
        str(bad),
        "--out",
        str(tmp_path / "run"),
        "--quiet",
    )
    assert code == 2 and str(bad) in _one_line(err)
    assert not (tmp_path / "run").exists()


def _load_toolkit(path: Path) -> None:
    from supnerf_bench.models.train import load_checkpoint

    load_checkpoint(path)


# 4-5. Options are validated before anything is written; failures are one line with exit code 2.


@pytest.mark.parametrize(
    "extra,expect",
    [
        (["--record", "0,5", "--iters", "2"], "--record 0,5: iterations must lie in 0..2"),
        (["--iters", "-1"], "--iters -1: must be 0 or more"),
        (["--batch-size", "0"], "--batch-size 0: must be at least 1"),
        (["--batch-size", "-3"], "--batch-size -3: must be at least 1"),
        (["--limit", "0"], "--limit 0: must be at least 1"),
        (["--record", "0,x"], "--record '0,x': comma-separated"),
        (["--device", "tpu"], "--device 'tpu'"),
    ],
)
def test_invalid_run_options_write_nothing(nuscenes_table, tiny_ckpt, tmp_path, capsys, extra, expect):
    out = tmp_path / "run"
    code, err = _cli(
        capsys,
        "run",
        "--method",
        "supnerf",
        "--data",
        str(nuscenes_table),
        "--checkpoint",
        str(tiny_ckpt),
        "--out",
        str(out),
        "--quiet",
        *extra,
    )
    assert code == 2 and expect in _one_line(err)
    assert not out.exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_device_cuda_without_a_gpu_says_so(nuscenes_table, tiny_ckpt, tmp_path, capsys):
    code, err = _cli(
        capsys,
        "run",
        "--method",
        "supnerf",
        "--data",
        str(nuscenes_table),
        "--checkpoint",
        str(tiny_ckpt),
        "--out",
        str(tmp_path / "run"),
        "--device",
        "cuda",
        "--quiet",
    )
    assert code == 2 and "no CUDA GPU is available" in _one_line(err)


def test_an_empty_table_is_refused_before_anything_is_written(nuscenes_table, tiny_ckpt, tmp_path, capsys):
    empty = tmp_path / "empty"
    curate(
        "nuscenes",
        dataroot=Path(json.loads((nuscenes_table / "manifest.json").read_text())["source"]["dataroot"]),
        split="all",
        out=empty,
        workers=1,
        progress=False,
        log=_quiet,
        recipe=_recipe_keeping_nothing(),
    )
    code, err = _cli(
        capsys,
        "run",
        "--method",
        "supnerf",
        "--data",
        str(empty),
        "--checkpoint",
        str(tiny_ckpt),
        "--out",
        str(tmp_path / "run"),
        "--quiet",
    )
    assert code == 2 and "has no rows" in _one_line(err)
    assert not (tmp_path / "run").exists()


def _recipe_keeping_nothing():
    import dataclasses

    from supnerf_bench.curation.recipe import default_recipe

    r = default_recipe("nuscenes")
    return dataclasses.replace(r, max_distance=0.0)


def test_out_that_is_a_file(nuscenes_table, nuscenes_root, tiny_ckpt, tmp_path, capsys):
    f = tmp_path / "a-file"
    f.write_text("x")
    code, err = _cli(
        capsys,
        "run",
        "--method",
        "supnerf",
        "--data",
        str(nuscenes_table),
        "--checkpoint",
        str(tiny_ckpt),
        "--out",
        str(f),
        "--quiet",
    )
    assert code == 2 and "is a file, not a folder" in _one_line(err)
    code, err = _cli(
        capsys,
        "curate",
        "nuscenes",
        "--dataroot",
        str(nuscenes_root),
        "--split",
        "all",
        "--out",
        str(f),
        "--quiet",
        "--workers",
        "1",
    )
    assert code == 2 and "is a file, not a folder" in _one_line(err)
    assert f.read_text() == "x"


def test_out_on_a_read_only_file_system(nuscenes_table, nuscenes_root, tiny_ckpt, tmp_path, capsys, monkeypatch):
    # Tests run as root, which ignores permission bits: a read-only mount is simulated at mkdir.
    real_mkdir = Path.mkdir
    ro = tmp_path / "ro"

    def mkdir(self, *a, **kw):
        if str(self).startswith(str(ro)):
            raise OSError(errno.EROFS, "Read-only file system", str(self))
        return real_mkdir(self, *a, **kw)

    monkeypatch.setattr(Path, "mkdir", mkdir)
    code, err = _cli(
        capsys,
        "run",
        "--method",
        "supnerf",
        "--data",
        str(nuscenes_table),
        "--checkpoint",
        str(tiny_ckpt),
        "--out",
        str(ro / "run"),
        "--quiet",
    )
    assert code == 2 and "Read-only file system" in _one_line(err)
    code, err = _cli(
        capsys,
        "curate",
        "nuscenes",
        "--dataroot",
        str(nuscenes_root),
        "--split",
        "all",
        "--out",
        str(ro / "t"),
        "--quiet",
        "--workers",
        "1",
    )
    assert code == 2 and "Read-only file system" in _one_line(err)


def test_no_subcommand_is_an_error(capsys):
    code, err = _cli(capsys)
    assert code == 2 and "a command is required" in err


def test_a_report_of_no_results_says_so(tmp_path, capsys):
    code = cli_main(["report", "--out", str(tmp_path / "r"), "--format", "md"])
    assert code == 0 and "paper's published numbers only" in capsys.readouterr().out


# 6-7. Run parts carry their run's fingerprint; run.json records the batch sizes the results came from.


def test_run_parts_of_another_run_are_refused_and_batch_sizes_recorded(nuscenes_table, tiny_ckpt, tmp_path):
    kw = dict(iters=1, record=(0, 1), limit=4, progress=False, log=_quiet)
    a = tmp_path / "a"
    run = run_benchmark("supnerf", nuscenes_table, tiny_ckpt, a, batch_size=2, **kw)
    assert run["batch_size"] == 2
    # Lose one part and resume with another batch size: both sizes are recorded.
    parts = sorted((a / "results").glob("part-*.parquet"))
    parts[-1].unlink()
    run = run_benchmark("supnerf", nuscenes_table, tiny_ckpt, a, batch_size=1, **kw)
    assert run["batch_size"] == [1, 2]
    # A part of another run copied in is refused, not mixed.
    b = tmp_path / "b"
    run_benchmark("supnerf", nuscenes_table, tiny_ckpt, b, batch_size=4, seed=1, **kw)
    stray = a / "results" / "part-999999.parquet"
    shutil.copy(sorted((b / "results").glob("part-*.parquet"))[0], stray)
    with pytest.raises(ValueError, match="part-999999.parquet: not made with this folder's run_settings.json"):
        run_benchmark("supnerf", nuscenes_table, tiny_ckpt, a, batch_size=2, **kw)


def test_cli_without_debug_prints_no_traceback_for_os_errors(tmp_path):
    # The installed entry point, as a user runs it: a missing table is one line.
    proc = subprocess.run(
        [sys.executable, "-m", "supnerf_bench.cli", "inspect", str(tmp_path / "nope")], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "nope" in proc.stderr


# 3. Paths named by a dataset table stay inside the dataroot.


def _copy_root(nuscenes_root: Path, tmp_path: Path) -> Path:
    root = tmp_path / "root"
    shutil.copytree(nuscenes_root, root)
    return root


def _curate_copy(root: Path, out: Path, **kw) -> dict:
    return curate("nuscenes", dataroot=root, split="all", out=out, workers=1, progress=False, log=_quiet, **kw)


def test_a_filename_outside_the_dataroot_is_a_bad_record(nuscenes_table, nuscenes_root, tmp_path):
    root = _copy_root(nuscenes_root, tmp_path)
    image = read_object_table(nuscenes_table, ["image_path"]).column("image_path").to_pylist()[0]
    # A real image outside the dataroot, named by ../: its pixels must not reach the table.
    outside = tmp_path / "x.jpg"
    shutil.copy(root / image, outside)
    version = next(root.glob("v1.0-*"))
    sd = json.loads((version / "sample_data.json").read_text())
    rec = next(r for r in sd if r["filename"] == image)
    rec["filename"] = "../x.jpg"
    (version / "sample_data.json").write_text(json.dumps(sd))
    # The masks table names the image by its old path: rename it there too, so only the path differs.
    masks = (root / "masks.jsonl").read_text().replace(f'"{image}"', '"../x.jpg"')
    (root / "masks.jsonl").write_text(masks)
    with pytest.raises(
        CurationError,
        match=rf"sample_data\.json \[{rec['token']}\]: path '\.\./x\.jpg' points "
        "outside the dataroot",
    ):
        _curate_copy(root, tmp_path / "o1")
    m = _curate_copy(root, tmp_path / "o2", on_error="skip")
    assert m["counts"]["skipped_records"] == 1 and m["counts"]["skipped_views"] >= 1
    assert "../x.jpg" not in read_object_table(tmp_path / "o2", ["image_path"]).column("image_path").to_pylist()


def test_path_inside_by_hand(tmp_path):
    from supnerf_bench.fileio import OutsideDatarootError, path_inside

    assert path_inside(tmp_path, "samples/CAM_FRONT/a.jpg") == tmp_path / "samples" / "CAM_FRONT" / "a.jpg"
    assert path_inside(tmp_path, "samples/../samples/a.jpg") == tmp_path / "samples" / "a.jpg"
    for bad in ("../x.jpg", "/etc/passwd", "samples/../../x.jpg", "..", "a\0b"):
        with pytest.raises(OutsideDatarootError):
            path_inside(tmp_path, bad)


# 7. Messages and counts.


def test_a_missing_sweep_is_listed_once_and_its_views_counted(nuscenes_root, nuscenes_table, tmp_path):
    root = _copy_root(nuscenes_root, tmp_path)
    pcd = kept_sweep(root, nuscenes_table)
    pcd.unlink()
    m = _curate_copy(root, tmp_path / "o", on_error="skip")
    hits = [s for s in m["skipped"] if pcd.name in s]
    assert len(hits) == 1 and m["counts"]["skipped_records"] == len(m["skipped"])
    # Every camera of that sample lost its views: more views than the one record.
    assert m["counts"]["skipped_views"] > 1


def test_a_bad_rle_names_the_file_and_line_once(nuscenes_root, tmp_path):
    root = _copy_root(nuscenes_root, tmp_path)
    lines = (root / "masks.jsonl").read_text().splitlines()
    rec = json.loads(lines[2])
    rec["rle"] = rec["rle"][: len(rec["rle"]) // 2]
    bad = root / "bad_rle.jsonl"
    bad.write_text("\n".join(lines[:2] + [json.dumps(rec)] + lines[3:]) + "\n")
    with pytest.raises(CurationError) as err:
        _curate_copy(root, tmp_path / "o", masks=bad)
    text = str(err.value)
    assert text.count("bad_rle.jsonl") == 1 and f"[line 3: {rec['image']}]" in text and "RLE" in text


def test_an_empty_split_is_an_error(nuscenes_root, tmp_path, capsys):
    root = _copy_root(nuscenes_root, tmp_path)
    scene_json = next(root.glob("v1.0-*/scene.json"))
    scenes = json.loads(scene_json.read_text())
    for i, sc in enumerate(scenes):
        sc["name"] = f"scene-in-no-split-{i}"  # names the devkit's split lists do not have
    scene_json.write_text(json.dumps(scenes))
    code = cli_main(
        [
            "curate",
            "nuscenes",
            "--dataroot",
            str(root),
            "--split",
            "val",
            "--out",
            str(tmp_path / "o"),
            "--quiet",
            "--workers",
            "1",
        ]
    )
    assert code == 2 and "has no scenes" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


def test_same_seed_worlds_write_identical_manifests(tmp_path, tiny_scale, monkeypatch):
    import supnerf_bench.synth.generate as generate

    monkeypatch.setattr(generate, "get_scale", lambda name: tiny_scale)
    for name in ("a", "b"):
        generate.generate_world(
            tmp_path / name, seed=2, scale="mini", workers=1, datasets=("kitti",), progress=False, log=_quiet
        )
    a, b = ((tmp_path / n / "synth_manifest.json").read_bytes() for n in ("a", "b"))
    assert a == b and b"seconds" not in a


def _bad_json(path: Path, text: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(text)
    return path


@pytest.mark.parametrize("text", [b'{"shards": [', b"\xff\xfe not utf-8"])
def test_a_json_file_that_does_not_parse_gives_one_line_naming_it(tmp_path, text):
    """Every reader of a JSON contract (table manifest, run.json, claims manifest, detection-eval
    metrics) names the file and says it is not valid JSON, for broken JSON and for bytes not UTF-8."""
    from supnerf_bench.claims.runs import ClaimsError, load_manifest
    from supnerf_bench.curation.table import read_manifest
    from supnerf_bench.report.collect import ReportError, load_result_folder
    from supnerf_bench.report.detections import load_detection_eval

    _bad_json(tmp_path / "table" / "manifest.json", text)
    with pytest.raises(TableError, match=r"table/manifest.json: not valid JSON"):
        read_manifest(tmp_path / "table")
    _bad_json(tmp_path / "run" / "run.json", text)
    with pytest.raises(ReportError, match=r"run/run.json: not valid JSON"):
        load_result_folder(tmp_path / "run")
    _bad_json(tmp_path / "claims" / "claims_manifest.json", text)
    with pytest.raises(ClaimsError, match=r"claims/claims_manifest.json: not valid JSON"):
        load_manifest(tmp_path / "claims")
    bad = _bad_json(tmp_path / "eval.json", text)
    with pytest.raises(ReportError, match=r"^--detection-eval .*eval.json: not valid JSON"):
        load_detection_eval(bad)
