"""Known-answer tests of the rendering primitives and the CodeNeRF decoder (CPU, small)."""

from __future__ import annotations

import math

import pytest
import torch

from supnerf_bench.models.decoder import (
    CodeNeRFDecoder,
    DecoderConfig,
    count_parameters,
    normalise_points,
    positional_encoding,
)
from supnerf_bench.models.rendering import (
    box_near_far,
    camera_rays,
    rays_to_object,
    roi_pixel_grid,
    sphere_near_far,
    stratified_samples,
    volume_render,
)

torch.set_num_threads(1)

K_SIMPLE = torch.tensor([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])


def _step_field(t: torch.Tensor, depth_step: float, color: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    sigma = torch.where(t >= depth_step, torch.tensor(1e4), torch.tensor(0.0))
    rgb = color.expand(*t.shape, 3).clone()
    return sigma, rgb


def test_volume_render_density_step() -> None:
    B, N, S = 2, 5, 64
    near = torch.full((B, N), 8.0)
    far = torch.full((B, N), 12.0)
    t = stratified_samples(near, far, S, torch.Generator().manual_seed(0), perturb=True)
    # Off-axis rays: the metric interval is longer than dt, which must not change the z-depth.
    ray_norm = torch.linspace(1.0, 1.3, N).expand(B, N)
    D = 10.3
    color = torch.tensor([0.2, 0.7, 0.4])
    sigma, rgb = _step_field(t, D, color)
    out = volume_render(sigma, rgb, t, ray_norm, background=torch.tensor([1.0, 1.0, 1.0]))
    spacing = (12.0 - 8.0) / S
    # The first sample at or beyond D absorbs everything: it lies in [D, D + 2 bins) with jitter.
    assert torch.all(out["depth"] >= D - 1e-4)
    assert torch.all(out["depth"] <= D + 2 * spacing)
    assert torch.allclose(out["distance"], out["depth"] * ray_norm)
    assert torch.allclose(out["occupancy"], torch.ones(B, N), atol=1e-5)
    assert torch.allclose(out["rgb"], color.expand(B, N, 3), atol=1e-5)
    assert torch.allclose(out["weights"].sum(-1), out["occupancy"], atol=1e-5)
    assert out["weights"].shape == (B, N, S)


def test_volume_render_step_on_bin_centres_within_one_spacing() -> None:
    near = torch.full((1, 3), 8.0)
    far = torch.full((1, 3), 12.0)
    S = 40
    t = stratified_samples(near, far, S, perturb=False)
    D = 10.0
    sigma, rgb = _step_field(t, D, torch.tensor([0.9, 0.1, 0.3]))
    out = volume_render(sigma, rgb, t, torch.ones(1, 3), background=torch.zeros(3))
    assert torch.all((out["depth"] - D).abs() <= (12.0 - 8.0) / S)


@pytest.mark.parametrize("bg", [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.3, 0.5, 0.9]])
def test_volume_render_empty_field_is_background(bg: list[float]) -> None:
    B, N, S = 2, 4, 16
    t = stratified_samples(torch.full((B, N), 5.0), torch.full((B, N), 7.0), S, perturb=False)
    rgb = torch.rand(B, N, S, 3, generator=torch.Generator().manual_seed(1))
    out = volume_render(torch.zeros(B, N, S), rgb, t, torch.ones(B, N), background=torch.tensor(bg))
    assert torch.all(out["occupancy"] == 0)
    assert torch.allclose(out["rgb"], torch.tensor(bg).expand(B, N, 3))
    # Empty rays report the far end.
    assert torch.allclose(out["depth"], t[..., -1])


def test_volume_render_last_sample_colour_replaced_by_background() -> None:
    # Only the last sample is dense: with delta_last = 1e10 it would saturate, but by the release's
    # semantics it is background and contributes nothing to occupancy.
    t = torch.linspace(1.0, 2.0, 8).reshape(1, 1, 8)
    sigma = torch.zeros(1, 1, 8)
    sigma[..., -1] = 100.0
    rgb = torch.zeros(1, 1, 8, 3)
    bg = torch.tensor([0.1, 0.2, 0.3])
    out = volume_render(sigma, rgb, t, torch.ones(1, 1), background=bg)
    assert out["occupancy"].item() == 0.0
    assert torch.allclose(out["rgb"][0, 0], bg)


