"""``supbench synth`` end to end, and its bad arguments."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from supnerf_bench.cli import main as cli_main


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "supnerf_bench.cli", *args], capture_output=True, text=True)


def test_unknown_scale_gives_one_clear_line(tmp_path):
    r = _run("synth", "--out", str(tmp_path / "w"), "--scale", "huge")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "huge" in lines[0] and "mini" in lines[0]


def test_unwritable_out_gives_one_clear_line(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    r = _run("synth", "--out", str(blocker / "world"), "--datasets", "nuscenes")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot write to output folder" in lines[0] and str(blocker) in lines[0]


def test_unknown_dataset_is_refused(tmp_path):
    r = _run("synth", "--out", str(tmp_path / "w"), "--datasets", "nuscenes,argoverse")
    assert r.returncode == 2 and "argoverse" in r.stderr


def test_synth_writes_three_trees_and_a_manifest(tmp_path, tiny_scale, monkeypatch, capsys):
    import supnerf_bench.synth.generate as generate

    # The real command at the test's small scale: same code path, smaller world.
    monkeypatch.setattr(generate, "get_scale", lambda name: tiny_scale)
    out = tmp_path / "world"
    assert cli_main(["synth", "--out", str(out), "--seed", "3", "--quiet", "--pred-instance"]) == 0
    text = capsys.readouterr().out
    assert "wrote the synthetic world" in text
    manifest = json.loads((out / "synth_manifest.json").read_text())
    assert set(manifest["datasets"]) == {"nuscenes", "kitti", "waymo"} and manifest["seed"] == 3
    assert (out / "nuscenes" / tiny_scale.nuscenes_version / "scene.json").exists()
    assert (out / "kitti" / "ImageSets" / "val.txt").exists()
    assert (out / "waymo" / tiny_scale.waymo_split / "camera_image").is_dir()
    assert list((out / "nuscenes" / "pred_instance" / "CAM_FRONT").glob("*.json"))
    for name, frame in (("nuscenes", "global"), ("kitti", "camera"), ("waymo", "camera")):
        det = json.loads((out / name / "detections" / "fcos3d_simulated.json").read_text())
        assert det["meta"]["simulated"] is True and det["meta"]["frame"] == frame and det["results"]
    assert manifest["datasets"]["nuscenes"]["pred_instance_images"] > 0
    # KITTI's masks also in the release's KITTI layout, one JSON per frame with masks.
    kitti_pi = sorted((out / "kitti" / "training" / "pred_instance").glob("*.json"))
    assert kitti_pi and manifest["datasets"]["kitti"]["pred_instance_images"] == len(kitti_pi)
    assert (kitti_pi[0].parent / f"{kitti_pi[0].stem}_0.png").exists()
    assert "pred_instance_images" not in manifest["datasets"]["waymo"]
    for name in ("nuscenes", "kitti", "waymo"):
        assert (out / name / "masks.jsonl").exists()
        assert not (out / f".{name}.partial").exists()


@pytest.mark.parametrize("bad", [["--seed", "-1"]])
def test_negative_seed_is_refused(tmp_path, bad):
    r = _run("synth", "--out", str(tmp_path / "w"), *bad)
    assert r.returncode == 2 and "seed" in r.stderr


def _fake_generate(calls: list, delay: float = 0.0):
    """Stands in for generate_world: records the call, then writes a whole world's manifest."""
    import time

    def fake(root, seed=0, scale="mini", log=None, progress=True):
        calls.append(str(root))
        time.sleep(delay)
        Path(root).mkdir(parents=True, exist_ok=True)
        from supnerf_bench.synth.generate import WORLD_VERSION

        datasets = {name: {"bytes": 1} for name in ("nuscenes", "kitti", "waymo")}
        manifest = {"world_version": WORLD_VERSION, "datasets": datasets}
        (Path(root) / "synth_manifest.json").write_text(json.dumps(manifest))
        return manifest

    return fake


def test_embedded_world_is_generated_once_when_asked_for_at_the_same_time(tmp_path, monkeypatch):
    import threading

    from supnerf_bench.curation import api
    from supnerf_bench.synth import generate

    calls: list = []
    monkeypatch.setenv("SUPBENCH_CACHE", str(tmp_path))
    monkeypatch.setattr(generate, "generate_world", _fake_generate(calls, delay=0.5))
    roots: list = []
    threads = [
        threading.Thread(target=lambda: roots.append(api.ensure_synthetic_world(log=lambda _m: None))) for _ in range(3)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert calls == [str(tmp_path / "synth-mini-seed0")]
    assert roots == [tmp_path / "synth-mini-seed0"] * 3


def test_embedded_world_of_one_split_or_unfinished_is_generated_again(tmp_path, monkeypatch):
    from supnerf_bench.curation import api
    from supnerf_bench.synth import generate

    calls: list = []
    monkeypatch.setenv("SUPBENCH_CACHE", str(tmp_path))
    monkeypatch.setattr(generate, "generate_world", _fake_generate(calls))
    root = tmp_path / "synth-mini-seed0"
    root.mkdir()
    split_world = {"nuscenes": {"split": "val"}, "kitti": {}, "waymo": {}}
    (root / "synth_manifest.json").write_text(json.dumps({"datasets": split_world}))
    api.ensure_synthetic_world(log=lambda _m: None)
    (root / "synth_manifest.json").write_text("{not json")
    api.ensure_synthetic_world(log=lambda _m: None)
    assert len(calls) == 2
    api.ensure_synthetic_world(log=lambda _m: None)  # now whole: used as it is
    assert len(calls) == 2


def test_embedded_world_of_an_earlier_world_version_is_generated_again(tmp_path, monkeypatch):
    """A whole world cached by a generator that drew other images (version 1: the cars' lamps hidden, or
    no version recorded) is written again, not used."""
    from supnerf_bench.curation import api
    from supnerf_bench.synth import generate

    calls: list = []
    monkeypatch.setenv("SUPBENCH_CACHE", str(tmp_path))
    monkeypatch.setattr(generate, "generate_world", _fake_generate(calls))
    root = tmp_path / "synth-mini-seed0"
    root.mkdir()
    whole = {name: {"bytes": 1} for name in ("nuscenes", "kitti", "waymo")}
    for stale in ({"datasets": whole}, {"world_version": generate.WORLD_VERSION - 1, "datasets": whole}):
        (root / "synth_manifest.json").write_text(json.dumps(stale))
        api.ensure_synthetic_world(log=lambda _m: None)
    assert len(calls) == 2
    api.ensure_synthetic_world(log=lambda _m: None)
    assert len(calls) == 2
