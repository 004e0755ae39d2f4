"""BootInv's triplane generator (``supnerf_bench.methods.bootinv.generator`` / ``stylegan``).

State-dict layout, the sampler's shapes and ranges, the latent forms, refused configurations, and,
when the authors' fork is extracted at ``/tmp/nfi`` (not in CI), a bit-exact comparison with it.
The full parity harness is ``benchmarks/bootinv_parity_generator.py``.
"""

from __future__ import annotations

import io
import math
import sys
import types
from pathlib import Path

import pytest
import torch

from supnerf_bench.methods.bootinv.generator import GeneratorConfig, TriplaneGenerator, laplace_cdf
from supnerf_bench.methods.bootinv.rendering import RenderConfig, render
from supnerf_bench.methods.bootinv.stylegan import binomial_lowpass_filter, upsample_2x

FORK = Path("/tmp/nfi")


@pytest.fixture(scope="module")
def generator() -> TriplaneGenerator:
    torch.manual_seed(0)
    model = TriplaneGenerator().eval()
    model.requires_grad_(False)
    return model


LATENT = torch.randn(1, 512, generator=torch.Generator().manual_seed(1))


@pytest.fixture(scope="module")
def field(generator: TriplaneGenerator):
    with torch.no_grad():
        return generator(LATENT)


def test_state_dict_layout_and_strict_round_trip(generator: TriplaneGenerator) -> None:
    state = generator.state_dict()
    assert len(state) == 162
    assert all(value.dtype == torch.float32 for value in state.values())
    expected = {
        "beta": (1,),
        "alpha": (1,),
        "mapping_network.backbone.fc0.weight": (512, 512),
        "mapping_network.backbone.fc1.bias": (512,),
        "synthesis_network.b4.const": (512, 4, 4),
        "synthesis_network.b4.resample_filter": (4, 4),
        "synthesis_network.b4.conv1.noise_const": (4, 4),
        "synthesis_network.b256.conv0.noise_const": (256, 256),
        "synthesis_network.b256.conv1.noise_strength": (),
        "synthesis_network.b256.torgb.weight": (96, 128, 1, 1),
        "decoder.net.0.weight": (64, 32),
        "decoder.net.2.weight": (11, 64),
        "texture_mapper.const": (1, 512),
        "texture_mapper.norm4.fc_gamma.weight": (512, 512),
        "texture_mapper.fc_values.bias": (30,),
    }
    for key, shape in expected.items():
        assert tuple(state[key].shape) == shape, key
    assert "texture_mapper.fc1.bias" not in state  # the colour mapper's inner layers have no bias
    assert sum(value.numel() for value in state.values()) == 32339112

    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    loaded = torch.load(buffer)
    copy = TriplaneGenerator()
    result = copy.load_state_dict(loaded, strict=True)
    assert not result.missing_keys and not result.unexpected_keys
    assert all(torch.equal(copy.state_dict()[k], v) for k, v in state.items())
    loaded["extra"] = torch.zeros(1)
    with pytest.raises(RuntimeError, match="Unexpected key"):
        copy.load_state_dict(loaded, strict=True)


def test_lowpass_filter_and_upsampling() -> None:
    kernel = binomial_lowpass_filter()
    assert kernel.sum().item() == 1.0 and kernel[1, 1].item() == 9 / 64
    constant = torch.full((1, 2, 8, 8), 3.0)
    up = upsample_2x(constant, kernel)
    assert up.shape == (1, 2, 16, 16)
    torch.testing.assert_close(up[..., 2:-2, 2:-2], torch.full((1, 2, 12, 12), 3.0))  # mean kept off the border


def test_sampler_shapes_and_ranges(field) -> None:
    assert field.planes.shape == (1, 3, 32, 256, 256)
    assert field.palette.shape == (1, 10, 3)
    assert float(field.palette.abs().max()) <= 1.002
    points = torch.rand(1, 5, 7, 3, generator=torch.Generator().manual_seed(2)) * 8 - 4  # some outside [-3, 3]
    out = field.sample(points, normals=True, semantics=True, coords=True, distance=True)
    assert out.sigma.shape == (1, 35) and out.rgb.shape == (1, 35, 3)
    assert out.normals.shape == (1, 35, 3) and out.semantics.shape == (1, 35, 10)
    assert out.coords.shape == (1, 35, 3) and out.distance.shape == (1, 35)
    torch.testing.assert_close(out.normals.norm(dim=-1), torch.ones(1, 35))
    torch.testing.assert_close(out.semantics.sum(-1), torch.ones(1, 35))
    assert float(out.rgb.abs().max()) <= 1.002
    outside = (points.reshape(1, -1, 3).abs() > 3).any(-1)
    assert bool(outside.any()) and bool((out.sigma[outside] == 0).all())
    # VolSDF density: cdf(-d; beta) / alpha with the initial beta = 0.1, alpha = 1.
    inside = ~outside
    torch.testing.assert_close(out.sigma[inside], laplace_cdf(-out.distance[inside], torch.tensor([0.1])))
    plain = field.sample(points)
    assert plain.normals is None and plain.semantics is None
    torch.testing.assert_close(plain.sigma, out.sigma)


