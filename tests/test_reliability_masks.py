"""`supbench masks` and `train-masks` under faults (issue 23): kills at every commit point, locks, bad input.

The kill tests run the CLI's ``main`` in processes of their own and SIGKILL them at each named
commit point (``SUPBENCH_KILL_AT``), then rerun and compare with an uninterrupted run byte for
byte. Importing torch and torchvision costs a fresh Python process 10-20 s here, so the runs are
forks of one server process that imported them once (:class:`CliServer`): each run is still a
process of its own, killed by the kernel, and pinned to one torch thread, so every run computes
in the same floating-point order. Everything else runs in-process.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import select
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from supnerf_bench.cli import main
from supnerf_bench.masks import MasksFormatError, manifest_path, read_masks_table, verify_masks_manifest
from supnerf_bench.segmentation.architectures import DemoDetectorConfig, build_demo_detector
from supnerf_bench.segmentation.weights import DEMO_CHECKPOINT_FORMAT, WeightsError, load_detector

REPO = Path(__file__).resolve().parents[1]
DEMO_WEIGHTS = REPO / "models" / "maskrcnn-demo.pt"
pytestmark = pytest.mark.skipif(not DEMO_WEIGHTS.exists(), reason="models/maskrcnn-demo.pt not trained yet")

# The commit points of `supbench masks`, in the order a run passes them (2 shards of 1 image).
KILL_POINTS = ("masks-shard:1", "masks-shard:2", "masks-staged", "masks-table", "masks-manifest", "masks-parts")
# Manifest entries that measure the run rather than describe the table.
TIMING = ("seconds", "seconds_per_image", "shards_resumed")

_SERVER = r"""
import json, os, sys, time, traceback
import torch, torchvision.models.detection, nuscenes.nuscenes  # paid for once, here
import supnerf_bench.cli as cli
import supnerf_bench.curation.api, supnerf_bench.segmentation.images, supnerf_bench.segmentation.weights
import supnerf_bench.segmentation.predict as predict

def child(job):
    for fd, name in ((1, job["stdout"]), (2, job["stderr"])):
        os.dup2(os.open(name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
    os.environ.pop("SUPBENCH_KILL_AT", None)
    os.environ.update(job["env"])
    torch.set_num_threads(1)
    if job["pause"]:  # hold the run at a commit point until the test says go
        point, marker, go = job["pause"]
        real = predict.commit_point
        def pausing(name):
            if name == point and not os.path.exists(marker):
                open(marker, "w").close()
                deadline = time.time() + 300
                while not os.path.exists(go) and time.time() < deadline:
                    time.sleep(0.02)
            real(name)
        predict.commit_point = pausing
    try:
        code = cli.main(job["argv"])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)

def reply(obj):
    os.write(1, (json.dumps(obj) + "\n").encode())

for line in sys.stdin:
    job = json.loads(line)
    if job["op"] == "wait":
        reply({"rc": os.waitstatus_to_exitcode(os.waitpid(job["pid"], 0)[1])})
        continue
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        child(job)
    if job["background"]:
        reply({"pid": pid})
    else:
        reply({"pid": pid, "rc": os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])})
