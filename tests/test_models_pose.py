"""Known-answer tests of the torch pose operations, the image encoder and the pose refiner."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from supnerf_bench import geometry
from supnerf_bench.models.encoder import EncoderConfig, ImageEncoder
from supnerf_bench.models.pose_ops import (
    apply_pose_update,
    axis_angle_to_matrix,
    box_corners_torch,
    c2o_to_o2c,
    geodesic_angle,
    geodesic_angle_deg,
    matrix_to_axis_angle,
    normalised_box_code,
    o2c_to_c2o,
    pose_with_parts,
    project_box_corners,
    sample_initial_pose,
)
from supnerf_bench.models.refiner import PoseRefiner, RefinerConfig

torch.set_num_threads(1)

F64 = torch.float64


def _random_axes(n: int, gen: torch.Generator) -> torch.Tensor:
    axes = torch.randn(n, 3, generator=gen, dtype=F64)
    return axes / axes.norm(dim=-1, keepdim=True)


def _random_rotations(n: int, gen: torch.Generator) -> torch.Tensor:
    angles = torch.rand(n, generator=gen, dtype=F64) * math.pi
    return axis_angle_to_matrix(_random_axes(n, gen) * angles[:, None])


def _k(f: float, cx: float = 320.0, cy: float = 240.0) -> torch.Tensor:
    return torch.tensor([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]], dtype=F64)


# --------------------------------------------------------------------------- rotations


def test_axis_angle_matches_scipy_style_rodrigues_and_is_orthonormal() -> None:
    gen = torch.Generator().manual_seed(0)
    v = _random_axes(64, gen) * (torch.rand(64, 1, generator=gen, dtype=F64) * math.pi)
    R = axis_angle_to_matrix(v)
    eye = torch.eye(3, dtype=F64).expand_as(R)
    torch.testing.assert_close(R @ R.transpose(-1, -2), eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(64, dtype=F64), atol=1e-12, rtol=0)
    # The rotation axis is fixed by R.
    torch.testing.assert_close((R @ v[..., None])[..., 0], v, atol=1e-12, rtol=0)
    # Known answer: 90 degrees about +z equals geometry.rotation_about_z.
    Rz = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=F64))
    np.testing.assert_allclose(Rz.numpy(), geometry.rotation_about_z(math.pi / 2), atol=1e-12)


@pytest.mark.parametrize("scale", ["random", "tiny", "zero"])
def test_axis_angle_round_trip(scale: str) -> None:
    gen = torch.Generator().manual_seed(1)
    axes = _random_axes(32, gen)
    if scale == "random":
        angles = torch.rand(32, 1, generator=gen, dtype=F64) * (math.pi - 1e-3)
    elif scale == "tiny":
        angles = torch.rand(32, 1, generator=gen, dtype=F64) * 1e-6
    else:
        angles = torch.zeros(32, 1, dtype=F64)
    v = axes * angles
    torch.testing.assert_close(matrix_to_axis_angle(axis_angle_to_matrix(v)), v, atol=1e-10, rtol=0)


def test_axis_angle_near_pi() -> None:
    gen = torch.Generator().manual_seed(2)
    axes = _random_axes(32, gen)
    for angle in (math.pi, math.pi - 1e-7, math.pi - 1e-4):
        R = axis_angle_to_matrix(axes * angle)
        v = matrix_to_axis_angle(R)
        torch.testing.assert_close(v.norm(dim=-1), torch.full((32,), angle, dtype=F64), atol=1e-7, rtol=0)
        # At pi, v and -v are the same rotation: compare matrices, and axes up to sign.
        torch.testing.assert_close(axis_angle_to_matrix(v), R, atol=1e-9, rtol=0)
        cos = (v / v.norm(dim=-1, keepdim=True) * axes).sum(-1).abs()
        torch.testing.assert_close(cos, torch.ones(32, dtype=F64), atol=1e-9, rtol=0)


def test_axis_angle_gradient_finite_at_zero() -> None:
    v = torch.zeros(2, 3, dtype=F64, requires_grad=True)
    axis_angle_to_matrix(v).sum().backward()
    assert torch.isfinite(v.grad).all()


def test_geodesic_angle_of_ten_degrees() -> None:
    gen = torch.Generator().manual_seed(3)
    axes = _random_axes(16, gen)
    R = axis_angle_to_matrix(axes * math.radians(10.0))
    eye = torch.eye(3, dtype=F64).expand_as(R)
    torch.testing.assert_close(geodesic_angle_deg(eye, R), torch.full((16,), 10.0, dtype=F64))
    torch.testing.assert_close(geodesic_angle_deg(R, R), torch.zeros(16, dtype=F64), atol=1e-5, rtol=0)


def test_geodesic_angle_equals_the_rotation_angle_with_unit_slope_up_to_a_flip() -> None:
    gen = torch.Generator().manual_seed(4)
    axes = _random_axes(8, gen)
    for deg in (0.5, 10.0, 90.0, 170.0, 179.0):
        angle = torch.full((8, 1), math.radians(deg), dtype=F64, requires_grad=True)
        R = axis_angle_to_matrix(axes * angle)
        eye = torch.eye(3, dtype=F64).expand_as(R)
        a = geodesic_angle(R, eye)
        torch.testing.assert_close(a, torch.full((8,), math.radians(deg), dtype=F64), atol=1e-9, rtol=0)
        torch.testing.assert_close(geodesic_angle(eye, R), a, atol=1e-9, rtol=0)
        # d angle / d angle = 1 at every angle, the flip's neighbourhood included.
        (grad,) = torch.autograd.grad(a.sum(), angle)
        torch.testing.assert_close(grad, torch.ones(8, 1, dtype=F64), atol=1e-6, rtol=0)


def test_corner_distance_slope_fades_at_a_flip_where_the_angle_does_not() -> None:
    """Why ``loss.w_rotation`` exists: a box corner at horizontal radius r, turned by a yaw error a, is
    the chord 2 r sin(a / 2) from its true place, whose slope r cos(a / 2) is 0.9998 r at 5 degrees and
    0.0436 r at 175; the geodesic angle's slope is 1 at both."""
    wlh = torch.tensor([[2.0, 4.0, 1.5]], dtype=F64)
    r = math.hypot(1.0, 2.0)  # every corner's horizontal radius: hypot(half width, half length)
    true = box_corners_torch(wlh)[0]
    for deg in (5.0, 175.0):
        yaw = torch.tensor(math.radians(deg), dtype=F64, requires_grad=True)
        zero = torch.zeros((), dtype=F64)
        R = axis_angle_to_matrix(torch.stack([zero, zero, yaw])[None])
        distance = (true @ R[0].T - true).norm(dim=-1).mean()
        torch.testing.assert_close(distance, 2 * r * torch.sin(yaw / 2))
        (slope,) = torch.autograd.grad(distance, yaw)
        assert slope.item() == pytest.approx(r * math.cos(math.radians(deg) / 2), rel=1e-9)
        R = axis_angle_to_matrix(torch.stack([zero, zero, yaw])[None])
        (angle_slope,) = torch.autograd.grad(geodesic_angle(R, torch.eye(3, dtype=F64)[None]).sum(), yaw)
        assert angle_slope.item() == pytest.approx(1.0, abs=1e-6)
    assert slope.item() / r < 0.05