def test_latent_forms(generator: TriplaneGenerator) -> None:
    z = torch.randn(2, 512)
    ws = generator.latent_to_ws(z)
    assert ws.shape == (2, 15, 512)
    assert torch.equal(ws[:, 0], ws[:, 14])  # one w repeated per layer
    assert generator.latent_to_ws(ws[:, :1]).shape == (2, 15, 512)
    assert generator.latent_to_ws(ws) is ws
    with pytest.raises(ValueError, match="latent must be"):
        generator.latent_to_ws(torch.zeros(2, 7, 512))


def test_get_average_w_draws_one_randn(generator: TriplaneGenerator) -> None:
    torch.manual_seed(5)
    mean_w = generator.get_average_w(num_samples=64)
    after = torch.get_rng_state()
    torch.manual_seed(5)
    z = torch.randn(64, 512)
    assert torch.equal(after, torch.get_rng_state())
    assert mean_w.shape == (1, 15, 512)
    with torch.no_grad():
        torch.testing.assert_close(mean_w, generator.mapping_network(z).mean(0, keepdim=True))


def test_normals_refused_in_training_mode(field, generator: TriplaneGenerator) -> None:
    generator.train()
    try:
        with pytest.raises(RuntimeError, match="eval mode"):
            field.sample(torch.zeros(1, 4, 3), normals=True)
    finally:
        generator.eval()


@pytest.mark.parametrize(
    ("change", "field_name"),
    [
        ({"use_viewdir": True}, "use_viewdir"),
        ({"use_encoder": True}, "use_encoder"),
        ({"num_classes": 5}, "num_classes"),
        ({"use_sdf": False}, "use_sdf"),
        ({"attention_values": 0}, "attention_values"),
        ({"disable_stylegan_noise": False}, "disable_stylegan_noise"),
    ],
)
def test_unsupported_configs_raise(change: dict, field_name: str) -> None:
    with pytest.raises(ValueError, match=field_name):
        GeneratorConfig(**change).validate()
    if field_name == "use_viewdir":
        with pytest.raises(ValueError, match="not ported"):
            TriplaneGenerator(GeneratorConfig(use_viewdir=True))


class _CachedField:
    """Stands in for the generator in ``render``, returning an already synthesised field (saves a
    StyleGAN pass per render; the synthesis itself draws no random numbers)."""

    def __init__(self, generator: TriplaneGenerator, field) -> None:
        self.scene_range = generator.scene_range
        self.field = field

    def __call__(self, ws: torch.Tensor):
        return self.field


def test_render_with_the_generator_is_deterministic_without_randomize(generator: TriplaneGenerator, field) -> None:
    cam2world = torch.tensor([[[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, -4.5], [0, 0, 0, 1]]])
    config = RenderConfig(depth_samples_per_ray=8)
    cached = _CachedField(generator, field)
    state = torch.get_rng_state()
    with torch.no_grad():
        a = render(cached, None, cam2world, 1.5, torch.tensor([[0.5, 0.5]]), 4, 4, config, randomize=False)
        b = render(cached, None, cam2world, 1.5, torch.tensor([[0.5, 0.5]]), 4, 4, config, randomize=False)
    assert torch.equal(state, torch.get_rng_state())
    assert a.rgb.shape == (1, 4, 4, 3) and a.depth.shape == (1, 4, 4)
    assert torch.equal(a.rgb, b.rgb) and torch.equal(a.depth, b.depth) and torch.equal(a.alpha, b.alpha)
    assert bool((a.alpha >= 0).all()) and bool((a.alpha <= 1).all())


def _load_fork() -> tuple[types.ModuleType, types.ModuleType]:
    sys.path.insert(0, str(FORK))
    try:
        from lib import nerf_utils  # noqa: PLC0415

        from models import generator as fork_generator  # noqa: PLC0415
    finally:
        # Keep the fork's generic package names (lib, models) out of the rest of the session.
        sys.path.remove(str(FORK))
        for name in [m for m in sys.modules if m.split(".")[0] in ("lib", "models")]:
            del sys.modules[name]
    return fork_generator, nerf_utils