def test_volume_render_invalid_rays_are_background() -> None:
    B, N, S = 1, 4, 16
    t = stratified_samples(torch.full((B, N), 5.0), torch.full((B, N), 7.0), S, perturb=False)
    sigma = torch.full((B, N, S), 50.0)
    rgb = torch.full((B, N, S, 3), 0.5)
    valid = torch.tensor([[True, False, True, False]])
    bg = torch.tensor([0.0, 1.0, 0.0]).expand(B, N, 3)
    out = volume_render(sigma, rgb, t, torch.ones(B, N), background=bg, valid=valid)
    assert torch.all(out["occupancy"][~valid] == 0)
    assert torch.allclose(out["rgb"][~valid], bg[~valid])
    assert torch.allclose(out["occupancy"][valid], torch.ones(2), atol=1e-5)
    assert torch.allclose(out["rgb"][valid], torch.full((2, 3), 0.5), atol=1e-5)


def test_roi_pixel_grid_2x2() -> None:
    # Box 10..30 x 20..40, margin 2: usable spans 12..28 / 22..38, side 16, cells of 8.
    # u = 12 + (0.5, 1.5) * 8 = (16, 24), v = 22 + (0.5, 1.5) * 8 = (26, 34); row-major over v.
    uv = roi_pixel_grid(torch.tensor([[10.0, 20.0, 30.0, 40.0]]), grid=2, margin=2.0)
    expected = torch.tensor([[[16.0, 26.0], [24.0, 26.0], [16.0, 34.0], [24.0, 34.0]]])
    assert uv.shape == (1, 4, 2)
    assert torch.allclose(uv, expected)


def test_camera_rays_and_identity_pose() -> None:
    uv = torch.tensor([[[50.0, 40.0], [150.0, 40.0], [50.0, 240.0]]])
    d = camera_rays(uv, K_SIMPLE[None])
    # K^-1 [u, v, 1] = ((u - 50) / 100, (v - 40) / 100, 1).
    expected = torch.tensor([[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 2.0, 1.0]]])
    assert torch.allclose(d, expected, atol=1e-6)
    o, d_obj = rays_to_object(d, torch.eye(3)[None], torch.tensor([[1.0, 2.0, 10.0]]))
    assert o.shape == (1, 1, 3)
    assert torch.allclose(o, torch.tensor([[[-1.0, -2.0, -10.0]]]))
    assert torch.allclose(d_obj, expected, atol=1e-6)


def test_rays_to_object_hand_made_pose() -> None:
    # A car 10 m ahead heading to the camera's right: object x (forward) -> camera +x, object z (up)
    # -> camera -y, so object y (left) = z x x -> (-y_cam) x x_cam = +z_cam (away from the camera).
    # The columns of R_o2c are these images; det R = +1.
    R = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    assert torch.linalg.det(R).item() == pytest.approx(1.0)
    T = torch.tensor([[0.0, 0.0, 10.0]])
    d_cam = torch.tensor([[[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]]])
    o, d_obj = rays_to_object(d_cam, R[None], T)
    # R^T T = (col0 . T, col1 . T, col2 . T) = (0, 10, 0), so o = (0, -10, 0):
    # the camera is on the car's right.
    assert torch.allclose(o, torch.tensor([[[0.0, -10.0, 0.0]]]))
    # R^T (0, 0, 1) = (0, 1, 0): the optical axis looks towards the car's left (+y);
    # R^T (0.5, 0, 1) = (0.5, 1, 0).
    assert torch.allclose(d_obj, torch.tensor([[[0.0, 1.0, 0.0], [0.5, 1.0, 0.0]]]))
    # Round trip: the point at z-depth 10 along ray 0 is the box centre.
    assert torch.allclose(o + 10.0 * d_obj[:, :1], torch.zeros(1, 1, 3), atol=1e-6)


def test_sphere_near_far_z_depth_scaling() -> None:
    # Sphere of radius 0.5 (unit diameter) at the object origin, camera 10 m away.
    # Central ray d = (0, 0, 1): near = 10 - 0.5 = 9.5, far = 10.5.
    # Ray towards a centre at (3, 0, 10): d = (0.3, 0, 1), |d| = sqrt(1.09), centre distance
    # sqrt(109); metric near/far = sqrt(109) -+ 0.5, so t = (sqrt(109) -+ 0.5) / sqrt(1.09).
    R = torch.eye(3).expand(2, 3, 3)
    T = torch.tensor([[0.0, 0.0, 10.0], [3.0, 0.0, 10.0]])
    d_cam = torch.tensor([[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]], [[0.3, 0.0, 1.0], [0.0, 1.0, 1.0]]])
    o, d = rays_to_object(d_cam, R, T)
    near, far, hit = sphere_near_far(o, d, torch.tensor([0.5, 0.5]))
    assert hit.tolist() == [[True, False], [True, False]]
    assert near[0, 0].item() == pytest.approx(9.5, abs=1e-5)
    assert far[0, 0].item() == pytest.approx(10.5, abs=1e-5)
    n = math.sqrt(1.09)
    assert near[1, 0].item() == pytest.approx((math.sqrt(109) - 0.5) / n, abs=1e-4)
    assert far[1, 0].item() == pytest.approx((math.sqrt(109) + 0.5) / n, abs=1e-4)
    # Missed rays: finite and near == far.
    assert torch.all(torch.isfinite(near)) and torch.all(near[~hit] == far[~hit])