# --------------------------------------------------------------------------- frames


def test_o2c_c2o_hand_made_case() -> None:
    R = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=F64)  # 90 deg about z
    T = torch.tensor([1.0, 2.0, 3.0], dtype=F64)
    R_c2o, T_c2o = o2c_to_c2o(R, T)
    torch.testing.assert_close(R_c2o, torch.tensor([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=F64))
    torch.testing.assert_close(T_c2o, torch.tensor([-2.0, 1.0, -3.0], dtype=F64))
    # X_o = R_c2o X_c + T_c2o inverts X_c = R X_o + T.
    X_o = torch.tensor([0.3, -0.7, 1.1], dtype=F64)
    torch.testing.assert_close(R_c2o @ (R @ X_o + T) + T_c2o, X_o)


def test_o2c_c2o_round_trip() -> None:
    gen = torch.Generator().manual_seed(4)
    R = _random_rotations(16, gen)
    T = torch.randn(16, 3, generator=gen, dtype=F64) * 10
    R2, T2 = c2o_to_o2c(*o2c_to_c2o(R, T))
    torch.testing.assert_close(R2, R)
    torch.testing.assert_close(T2, T)


# --------------------------------------------------------------------------- boxes and projection


def test_box_corners_and_projection_agree_with_geometry() -> None:
    gen = torch.Generator().manual_seed(5)
    B = 8
    wlh = 1.0 + 3.0 * torch.rand(B, 3, generator=gen, dtype=F64)
    R = _random_rotations(B, gen)
    T = torch.randn(B, 3, generator=gen, dtype=F64) * 3 + torch.tensor([0.0, 0.0, 15.0], dtype=F64)
    K = torch.stack([_k(400.0 + 100.0 * i, 300.0 + i, 200.0 - i) for i in range(B)])
    uv = project_box_corners(wlh, R, T, K)
    corners = box_corners_torch(wlh)
    for i in range(B):
        np.testing.assert_allclose(corners[i].numpy(), geometry.box_corners(wlh[i].numpy()), atol=1e-12)
        ref, _ = geometry.project_points(geometry.box_corners(wlh[i].numpy(), R[i].numpy(), T[i].numpy()), K[i].numpy())
        np.testing.assert_allclose(uv[i].numpy(), ref, atol=1e-9)


def test_normalised_box_code_is_camera_invariant() -> None:
    gen = torch.Generator().manual_seed(6)
    wlh = torch.tensor([[1.9, 4.5, 1.6]], dtype=F64)
    R = _random_rotations(1, gen)
    T = torch.tensor([[1.5, 0.8, 18.0]], dtype=F64)
    codes = []
    for f in (500.0, 1000.0):
        K = _k(f)[None]
        uv = project_box_corners(wlh, R, T, K)
        roi = torch.cat([uv.min(dim=1).values, uv.max(dim=1).values], dim=-1)
        codes.append(normalised_box_code(uv, roi))
    assert codes[0].shape == (1, 16)
    torch.testing.assert_close(codes[0], codes[1], atol=1e-5, rtol=0)
    # In ROI units the extent spans exactly 1 along its longer side.
    spans = codes[0].view(8, 2).amax(0) - codes[0].view(8, 2).amin(0)
    assert abs(float(spans.max()) - 1.0) < 1e-12


# --------------------------------------------------------------------------- pose update and sampler


def test_apply_pose_update_hand_computed() -> None:
    K = torch.tensor([[[100.0, 0.0, 50.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]]], dtype=F64)
    T = torch.tensor([[0.0, 0.0, 10.0]], dtype=F64)
    roi = torch.tensor([[30.0, 30.0, 70.0, 70.0]], dtype=F64)
    gen = torch.Generator().manual_seed(7)
    R = _random_rotations(1, gen)

    delta = torch.tensor([[0.0, 0.0, 0.0, 0.25, -0.5, 1.0]], dtype=F64)
    R_new, T_new = apply_pose_update(R, T, K, roi, delta)
    torch.testing.assert_close(T_new, torch.tensor([[2.0, -4.0, 20.0]], dtype=F64))
    torch.testing.assert_close(R_new, R)

    delta = torch.tensor([[0.0, (math.pi / 2) / (2 * math.pi), 0.0, 0.0, 0.0, 0.0]], dtype=F64)
    R_new, T_new = apply_pose_update(R, T, K, roi, delta)
    expected = torch.from_numpy(geometry.rotation_about_y(math.pi / 2)) @ R[0]
    torch.testing.assert_close(R_new[0], expected)
    torch.testing.assert_close(geodesic_angle_deg(R_new, R), torch.tensor([90.0], dtype=F64))
    torch.testing.assert_close(T_new, T)


def test_depth_ratio_is_clamped_so_the_box_stays_in_front() -> None:
    K = torch.tensor([[[100.0, 0.0, 50.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]]], dtype=F64)
    T = torch.tensor([[0.0, 0.0, 10.0]], dtype=F64)
    roi = torch.tensor([[30.0, 30.0, 70.0, 70.0]], dtype=F64)
    R = torch.eye(3, dtype=F64)[None]
    for d5, z in ((-3.0, 2.0), (-0.5, 5.0), (10.0, 50.0)):  # ratios -2 -> 0.2, 0.5, 11 -> 5
        _, T_new = apply_pose_update(R, T, K, roi, torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, d5]], dtype=F64))
        torch.testing.assert_close(T_new, torch.tensor([[0.0, 0.0, z]], dtype=F64))


