"""`supbench curate` under faults: it owns only its files, resumes exactly from every kill point,
surfaces worker errors instead of hanging, and treats bad calibration, cut images, non-finite
lidar points and thin masks as the bad input they are (issue 23).

Kill tests run the real command line in a forked child process (``os.fork`` after the imports,
which a fresh interpreter would spend ~10 s on: the nuScenes devkit imports scikit-learn) with
``SUPBENCH_KILL_AT`` set, so the child is SIGKILLed at the named commit point; the rerun runs in
this process and is compared with an uninterrupted run. One test runs ``python -m
supnerf_bench.cli`` itself for each of the two hazards the issue found (the --limit kill, the
two-worker hang).
"""

from __future__ import annotations

import errno
import importlib
import inspect
import json
import os
import pickle
import pkgutil
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import supnerf_bench
from supnerf_bench.cli import main as cli_main
from supnerf_bench.curation import runner
from supnerf_bench.curation.api import curate
from supnerf_bench.curation.table import read_object_table
from supnerf_bench.curation.views import CurationError
from supnerf_bench.fileio import KILL_ENV

from .nuscenes_files import kept_sweep

LIMIT, SEED = 7, 3


def _quiet(_m: str) -> None:
    pass


def _curate(root: Path, out: Path, **kw) -> dict:
    return curate(
        "nuscenes",
        dataroot=root,
        split=kw.pop("split", "all"),
        out=out,
        workers=kw.pop("workers", 1),
        progress=False,
        log=kw.pop("log", _quiet),
        **kw,
    )


def _argv(root: Path, out: Path, *extra: str) -> list[str]:
    return ["curate", "nuscenes", "--dataroot", str(root), "--split", "all", "--out", str(out), "--quiet", *extra]


def _forked(argv: list[str], env: dict[str, str] | None = None, timeout_s: float = 180.0) -> tuple[int, str]:
    """``supbench <argv>`` in a forked child: ``(exit code, or -signal; its stderr)``.

    The child gets ``env`` added to its environment. A child still running after ``timeout_s``
    is killed and the test fails: a hang.
    """
    with tempfile.TemporaryFile() as err:
        pid = os.fork()
        if pid == 0:  # the child: never returns into pytest
            code = 70
            try:
                os.environ.update(env or {})
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 1)
                os.dup2(err.fileno(), 2)
                sys.stdout = open(1, "w", closefd=False)
                sys.stderr = open(2, "w", closefd=False)
                code = cli_main(argv)
            except BaseException:  # noqa: BLE001 - the child reports everything, then ends
                import traceback

                traceback.print_exc()
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
        deadline = time.monotonic() + timeout_s
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if time.monotonic() > deadline:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                pytest.fail(f"supbench {' '.join(argv)} still running after {timeout_s:.0f} s: it hangs")
            time.sleep(0.05)
        err.seek(0)
        text = err.read().decode()
    return (-os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)), text


def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _rows(folder: Path) -> list[dict]:
    return sorted(read_object_table(folder).to_pylist(), key=lambda r: r["object_id"])


def _manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


def _assert_same_table(out: Path, ref: Path) -> None:
    """``out`` is the table of ``ref``: rows, counts, shard list (with checksums), index, and no leftovers."""
    a, b = _manifest(out), _manifest(ref)
    assert a["counts"] == b["counts"] and a["shards"] == b["shards"]
    assert _rows(out) == _rows(ref)
    assert (out / "objects_index.json").read_bytes() == (ref / "objects_index.json").read_bytes()
    assert sorted(p.name for p in (out / "data").iterdir()) == sorted(Path(s["file"]).name for s in b["shards"])
    assert not (out / runner.FULL_DIR).exists()


@pytest.fixture(scope="module")
def limited(nuscenes_root, tmp_path_factory) -> Path:
    """The reference ``--limit 7 --seed 3`` table, uninterrupted."""
    out = tmp_path_factory.mktemp("limited") / "t"
    _curate(nuscenes_root, out, limit=LIMIT, seed=SEED)
    return out


def _copy(nuscenes_root: Path, tmp_path: Path, name: str = "root") -> Path:
    root = tmp_path / name
    shutil.copytree(nuscenes_root, root)
    return root


# ---------------------------------------------------------------------------------------------
# Item 2: a folder is the toolkit's only if its files are; --overwrite removes only those.


