"""The release protocol's primitives, and batched runs equal to one object at a time."""

from __future__ import annotations

import dataclasses
import json
import math
import random

import numpy as np
import pytest
import torch

from supnerf_bench.evaluation.metrics import release_psnr
from supnerf_bench.models.release import (
    ReleaseInputs,
    ReleaseProtocolConfig,
    iteration_after_steps,
    load_release_checkpoint,
    run_release_protocol,
)
from supnerf_bench.models.release.pipeline import (
    process_roi,
    random_start_pose,
    resize_targets,
    volume_rendering2,
)
from supnerf_bench.models.release.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from supnerf_bench.protocols.release import release_metrics, toolkit_psnr
from tests.release_support import release_checkpoint, release_dir


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(2)


def test_process_roi_truncates_pads_and_clips():
    # margin 5 -> [5, 15, 65, 35]; square 60: centre y 25 -> [-5, 55] -> clipped to 0.
    assert process_roi([10, 20, 60, 30], 100, 200, 5, sq_pad=True).tolist() == [5, 0, 65, 55]
    assert process_roi([10, 20, 60, 30], 100, 200, 5, sq_pad=False).tolist() == [5, 15, 65, 35]
    # Odd side difference: the float half-pixel is truncated toward zero (int32 store).
    assert process_roi([10, 20, 61, 30], 100, 200, 0, sq_pad=True).tolist() == [10, 0, 61, 50]
    assert process_roi([180, 90, 220, 120], 100, 200, 5, sq_pad=False).tolist() == [175, 85, 199, 99]


def test_rotations_both_pytorch3d_behaviours():
    ref = np.load(release_dir() / "reference_supnerf.npz")
    meta = json.loads(str(ref["meta_json"]))
    R = torch.from_numpy(ref["in_obj_pose_init"][:3, :3])
    legacy = matrix_to_axis_angle(R, standardize=False)
    std = matrix_to_axis_angle(R, standardize=True)
    np.testing.assert_allclose(legacy.numpy(), meta["init_pose_axis_angle_legacy"], atol=1e-6)
    np.testing.assert_allclose(std.numpy(), meta["init_pose_axis_angle_std"], atol=1e-6)
    assert legacy.norm() > math.pi > std.norm()
    for v in (legacy, std):  # both vectors are the same rotation
        torch.testing.assert_close(axis_angle_to_matrix(v), R, atol=1e-6, rtol=0)
    small = torch.tensor([[1e-8, -2e-8, 3e-8]], requires_grad=True)
    axis_angle_to_matrix(small).sum().backward()
    assert torch.isfinite(small.grad).all()


def test_random_start_matches_the_release_draws():
    ref = np.load(release_dir() / "reference_supnerf.npz")
    meta = json.loads(str(ref["meta_json"]))
    seed = int(meta["init_pose"].split("random.seed(")[1].split(")")[0])
    pose = random_start_pose(ref["in_K"], ref["in_box2d"], random.Random(seed), math.pi, 0.0, 0.3, 20.0)
    np.testing.assert_allclose(pose, ref["in_obj_pose_init"], atol=1e-6)


def test_iteration_indexing():
    sup = ReleaseProtocolConfig.paper("supnerf")
    arf = ReleaseProtocolConfig.paper("autorfmix")
    assert (sup.reg_iters, sup.first_step_iter, arf.first_step_iter) == (3, 4, 0)
    assert [iteration_after_steps(sup, k) for k in (0, 1, 46, 50)] == [3, 5, 50, 54]
    assert [iteration_after_steps(arf, k) for k in (0, 1, 50)] == [0, 1, 50]


def test_psnr_conventions_and_volume_rendering():
    rgb = torch.full((1, 4, 3), 0.5)
    tgt = torch.full((1, 4, 3), 0.6)
    occ = torch.tensor([[1.0, 1.0, 0.0, -1.0]])
    release, toolkit = release_psnr(rgb, tgt, occ)[0], toolkit_psnr(rgb, tgt, occ)[0]
    assert release == pytest.approx(-10 * math.log10(3 * 0.01), abs=1e-4)
    assert toolkit - release == pytest.approx(10 * math.log10(3), abs=1e-4)  # the 4.77 dB
    sigma = torch.rand(5, 16, 1)
    z = torch.linspace(10, 12, 16).expand(5, 16)
    out_rgb, depth, acc = volume_rendering2(sigma, torch.rand(5, 16, 3), z)
    assert out_rgb.shape == (5, 3) and depth.shape == acc.shape == (5,)
    assert ((depth > 9.99) & (depth < 12.01)).all()  # the 1e10 last interval saturates every ray
    crop = torch.rand(40, 40, 3)
    mask = torch.ones(40, 40)
    mask[:, :20] = -1
    _, occ_t = resize_targets(crop, mask, 8)
    assert set(occ_t.tolist()) <= {-1.0, 0.0, 1.0}


