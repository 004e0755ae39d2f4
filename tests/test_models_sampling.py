"""Which samples go through the decoder: the ray-box slab test and the packed renderings (CPU, small)."""

from __future__ import annotations

import math

import pytest
import torch

from supnerf_bench.models.decoder import CodeNeRFDecoder, DecoderConfig
from supnerf_bench.models.methods import get_method
from supnerf_bench.models.model import ObjectReconstructor
from supnerf_bench.models.rendering import (
    box_near_far,
    box_support_window,
    camera_rays,
    compositing_weights,
    rays_to_object,
    roi_pixel_grid,
    samples_in_interval,
    volume_render,
)

torch.set_num_threads(1)

K = torch.tensor([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])
WLH = torch.tensor([1.8, 4.4, 1.6])


def test_box_near_far_oblique_ray_hand_computed() -> None:
    # Box wlh (2, 4, 2): |x| <= 2, |y| <= 1, |z| <= 1. From o = (-6, -3, 0) along d = (2, 1, 0):
    # x enters at t = 2 (x = -2) and leaves at t = 4 (x = 2); y enters at t = 2 (y = -1), leaves at t = 4 (y = 1).
    # Shift the origin to (-6, -2.5, 0): y enters at t = 1.5 and leaves at t = 3.5 -> near 2, far 3.5.
    wlh = torch.tensor([[2.0, 4.0, 2.0]])
    o = torch.tensor([[[-6.0, -2.5, 0.0]]])
    d = torch.tensor([[[2.0, 1.0, 0.0], [2.0, 1.0, 0.5]]])
    near, far, hit = box_near_far(o, d, wlh)
    # With z = 0.5 t the ray leaves through the top face z = 1 at t = 2, where it enters: it only grazes an edge.
    assert hit.tolist() == [[True, False]]
    assert near[0, 0].item() == pytest.approx(2.0, abs=1e-6) and far[0, 0].item() == pytest.approx(3.5, abs=1e-6)
    assert near[0, 1].item() == far[0, 1].item() == pytest.approx(2.0, abs=1e-6)