@pytest.mark.parametrize("foreign", ["data/notes.txt", "_stats/mine.json", "manifest.json", "_inputs.json"])
@pytest.mark.parametrize("overwrite", [False, True])
def test_a_folder_with_files_of_others_is_refused_and_left_as_it_was(
    nuscenes_root, tmp_path, capsys, foreign, overwrite
):
    out = tmp_path / "mine"
    (out / foreign).parent.mkdir(parents=True, exist_ok=True)
    (out / foreign).write_text('{"mine": 1}')
    before = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    code = cli_main(_argv(nuscenes_root, out, "--workers", "1", *(["--overwrite"] if overwrite else [])))
    line = _one_line(capsys.readouterr().err)
    assert code == 2 and f"holds files that no supnerf-bench table wrote ({foreign})" in line
    assert "choose another --out" in line and ("--overwrite replaces only a table" in line) == overwrite
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == before  # not even a lock file
    assert (out / foreign).read_text() == '{"mine": 1}'


def test_overwrite_and_resume_remove_only_files_the_toolkit_wrote(nuscenes_root, nuscenes_table, tmp_path):
    out = tmp_path / "t"
    shutil.copytree(nuscenes_table, out)
    first = _manifest(out)["shards"][0]["file"]
    mine = {
        "data/notes.txt": b"my notes",
        "data/part-99999-mine.parquet": (out / first).read_bytes(),
        "data/sub/x.bin": b"x",
        "_stats/notes.txt": b"n",
        "README": b"r",
    }
    for name, data in mine.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_bytes(data)
    # A killed run's temporary is the toolkit's: removed by the resume.
    tmp = out / "data" / f".{Path(first).name}.tmp"
    tmp.write_bytes(b"half a shard")
    logs: list[str] = []
    m = _curate(nuscenes_root, out, log=logs.append)
    assert m["_resumed_shards"] == len(m["shards"]) and not tmp.exists()
    assert any("left alone" in line and "data/notes.txt" in line for line in logs)
    # Rebuilt from other inputs: the old table's shards and statistics go, the user's files stay.
    logs.clear()
    val = _curate(nuscenes_root, out, split="mini_val", overwrite=True, log=logs.append)
    for name, data in mine.items():
        assert (out / name).read_bytes() == data, name
    kept = {p.name for p in (out / "data").iterdir()}
    assert kept == {Path(s["file"]).name for s in val["shards"]} | {"notes.txt", "part-99999-mine.parquet", "sub"}
    assert {p.name for p in (out / "_stats").iterdir()} == {f"{Path(s['file']).name}.json" for s in val["shards"]} | {
        "notes.txt"
    }
    assert any("did not write" in line and "data/notes.txt" in line for line in logs)
    assert read_object_table(out).num_rows == val["counts"]["rows"]


def test_a_shard_changed_since_it_was_written_is_not_deleted_by_overwrite(nuscenes_table, nuscenes_root, tmp_path):
    out = tmp_path / "t"
    shutil.copytree(nuscenes_table, out)
    shards = _manifest(out)["shards"]
    edited = out / shards[-1]["file"]
    edited.write_bytes(b"edited by hand")
    val = _curate(nuscenes_root, out, split="mini_val", overwrite=True)
    assert edited.name not in {Path(s["file"]).name for s in val["shards"]}
    # Its checksum is no longer the one the toolkit recorded: the file is the user's now.
    assert edited.read_bytes() == b"edited by hand"


# ---------------------------------------------------------------------------------------------
# Every kill point resumes exactly (item 4 and the "Deliver").


# Every commit point of a curate, in the order a run meets them (``:k``: the k-th time). The
# limit run's own points follow its unit shards, which pass the same points as above; its
# ``curate.manifest`` comes before the unit shards are removed, so it is tested there too.
FULL_POINTS = [
    "curate.inputs",
    "curate.shard_tmp",
    "curate.shard_stats",
    "curate.shard_done",
    "curate.index",
    "curate.manifest",
]
LIMIT_POINTS = [
    "curate.limit_tmp",
    "curate.limit_stats",
    "curate.limit_file:2",
    "curate.manifest",
    "curate.full_removed",
]