"""


@dataclass
class Result:
    """One run: exit code (``-9``: killed by SIGKILL), its stdout and stderr, its process id."""

    rc: int
    out: str
    err: str
    pid: int


class CliServer:
    """A Python process that imported the CLI once and runs each command in a fork of itself."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.count = 0
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _SERVER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=REPO, bufsize=0
        )

    def _ask(self, job: dict, timeout_s: float = 300.0) -> dict:
        self.proc.stdin.write((json.dumps(job) + "\n").encode())  # type: ignore[union-attr]
        self.proc.stdin.flush()  # type: ignore[union-attr]
        line = b""
        deadline = time.time() + timeout_s
        while not line.endswith(b"\n"):
            ready, _, _ = select.select([self.proc.stdout], [], [], max(0.0, deadline - time.time()))
            if not ready:
                raise TimeoutError(f"no answer to {job} in {timeout_s} s")
            chunk = os.read(self.proc.stdout.fileno(), 1 << 16)  # type: ignore[union-attr]
            if not chunk:
                raise RuntimeError(f"the CLI server ended (exit {self.proc.wait()})")
            line += chunk
        return json.loads(line)

    def run(
        self,
        *argv: str | Path,
        kill_at: str | None = None,
        pause: tuple[str, Path, Path] | None = None,
        background: bool = False,
    ) -> Result:
        """Run ``supbench argv``; with ``background`` return at once (``rc`` -1, see :meth:`wait`)."""
        self.count += 1
        stdout, stderr = self.logs / f"{self.count}.out", self.logs / f"{self.count}.err"
        job = {
            "op": "run",
            "argv": [str(a) for a in argv],
            "env": {"SUPBENCH_KILL_AT": kill_at} if kill_at else {},
            "pause": [pause[0], str(pause[1]), str(pause[2])] if pause else None,
            "background": background,
            "stdout": str(stdout),
            "stderr": str(stderr),
        }
        answer = self._ask(job)
        if background:
            return Result(-1, "", "", answer["pid"])
        return Result(answer["rc"], stdout.read_text(), stderr.read_text(), answer["pid"])

    def wait(self, pid: int) -> int:
        return self._ask({"op": "wait", "pid": pid})["rc"]

    def close(self) -> None:
        self.proc.stdin.close()  # type: ignore[union-attr]
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = CliServer(tmp_path_factory.mktemp("cli-logs"))
    yield s
    s.close()


def _args(root: Path, *extra: str) -> list[str]:
    """Two images, one per shard, the demo detector: the new inputs of the kill tests."""
    return [
        "masks",
        "nuscenes",
        "--dataroot",
        str(root),
        "--split",
        "all",
        "--max-images",
        "2",
        "--shard-size",
        "1",
        "--quiet",
        *extra,
    ]


OLD = ("--score-threshold", "0.8")  # the older table's inputs: fewer masks, another table


@pytest.fixture(scope="module")
def baselines(server, nuscenes_root, tmp_path_factory) -> dict[str, Path]:
    """Uninterrupted runs: the new inputs' table and the old inputs' table, each with its manifest."""
    base = tmp_path_factory.mktemp("baselines")
    tables = {}
    for name, extra in (("new", ()), ("old", OLD)):
        out = base / name / "m.parquet"
        r = server.run(*_args(nuscenes_root, *extra), "--out", out)
        assert r.rc == 0, r.err
        tables[name] = out
    assert tables["new"].read_bytes() != tables["old"].read_bytes()
    assert read_masks_table(tables["new"]), "the demo detector finds cars in the two images"
    return tables


def _manifest(table: Path) -> dict:
    m = json.loads(manifest_path(table).read_text())
    return {k: v for k, v in m.items() if k not in TIMING}


def _assert_is(table: Path, baseline: Path) -> None:
    """``table`` is ``baseline``'s bytes, its manifest describes it, and no parts folder is left."""
    assert table.read_bytes() == baseline.read_bytes()
    assert _manifest(table) == _manifest(baseline)
    verify_masks_manifest(table)
    assert not table.with_name(table.name + ".parts").exists()


# ----------------------------------------------------------------------------------------------- kills


@pytest.mark.parametrize("point", KILL_POINTS)
def test_a_kill_at_each_commit_point_resumes_to_the_uninterrupted_table(
    server, nuscenes_root, baselines, tmp_path, point
):
    out = tmp_path / "m.parquet"
    r = server.run(*_args(nuscenes_root), "--out", out, kill_at=point)
    assert r.rc == -9, r.err
    parts = tmp_path / "m.parquet.parts"
    # What the kill left: whole shards only before the switch, the new table after it.
    assert out.exists() == (point in ("masks-table", "masks-manifest", "masks-parts"))
    assert manifest_path(out).exists() == (point in ("masks-manifest", "masks-parts"))
    assert sorted(p.name for p in parts.glob("shard-*.jsonl")) == (
        []
        if point == "masks-parts"
        else ["shard-00000.jsonl", "shard-00001.jsonl"][: 1 if point == "masks-shard:1" else 2]
    )
    r = server.run(*_args(nuscenes_root), "--out", out)
    assert r.rc == 0, r.err
    _assert_is(out, baselines["new"])