def test_sphere_near_far_origin_inside() -> None:
    near, far, hit = sphere_near_far(torch.zeros(1, 1, 3), torch.tensor([[[0.0, 0.0, 2.0]]]), torch.ones(1))
    # |t d| = 1 with |d| = 2 -> t = 0.5; near clamps to 0.
    assert hit.item() and near.item() == 0.0 and far.item() == pytest.approx(0.5)


def test_box_near_far_axis_aligned() -> None:
    # Box wlh = (2, 4, 1.5): |x| <= 2 (length), |y| <= 1 (width), |z| <= 0.75 (height).
    wlh = torch.tensor([[2.0, 4.0, 1.5]])
    o = torch.tensor([[[10.0, 0.0, 0.0]]])
    # Along -x from x = 10: enters at x = 2 (t = 8), leaves at x = -2 (t = 12).
    # Along (-1, 0.1, 0): y = 0.1 t reaches 1 at t = 10, x = 0 inside: near 8, far 10.
    # Along (-1, 0.5, 0): y reaches 1 at t = 2 before x reaches 2 at t = 8: miss.
    d = torch.tensor([[[-1.0, 0.0, 0.0], [-1.0, 0.1, 0.0], [-1.0, 0.5, 0.0]]])
    near, far, hit = box_near_far(o, d, wlh)
    assert hit.tolist() == [[True, True, False]]
    assert near[0, :2].tolist() == pytest.approx([8.0, 8.0], abs=1e-5)
    assert far[0, :2].tolist() == pytest.approx([12.0, 10.0], abs=1e-5)
    assert torch.all(torch.isfinite(near)) and near[0, 2] == far[0, 2]


def test_stratified_samples_sorted_bounded_deterministic() -> None:
    gen = torch.Generator().manual_seed(0)
    near = torch.tensor([[1.0, 5.0], [0.0, 2.0]])
    far = torch.tensor([[2.0, 9.0], [0.5, 2.0]])
    t1 = stratified_samples(near, far, 32, torch.Generator().manual_seed(123), perturb=True)
    t2 = stratified_samples(near, far, 32, torch.Generator().manual_seed(123), perturb=True)
    t3 = stratified_samples(near, far, 32, gen, perturb=True)
    assert t1.shape == (2, 2, 32) and t1.dtype == torch.float32
    assert torch.equal(t1, t2) and not torch.equal(t1, t3)
    assert torch.all(t1[..., 1:] >= t1[..., :-1])
    assert torch.all(t1 >= near[..., None]) and torch.all(t1 <= far[..., None])
    centres = stratified_samples(near, far, 4, perturb=False)
    assert centres[0, 0].tolist() == pytest.approx([1.125, 1.375, 1.625, 1.875])


def test_positional_encoding_sizes_and_values() -> None:
    x = torch.zeros(2, 7, 3)
    assert positional_encoding(x, 10).shape == (2, 7, 63)
    assert positional_encoding(x, 4).shape == (2, 7, 27)
    # D = 1, x = 0.5, F = 2: [x, sin(0.5), sin(1.0), cos(0.5), cos(1.0)] (2^0 x = 0.5, 2^1 x = 1.0).
    enc = positional_encoding(torch.tensor([0.5]), 2)
    expected = [0.5, math.sin(0.5), math.sin(1.0), math.cos(0.5), math.cos(1.0)]
    assert enc.tolist() == pytest.approx(expected, abs=1e-6)


def test_normalise_points_box_in_half_ball() -> None:
    wlh = torch.tensor([[2.0, 4.0, 1.5], [1.0, 1.0, 1.0]])
    corners = torch.tensor([[[2.0, 1.0, 0.75], [-2.0, -1.0, -0.75]], [[0.5, 0.5, 0.5], [0.0, 0.0, 0.0]]])
    p = normalise_points(corners, wlh)
    assert torch.allclose(p[:, 0].norm(dim=-1), torch.full((2,), 0.5))
    assert torch.allclose(p[0, 0], corners[0, 0] / math.sqrt(4 + 16 + 2.25))