def test_disentangled_poses_take_one_group_each_from_the_prediction() -> None:
    K = torch.tensor([[[100.0, 0.0, 50.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]]], dtype=F64)
    R_true = torch.eye(3, dtype=F64)[None]
    T_true = torch.tensor([[0.0, 0.0, 10.0]], dtype=F64)
    R = torch.from_numpy(geometry.rotation_about_y(0.3))[None]
    T = torch.tensor([[1.0, 2.0, 20.0]], dtype=F64, requires_grad=True)
    (R_a, T_a), (R_b, T_b), (R_c, T_c) = pose_with_parts(R, T, R_true, T_true, K)
    # Rotation part: the predicted rotation at the true centre.
    torch.testing.assert_close(R_a, R)
    torch.testing.assert_close(T_a, T_true)
    # Centre part: T projects to (55, 60); back at the true depth 10 that is (0.5, 1, 10).
    torch.testing.assert_close(R_b, R_true)
    torch.testing.assert_close(T_b, torch.tensor([[0.5, 1.0, 10.0]], dtype=F64))
    # Depth part: the true (u, v) = (50, 50) at the predicted depth 20.
    torch.testing.assert_close(T_c, torch.tensor([[0.0, 0.0, 20.0]], dtype=F64))
    # The depth part moves Z only: no gradient reaches the predicted x and y.
    T_c.sum().backward()
    torch.testing.assert_close(T.grad, torch.tensor([[0.0, 0.0, 1.0]], dtype=F64))