@pytest.mark.parametrize("point", KILL_POINTS)
def test_a_killed_overwrite_never_passes_for_the_old_inputs_table(server, nuscenes_root, baselines, tmp_path, point):
    out = tmp_path / "m.parquet"
    shutil.copy(baselines["old"], out)
    shutil.copy(manifest_path(baselines["old"]), manifest_path(out))
    r = server.run(*_args(nuscenes_root), "--out", out, "--overwrite", kill_at=point)
    assert r.rc == -9, r.err
    switched = point in ("masks-table", "masks-manifest", "masks-parts")
    assert out.read_bytes() == baselines["new" if switched else "old"].read_bytes()
    if point == "masks-table":  # the new table beside the old manifest: a half-committed table
        with pytest.raises(MasksFormatError, match="SHA-256 differs.*interrupted between the table and its manifest"):
            verify_masks_manifest(out)
    else:
        verify_masks_manifest(out)

    # The old inputs again: the old table as finished before the switch, a refusal after it.
    r = server.run(*_args(nuscenes_root, *OLD), "--out", out)
    if not switched:
        assert r.rc == 0, r.err
        assert "already the finished table" in r.out
        assert out.read_bytes() == baselines["old"].read_bytes()
    else:
        assert r.rc == 2 and len(r.err.strip().splitlines()) == 1, r.err
        expected = (
            "is the table of an interrupted run of other inputs (score_threshold differ"
            if point == "masks-table"
            else "is a masks table made from other inputs (score_threshold differ"
        )
        assert expected in r.err, r.err
        assert out.read_bytes() == baselines["new"].read_bytes()

    # The interrupted command again completes to the new table.
    r = server.run(*_args(nuscenes_root), "--out", out, "--overwrite")
    assert r.rc == 0, r.err
    _assert_is(out, baselines["new"])


def test_a_half_committed_table_is_finished_by_its_own_rerun_only(server, nuscenes_root, baselines, tmp_path):
    """Killed between the two switches of a first run: the same command finishes it, without --overwrite."""
    out = tmp_path / "m.parquet"
    assert server.run(*_args(nuscenes_root), "--out", out, kill_at="masks-table").rc == -9
    r = server.run(*_args(nuscenes_root, *OLD), "--out", out)
    assert r.rc == 2 and "interrupted run of other inputs (score_threshold differ" in r.err, r.err
    r = server.run(*_args(nuscenes_root), "--out", out)
    assert r.rc == 0, r.err
    assert "2 of 2 shard(s) resumed" in r.out
    _assert_is(out, baselines["new"])


def test_two_masks_runs_into_one_out_the_second_is_refused_naming_the_first(server, nuscenes_root, baselines, tmp_path):
    out = tmp_path / "m.parquet"
    marker, go = tmp_path / "paused", tmp_path / "go"
    first = server.run(*_args(nuscenes_root), "--out", out, pause=("masks-shard", marker, go), background=True)
    deadline = time.time() + 300
    while not marker.exists() and time.time() < deadline:
        time.sleep(0.05)
    assert marker.exists(), "the first run never reached its first shard"
    second = server.run(*_args(nuscenes_root), "--out", out)
    go.touch()
    assert server.wait(first.pid) == 0
    assert second.rc == 2
    assert second.err.strip().splitlines() == [
        f"supbench masks: error: {out} [--out]: being written by another supbench process (pid {first.pid}, "
        f"supbench masks, since {second.err.split(', since ')[1].split(')')[0]}): wait for it to end, or choose "
        "another output"
    ]
    _assert_is(out, baselines["new"])


# ----------------------------------------------------------------------------------------------- manifest check


def _jsonl_table(tmp_path: Path, nuscenes_root: Path) -> Path:
    """A finished .jsonl masks table of one image, written in-process."""
    out = tmp_path / "m.jsonl"
    assert main([*_args(nuscenes_root), "--max-images", "1", "--out", str(out)]) == 0
    return out