def _objects(ref) -> ReleaseInputs:
    """Three different objects built from the reference sample (shifted / rescaled boxes, dimmed image)."""
    img = torch.from_numpy(ref["in_image"])
    mask = torch.from_numpy(ref["in_mask_occ"])
    box = ref["in_box2d"].astype(np.int64)
    boxes = np.stack([box, box + np.array([7, -3, 7, -3]), box + np.array([-6, -4, 9, 5])])
    K = torch.from_numpy(ref["in_K"])[None].repeat(3, 1, 1)
    K[2, 0, 0] *= 1.05
    wlh = torch.from_numpy(ref["in_wlh"])[None].repeat(3, 1)
    wlh[1] *= 1.1
    return ReleaseInputs(
        [img, img, img * 0.8],
        [mask, mask, mask],
        [ref["in_depth_map"]] * 3,
        K,
        boxes,
        wlh,
        torch.from_numpy(ref["in_obj_pose_gt"])[None].repeat(3, 1, 1),
        torch.from_numpy(ref["in_obj_pose_init"])[None].repeat(3, 1, 1),
    )


FIELDS = (
    "c2o",
    "shape",
    "texture",
    "z_vals",
    "depth_z_vals",
    "loss",
    "psnr_release",
    "rot_err_rad",
    "trans_err",
    "depth_err_release",
    "psnr",
    "rot_err_deg",
    "depth_err_z",
    "opt_shape",
    "opt_rotvec",
    "opt_trans",
    "grad_shape",
    "grad_rotvec",
)
# Computed by the benchmark stage from what the loop returns (release_metrics), the rest by the loop.
METRIC_FIELDS = ("psnr_release", "rot_err_rad", "trans_err", "depth_err_release", "psnr", "rot_err_deg", "depth_err_z")


@pytest.mark.parametrize("arch", ["supnerf", "autorfmix"])
def test_batched_equals_one_object_at_a_time(arch):
    """B objects in one call give every object bit for bit its one-object result (a 4x4 render grid
    to keep the test fast; the release's 64 samples, encoder and networks)."""
    ref = np.load(release_dir() / f"reference_{arch}.npz")
    ck = load_release_checkpoint(release_checkpoint(arch), arch=arch)
    cfg = ReleaseProtocolConfig.paper(
        arch, num_iters=6 if arch == "supnerf" else 3, render_im_sz=4, n_samples=64, render_chunk=2
    )
    objs = _objects(ref)
    if arch == "supnerf":
        objs = dataclasses.replace(objs, pose_init=None)  # the release's random start, per-object seeds
    objs = objs.subset([0, 2]) if arch == "autorfmix" else objs
    seeds = [11, 12, 13][: len(objs)]
    batched = run_release_protocol(ck.model, ck.mean_shape, ck.mean_texture, objs, cfg, seeds=seeds)
    assert batched.step_iters.tolist() == ([4, 5] if arch == "supnerf" else [0, 1, 2])
    assert batched.n_steps.tolist() == ([0, 0, 0, 0, 0, 1] if arch == "supnerf" else [0, 1, 2])
    batched_m = release_metrics(batched)
    assert not np.allclose(batched_m.psnr_release[:, 0], batched_m.psnr_release[:, 1])  # the objects differ
    for b in range(len(objs)):
        single = run_release_protocol(ck.model, ck.mean_shape, ck.mean_texture, objs.subset([b]), cfg, seeds=[seeds[b]])
        single_m = release_metrics(single)
        for name in FIELDS:
            # Every field is [iterations or steps, B, ...]: object b of the batch vs the single run.
            src_b, src_1 = (batched_m, single_m) if name in METRIC_FIELDS else (batched, single)
            got_b, one_b = getattr(src_b, name)[:, b], getattr(src_1, name)[:, 0]
            if isinstance(got_b, torch.Tensor):
                assert torch.equal(got_b, one_b), f"{name} of object {b} differs batched vs alone"
            else:
                np.testing.assert_array_equal(got_b, one_b, err_msg=f"{name} of object {b}")
        assert np.array_equal(batched.roi_render[b], single.roi_render[0])
        assert np.array_equal(batched.lidar_xy[b], single.lidar_xy[0])