@pytest.mark.parametrize("point", FULL_POINTS)
def test_a_kill_at_each_commit_point_resumes_to_the_uninterrupted_table(nuscenes_root, nuscenes_table, tmp_path, point):
    out = tmp_path / "t"
    code, _ = _forked(_argv(nuscenes_root, out, "--workers", "1"), {KILL_ENV: point})
    assert code == -signal.SIGKILL
    finished = point == "curate.manifest"
    assert (out / "manifest.json").exists() == finished
    m = _curate(nuscenes_root, out)
    assert m["_resumed_shards"] == {
        "curate.inputs": 0,
        "curate.shard_tmp": 0,
        "curate.shard_stats": 0,
        "curate.shard_done": 1,
    }.get(point, 2)
    if point == "curate.shard_stats":  # the killed run's statistics and temporary are replaced, not reused
        assert not list((out / "data").glob(".*.tmp"))
    _assert_same_table(out, nuscenes_table)


@pytest.mark.parametrize("point", LIMIT_POINTS)
def test_a_kill_at_each_commit_point_of_a_limit_resumes_to_the_same_sample(nuscenes_root, limited, tmp_path, point):
    out = tmp_path / "t"
    code, _ = _forked(
        _argv(nuscenes_root, out, "--workers", "1", "--limit", str(LIMIT), "--seed", str(SEED)), {KILL_ENV: point}
    )
    assert code == -signal.SIGKILL
    assert (out / "manifest.json").exists() == (point in ("curate.manifest", "curate.full_removed"))
    # The unit shards are never rewritten: whatever the kill left, they are whole.
    for st in (out / "_stats").glob("part-*.parquet.json"):
        stats = json.loads(st.read_text())
        shard = out / stats["file"]
        assert stats["file"].startswith("_full/") and (
            not shard.exists() or runner.sha256_file(shard) == stats["sha256"]
        )
    m = _curate(nuscenes_root, out, limit=LIMIT, seed=SEED)
    assert m["counts"]["rows"] == LIMIT
    _assert_same_table(out, limited)


def test_the_command_line_killed_while_applying_the_limit_resumes_exactly(nuscenes_root, limited, tmp_path):
    """The issue's case, as a user meets it: ``supbench curate --limit`` killed in the limit step."""
    out = tmp_path / "t"
    cmd = [
        sys.executable,
        "-m",
        "supnerf_bench.cli",
        *_argv(nuscenes_root, out, "--workers", "1", "--limit", str(LIMIT), "--seed", str(SEED)),
    ]
    done = subprocess.run(cmd, env={**os.environ, KILL_ENV: "curate.limit_file"}, capture_output=True, timeout=600)
    assert done.returncode == -signal.SIGKILL
    assert list((out / "data").glob("part-*")) and not (out / "manifest.json").exists()
    _curate(nuscenes_root, out, limit=LIMIT, seed=SEED)
    _assert_same_table(out, limited)


@pytest.mark.parametrize("point", ["curate.clear_manifest", "curate.clear_file:2"])
def test_a_kill_while_overwrite_clears_the_old_table_resumes_to_the_new_one(
    nuscenes_root, nuscenes_table, tmp_path, point
):
    out = tmp_path / "t"
    _curate(nuscenes_root, out, split="mini_val")
    code, _ = _forked(_argv(nuscenes_root, out, "--workers", "1", "--overwrite"), {KILL_ENV: point})
    assert code == -signal.SIGKILL and not (out / "manifest.json").exists()
    # No table is left to protect: the rerun needs no --overwrite.
    _curate(nuscenes_root, out)
    _assert_same_table(out, nuscenes_table)


# ---------------------------------------------------------------------------------------------
# Item 7: errors cross process boundaries.


def _package_exception_classes() -> list[type[BaseException]]:
    """Every exception class defined in a module of the package (modules needing absent extras skipped)."""
    found = {}
    for info in pkgutil.walk_packages(supnerf_bench.__path__, "supnerf_bench."):
        try:
            module = importlib.import_module(info.name)
        except ImportError:  # an optional extra (ray) is not installed
            continue
        for obj in vars(module).values():
            if inspect.isclass(obj) and issubclass(obj, BaseException) and obj.__module__ == info.name:
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return [found[k] for k in sorted(found)]


