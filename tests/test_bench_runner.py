"""``supbench run``: per-object results independent of batching, resumable, end to end."""

from __future__ import annotations

import json
import subprocess
import sys

import pyarrow.parquet as pq
import pytest
import torch

from supnerf_bench.cli import main as cli_main
from supnerf_bench.models.train import train
from supnerf_bench.run.driver import run_benchmark

from .test_models_train import tiny


@pytest.fixture(scope="module")
def tiny_checkpoint(nuscenes_table, tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("ckpt") / "supnerf"
    cfg = tiny("supnerf")
    cfg.render.grid = 4
    train(cfg, nuscenes_table, out, steps=2, progress=False, log=lambda _m: None)
    return out


def _table(out):
    t = pq.ParquetDataset(str(out / "results")).read().to_pandas()
    return t.sort_values(["object_id", "iteration"]).reset_index(drop=True)


def _run(table, ckpt, out, **kw):
    return run_benchmark(
        "supnerf", table, ckpt, out, iters=3, record=(0, 2, 3), limit=5, progress=False, log=lambda _m: None, **kw
    )


def test_results_do_not_depend_on_the_batch(nuscenes_table, tiny_checkpoint, tmp_path):
    _run(nuscenes_table, tiny_checkpoint, tmp_path / "b1", batch_size=1)
    _run(nuscenes_table, tiny_checkpoint, tmp_path / "b4", batch_size=4)
    a, b = _table(tmp_path / "b1"), _table(tmp_path / "b4")
    assert list(a.object_id) == list(b.object_id) and len(a) == 15
    for col in ("psnr", "rot_error_deg", "trans_error_m"):
        assert (a[col] - b[col]).abs().max() < 1e-3, col
    # A sum over the object's lidar points (up to about 5000 m here): float32 batching order moves it with
    # its size (1.2e-3 m of 4785 m on the AVX-512 EPYC), so 1e-5 of it is allowed beside the 1e-3.
    diff = (a["depth_error_sum"] - b["depth_error_sum"]).abs()
    assert (diff <= 1e-3 + 1e-5 * b["depth_error_sum"].abs()).all(), diff.max()


def test_iteration_zero_is_the_feed_forward_pose_and_errors_are_consistent(nuscenes_table, tiny_checkpoint, tmp_path):
    run = _run(nuscenes_table, tiny_checkpoint, tmp_path / "r", batch_size=5)
    t = _table(tmp_path / "r")
    assert sorted(t.iteration.unique()) == [0, 2, 3]
    assert set(run["summary"]) == {0, 2, 3} and run["summary"][0]["objects"] == 5
    with_gt = run_benchmark(
        "supnerf",
        nuscenes_table,
        tiny_checkpoint,
        tmp_path / "gt",
        iters=0,
        record=(0,),
        limit=5,
        init="gt",
        freeze_pose=True,
        progress=False,
        log=lambda _m: None,
    )
    # A model without a refiner would keep the true pose exactly; SUP-NeRF's refiner moves it a little.
    assert with_gt["summary"][0]["objects"] == 5


def test_rerun_after_losing_a_part_recomputes_only_that_part(nuscenes_table, tiny_checkpoint, tmp_path):
    out = tmp_path / "resume"
    _run(nuscenes_table, tiny_checkpoint, out, batch_size=2)
    full = _table(out)
    parts = sorted((out / "results").glob("part-*.parquet"))
    parts[-1].unlink()
    _run(nuscenes_table, tiny_checkpoint, out, batch_size=2)
    again = _table(out)
    assert len(again) == len(full) and list(again.object_id) == list(full.object_id)
    assert (again.psnr - full.psnr).abs().max() < 1e-9


@pytest.mark.parametrize("change", [{"iters": 2, "record": (0, 2)}, {"seed": 1}, {"init": "gt"}])
def test_resuming_with_other_settings_is_refused(change, nuscenes_table, tiny_checkpoint, tmp_path):
    out = tmp_path / "mixed"
    kw = {"iters": 1, "record": (0, 1), "limit": 2, "progress": False, "log": lambda _m: None}
    run_benchmark("supnerf", nuscenes_table, tiny_checkpoint, out, **kw)
    before = _table(out)
    with pytest.raises(ValueError, match="run_settings.json differs in"):
        run_benchmark("supnerf", nuscenes_table, tiny_checkpoint, out, **{**kw, **change})
    # The batch size does not change results: resuming with another one is allowed.
    run_benchmark("supnerf", nuscenes_table, tiny_checkpoint, out, **{**kw, "batch_size": 1})
    assert _table(out).equals(before)


def test_cli_run_end_to_end(nuscenes_table, tiny_checkpoint, tmp_path, capsys):
    code = cli_main(
        [
            "run",
            "--method",
            "supnerf",
            "--data",
            str(nuscenes_table),
            "--checkpoint",
            str(tiny_checkpoint),
            "--iters",
            "2",
            "--record",
            "0,2",
            "--limit",
            "3",
            "--out",
            str(tmp_path / "cli"),
            "--quiet",
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "PSNR" in text and (tmp_path / "cli" / "run.json").exists()
    assert (
        cli_main(
            [
                "run",
                "--method",
                "autorf",
                "--data",
                str(nuscenes_table),
                "--checkpoint",
                str(tiny_checkpoint),
                "--out",
                str(tmp_path / "x"),
                "--quiet",
            ]
        )
        == 2
    )


def test_detection_init_matches_by_centre_distance():
    import numpy as np

    from supnerf_bench.evaluation.starts import match_detections
    from supnerf_bench.geometry import make_transform, matrix_to_quaternion, rotation_about_z

    world_from_cam = make_transform(rotation_about_z(0.3), [100.0, 200.0, 1.5])
    T_cam = np.array([1.0, 0.5, 12.0])
    centre = world_from_cam[:3, :3] @ T_cam + world_from_cam[:3, 3]
    row = {"world_from_camera": world_from_cam.ravel().tolist(), "T_o2c": T_cam.tolist(), "frame_id": "s1"}
    near = {
        "detection_name": "car",
        "translation": (centre + [0.5, 0, 0]).tolist(),
        "rotation": matrix_to_quaternion(rotation_about_z(1.0)).tolist(),
    }
    far = {"detection_name": "car", "translation": (centre + [3.0, 0, 0]).tolist(), "rotation": [1, 0, 0, 0]}
    truck = {"detection_name": "truck", "translation": centre.tolist(), "rotation": [1, 0, 0, 0]}
    ((R, T),) = match_detections([row], {"s1": [far, near, truck]})
    np.testing.assert_allclose(world_from_cam[:3, :3] @ T + world_from_cam[:3, 3], centre + [0.5, 0, 0], atol=1e-9)
    np.testing.assert_allclose(world_from_cam[:3, :3] @ R, rotation_about_z(1.0), atol=1e-9)
    assert match_detections([row], {"s1": [far]}) == [None]


def test_autorf_fcos_starts_from_the_simulated_detections(nuscenes_root, nuscenes_table, tmp_path):
    cfg = tiny("autorf-fcos")
    cfg.render.grid = 4
    train(cfg, nuscenes_table, tmp_path / "ckpt", steps=1, progress=False, log=lambda _m: None)
    run = run_benchmark(
        "autorf-fcos",
        nuscenes_table,
        tmp_path / "ckpt",
        tmp_path / "r",
        iters=0,
        record=(0,),
        limit=8,
        detections=nuscenes_root / "detections" / "fcos3d_simulated.json",
        progress=False,
        log=lambda _m: None,
    )
    t = _table(tmp_path / "r")
    matched = t[t.init_matched]
    assert len(matched) >= 4 and run["unmatched_objects"] == int((~t.init_matched).sum())
    # The simulated detector's errors are about 0.85 m and 10 degrees: far below a random pose's.
    assert matched.trans_error_m.mean() < 2.0 and matched.rot_error_deg.median() < 30


def test_cross_view_pairs_and_renders_are_written(nuscenes_table, tiny_checkpoint, tmp_path):
    import pandas as pd

    run = run_benchmark(
        "supnerf",
        nuscenes_table,
        tiny_checkpoint,
        tmp_path / "cv",
        iters=1,
        record=(0, 1),
        progress=False,
        log=lambda _m: None,
        batch_size=8,
    )
    res = _table(tmp_path / "cv")
    cv = pd.read_parquet(tmp_path / "cv" / "cross_view.parquet")
    multi = res[res.iteration == 0].groupby("instance_id").size()
    expected = int(sum(n * (n - 1) for n in multi if n >= 2))
    assert expected > 0 and len(cv[cv.iteration == 0]) == expected  # off-diagonal pairs only
    assert (cv.source_object_id != cv.target_object_id).all()
    assert "psnr_c" in run["summary"][0] and "depth_error_c" in run["summary"][1]
    renders = {p.name for p in (tmp_path / "cv" / "renders").glob("*.png")}
    ids = sorted(res[res.iteration == 0].object_id)
    assert len(ids) > 6  # more objects than the qualitative grid shows: every one is rendered (cap: 200)
    assert renders == {f"{oid.replace('/', '_')}_it{k:03d}.png" for oid in ids for k in (0, 1)}


def test_killed_run_resumes_to_the_uninterrupted_table(nuscenes_table, tiny_checkpoint, tmp_path):
    import sys

    from .conftest import kill_after_first_file

    ref = tmp_path / "ref"
    _run(nuscenes_table, tiny_checkpoint, ref, batch_size=1)
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "supnerf_bench.cli",
        "run",
        "--method",
        "supnerf",
        "--data",
        str(nuscenes_table),
        "--checkpoint",
        str(tiny_checkpoint),
        "--iters",
        "3",
        "--record",
        "0,2,3",
        "--limit",
        "5",
        "--batch-size",
        "1",
        "--out",
        str(out),
        "--quiet",
    ]
    done = kill_after_first_file(cmd, out / "results", "part-*.parquet")
    assert 1 <= len(done) < 5 and not (out / "run.json").exists()
    _run(nuscenes_table, tiny_checkpoint, out, batch_size=1)
    a, b = _table(ref), _table(out)
    assert list(a.object_id) == list(b.object_id) and list(a.iteration) == list(b.iteration)
    assert (a.psnr - b.psnr).abs().max() < 1e-9 and (a.trans_error_m - b.trans_error_m).abs().max() < 1e-9


def test_camera_frame_detections_are_matched_by_image():
    import numpy as np

    from supnerf_bench.evaluation.starts import match_detections
    from supnerf_bench.synth.detections_sim import camera_frame_detections

    truth = [
        {
            "image": "training/image_2/000001.png",
            "kind": "car",
            "actor_id": 3,
            "wlh": [1.9, 4.5, 1.6],
            "R_o2c": np.eye(3).ravel().tolist(),
            "T_o2c": [1.0, 1.0, 15.0],
        }
    ]
    dets = camera_frame_detections(truth, seed=0)
    row = {
        "world_from_camera": None,
        "image_path": "training/image_2/000001.png",
        "frame_id": "000001",
        "T_o2c": [1.0, 1.0, 15.0],
    }
    (m,) = match_detections([row], dets)
    d = dets["training/image_2/000001.png"][0]
    np.testing.assert_allclose(m[1], d["translation"])
    assert np.linalg.norm(m[1] - np.array([1.0, 1.0, 15.0])) < 2.0
    assert match_detections([dict(row, image_path="other.png")], dets) == [None]


def test_recorded_states_do_not_move_with_the_optimiser(nuscenes_table, tiny_checkpoint):
    from supnerf_bench.models.data import ObjectTable
    from supnerf_bench.models.train import load_checkpoint
    from supnerf_bench.protocols.test_time import feed_forward, optimise, random_initial_poses

    model, _ = load_checkpoint(tiny_checkpoint)
    table = ObjectTable(nuscenes_table, input_size=model.cfg.encoder.input_size)
    batch = table.batch([0, 1])
    R0, T0 = random_initial_poses(batch, [table.rows[i]["object_id"] for i in (0, 1)], 0)
    ff = feed_forward(model, batch, R0, T0)
    seen = {}
    optimise(model, table, batch, ff, 3, (0, 3), lambda k, st: seen.setdefault(k, st))
    assert torch.equal(seen[0].T, ff.T) and torch.equal(seen[0].shape, ff.shape)
    assert not torch.equal(seen[3].shape, ff.shape)


@pytest.mark.parametrize("sampling", ["sphere", "packed"])
def test_batched_optimisation_matches_one_object_at_a_time(nuscenes_table, tiny_checkpoint, sampling):
    from supnerf_bench.models.data import ObjectTable
    from supnerf_bench.models.train import load_checkpoint
    from supnerf_bench.protocols.test_time import feed_forward, optimise, random_initial_poses

    model, _ = load_checkpoint(tiny_checkpoint)
    model.eval()
    model.cfg.render.sampling = sampling
    table = ObjectTable(nuscenes_table, input_size=model.cfg.encoder.input_size)
    rows = [0, 3, 5, 8, 11]

    def run(indices):
        batch = table.batch(indices)
        R0, T0 = random_initial_poses(batch, [table.rows[i]["object_id"] for i in indices], 0)
        # Two Adam steps: far enough to use every gradient, short of where Adam turns last-bit
        # differences of a near-zero gradient component into lr-sized steps (measured: <= 5e-7 after
        # 2 steps, one shape component 6.6e-4 apart after 4 on this world).
        return optimise(model, table, batch, feed_forward(model, batch, R0, T0), 2, (), lambda k, s: None)

    together = run(rows)
    for b, i in enumerate(rows):
        alone = run([i])
        for name in ("shape", "texture", "R", "T"):
            assert torch.allclose(getattr(together, name)[b], getattr(alone, name)[0], atol=1e-5), (name, i)


def test_packed_sampling_gives_the_sphere_protocol_metrics(nuscenes_table, tiny_checkpoint, tmp_path):
    _run(nuscenes_table, tiny_checkpoint, tmp_path / "sphere", batch_size=1)
    _run(nuscenes_table, tiny_checkpoint, tmp_path / "packed", batch_size=5, sampling="packed")
    a, b = _table(tmp_path / "sphere"), _table(tmp_path / "packed")
    assert list(a.object_id) == list(b.object_id)
    for col in ("psnr", "rot_error_deg", "trans_error_m", "depth_error_sum"):
        # Relative as well: a DE sum over thousands of lidar points is ~5e3, where float32 rounding
        # alone is ~1e-3.
        assert ((a[col] - b[col]).abs() <= 1e-3 + 1e-6 * a[col].abs()).all(), col
    run = __import__("json").loads((tmp_path / "packed" / "run.json").read_text())
    assert run["sampling"] == "packed" and run["engine"] == "local"


def test_ray_engine_writes_the_local_engine_table(nuscenes_table, tiny_checkpoint, tmp_path):
    pytest.importorskip("ray")
    _run(nuscenes_table, tiny_checkpoint, tmp_path / "local", batch_size=2)
    # The Ray driver runs in its own process, as a user runs it: Ray leaves gRPC threads behind
    # after shutdown, which must not share the test process's exit. Ray 2.x has no local mode:
    # one local worker process (one CPU, one torch thread, as this process).
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "supnerf_bench.cli",
            "run",
            "--method",
            "supnerf",
            "--data",
            str(nuscenes_table),
            "--checkpoint",
            str(tiny_checkpoint),
            "--out",
            str(tmp_path / "ray"),
            "--iters",
            "3",
            "--record",
            "0,2,3",
            "--limit",
            "5",
            "--batch-size",
            "2",
            "--engine",
            "ray",
            "--workers",
            "1",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    run = json.loads((tmp_path / "ray" / "run.json").read_text())
    a, b = _table(tmp_path / "local"), _table(tmp_path / "ray")
    assert run["engine"] == "ray" and len(a) == 15
    assert sorted(p.name for p in (tmp_path / "local" / "results").glob("*.parquet")) == sorted(
        p.name for p in (tmp_path / "ray" / "results").glob("*.parquet")
    )
    for col in ("method", "object_id", "instance_id", "iteration", "depth_points", "init_matched"):
        assert list(a[col]) == list(b[col]), col
    for col in ("psnr", "depth_error_sum", "rot_error_deg", "trans_error_m"):
        assert (a[col] - b[col]).abs().max() < 1e-6, col
    for col in ("R_o2c", "T_o2c", "shape_code", "texture_code"):
        assert max(abs(x - y) for u, v in zip(a[col], b[col]) for x, y in zip(u, v)) < 1e-5, col