def test_sample_initial_pose_at_test_time() -> None:
    B = 64
    roi = torch.tensor([[100.0, 80.0, 300.0, 180.0]], dtype=F64).expand(B, 4)
    K = _k(800.0)[None].expand(B, 3, 3)
    R, T = sample_initial_pose(roi, K, torch.Generator().manual_seed(8), train=False)
    R2, T2 = sample_initial_pose(roi, K, torch.Generator().manual_seed(8), train=False)
    torch.testing.assert_close(R, R2, atol=0, rtol=0)
    torch.testing.assert_close(T, T2, atol=0, rtol=0)

    # Upright: the object's up axis (z, third column) is camera -y exactly.
    up = torch.tensor([0.0, -1.0, 0.0], dtype=F64).expand(B, 3)
    torch.testing.assert_close(R[:, :, 2], up, atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(B, dtype=F64))
    # Yaw covers the circle: heading of the object's front (x) in the camera x-z plane.
    heading = torch.atan2(R[:, 0, 0], R[:, 2, 0])
    assert heading.min() < -2.5 and heading.max() > 2.5
    torch.testing.assert_close(T[:, 2], torch.full((B,), 20.0, dtype=F64))
    uv = (T @ K[0].T)[:, :2] / T[:, 2:3]
    centre, size = torch.tensor([200.0, 130.0], dtype=F64), torch.tensor([200.0, 100.0], dtype=F64)
    assert ((uv - centre).abs() <= 0.3 * size + 1e-9).all()


def test_sample_initial_pose_training_tilt_is_bounded() -> None:
    B = 256
    roi = torch.tensor([[0.0, 0.0, 64.0, 64.0]], dtype=F64).expand(B, 4)
    K = _k(500.0)[None].expand(B, 3, 3)
    R, _ = sample_initial_pose(roi, K, torch.Generator().manual_seed(9), train=True)
    up = torch.tensor([0.0, -1.0, 0.0], dtype=F64)
    tilt = torch.rad2deg(torch.acos((R[:, :, 2] @ up).clamp(-1, 1)))
    assert tilt.max() > 5.0  # really perturbed
    assert tilt.max() <= 20.0 * math.sqrt(2) + 1e-6  # pitch and roll each within pi/9


# --------------------------------------------------------------------------- encoder


@pytest.mark.parametrize("depth", [18, 34])
def test_encoder_output_shapes(depth: int) -> None:
    torch.manual_seed(0)
    enc = ImageEncoder(EncoderConfig(depth=depth, width_multiplier=0.25, code_dim=64, predict_dimensions=True))
    out = enc(torch.rand(2, 4, 128, 128))
    for key in ("shape_code", "texture_code", "pose_code"):
        assert out[key].shape == (2, 64)
    assert out["corners"].shape == (2, 16)
    assert out["wlh"].shape == (2, 3)
    assert ImageEncoder(EncoderConfig(depth=depth, width_multiplier=0.25))(torch.rand(1, 4, 128, 128))["wlh"] is None


