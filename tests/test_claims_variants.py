"""The controlled test-time variants of ``supbench run`` (bench/variants.py): known answers, end to end."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from supnerf_bench.cli import main as cli_main
from supnerf_bench.models.data import ObjectTable
from supnerf_bench.models.pose_ops import (
    apply_pose_update,
    axis_angle_to_matrix,
    geodesic_angle_deg,
    normalised_box_code,
    project_box_corners,
)
from supnerf_bench.models.train import load_checkpoint, train
from supnerf_bench.protocols.test_time import PoseParameters, encode
from supnerf_bench.protocols.variants import perturbed_initial_poses, scale_intrinsics
from supnerf_bench.run.config import TestTimeVariants
from supnerf_bench.run.driver import run_benchmark

from .test_models_train import tiny

F64 = torch.float64


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def ckpt(nuscenes_table, tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("ckpt") / "supnerf"
    cfg = tiny("supnerf")
    # 64 px input: layer 4 keeps 2x2 cells, so BatchNorm has statistics for a batch of one image.
    cfg.render.grid, cfg.encoder.input_size = 4, 64
    train(cfg, nuscenes_table, out, steps=2, progress=False, log=lambda _m: None)
    return out


def _poses(n: int = 4):
    g = torch.Generator().manual_seed(0)
    R = axis_angle_to_matrix(torch.randn(n, 3, generator=g, dtype=F64))
    T = torch.stack(
        [
            torch.randn(n, generator=g, dtype=F64),
            torch.randn(n, generator=g, dtype=F64),
            10 + 20 * torch.rand(n, generator=g, dtype=F64),
        ],
        dim=-1,
    )
    return R, T


def _results(out):
    t = pq.ParquetDataset(str(out / "results")).read().to_pandas()
    return t.sort_values(["object_id", "iteration"]).reset_index(drop=True)


def _cli(table, ckpt, out, *extra) -> int:
    return cli_main(
        [
            "run",
            "--method",
            "supnerf",
            "--data",
            str(table),
            "--checkpoint",
            str(ckpt),
            "--limit",
            "3",
            "--out",
            str(out),
            "--quiet",
            *extra,
        ]
    )


# ------------------------------------------------------------------ perturbations (known answers)


@pytest.mark.parametrize("deg", [0.0, 5.0, 30.0, 90.0, 180.0])
def test_vertical_rotation_is_exactly_that_angle_about_the_object_up_axis(deg):
    R, T = _poses()
    R0, T0 = perturbed_initial_poses(
        R, T, list("abcd"), 0, TestTimeVariants(init_rotation_deg=deg, init_axis="vertical")
    )
    assert torch.allclose(geodesic_angle_deg(R0, R), torch.full((4,), deg, dtype=F64), atol=1e-5)
    # The relative rotation R^T R0 fixes the object's z (up) axis: a pure yaw.
    up = (R.transpose(1, 2) @ R0)[:, :, 2]
    assert torch.allclose(up, torch.tensor([0.0, 0.0, 1.0], dtype=F64).expand(4, 3), atol=1e-9)
    assert torch.equal(T0, T)


def test_random_axis_rotation_is_exactly_that_angle_and_the_axes_differ_per_object():
    R, T = _poses()
    R0, _ = perturbed_initial_poses(R, T, list("abcd"), 0, TestTimeVariants(init_rotation_deg=30, init_axis="random"))
    assert torch.allclose(geodesic_angle_deg(R0, R), torch.full((4,), 30.0, dtype=F64), atol=1e-5)
    axes = R0 @ R.transpose(1, 2)
    assert len({tuple(np.round(a.numpy(), 4).ravel()) for a in axes}) == 4
    # The draw depends on the object id and seed, not on the batch.
    again, _ = perturbed_initial_poses(
        R[2:], T[2:], list("cd"), 0, TestTimeVariants(init_rotation_deg=30, init_axis="random")
    )
    assert torch.allclose(again, R0[2:])


def test_depth_ratio_puts_the_centre_at_that_ratio_along_its_ray():
    R, T = _poses()
    _, T0 = perturbed_initial_poses(R, T, list("abcd"), 0, TestTimeVariants(init_depth_ratio=1.3))
    assert torch.allclose(T0.norm(dim=-1), 1.3 * T.norm(dim=-1))
    assert torch.allclose(torch.linalg.cross(T0, T), torch.zeros_like(T), atol=1e-9)  # same viewing ray


# ------------------------------------------------------------------ pose parametrisations


@pytest.mark.parametrize("frame,translation", [("o2c", "absolute"), ("c2o", "absolute"), ("o2c", "relative")])
def test_zero_update_leaves_the_pose_unchanged(frame, translation):
    R, T = _poses()
    K = torch.tensor([[800.0, 0, 400], [0, 800, 300], [0, 0, 1]], dtype=F64).expand(4, 3, 3)
    roi = torch.tensor([[100.0, 100, 200, 200]], dtype=F64).expand(4, 4)
    p = PoseParameters(R, T, K, roi, frame, translation)
    R1, T1 = p.pose()
    assert torch.allclose(R1, R, atol=1e-12) and torch.allclose(T1, T, atol=1e-10)


def test_c2o_and_o2c_rotation_steps_differ_and_relative_depth_scales_the_distance():
    R, T = _poses(1)
    K = torch.tensor([[[800.0, 0, 400], [0, 800, 300], [0, 0, 1]]], dtype=F64)
    roi = torch.tensor([[100.0, 100, 200, 200]], dtype=F64)
    o2c, c2o = PoseParameters(R, T, K, roi, "o2c"), PoseParameters(R, T, K, roi, "c2o")
    with torch.no_grad():
        o2c.omega += torch.tensor([[0.0, 0.1, 0.0]], dtype=F64)
        c2o.omega += torch.tensor([[0.0, 0.1, 0.0]], dtype=F64)
    (_, Ta), (_, Tb) = o2c.pose(), c2o.pose()
    # A rotation of the camera about the object moves the object's centre in the camera frame.
    assert torch.allclose(Ta, T) and not torch.allclose(Tb, T, atol=1e-3)
    rel = PoseParameters(R, T, K, roi, "o2c", "relative")
    with torch.no_grad():
        rel.trans += torch.tensor([[0.0, 0.0, math.log(1.3)]], dtype=F64)
    assert torch.allclose(rel.pose()[1], 1.3 * T)


def test_additive_rotation_update_is_the_release_one():
    R, T = _poses(2)
    K = torch.tensor([[800.0, 0, 400], [0, 800, 300], [0, 0, 1]], dtype=F64).expand(2, 3, 3)
    roi = torch.tensor([[100.0, 100, 200, 200]], dtype=F64).expand(2, 4)
    zero = torch.zeros(2, 6, dtype=F64)
    Ra, _ = apply_pose_update(R, T, K, roi, zero, rotation_update="additive")
    assert torch.allclose(Ra, R, atol=1e-9)
    d = torch.tensor([[0.01, 0.02, -0.03, 0, 0, 0]] * 2, dtype=F64)
    eye = torch.eye(3, dtype=F64).expand(2, 3, 3)
    # From the identity both updates agree; elsewhere they differ.
    assert torch.allclose(
        apply_pose_update(eye, T, K, roi, d, rotation_update="additive")[0],
        apply_pose_update(eye, T, K, roi, d)[0],
        atol=1e-9,
    )
    assert not torch.allclose(
        apply_pose_update(R, T, K, roi, d, rotation_update="additive")[0],
        apply_pose_update(R, T, K, roi, d)[0],
        atol=1e-4,
    )


# ------------------------------------------------------------------ intrinsics and box code


def test_focal_scaling_keeps_the_normalised_box_code_and_the_projections_consistent(nuscenes_table):
    a = ObjectTable(nuscenes_table, input_size=32)
    b = ObjectTable(nuscenes_table, input_size=32)
    scale_intrinsics(b, 2.0)
    idx = list(range(min(4, len(a))))
    ba, bb = a.batch(idx), b.batch(idx)
    assert torch.allclose(bb.K[:, 0, 0], 2 * ba.K[:, 0, 0]) and torch.allclose(bb.K[:, :2, 2], ba.K[:, :2, 2])
    ca = normalised_box_code(project_box_corners(ba.wlh, ba.R_o2c, ba.T_o2c, ba.K), ba.roi)
    cb = normalised_box_code(project_box_corners(bb.wlh, bb.R_o2c, bb.T_o2c, bb.K), bb.roi)
    # Up to the rounding of the new crop side to whole pixels.
    assert (ca - cb).abs().max() < 0.01
    for i in idx:
        side = int(round(a.rows[i]["crop_box"][2] - a.rows[i]["crop_box"][0]))
        assert b.crops(i)[1].shape == (round(2 * side), round(2 * side))
        assert b.rows[i]["intrinsics_scale"] == 2.0
        # A lidar point still maps to its 3D point: its ray direction is unchanged.
        p_a = np.asarray(a.rows[i]["lidar_uvz"]).reshape(-1, 3)
        p_b = np.asarray(b.rows[i]["lidar_uvz"]).reshape(-1, 3)
        if len(p_a):
            Ka, Kb = (np.asarray(t.rows[i]["K"]).reshape(3, 3) for t in (a, b))
            ra = np.linalg.solve(Ka, np.c_[p_a[:, :2], np.ones(len(p_a))].T)
            rb = np.linalg.solve(Kb, np.c_[p_b[:, :2], np.ones(len(p_b))].T)
            assert np.allclose(ra, rb, atol=1e-6) and np.allclose(p_a[:, 2], p_b[:, 2])


def test_per_image_batchnorm_leaves_the_model_unchanged_and_depends_on_the_image_only(nuscenes_table, ckpt):
    model, _ = load_checkpoint(ckpt)
    model.eval()
    table = ObjectTable(nuscenes_table, input_size=model.cfg.encoder.input_size)
    batch = table.batch([0, 1, 2])
    before = {k: v.clone() for k, v in model.encoder.state_dict().items()}
    both = encode(model, batch.image, "per-image")
    one = encode(model, batch.image[1:2], "per-image")
    assert torch.allclose(both["pose_code"][1:2], one["pose_code"], atol=1e-5)
    assert not torch.allclose(both["pose_code"], encode(model, batch.image)["pose_code"], atol=1e-4)
    assert all(torch.equal(v, before[k]) for k, v in model.encoder.state_dict().items())
    assert not any(m.training for m in model.encoder.modules())


# ------------------------------------------------------------------ supbench run, end to end


def test_cli_init_rotation_yields_that_exact_initial_error(nuscenes_table, ckpt, tmp_path):
    # Without refiner iterations, iteration 0 is the initial pose itself.
    assert (
        _cli(
            nuscenes_table,
            ckpt,
            tmp_path / "r",
            "--init",
            "gt",
            "--init-rotation-deg",
            "30",
            "--init-axis",
            "vertical",
            "--refiner-iterations",
            "0",
            "--iters",
            "0",
        )
        == 0
    )
    t = _results(tmp_path / "r")
    assert np.allclose(t.rot_error_deg, 30.0, atol=1e-3) and np.allclose(t.trans_error_m, 0.0, atol=1e-5)
    settings = json.loads((tmp_path / "r" / "run_settings.json").read_text())
    # The whole section enters the fingerprint (derived from the declarations), the two options as given.
    assert {k: settings["variants"][k] for k in ("init_rotation_deg", "init_axis")} == {
        "init_rotation_deg": 30.0,
        "init_axis": "vertical",
    }
    assert settings["variants"] == {
        **dataclasses.asdict(TestTimeVariants()),
        "init_rotation_deg": 30.0,
        "init_axis": "vertical",
    }


def test_cli_init_depth_ratio_yields_that_translation(nuscenes_table, ckpt, tmp_path):
    assert (
        _cli(
            nuscenes_table,
            ckpt,
            tmp_path / "d",
            "--init",
            "gt",
            "--init-depth-ratio",
            "1.3",
            "--refiner-iterations",
            "0",
            "--iters",
            "0",
        )
        == 0
    )
    t = _results(tmp_path / "d")
    gt = {r["object_id"]: np.asarray(r["T_o2c"]) for r in ObjectTable(nuscenes_table).rows}
    for _, r in t.iterrows():
        assert np.allclose(np.asarray(r.T_o2c), 1.3 * gt[r.object_id], atol=1e-4)
        assert r.trans_error_m == pytest.approx(0.3 * np.linalg.norm(gt[r.object_id]), rel=1e-4)


@pytest.mark.parametrize(
    "extra",
    [
        ("--pose-frame", "c2o", "--init", "gt", "--init-rotation-deg", "10", "--init-axis", "random"),
        ("--pose-translation", "relative", "--init", "gt", "--init-depth-ratio", "0.7"),
        ("--intrinsics-scale", "2", "--box-code", "pixels"),
        ("--encoder-bn", "per-image", "--refiner-rotation-update", "additive"),
        (
            "--depth-metric",
            "ray",
        ),
    ],
)
def test_cli_each_variant_runs_end_to_end_and_enters_the_fingerprint(extra, nuscenes_table, ckpt, tmp_path):
    out = tmp_path / "v"
    assert _cli(nuscenes_table, ckpt, out, "--iters", "2", "--record", "0,2", *extra) == 0
    t = _results(out)
    assert sorted(t.iteration.unique()) == [0, 2] and t.psnr.notna().all()
    assert json.loads((out / "run_settings.json").read_text())["variants"]
    # Resuming the folder without the variant is refused: its results would differ.
    assert _cli(nuscenes_table, ckpt, out, "--iters", "2", "--record", "0,2") == 2


def test_variants_change_the_results_they_should(nuscenes_table, ckpt, tmp_path):
    kw = {"iters": 2, "record": (0, 2), "limit": 3, "progress": False, "log": lambda _m: None}
    base = run_benchmark("supnerf", nuscenes_table, ckpt, tmp_path / "base", **kw)["summary"]
    ray = run_benchmark(
        "supnerf", nuscenes_table, ckpt, tmp_path / "ray", **kw, variants=TestTimeVariants(depth_metric="ray")
    )["summary"]
    # Same poses and renders, other depth convention: ray distance > z-depth off the principal axis.
    assert ray[2]["rot_error_deg"] == pytest.approx(base[2]["rot_error_deg"], abs=1e-6)
    assert ray[2]["depth_error"] != pytest.approx(base[2]["depth_error"], abs=1e-6)
    same = run_benchmark(
        "supnerf",
        nuscenes_table,
        ckpt,
        tmp_path / "s1",
        **kw,
        variants=TestTimeVariants(intrinsics_scale=1.0, box_code="pixels"),
    )["summary"]
    assert same[0]["rot_error_deg"] == pytest.approx(base[0]["rot_error_deg"], abs=1e-4)


@pytest.mark.parametrize(
    "extra,needle",
    [
        (("--init-rotation-deg", "30"), "needs --init gt"),
        (("--init", "gt", "--init-axis", "random"), "--init-axis needs --init-rotation-deg"),
        (("--init", "gt", "--init-rotation-deg", "200"), "0..180"),
        (("--init", "gt", "--init-depth-ratio", "-1"), "positive"),
        (("--pose-frame", "c2o", "--pose-translation", "relative"), "O2C"),
        (("--freeze-pose", "--pose-frame", "c2o"), "--freeze-pose"),
        (("--intrinsics-scale", "0"), "--intrinsics-scale"),
    ],
)
def test_cli_bad_variant_combinations_exit_2_with_one_line(extra, needle, nuscenes_table, ckpt, tmp_path, capsys):
    assert _cli(nuscenes_table, ckpt, tmp_path / "bad", *extra) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "bad").exists()


def test_refiner_options_need_a_refiner(nuscenes_table, tmp_path, capsys):
    out = tmp_path / "autorf"
    cfg = tiny("autorf")
    cfg.render.grid = 4
    train(cfg, nuscenes_table, out, steps=1, progress=False, log=lambda _m: None)
    code = cli_main(
        [
            "run",
            "--method",
            "autorf",
            "--data",
            str(nuscenes_table),
            "--checkpoint",
            str(out),
            "--box-code",
            "pixels",
            "--out",
            str(tmp_path / "x"),
            "--quiet",
        ]
    )
    assert code == 2 and "has none" in capsys.readouterr().err