def test_verify_masks_manifest_finds_an_edited_table(nuscenes_root, tmp_path, capsys):
    out = _jsonl_table(tmp_path, nuscenes_root)
    assert '"car"' in out.read_text()
    verify_masks_manifest(out)
    manifest = json.loads(manifest_path(out).read_text())
    assert manifest["table_bytes"] == out.stat().st_size and len(manifest["table_sha256"]) == 64
    out.write_text(out.read_text().replace('"car"', '"bus"', 1))
    with pytest.raises(
        MasksFormatError, match=re.escape(f"{out}: its SHA-256 differs from the one {manifest_path(out)}")
    ):
        verify_masks_manifest(out)
    # An edited table is the user's: never replaced, --overwrite or not.
    capsys.readouterr()
    assert main([*_args(nuscenes_root), "--max-images", "1", "--out", str(out), "--overwrite"]) == 2
    assert "its SHA-256 differs from the one m.jsonl.manifest.json records" in capsys.readouterr().err
    assert '"bus"' in out.read_text()
    # curate refuses it too: it is not the table its manifest describes.
    from supnerf_bench.curation.masks_index import MasksIndex
    from supnerf_bench.curation.views import CurationError

    with pytest.raises(CurationError, match=re.escape(f"{out} [masks]: {out}: its SHA-256 differs")):
        MasksIndex.load(out)
    # No manifest (another tool's table) and an older toolkit's manifest (no checksum) pass.
    legacy = {k: v for k, v in manifest.items() if k not in ("table_sha256", "table_bytes")}
    manifest_path(out).write_text(json.dumps(legacy))
    verify_masks_manifest(out)
    manifest_path(out).unlink()
    verify_masks_manifest(out)
    assert MasksIndex.load(out).source == str(out)
    verify_masks_manifest(tmp_path)  # a folder (pred_instance layout) has no manifest