def test_decoder_shapes_ranges_and_gradients() -> None:
    torch.manual_seed(0)
    cfg = DecoderConfig(width=32, code_dim=16)
    dec = CodeNeRFDecoder(cfg)
    B, P = 2, 10
    x = (torch.rand(B, P, 3) - 0.5).requires_grad_(True)
    dirs = torch.nn.functional.normalize(torch.randn(B, P, 3), dim=-1)
    zs = torch.randn(B, 16, requires_grad=True)
    zt = torch.randn(B, 16, requires_grad=True)
    sigma, rgb = dec(x, dirs, zs, zt)
    assert sigma.shape == (B, P) and rgb.shape == (B, P, 3)
    assert torch.all(sigma >= 0) and torch.all((rgb >= 0) & (rgb <= 1))
    (sigma.sum() + rgb.sum()).backward()
    for g in (x.grad, zs.grad, zt.grad):
        assert g is not None and torch.all(torch.isfinite(g)) and g.abs().sum() > 0


def test_decoder_parameter_count() -> None:
    # Default width 256 (CodeNeRF layout): 583,172 parameters; width 128 with code_dim 256: 201,476.
    dec = CodeNeRFDecoder(DecoderConfig())
    n = count_parameters(dec)
    assert n > 0 and n == sum(p.numel() for p in dec.parameters())
    assert n == 583_172
    assert count_parameters(CodeNeRFDecoder(DecoderConfig(width=128))) == 201_476


def test_render_pipeline_end_to_end_shapes() -> None:
    # Glue of all primitives for a 4x4 ROI render; checks shapes and finiteness only.
    torch.manual_seed(0)
    B, G, S = 2, 4, 8
    K = K_SIMPLE.expand(B, 3, 3)
    R = torch.eye(3).expand(B, 3, 3)
    T = torch.tensor([[0.0, 0.0, 10.0], [0.5, 0.2, 15.0]])
    wlh = torch.tensor([[1.8, 4.5, 1.6], [2.0, 5.0, 1.8]])
    uv = roi_pixel_grid(torch.tensor([[30.0, 20.0, 70.0, 60.0], [35.0, 25.0, 75.0, 65.0]]), G, 1.0)
    d_cam = camera_rays(uv, K)
    o, d = rays_to_object(d_cam, R, T)
    near, far, hit = sphere_near_far(o, d, wlh.norm(dim=-1) / 2)
    t = stratified_samples(near, far, S, torch.Generator().manual_seed(0), perturb=True)
    p = o[:, :, None, :] + t[..., None] * d[:, :, None, :]  # [B, N, S, 3]
    dec = CodeNeRFDecoder(DecoderConfig(width=16, code_dim=8))
    dirs = torch.nn.functional.normalize(d, dim=-1)[:, :, None, :].expand(-1, -1, S, -1)
    x = normalise_points(p, wlh).reshape(B, -1, 3)
    sigma, rgb = dec(x, dirs.reshape(B, -1, 3), torch.randn(B, 8), torch.randn(B, 8))
    out = volume_render(
        sigma.reshape(B, G * G, S), rgb.reshape(B, G * G, S, 3), t, d.norm(dim=-1), torch.ones(3), valid=hit
    )
    assert hit.any()
    assert out["rgb"].shape == (B, G * G, 3) and out["depth"].shape == (B, G * G)
    assert all(torch.all(torch.isfinite(v)) for v in out.values())
    # Inside the sphere, depth lies between near and far.
    assert torch.all(out["depth"][hit] >= near[hit] - 1e-4) and torch.all(out["depth"][hit] <= far[hit] + 1e-4)


def test_pose_gradients_finite_with_missed_rays() -> None:
    # Test-time optimisation differentiates through the ray set-up; missed rays must not give NaNs.
    T = torch.tensor([[0.2, 0.1, 10.0]], requires_grad=True)
    uv = roi_pixel_grid(torch.tensor([[30.0, 20.0, 70.0, 60.0]]), 4)
    o, d = rays_to_object(camera_rays(uv, K_SIMPLE[None]), torch.eye(3)[None], T)
    near, far, hit = sphere_near_far(o, d, torch.tensor([2.0]))
    assert hit.any() and (~hit).any()
    t = stratified_samples(near, far, 8, perturb=False)
    p = o[:, :, None, :] + t[..., None] * d[:, :, None, :]
    sigma = 5.0 * torch.relu(2.0 - p.norm(dim=-1))
    out = volume_render(sigma, torch.full((*sigma.shape, 3), 0.5), t, d.norm(dim=-1), torch.ones(3), valid=hit)
    (out["occupancy"].sum() + out["depth"].sum()).backward()
    assert T.grad is not None and torch.all(torch.isfinite(T.grad)) and T.grad.abs().sum() > 0