def test_encoder_shortcut_changes_shape_code_only() -> None:
    torch.manual_seed(0)
    cfg = dict(depth=18, width_multiplier=0.25, code_dim=32)
    with_sc = ImageEncoder(EncoderConfig(shortcut=True, **cfg)).eval()
    without = ImageEncoder(EncoderConfig(shortcut=False, **cfg)).eval()
    without.load_state_dict(with_sc.state_dict())
    x = torch.rand(2, 4, 128, 128)
    with torch.no_grad():
        a, b = with_sc(x), without(x)
    torch.testing.assert_close(a["pose_code"], b["pose_code"])
    assert (a["shape_code"] - b["shape_code"]).abs().max() > 1e-4
    assert (a["texture_code"] - b["texture_code"]).abs().max() > 1e-4


def test_encoder_weights_path_round_trip(tmp_path) -> None:
    torch.manual_seed(0)
    cfg = dict(depth=18, width_multiplier=0.25, code_dim=32, predict_dimensions=True)
    src = ImageEncoder(EncoderConfig(**cfg)).eval()
    path = tmp_path / "encoder.pt"
    torch.save(src.state_dict(), path)
    torch.manual_seed(1)
    dst = ImageEncoder(EncoderConfig(weights_path=str(path), **cfg)).eval()
    for (k, p), q in zip(src.state_dict().items(), dst.state_dict().values(), strict=True):
        assert torch.equal(p, q), k
    x = torch.rand(1, 4, 128, 128)
    with torch.no_grad():
        torch.testing.assert_close(src(x)["corners"], dst(x)["corners"])


def _n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_encoder_parameter_counts_full_width() -> None:
    # Meta tensors: the count needs the shapes only, not 50M initialised weights.
    with torch.device("meta"):
        n34 = _n_params(ImageEncoder(EncoderConfig(depth=34)))
        n50 = _n_params(ImageEncoder(EncoderConfig(depth=50)))
    print(f"encoder parameters: depth 34 = {n34:,}, depth 50 = {n50:,}")
    # ResNet-34 minus fc is ~21.3M with layer 4 ~13.1M; two extra layer-4 branches -> ~48M.
    assert 40e6 < n34 < 55e6
    # ResNet-50 minus fc is ~23.5M with layer 4 ~15.0M; two extra branches -> ~55M.
    assert 48e6 < n50 < 62e6


# --------------------------------------------------------------------------- refiner


def test_refiner_first_update_is_small_and_gradients_flow() -> None:
    torch.manual_seed(0)
    B = 2
    refiner = PoseRefiner(RefinerConfig(code_dim=32, hidden=32, iterations=3))
    pose_code = torch.randn(B, 32, requires_grad=True)
    roi = torch.tensor([[20.0, 30.0, 120.0, 90.0], [200.0, 100.0, 260.0, 180.0]])
    K = torch.stack([_k(500.0), _k(1000.0)]).float()
    wlh = torch.tensor([[1.9, 4.5, 1.6], [1.8, 4.2, 1.5]])
    R0, T0 = sample_initial_pose(roi, K, torch.Generator().manual_seed(0), train=True)

    steps = refiner(pose_code, R0, T0, K, roi, wlh)
    assert len(steps) == 3
    R1, T1, _ = steps[0]
    assert geodesic_angle_deg(R0, R1).max() < 5.0
    assert (T1 - T0).norm(dim=-1).max() < 1.0
    for R, T, uv in steps:
        assert R.shape == (B, 3, 3) and T.shape == (B, 3) and uv.shape == (B, 8, 2)
        torch.testing.assert_close(uv, project_box_corners(wlh, R, T, K))

    gt_uv = project_box_corners(wlh, R0, T0 * 0.5 + 1.0, K)
    loss = (steps[-1][2] - gt_uv).norm(dim=-1).mean()
    loss.backward()
    assert pose_code.grad is not None and pose_code.grad.abs().sum() > 0
    for name, p in refiner.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    n = _n_params(PoseRefiner())
    print(f"refiner parameters (default config): {n:,}")
    assert 250_000 < n < 350_000