def test_overwrite_never_replaces_a_file_masks_did_not_write(nuscenes_root, tmp_path, capsys):
    out = tmp_path / "mine.jsonl"
    out.write_text("my own notes\n")
    assert main([*_args(nuscenes_root), "--out", str(out), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == (
        f"supbench masks: error: {out} exists and was not written by supbench masks (no "
        "mine.jsonl.manifest.json beside it): it is never replaced, --overwrite or not; move it "
        "away or choose another --out"
    )
    assert out.read_text() == "my own notes\n"


# ----------------------------------------------------------------------------------------------- images


def _world_copy(nuscenes_root: Path, tmp_path: Path) -> Path:
    root = tmp_path / "world"
    shutil.copytree(
        nuscenes_root,
        root,
        ignore=shutil.ignore_patterns("masks.jsonl", "instance_masks_gt.jsonl", "synth_truth.jsonl"),
    )
    return root


def _first_image(nuscenes_root: Path, root: Path) -> tuple[str, dict, Path]:
    """The first image key (the one `--limit 1` keeps), its sample_data record and table file in the copy ``root``.

    The key is listed in the original world: listing the copy would cache its tables in the
    devkit (per process) before the test edits them.
    """
    from supnerf_bench.segmentation.images import list_images

    key = list_images("nuscenes", nuscenes_root, "all").keys[0]
    table = next(root.glob("v1.0-*/sample_data.json"))
    record = next(sd for sd in json.loads(table.read_text()) if sd["filename"] == key)
    return key, record, table


def _left_in(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if not p.name.endswith(".lock"))


def test_a_truncated_jpeg_is_an_unreadable_image_and_its_fix_reruns(nuscenes_root, tmp_path, capsys):
    root = _world_copy(nuscenes_root, tmp_path)
    key, _, _ = _first_image(nuscenes_root, root)
    image = root / key
    whole = image.read_bytes()
    image.write_bytes(whole[: len(whole) // 2])
    outdir = tmp_path / "out"
    outdir.mkdir()
    out = outdir / "m.jsonl"
    assert main([*_args(root), "--max-images", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.strip() == (
        f"supbench masks: error: {image} [{key}]: truncated JPEG ({len(whole) // 2} bytes, no "
        "end-of-image marker): the file is cut short (an interrupted copy?); restore it"
    )
    assert _left_in(outdir) == []  # nothing written, no inputs file that could block the rerun
    image.write_bytes(whole)
    assert main([*_args(root), "--max-images", "1", "--out", str(out)]) == 0
    assert _left_in(outdir) == ["m.jsonl", "m.jsonl.manifest.json"]


def test_an_image_of_another_size_than_its_record_is_a_bad_record(nuscenes_root, tmp_path, capsys):
    root = _world_copy(nuscenes_root, tmp_path)
    key, record, table = _first_image(nuscenes_root, root)
    original = table.read_text()
    rows = json.loads(original)
    for sd in rows:
        if sd["token"] == record["token"]:
            sd["width"], sd["height"] = 1600, 900
    table.write_text(json.dumps(rows))
    out = tmp_path / "out" / "m.parquet"
    assert main([*_args(root), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.strip() == (
        f"supbench masks: error: {table} [{record['token']}]: image {key} is 800x450 pixels but the "
        "record says 1600x900"
    )
    assert _left_in(out.parent) == []
    # The corrected record (other dataroot tables, so other inputs) is not refused by what the refusal left.
    table.write_text(original)
    from supnerf_bench.curation import nuscenes as devkit_tables

    for cached in [k for k in devkit_tables._NUSC_CACHE if k[0] == str(root)]:  # a new process reads them afresh
        del devkit_tables._NUSC_CACHE[cached]
    assert main([*_args(root), "--out", str(out)]) == 0


def test_image_reader_refuses_cut_pngs_and_waymo_images_of_another_size(tmp_path):
    import cv2
    import pyarrow as pa
    import pyarrow.parquet as pq

    from supnerf_bench.curation.views import CurationError
    from supnerf_bench.segmentation.images import ImageReader, ImageSet

    rgb = np.random.default_rng(0).integers(0, 255, (6, 8, 3), dtype=np.uint8)
    png = cv2.imencode(".png", rgb[:, :, ::-1])[1].tobytes()
    (tmp_path / "training" / "image_2").mkdir(parents=True)
    key = "training/image_2/000000.png"
    (tmp_path / key).write_bytes(png)
    reader = ImageReader(ImageSet("kitti", str(tmp_path), "val", (key,), cameras=("image_2",)))
    assert np.array_equal(reader.read(key), rgb)  # PNG is lossless: the pixels as written
    (tmp_path / key).write_bytes(png[:-12])
    with pytest.raises(
        CurationError,
        match=re.escape(f"{tmp_path / key} [{key}]: truncated PNG ({len(png) - 12} bytes, no IEND chunk)"),
    ):
        ImageReader(ImageSet("kitti", str(tmp_path), "val", (key,))).read(key)

    # Waymo: a segment whose calibration says 16x12 for camera 1, and an 8x6 JPEG.
    jpeg = cv2.imencode(".jpg", rgb)[1].tobytes()
    for component, table in (
        (
            "camera_image",
            {
                "key.segment_context_name": ["seg"],
                "key.frame_timestamp_micros": [5],
                "key.camera_name": [1],
                "[CameraImageComponent].image": [jpeg],
            },
        ),
        (
            "camera_calibration",
            {
                "key.segment_context_name": ["seg"],
                "key.camera_name": [1],
                "[CameraCalibrationComponent].width": [16],
                "[CameraCalibrationComponent].height": [12],
            },
        ),
    ):
        (tmp_path / "validation" / component).mkdir(parents=True)
        pq.write_table(pa.table(table), tmp_path / "validation" / component / "seg.parquet")
    waymo = ImageReader(ImageSet("waymo", str(tmp_path), "validation", ("seg/5/1",), cameras=("1",)))
    calib = tmp_path / "validation" / "camera_calibration" / "seg.parquet"
    with pytest.raises(
        CurationError,
        match=re.escape(f"{calib} [seg/camera 1]: image seg/5/1 is 8x6 pixels but the calibration says 16x12"),
    ):
        waymo.read("seg/5/1")


# ----------------------------------------------------------------------------------------------- options


MASKS_OPTION_CASES = [
    (("--batch-size", "0"), "--batch-size 0: must be >= 1"),
    (("--decode-threads", "0"), "--decode-threads 0: must be >= 1"),
    (("--max-images", "0"), "--max-images 0: must be >= 1"),
    (("--shard-size", "0"), "--shard-size 0: must be >= 1"),
    (("--score-threshold", "nan"), "--score-threshold nan: must be a number in [0, 1]"),
    (("--score-threshold", "inf"), "--score-threshold inf: must be a number in [0, 1]"),
    (("--score-threshold", "-0.1"), "--score-threshold -0.1: must be a number in [0, 1]"),
    (("--classes", ","), "--classes ',': names no class (give comma-separated names, e.g. car,truck, or 'all')"),
]
TRAIN_OPTION_CASES = [
    (("--steps", "0"), "--steps 0: must be >= 1"),
    (("--batch-size", "0"), "--batch-size 0: must be >= 1"),
    (("--threads", "0"), "--threads 0: must be >= 1"),
    (("--seed", "-1"), "--seed -1: must be >= 0"),
]


@pytest.mark.parametrize(
    ("extra", "message"), MASKS_OPTION_CASES + [(("train-masks",) + e, m) for e, m in TRAIN_OPTION_CASES]
)
def test_numeric_options_are_range_checked_before_anything_is_written(nuscenes_root, tmp_path, capsys, extra, message):
    if extra[0] == "train-masks":
        command, cli = (
            "train-masks",
            [
                "train-masks",
                "--dataroot",
                str(nuscenes_root),
                "--split",
                "all",
                "--quiet",
                "--out",
                str(tmp_path / "train"),
                *extra[1:],
            ],
        )
    else:
        command, cli = "masks", [*_args(nuscenes_root), "--out", str(tmp_path / "m.parquet"), *extra]
    threads = torch.get_num_threads()
    assert main(cli) == 2
    assert capsys.readouterr().err.strip() == f"supbench {command}: error: {message}"
    assert list(tmp_path.iterdir()) == []  # not even a lock file
    assert torch.get_num_threads() == threads


def test_out_equal_to_the_weights_file_is_refused(nuscenes_root, tmp_path, capsys):
    weights = tmp_path / "detector.jsonl"  # a weights file may have any name
    shutil.copy(DEMO_WEIGHTS, weights)
    assert main([*_args(nuscenes_root), "--weights", str(weights), "--out", str(weights)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"supbench masks: error: {weights} [--out]: is the command's input --weights {weights}: writing it would "
        "replace what is being read; choose another output"
    )
    assert weights.read_bytes() == DEMO_WEIGHTS.read_bytes()


def test_a_write_failure_names_the_file_and_blocks_no_rerun(nuscenes_root, tmp_path, capsys, monkeypatch):
    out = tmp_path / "m.jsonl"

    def full_disk(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("supnerf_bench.fileio.os.fsync", full_disk)
    assert main([*_args(nuscenes_root), "--max-images", "1", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"supbench masks: error: {out}.parts/_inputs.json No space left on device (--debug shows the traceback)"
    )
    monkeypatch.undo()
    assert main([*_args(nuscenes_root), "--max-images", "1", "--out", str(out)]) == 0
    assert _left_in(tmp_path) == ["m.jsonl", "m.jsonl.manifest.json"]


# ----------------------------------------------------------------------------------------------- weights


def _demo_file(path: Path, **changes: object) -> Path:
    cfg = DemoDetectorConfig()
    obj = {
        "format": DEMO_CHECKPOINT_FORMAT,
        "arch": "maskrcnn_demo",
        "network": json.loads(json.dumps(cfg.__dict__)),
        "state_dict": build_demo_detector(cfg).state_dict(),
        "training": {},
    }
    for key, value in changes.items():
        if key.startswith("network."):
            obj["network"][key.split(".", 1)[1]] = value
        else:
            obj[key] = value
    torch.save(obj, path)
    return path


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"network": "64 channels"}, r"\[network\]: str where a demo detector file holds a mapping"),
        ({"network.fpn_channels": -64}, r"\[network.fpn_channels\]: -64 is not a positive integer"),
        ({"network.stage_channels": "wide"}, r"\[network.stage_channels\]: 'wide' is not a non-empty list of positive"),
        ({"network.depth": 3}, r"\[network.depth\]: not a field of the demo detector's network"),
        ({"network.classes": ["__background__"]}, r"\[network.classes\]: \['__background__'\] names no class"),
        ({"state_dict": None}, r"\[state_dict\]: not a state dict of tensors"),
    ],
)
def test_a_malformed_demo_detector_file_names_the_file_and_field(tmp_path, change, message):
    path = _demo_file(tmp_path / "detector.pt", **change)
    with pytest.raises(WeightsError, match=rf"^{re.escape(str(path))} {message}"):
        load_detector(path)


def test_a_pickle_as_weights_names_trust_weights(nuscenes_root, tmp_path, capsys):
    path = tmp_path / "weights.pkl"
    with open(path, "wb") as fh:
        pickle.dump({"backbone.weight": [1.0, 2.0]}, fh)
    out = tmp_path / "m.jsonl"
    assert main([*_args(nuscenes_root), "--weights", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        f"supbench masks: error: weights file {path} is a plain Python pickle (pickle.dump, not "
        "torch.save): it holds Python objects, and loading it would run code from the file; "
        "refused; if you trust this file and its source, pass --trust-weights"
    )
    assert "corrupt" not in err and len(err.splitlines()) == 1
    # Trusted, it is read (and then found to hold no tensors).
    assert main([*_args(nuscenes_root), "--weights", str(path), "--trust-weights", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"supbench masks: error: {path} is not a state dict of tensors (keys ['backbone.weight'])"
    )
    assert not out.exists()


# ----------------------------------------------------------------------------------------------- train-masks


def test_train_masks_refused_run_leaves_nothing_that_blocks_the_fixed_rerun(nuscenes_root, tmp_path, capsys):
    out = tmp_path / "train"
    bad = tmp_path / "gt.jsonl"
    bad.write_text("{not json\n")
    base = [
        "train-masks",
        "--dataroot",
        str(nuscenes_root),
        "--split",
        "all",
        "--quiet",
        "--out",
        str(out),
        "--steps",
        "1",
        "--batch-size",
        "1",
    ]
    assert main([*base, "--gt-masks", str(bad)]) == 2
    assert (
        capsys.readouterr().err.strip() == f"supbench train-masks: error: {bad}:1: malformed JSON: Expecting "
        "property name enclosed in double quotes"
    )
    assert _left_in(out) == []
    assert main(base) == 0  # the world's true masks: other settings, but nothing was trained
    assert [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()] == [1]


def test_train_masks_out_inside_its_inputs_and_a_second_writer_are_refused(nuscenes_root, tmp_path, capsys):
    from supnerf_bench.fileio import output_lock

    base = ["train-masks", "--dataroot", str(nuscenes_root), "--split", "all", "--quiet", "--steps", "1"]
    assert main([*base, "--out", str(nuscenes_root / "training")]) == 2
    assert capsys.readouterr().err.strip() == (
        f"supbench train-masks: error: {nuscenes_root / 'training'} [--out]: lies inside the command's input "
        f"--dataroot {nuscenes_root}: choose an output outside it"
    )
    assert not (nuscenes_root / "training").exists()
    out = tmp_path / "train"
    with output_lock(out, "train-masks"):
        assert main([*base, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        f"supbench train-masks: error: {out} [--out]: being written by another supbench process "
        f"(pid {os.getpid()}, supbench train-masks, since "
    )
    assert _left_in(out) == []


def test_train_masks_resume_drops_metrics_after_the_checkpoint(tmp_path):
    from supnerf_bench.segmentation.train import _cut_metrics

    path = tmp_path / "metrics.jsonl"
    path.write_text("".join(json.dumps({"step": s, "loss": 1.0}) + "\n" for s in (10, 20, 30)) + '{"step": 4')
    _cut_metrics(path, 20)  # killed at step 30-odd, resumed from the checkpoint of step 20
    assert [json.loads(line)["step"] for line in path.read_text().splitlines()] == [10, 20]