def _instance(cls: type[BaseException]) -> BaseException:
    """An instance of ``cls`` made with a string for each required argument."""
    try:
        params = list(inspect.signature(cls).parameters.values())
    except (TypeError, ValueError):
        return cls("a message")
    required = [p for p in params if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return cls(*[f"<{p.name}>" for p in required]) if required else cls("a message")


def test_every_exception_class_of_the_package_pickles():
    classes = _package_exception_classes()
    names = {c.__name__ for c in classes}
    assert {"CurationError", "OutputError", "TableError", "WorkerError", "MasksFormatError"} <= names
    for cls in classes:
        exc = _instance(cls)
        back = pickle.loads(pickle.dumps(exc))
        assert type(back) is cls and str(back) == str(exc) and vars(back) == vars(exc), cls
    err = pickle.loads(pickle.dumps(CurationError("a.json", "tok", "bad", views=5)))
    assert (str(err), err.path, err.record, err.views) == ("a.json [tok]: bad", "a.json", "tok", 5)


def _first_kept_image(nuscenes_table: Path) -> str:
    return read_object_table(nuscenes_table, ["image_path"]).column("image_path").to_pylist()[0]


def _break(case: str, root: Path, nuscenes_table: Path) -> list[str]:
    """Put the bad record ``case`` (docs/bad-input.md, "Records inside a dataset") into ``root``;
    returns the extra command-line options it needs."""
    version = next(root.glob("v1.0-*"))
    image = _first_kept_image(nuscenes_table)
    pcd = kept_sweep(root, nuscenes_table)
    masks = (root / "masks.jsonl").read_text().splitlines()
    if case == "outside_dataroot":
        shutil.copy(root / image, root.parent / "x.jpg")
        sd = json.loads((version / "sample_data.json").read_text())
        next(r for r in sd if r["filename"] == image)["filename"] = "../x.jpg"
        (version / "sample_data.json").write_text(json.dumps(sd))
        (root / "masks.jsonl").write_text((root / "masks.jsonl").read_text().replace(f'"{image}"', '"../x.jpg"'))
    elif case == "missing_sweep":
        pcd.unlink()
    elif case == "corrupt_sweep":
        pcd.write_bytes(pcd.read_bytes()[:-4])
    elif case == "missing_image":
        (root / image).unlink()
    elif case == "corrupt_image":
        data = (root / image).read_bytes()
        (root / image).write_bytes(data[: len(data) // 3])
    elif case == "malformed_table":
        (version / "sample.json").write_text('[{"token": "x",')
    elif case == "bad_rle":
        rec = json.loads(masks[2])
        rec["rle"] = rec["rle"][: len(rec["rle"]) // 2]
        (root / "bad.jsonl").write_text("\n".join(masks[:2] + [json.dumps(rec)] + masks[3:]) + "\n")
        return ["--masks", str(root / "bad.jsonl")]
    elif case == "unknown_mask_images":
        rec = json.loads(masks[0])
        rec["image"] = "samples/CAM_FRONT/not_there.jpg"
        (root / "bad.jsonl").write_text("\n".join(masks + [json.dumps(rec)]) + "\n")
        return ["--masks", str(root / "bad.jsonl")]
    elif case == "zero_focal_length":
        cs = json.loads((version / "calibrated_sensor.json").read_text())
        next(c for c in cs if c["camera_intrinsic"])["camera_intrinsic"][0][0] = 0
        (version / "calibrated_sensor.json").write_text(json.dumps(cs))
    else:
        raise KeyError(case)
    return []


BAD_RECORDS = {
    "outside_dataroot": "points outside the dataroot",
    "missing_sweep": "lidar file not found",
    "corrupt_sweep": "not a whole number of 5-float points",
    "missing_image": "image file not found",
    "corrupt_image": "corrupt image",
    "malformed_table": "malformed JSON table",
    "bad_rle": "RLE",
    "unknown_mask_images": "not_there.jpg",
    "zero_focal_length": "focal length fx=0",
}


@pytest.mark.parametrize("case", sorted(BAD_RECORDS))
def test_each_bad_record_with_two_workers_fails_as_with_one(case, nuscenes_root, nuscenes_table, tmp_path, capsys):
    root = _copy(nuscenes_root, tmp_path)
    extra = _break(case, root, nuscenes_table)
    two, err2 = _forked(_argv(root, tmp_path / "o2", "--workers", "2", *extra), timeout_s=240)
    one = cli_main(_argv(root, tmp_path / "o1", "--workers", "1", *extra))
    err1 = capsys.readouterr().err
    assert (one, two) == (2, 2)
    line = _one_line(err1)
    assert _one_line(err2).replace(str(tmp_path / "o2"), "OUT") == line.replace(str(tmp_path / "o1"), "OUT")
    assert BAD_RECORDS[case] in line and str(root) in line


def test_the_command_line_with_default_workers_does_not_hang_on_a_corrupt_image(
    nuscenes_root, nuscenes_table, tmp_path
):
    root = _copy(nuscenes_root, tmp_path)
    _break("corrupt_image", root, nuscenes_table)
    cmd = [
        sys.executable,
        "-m",
        "supnerf_bench.cli",
        "curate",
        "nuscenes",
        "--dataroot",
        str(root),
        "--split",
        "all",
        "--out",
        str(tmp_path / "o"),
        "--quiet",
    ]  # the default: 2 workers or more
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and "corrupt image" in _one_line(done.stderr)


def test_a_worker_that_dies_or_raises_what_cannot_pickle_is_an_error_not_a_hang():
    from supnerf_bench.parallel import WorkerError, map_in_order

    with pytest.raises(WorkerError, match="ended abruptly"):
        list(map_in_order(_die_on_one, [0, 1, 2], workers=2, progress=False))
    with pytest.raises(WorkerError, match="Unpicklable: no way"):
        list(map_in_order(_raise_unpicklable, [0, 1], workers=2, progress=False))
    assert list(map_in_order(abs, [-1, -2, 3], workers=2, progress=False)) == [1, 2, 3]


class Unpicklable(Exception):
    def __init__(self, a: str, b: str) -> None:
        super().__init__(f"{a} {b}")

    def __reduce__(self):
        raise TypeError("refuses to pickle")


def _raise_unpicklable(_x: int) -> None:
    raise Unpicklable("no", "way")


def _die_on_one(x: int) -> int:
    if x == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return x


# ---------------------------------------------------------------------------------------------
# Item 10: a refused run leaves nothing that blocks the corrected rerun.


def test_the_corrected_rerun_after_a_bad_record_needs_no_overwrite(nuscenes_root, nuscenes_table, tmp_path, capsys):
    root = _copy(nuscenes_root, tmp_path)
    path = next(root.glob("v1.0-*")) / "calibrated_sensor.json"
    good = path.read_text()
    cs = json.loads(good)
    # A camera of the second scene (in name order, as curate goes): the first scene's shard is
    # finished when the run stops.
    scene = max(json.loads((path.parent / "scene.json").read_text()), key=lambda sc: sc["name"])
    sample = json.loads((path.parent / "sample.json").read_text())
    sd = json.loads((path.parent / "sample_data.json").read_text())
    first = next(s for s in sample if s["token"] == scene["first_sample_token"])
    cams = {
        r["calibrated_sensor_token"] for r in sd if r["sample_token"] == first["token"] and r["fileformat"] == "jpg"
    }
    bad = next(c for c in cs if c["token"] in cams)
    bad["camera_intrinsic"][1][1] = float("nan")
    path.write_text(json.dumps(cs))
    out = tmp_path / "o"
    # The refused run in a process of its own, as a user runs it (this process then reads the
    # corrected tables afresh: the devkit's tables are cached per process).
    code, err = _forked(_argv(root, out, "--workers", "1"))
    assert code == 2
    line = _one_line(err)
    assert f"calibrated_sensor.json [{bad['token']}]: camera_intrinsic: intrinsics are not finite" in line
    assert not (out / "manifest.json").exists() and list((out / "data").glob("part-*"))
    path.write_text(good)
    assert cli_main(_argv(root, out, "--workers", "1")) == 0
    assert "unfinished table of other inputs" in capsys.readouterr().out
    _assert_same_table(out, nuscenes_table)
    # A refusal found before any file (a malformed table) writes nothing at all.
    broken = _copy(nuscenes_root, tmp_path, "broken")
    next(broken.glob("v1.0-*/sample.json")).write_text("[")
    assert cli_main(_argv(broken, tmp_path / "never", "--workers", "1")) == 2
    assert "malformed JSON table" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "never").exists()


# ---------------------------------------------------------------------------------------------
# Item 8: inputs validated as data.


def test_zero_or_nan_intrinsics_are_a_bad_record_named_or_skipped(nuscenes_root, tmp_path):
    root = _copy(nuscenes_root, tmp_path)
    path = next(root.glob("v1.0-*")) / "calibrated_sensor.json"
    cs = json.loads(path.read_text())
    bad = [c for c in cs if c["camera_intrinsic"]][:2]
    bad[0]["camera_intrinsic"][0][0] = 0
    bad[1]["camera_intrinsic"][1][2] = float("inf")
    path.write_text(json.dumps(cs))
    with pytest.raises(
        CurationError,
        match=rf"calibrated_sensor\.json \[{bad[0]['token']}\]: camera_intrinsic: "
        r"focal length fx=0",
    ):
        _curate(root, tmp_path / "err")
    m = _curate(root, tmp_path / "skip", on_error="skip")
    assert m["counts"]["skipped_records"] == 2 == len(m["skipped"])
    assert bad[0]["token"] in m["skipped"][0] and "intrinsics are not finite" in m["skipped"][1]


def test_kitti_calibration_with_zero_focal_length_or_nan_is_a_bad_record(tmp_path):
    from supnerf_bench.curation.kitti import _read_calib

    P = "7.0e+02 0 6.0e+02 4.5e+01 0 7.0e+02 1.7e+02 -3.0e-01 0 0 1 4.9e-03"
    eye34 = "1 0 0 0 0 1 0 0 0 0 1 0"
    lines = {
        "P0": P,
        "P1": P,
        "P2": P,
        "P3": P,
        "R0_rect": "1 0 0 0 1 0 0 0 1",
        "Tr_velo_to_cam": eye34,
        "Tr_imu_to_velo": eye34,
    }
    path = tmp_path / "000007.txt"

    def write(**change: str) -> Path:
        path.write_text("".join(f"{k}: {change.get(k, v)}\n" for k, v in lines.items()))
        return path

    assert _read_calib(write(), "000007").K(2)[0, 0] == 700.0
    with pytest.raises(CurationError, match=r"000007\.txt \[000007\]: malformed calib file: P2 focal length fx=0"):
        _read_calib(write(P2=P.replace("7.0e+02 0 6.0e+02", "0 0 6.0e+02", 1)), "000007")
    with pytest.raises(CurationError, match=r"Tr_velo_to_cam is not finite"):
        _read_calib(write(Tr_velo_to_cam=eye34.replace("1", "nan", 1)), "000007")


def test_waymo_calibration_and_lidar_are_checked():
    from supnerf_bench.curation.waymo import _camera_calibration, _TopLidar

    p = "[CameraCalibrationComponent]."
    row = {
        "key.camera_name": 1,
        p + "intrinsic.f_u": 2000.0,
        p + "intrinsic.f_v": 2000.0,
        p + "intrinsic.c_u": 960.0,
        p + "intrinsic.c_v": 640.0,
        p + "extrinsic.transform": np.eye(4).ravel().tolist(),
        p + "width": 1920,
        p + "height": 1280,
    }
    K, _, w, h = _camera_calibration(row, "cal.parquet", "seg")
    assert K[0, 0] == 2000.0 and (w, h) == (1920, 1280)
    for key, value, why in (
        (p + "intrinsic.f_u", 0.0, "focal length fx=0"),
        (p + "intrinsic.c_v", float("nan"), "not finite"),
    ):
        with pytest.raises(CurationError, match=rf"cal\.parquet \[seg camera 1\]: camera calibration: .*{why}"):
            _camera_calibration({**row, key: value}, "cal.parquet", "seg")
    # Non-finite ranges are no returns: counted, and the points equal those of the sweep without them.
    top = _TopLidar(extrinsic=np.eye(4), inclinations=np.linspace(-0.3, 0.05, 4), incl_min=-0.3, incl_max=0.05)
    ranges = np.random.default_rng(0).uniform(2.0, 40.0, (4, 16, 4)).astype(np.float32)
    bad = ranges.copy()
    bad[1, 3, 0], bad[2, 7, 0], bad[3, 0, 0] = np.nan, np.inf, -np.inf
    absent = ranges.copy()
    absent[1, 3, 0] = absent[2, 7, 0] = absent[3, 0, 0] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pts, dropped = top.points(bad)
    ref, none = top.points(absent)
    assert dropped == 3 and none == 0 and np.array_equal(pts, ref) and np.isfinite(pts).all()


def test_truncated_images_are_corrupt_images(nuscenes_root, nuscenes_table, tmp_path):
    import cv2

    from supnerf_bench.curation.kitti import _image_hw
    from supnerf_bench.curation.waymo import decode_jpeg

    root = _copy(nuscenes_root, tmp_path)
    image = _first_kept_image(nuscenes_table)
    data = (root / image).read_bytes()
    (root / image).write_bytes(data[:-2])  # only the end-of-image marker is missing
    with pytest.raises(CurationError, match=r"corrupt image: truncated JPEG"):
        _curate(root, tmp_path / "o")
    m = _curate(root, tmp_path / "skip", on_error="skip")
    assert m["counts"]["skipped_records"] == 1 and image.split("/")[-1] in m["skipped"][0]
    assert m["counts"]["skipped_views"] >= 1
    img = np.random.default_rng(1).integers(0, 255, (40, 60, 3), dtype=np.uint8)
    jpeg = cv2.imencode(".jpg", img)[1].tobytes()
    assert decode_jpeg(jpeg, "cam.parquet", "k").shape == (40, 60, 3)
    with pytest.raises(CurationError, match=r"cam\.parquet \[k\]: corrupt JPEG image: truncated JPEG"):
        decode_jpeg(jpeg[: len(jpeg) * 2 // 3], "cam.parquet", "k")
    png = tmp_path / "000001.png"
    png.write_bytes(cv2.imencode(".png", img)[1].tobytes())
    assert _image_hw(png, "000001") == (40, 60)
    png.write_bytes(png.read_bytes()[:-20])
    with pytest.raises(CurationError, match=r"000001\.png \[000001\]: corrupt image: truncated PNG"):
        _image_hw(png, "000001")


def test_nonfinite_lidar_points_are_dropped_counted_and_change_nothing_else(nuscenes_root, tmp_path):
    with_nan, without = _copy(nuscenes_root, tmp_path, "nan"), _copy(nuscenes_root, tmp_path, "absent")
    # The sweeps of the daytime scene (mini_val): the scene whose views reach the lidar rule.
    version = next(with_nan.glob("v1.0-*"))
    scenes = {sc["token"] for sc in json.loads((version / "scene.json").read_text()) if sc["name"] == "scene-0103"}
    samples = {sa["token"] for sa in json.loads((version / "sample.json").read_text()) if sa["scene_token"] in scenes}
    sweeps = sorted(
        with_nan / r["filename"]
        for r in json.loads((version / "sample_data.json").read_text())
        if r["sample_token"] in samples and r["filename"].endswith(".pcd.bin")
    )
    assert len(sweeps) == 3
    bad = 0
    for k, pcd in enumerate(sweeps):
        raw = np.fromfile(pcd, dtype=np.float32).reshape(-1, 5)
        rows = np.random.default_rng(k).choice(len(raw), size=40, replace=False)
        raw[rows[:20], 0] = np.nan
        raw[rows[20:30], 1] = np.inf
        raw[rows[30:], 2] = -np.inf
        raw.tofile(pcd)
        np.delete(raw, rows, axis=0).tofile(without / "samples" / "LIDAR_TOP" / pcd.name)
        bad += len(rows)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy warning on the way
        a = _curate(with_nan, tmp_path / "a", split="mini_val")
    b = _curate(without, tmp_path / "b", split="mini_val")
    assert a["counts"]["rows"] > 0
    assert a["counts"]["nonfinite_lidar_points"] == bad and b["counts"]["nonfinite_lidar_points"] == 0
    assert {k: v for k, v in a["counts"].items() if k != "nonfinite_lidar_points"} == {
        k: v for k, v in b["counts"].items() if k != "nonfinite_lidar_points"
    }
    assert [(r["object_id"], r["num_lidar_in_mask"], r["lidar_uvz"]) for r in _rows(tmp_path / "a")] == [
        (r["object_id"], r["num_lidar_in_mask"], r["lidar_uvz"]) for r in _rows(tmp_path / "b")
    ]
    assert _manifest(tmp_path / "a")["counts"]["nonfinite_lidar_points"] == bad


def test_masks_coverage_is_recorded_warned_and_strict(nuscenes_root, nuscenes_table, tmp_path, capsys):
    # The world's simulated masks cover every image: recorded, and no warning.
    cov = _manifest(nuscenes_table)["masks_coverage"]
    assert cov["fraction"] == 1.0 and cov["images"] == cov["images_with_masks"] > 0
    lines = (nuscenes_root / "masks.jsonl").read_text().splitlines()
    images = sorted({json.loads(line)["image"] for line in lines})
    few = set(images[: len(images) // 4])
    thin = tmp_path / "thin.jsonl"
    thin.write_text("\n".join(line for line in lines if json.loads(line)["image"] in few) + "\n")
    assert cli_main(_argv(nuscenes_root, tmp_path / "o", "--workers", "1", "--masks", str(thin))) == 0
    out = capsys.readouterr().out
    warning = [line for line in out.splitlines() if line.startswith("warning:")]
    share = 100 * len(few) / cov["images"]
    assert len(warning) == 1 and f"masks for {len(few)} of the {cov['images']} images" in warning[0]
    assert f"({share:.1f}%, below 50%)" in warning[0] and "--strict" in warning[0]
    assert _manifest(tmp_path / "o")["masks_coverage"]["images_with_masks"] == len(few)
    assert cli_main(_argv(nuscenes_root, tmp_path / "s", "--workers", "1", "--masks", str(thin), "--strict")) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"thin.jsonl [--masks]: masks for {len(few)} of the" in line and "(--strict)" in line
    assert not (tmp_path / "s").exists()


# ---------------------------------------------------------------------------------------------
# Item 11: one writer per --out, options named, write failures named, outputs outside the inputs.


def test_two_curates_into_one_out_the_second_names_the_first(nuscenes_root, tmp_path, capsys):
    out = tmp_path / "t"
    ready = tmp_path / "holding"

    def hold_at_the_first_shard() -> None:
        def pause(name: str) -> None:
            if name == "curate.shard_done":
                ready.write_text("1")
                time.sleep(600)

        runner.commit_point = pause

    pid_file = tmp_path / "pid"
    child = os.fork()
    if child == 0:
        code = 70
        try:
            pid_file.write_text(str(os.getpid()))
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            hold_at_the_first_shard()
            code = cli_main(_argv(nuscenes_root, out, "--workers", "1"))
        finally:
            os._exit(code)
    try:
        deadline = time.monotonic() + 120
        while not ready.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ready.exists(), "the first curate never reached its first shard"
        code = cli_main(_argv(nuscenes_root, out, "--workers", "1"))
        line = _one_line(capsys.readouterr().err)
        assert code == 2 and f"being written by another supbench process (pid {child}, supbench curate, since" in line
        assert "Errno" not in line
    finally:
        os.kill(child, signal.SIGKILL)
        os.waitpid(child, 0)
    # The killed holder blocks nothing.
    assert cli_main(_argv(nuscenes_root, out, "--workers", "1")) == 0


@pytest.mark.parametrize(
    "option, expect",
    [
        (("--seed", "-1"), "--seed -1: must be 0 or more"),
        (("--workers", "0"), "--workers 0: must be at least 1"),
        (("--limit", "0"), "--limit 0: must be at least 1"),
    ],
)
def test_numeric_options_name_themselves(nuscenes_root, tmp_path, capsys, option, expect):
    assert cli_main(_argv(nuscenes_root, tmp_path / "o", *option)) == 2
    assert expect in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


def test_a_full_disk_names_the_shard_and_leaves_no_temporary(nuscenes_root, tmp_path, capsys, monkeypatch):
    def full(table, where, **kw):
        Path(where).write_bytes(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(runner.pq, "write_table", full)
    out = tmp_path / "o"
    assert cli_main(_argv(nuscenes_root, out, "--workers", "1")) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"{out}/data/part-00000-" in line and "No space left on device" in line
    assert not [p for p in (out / "data").iterdir()]


def test_an_out_inside_the_dataroot_or_the_masks_folder_is_refused(nuscenes_root, tmp_path, capsys):
    from supnerf_bench.masks import read_masks_table, write_pred_instance_layout

    root = tmp_path / "root"
    shutil.copytree(nuscenes_root, root, copy_function=os.symlink)
    listing = sorted(str(p) for p in root.rglob("*"))
    for out, expect in (
        (root, "is the command's input --dataroot"),
        (root / "curated", "lies inside the command's input --dataroot"),
    ):
        assert cli_main(_argv(root, out, "--workers", "1")) == 2
        assert expect in _one_line(capsys.readouterr().err)
    assert sorted(str(p) for p in root.rglob("*")) == listing
    masks = tmp_path / "masks"
    write_pred_instance_layout(read_masks_table(nuscenes_root / "masks.jsonl"), masks)
    assert (
        cli_main(
            _argv(
                nuscenes_root, masks / "pred_instance" / "t", "--workers", "1", "--masks", str(masks / "pred_instance")
            )
        )
        == 2
    )
    assert "lies inside the command's input --masks" in _one_line(capsys.readouterr().err)