def test_box_near_far_miss_behind_and_inside() -> None:
    wlh = torch.tensor([[2.0, 4.0, 2.0]])
    # Misses above the box; the box lies behind the second ray; the third starts inside.
    o = torch.tensor([[[-6.0, 0.0, 3.0], [6.0, 0.0, 0.0], [0.5, 0.0, 0.0]]])
    d = torch.tensor([[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    near, far, hit = box_near_far(o, d, wlh)
    assert hit.tolist() == [[False, False, True]]
    # Inside: near clamps to 0, exit at x = 2 -> t = 1.5.
    assert near[0, 2].item() == 0.0 and far[0, 2].item() == pytest.approx(1.5, abs=1e-6)
    assert torch.all(torch.isfinite(near)) and torch.all(near[~hit] == far[~hit])


def test_compositing_weights_match_volume_render() -> None:
    g = torch.Generator().manual_seed(0)
    sigma = torch.rand(2, 5, 16, generator=g) * 3
    t = torch.sort(torch.rand(2, 5, 16, generator=g) * 4 + 8, dim=-1).values
    norm = 1 + torch.rand(2, 5, generator=g)
    out = volume_render(sigma, torch.rand(2, 5, 16, 3, generator=g), t, norm, torch.zeros(3))
    assert torch.allclose(compositing_weights(sigma, t, norm), out["weights"], atol=1e-7)


class _BoxField(CodeNeRFDecoder):
    """A random decoder whose density is zero outside the box ``WLH`` (in its normalised space)."""

    def density(self, x_norm, shape_code, index=None):
        sigma, feature = super().density(x_norm, shape_code, index)
        p = x_norm * torch.linalg.norm(WLH)
        half = torch.stack([WLH[1], WLH[0], WLH[2]]) / 2
        return 5.0 * sigma * (p.abs() <= half).all(-1), feature


def _model(field: bool = False, samples: int = 24) -> ObjectReconstructor:
    torch.manual_seed(0)
    cfg = get_method("supnerf", "demo")
    cfg.encoder.depth, cfg.encoder.width_multiplier, cfg.encoder.input_size = 18, 0.125, 32
    cfg.decoder.width = cfg.decoder.code_dim = 16
    cfg.render.samples = samples
    model = ObjectReconstructor(cfg)
    if field:
        model.decoder = _BoxField(DecoderConfig(width=16, code_dim=16))
    return model.eval()


def _scene(b: int = 3):
    yaw = torch.tensor([0.3, -1.0, 2.2])[:b]
    base = torch.tensor([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # object (x fwd, z up) -> camera
    rz = torch.zeros(b, 3, 3)
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = yaw.cos(), -yaw.sin(), yaw.sin(), yaw.cos(), 1
    R = base @ rz
    T = torch.tensor([[0.3, 0.8, 12.0], [-1.0, 0.6, 15.0], [0.5, 1.0, 9.0]])[:b]
    roi = torch.tensor([[20.0, 10.0, 80.0, 70.0], [25.0, 15.0, 75.0, 65.0], [10.0, 0.0, 90.0, 80.0]])[:b]
    g = torch.Generator().manual_seed(1)
    codes = torch.randn(b, 16, generator=g), torch.randn(b, 16, generator=g)
    return codes, R, T, K.expand(b, 3, 3), roi_pixel_grid(roi, 12), WLH.expand(b, 3)


@pytest.mark.parametrize("mode", ["packed", "box"])
def test_packed_renders_equal_the_sphere_protocol_for_a_field_empty_outside_the_box(mode) -> None:
    model = _model(field=True)
    (shape, texture), R, T, Ks, uv, wlh = _scene()
    ref = model.render_rays(shape, texture, R, T, Ks, uv, wlh, sampling="sphere")
    out = model.render_rays(shape, texture, R, T, Ks, uv, wlh, sampling=mode)
    assert ref["occupancy"].max() > 0.5 and (ref["occupancy"] == 0).any()  # some rays hit, some miss
    for key in ("rgb", "occupancy", "depth"):
        assert torch.allclose(ref[key], out[key], atol=1e-5), key


def test_packed_gradients_equal_the_sphere_protocol() -> None:
    model = _model()
    for p in model.parameters():
        p.requires_grad_(False)
    (shape, texture), R, T, Ks, uv, wlh = _scene()
    grads = {}
    for mode in ("sphere", "packed"):
        leaves = [x.clone().requires_grad_(True) for x in (shape, texture, T)]
        out = model.render_rays(leaves[0], leaves[1], R, leaves[2], Ks, uv, wlh, sampling=mode)
        (out["rgb"].sum() + out["occupancy"].sum() + 0.01 * out["depth"].sum()).backward()
        grads[mode] = [x.grad for x in leaves]
    for a, b in zip(grads["sphere"], grads["packed"]):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-5)


def test_colour_skip_and_ray_mask_stay_within_their_bounds() -> None:
    model = _model()
    (shape, texture), R, T, Ks, uv, wlh = _scene()
    with torch.no_grad():
        ref = model.render_rays(shape, texture, R, T, Ks, uv, wlh, sampling="sphere")
        model.cfg.render.min_weight = 1e-3
        out = model.render_rays(shape, texture, R, T, Ks, uv, wlh, sampling="packed")
        # A skipped colour changes the pixel by at most its weight, and early termination leaves out at most
        # the transmittance (< min_weight) behind the last segment evaluated.
        err = (ref["rgb"] - out["rgb"]).abs().max().item()
        assert err <= 1e-3 * model.cfg.render.samples
        assert (ref["occupancy"] - out["occupancy"]).abs().max() <= 1e-3
        mask = torch.ones(uv.shape[:2], dtype=torch.bool)
        mask[:, ::2] = False
        masked = model.render_rays(shape, texture, R, T, Ks, uv, wlh, sampling="packed", ray_mask=mask)
    # Masked-out rays render an empty ray: background, occupancy 0, depth of the last sample; the others unchanged.
    assert torch.all(masked["occupancy"][~mask] == 0) and torch.all(masked["rgb"][~mask] == 0)
    assert torch.equal(masked["occupancy"][mask], out["occupancy"][mask])


def test_training_path_runs_packed_with_perturbed_samples() -> None:
    model = _model()
    model.train()
    model.cfg.render.sampling = "packed"
    (shape, texture), R, T, Ks, uv, wlh = _scene()
    outs = [
        model.render_rays(
            shape, texture, R, T, Ks, uv, wlh, torch.Generator().manual_seed(3), perturb=True, sampling=mode
        )
        for mode in ("sphere", "packed")
    ]
    assert torch.allclose(outs[0]["rgb"], outs[1]["rgb"], atol=1e-5)
    outs[1]["rgb"].sum().backward()
    assert model.decoder.encoding_xyz[0].weight.grad is not None
    assert math.isfinite(model.decoder.encoding_xyz[0].weight.grad.abs().sum().item())


def test_samples_in_interval_keeps_the_box_span_of_hitting_rays() -> None:
    t = torch.tensor([[[1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 4.0]]])
    near, far = torch.tensor([[1.5, 1.5]]), torch.tensor([[3.0, 3.0]])
    hit = torch.tensor([[True, False]])
    assert samples_in_interval(t, near, far, hit).tolist() == [[[False, True, True, False], [False] * 4]]


def test_box_support_window_by_hand() -> None:
    # Box wlh (2, 4, 2): half extents l 2, w 1, h 1 along x, y, z; ramp of half the half extent.
    wlh = torch.tensor([[2.0, 4.0, 2.0]])
    p = torch.tensor(
        [[[0.0, 0.0, 0.0], [2.0, -1.0, 1.0], [2.5, 0.0, 0.0], [-2.5, 1.25, 0.0], [3.0, 0.0, 0.0], [0.0, 0.0, -1.6]]]
    )
    w = box_support_window(p, wlh, margin=0.5)
    # Inside and on the faces 1; 0.5 m beyond the front face (half the 1 m ramp) 0.5; on two ramps
    # 0.5 * 0.5; at the end of the ramp and beyond it 0.
    assert w[0].tolist() == pytest.approx([1.0, 1.0, 0.5, 0.25, 0.0, 0.0], abs=1e-6)
    with pytest.raises(ValueError, match="margin"):
        box_support_window(p, wlh, margin=0.0)


@pytest.mark.parametrize("mode", ["packed", "box"])
def test_box_support_makes_every_sampling_render_and_differentiate_the_same(mode) -> None:
    # A random decoder fills the whole sphere; the box support cuts it to the box plus the margin.
    model = _model()
    model.cfg.render.support, model.cfg.render.support_margin = "box", 0.2
    for p in model.parameters():
        p.requires_grad_(False)
    (shape, texture), R, T, Ks, uv, wlh = _scene()
    outs, grads = {}, {}
    for m in ("sphere", mode):
        leaves = [x.clone().requires_grad_(True) for x in (shape, texture, T)]
        outs[m] = model.render_rays(leaves[0], leaves[1], R, leaves[2], Ks, uv, wlh, sampling=m)
        (outs[m]["rgb"].sum() + outs[m]["occupancy"].sum()).backward()
        grads[m] = [x.grad for x in leaves]
    for key in ("rgb", "occupancy", "depth"):
        assert torch.allclose(outs["sphere"][key], outs[mode][key], atol=1e-5), key
    for a, b in zip(grads["sphere"], grads[mode]):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-5)
    assert grads[mode][2].abs().sum() > 0  # the pose gets gradient through the points and the ramp
    # Rays that miss the box scaled by 1 + margin render empty; without the support they would not.
    o, d = rays_to_object(camera_rays(uv, Ks), R, T)
    _, _, near_box = box_near_far(o, d, wlh * 1.2)
    model.cfg.render.support = "sphere"
    free = model.render_rays(shape, texture, R, T, Ks, uv, wlh, sampling="sphere")
    assert (free["occupancy"][~near_box] > 0.01).any()
    assert torch.all(outs[mode]["occupancy"][~near_box] == 0)
    model.cfg.render.support = "cube"
    with pytest.raises(ValueError, match="support"):
        model.render_rays(shape, texture, R, T, Ks, uv, wlh)


def test_bfloat16_decoder_weights_render_close_and_switch_back_exactly() -> None:
    model = _model(field=True)
    model.cfg.render.sampling = "box"
    (shape, texture), R, T, Ks, uv, wlh = _scene()
    before = {k: v.clone() for k, v in model.decoder.state_dict().items()}
    ref = model.render_rays(shape, texture, R, T, Ks, uv, wlh)
    model.set_decoder_precision("bfloat16")
    assert model.decoder.encoding_xyz[0].weight.dtype == torch.bfloat16
    out = model.render_rays(shape, texture, R, T, Ks, uv, wlh)
    assert out["rgb"].dtype == torch.float32
    # bfloat16 keeps 8 bits of mantissa: a few parts in a thousand of the colour, not more.
    assert (out["rgb"] - ref["rgb"]).abs().max() < 0.03 and (out["occupancy"] - ref["occupancy"]).abs().max() < 0.03
    model.set_decoder_precision("float32")
    for k, v in model.decoder.state_dict().items():
        assert v.dtype == torch.float32 and torch.equal(v, before[k]), k
    assert torch.equal(model.render_rays(shape, texture, R, T, Ks, uv, wlh)["rgb"], ref["rgb"])
    with pytest.raises(ValueError, match="precision"):
        model.set_decoder_precision("float16")