@pytest.mark.skipif(
    not (FORK / "models" / "generator.py").exists(), reason="the authors' fork is not extracted at /tmp/nfi"
)
def test_matches_the_fork_bit_for_bit(generator: TriplaneGenerator, field) -> None:
    fork_generator, nerf_utils = _load_fork()
    with torch.device("meta"):  # skip their random init: every tensor is replaced by ours below
        theirs = fork_generator.Generator(512, 3.0, attention_values=10, disable_stylegan_noise=True, use_sdf=True)
    assert [(k, v.shape, v.dtype) for k, v in theirs.state_dict().items()] == [
        (k, v.shape, v.dtype) for k, v in generator.state_dict().items()
    ]
    theirs.load_state_dict(generator.state_dict(), strict=True, assign=True)
    theirs.eval().requires_grad_(False)
    with torch.no_grad():
        ws = generator.latent_to_ws(LATENT)  # the fixture's field was built from the same latent
    points = torch.rand(1, 300, 3, generator=torch.Generator().manual_seed(4)) * 7 - 3.5
    sampler = theirs(None, ws, ["sampler"])["sampler"]
    ref = sampler(points.clone(), ["sigma", "rgb", "normals", "semantics"])
    out = field.sample(points.clone(), normals=True, semantics=True)
    for name in ("sigma", "rgb", "normals", "semantics"):
        assert torch.equal(getattr(out, name), ref[name].reshape(getattr(out, name).shape)), name

    # The ray primitives, jitter included, after the same seed.
    cam2world = torch.tensor([[[0.8, 0.0, -0.6, -2.7], [0.0, -1.0, 0.0, 0.3], [-0.6, 0.0, -0.8, -3.6], [0, 0, 0, 1]]])
    focal, center = torch.tensor([1.5]), torch.tensor([[0.47, 0.53]])
    ref_o, ref_d = nerf_utils.get_ray_bundle(6, 5, focal, cam2world, None, center)
    from supnerf_bench.methods.bootinv import rendering  # noqa: PLC0415

    our_o, our_d = rendering.ray_bundle(6, 5, focal, cam2world, center)
    assert torch.equal(our_o, ref_o) and torch.equal(our_d, ref_d)
    unit = torch.nn.functional.normalize(our_d, dim=-1)
    ref_near, ref_far = nerf_utils.compute_near_far_planes(our_o, unit, 3.0)
    our_near, our_far = rendering.near_far_planes(our_o, unit, 3.0)
    assert torch.equal(our_near, ref_near) and torch.equal(our_far, ref_far)
    torch.manual_seed(9)
    ref_pts, ref_depths = nerf_utils.compute_query_points_from_rays(our_o, unit, our_near, our_far, 8, True)
    ref_pdf = nerf_utils.sample_pdf(ref_depths.flatten(0, 2)[:, 1:], torch.rand(30, 6) + 0.1, 8)
    torch.manual_seed(9)
    our_pts, our_depths = rendering.stratified_depths(our_o, unit, our_near, our_far, 8, True)
    our_pdf = rendering.sample_pdf(our_depths.flatten(0, 2)[:, 1:], torch.rand(30, 6) + 0.1, 8)
    assert torch.equal(our_pts, ref_pts) and torch.equal(our_depths, ref_depths)
    assert torch.equal(our_pdf, ref_pdf)
    assert math.isfinite(float(our_pdf.sum()))


def test_a_smaller_generator_has_the_layout_its_sizes_say():
    """The sizes are configurable for a CPU training (benchmarks/bootinv_gan_attempt.py); the authors' stay
    the default: 15 ws (14 synthesis + the palette's) at 256 x 256, 2 log2(R) - 1 in general."""
    cfg = GeneratorConfig(
        latent_dim=16, w_dim=24, plane_resolution=16, plane_channels=4, channel_base=256, channel_max=32
    )
    gen = TriplaneGenerator(cfg)
    assert gen.num_ws == 2 * 4 - 1
    field = gen(torch.randn(2, 16))
    assert field.planes.shape == (2, 3, 4, 16, 16) and field.palette.shape == (2, 10, 3)
    assert gen.latent_to_ws(torch.randn(2, 16)).shape == (2, 7, 24)
    assert GeneratorConfig().w_dim == 512 and GeneratorConfig().plane_resolution == 256
