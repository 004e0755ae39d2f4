#!/usr/bin/env python3
"""Parity of BootInv's generator and renderer (``supnerf_bench.methods.bootinv``) with the authors' code.

    .venv/bin/python benchmarks/bootinv_parity_generator.py --fork /tmp/nfi [--seed 0] [--quick]

``--fork`` is the directory of the SUP-NeRF authors' nerf-from-image fork (holding ``models/``,
``lib/`` and ``eval_nusc_persp.py``). Their ``models.generator``, ``lib.nerf_utils`` and
``lib.pose_utils`` are imported from there (the path is put on ``sys.path`` by this script only);
their ``render`` lives in ``eval_nusc_persp.py``, whose module imports the whole evaluation stack
(datasets, cv2, tensorboard, ...), so that one function is taken from the file's syntax tree and
executed with the globals it reads (``args``, ``dataset_config`` set to the perspective
evaluation's values: use_sdf, attention_values 10, fine sampling, scene_range 3.0, white
background, flipped camera).

Both models are built at that configuration (latent_dim 512, attention_values 10, use_sdf, no view
direction, no encoder, StyleGAN noise disabled, unconditional) and get the *same* state dict with
``strict=True``. Stand-in weights: ``torch.manual_seed(seed)``, our ``TriplaneGenerator()`` is
constructed, and its state dict is edited so that the scene holds a visible object (the default
initialisation gives a degenerate SDF: every decoded distance is positive, 0.2 .. 1.1, so the
render is a faint fog with alpha <= 0.16):

* channel 0 of each of the three planes is made a smooth central bump: the 4x4 constant's channel 0
  is a 2x2 block of ones, ``b4.conv1`` passes that channel through (centre tap 1, style 1), the 4x4
  ``torgb`` copies it to plane channels 0 / 32 / 64 and every ``torgb`` row of those channels is
  zeroed, so the bump is only upsampled (to 1 at the centre, 0 at the edges);
* the decoder's signed distance becomes ``0.85 - f0`` (``f0`` = the three planes' mean channel 0,
  through one softplus unit held in its linear range), i.e. a rounded blob of radius ~1 scene unit;
* the colour logits are scaled by 6 (visible texture from the random channels), and the VolSDF
  parameters are set to ``alpha = beta = 0.02`` (sharp, opaque surface).

Everything else stays at its random initialisation. The renders then have alpha from ~0 to 1.

Checks (one line each: name, shape, max abs diff, max rel diff = max|a - b| / max|b|, tolerance,
PASS/FAIL): the state dict's keys, shapes and dtypes; ``get_average_w`` after the same seed and the
mapping network for a fixed z; the palette and the triplanes for fixed ws; the sampler's sigma,
rgb, normals and semantics at fixed points (a few outside the box); full renders at 32x32
(``randomize=True`` with normals and semantics, and ``randomize=False`` with coordinates) and at
128x128 (the fork's resolution, ``randomize=True``), each after the same ``torch.manual_seed`` and
with the default generator's state compared afterwards (same random draws); and the gradients of
a fixed random projection of rgb, alpha and depth w.r.t. ws and cam2world at 32x32 (also with
``detach_camera``) and 128x128. The camera is placed by the fork's ``pose_utils.pose_to_matrix``
(``camera_flipped=True``) about 4.5 scene units from the object, the focal is 1.5 and the centre
comes from a K normalised by the crop size as the fork's datasets do (about 0.5).

Tolerances: both sides run the same ATen kernels in the same order in float32 on the same build, so
the expected difference is exactly 0; the bound allows a few float32 ulps of the array's scale in
case a kernel picks a different reduction split (``1e-6 * max(1, max|ref|)``; gradients, whose
sums run over ~10^5 samples and the whole synthesis network, ``1e-5 * max|ref|``). Exits 1 when any
check fails. ``--quick`` skips the 128x128 gradient (the slowest part, ~50 s of the ~2 min).
"""

from __future__ import annotations

import argparse
import ast
import math
import sys
import time
import types
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

from supnerf_bench.methods.bootinv import rendering
from supnerf_bench.methods.bootinv.generator import GeneratorConfig, TriplaneGenerator, standin_state_dict

# Same kernels, same order: only ulps could differ (see the module docstring).
VALUE_RTOL = 1e-6
GRAD_RTOL = 1e-5


@dataclass
class Check:
    name: str
    shape: str
    max_abs: float
    max_rel: float
    tol: float
    ok: bool


def compare(name: str, ours: torch.Tensor | None, ref: torch.Tensor | None, rtol: float = VALUE_RTOL) -> Check:
    """Scale-relative bound: ``max|ours - ref| <= rtol * max(1, max|ref|)`` (``max(|ref|)`` for gradients)."""
    if ours is None or ref is None:
        return Check(name, "missing", math.nan, math.nan, math.nan, False)
    ours = ours.detach().double()
    ref = ref.detach().double()
    if ours.shape != ref.shape:
        return Check(name, f"{tuple(ours.shape)} vs {tuple(ref.shape)}", math.nan, math.nan, math.nan, False)
    scale = ref.abs().max().item() if ref.numel() else 0.0
    max_abs = (ours - ref).abs().max().item() if ref.numel() else 0.0
    floor = 1.0 if rtol == VALUE_RTOL else 0.0
    tol = rtol * max(floor, scale)
    finite = bool(torch.isfinite(ours).all()) and bool(torch.isfinite(ref).all())
    return Check(
        name, str(tuple(ref.shape)), max_abs, max_abs / scale if scale else 0.0, tol, finite and max_abs <= tol
    )


def load_fork(fork: Path) -> tuple[types.ModuleType, types.ModuleType, types.ModuleType, object]:
    """The fork's generator, nerf_utils and pose_utils modules, and its ``render`` function."""
    sys.path.insert(0, str(fork))
    from lib import nerf_utils, pose_utils  # noqa: PLC0415  (from the fork, on purpose)

    from models import generator  # noqa: PLC0415

    eval_file = fork / "eval_nusc_persp.py"
    tree = ast.parse(eval_file.read_text())
    render_defs = [node for node in tree.body if isinstance(node, ast.FunctionDef) and node.name == "render"]
    if len(render_defs) != 1:
        raise SystemExit(f"{eval_file}: expected one top-level render(), found {len(render_defs)}")
    namespace = {
        "torch": torch,
        "F": F,
        "nerf_utils": nerf_utils,
        "pose_utils": pose_utils,
        "args": types.SimpleNamespace(use_viewdir=False, use_sdf=True, attention_values=10, fine_sampling=True),
        "dataset_config": {"scene_range": 3.0, "camera_flipped": True, "white_background": True},
    }
    exec(compile(ast.Module(body=render_defs, type_ignores=[]), str(eval_file), "exec"), namespace)
    return generator, nerf_utils, pose_utils, namespace["render"]


@dataclass
class Pair:
    """Both generators and the fork's ``render`` at one scene: latents ``ws``, a camera, and the seed."""

    ours: TriplaneGenerator
    theirs: torch.nn.Module
    fork_render: Callable[..., tuple]
    ws: torch.Tensor
    cam2world: torch.Tensor
    focal: torch.Tensor
    center: torch.Tensor
    seed: int


def build_generators(fork_generator: types.ModuleType, seed: int) -> tuple[TriplaneGenerator, torch.nn.Module, Check]:
    """Ours and the fork's generator with the same stand-in state dict (eval mode, frozen), and the layout check."""
    state = standin_state_dict(seed)
    ours = TriplaneGenerator(GeneratorConfig())
    theirs = fork_generator.Generator(
        512,
        3.0,
        attention_values=10,
        use_viewdir=False,
        use_encoder=False,
        disable_stylegan_noise=True,
        use_sdf=True,
        num_classes=None,
    )
    their_layout = [(k, tuple(v.shape), v.dtype) for k, v in theirs.state_dict().items()]
    our_layout = [(k, tuple(v.shape), v.dtype) for k, v in ours.state_dict().items()]
    layout_ok = their_layout == our_layout
    layout = Check(
        "state_dict layout", f"{len(our_layout)} entries", 0.0 if layout_ok else math.nan, 0.0, 0.0, layout_ok
    )
    ours.load_state_dict(state, strict=True)
    theirs.load_state_dict(state, strict=True)
    for model in (ours, theirs):
        model.eval()
        model.requires_grad_(False)  # as the fork's model_ema; inputs get the gradients
    return ours, theirs, layout


def mapping_checks(
    ours: TriplaneGenerator, theirs: torch.nn.Module, seed: int, fixed: torch.Generator
) -> tuple[list[Check], torch.Tensor]:
    """``get_average_w`` after the same seed and the mapping of a fixed z; also our average w."""
    checks: list[Check] = []
    torch.manual_seed(seed + 1)
    their_avg = theirs.mapping_network.get_average_w()
    torch.manual_seed(seed + 1)
    our_avg = ours.get_average_w()
    checks.append(compare("get_average_w", our_avg, their_avg))
    z = torch.randn(4, 512, generator=fixed)
    checks.append(compare("mapping(z)", ours.mapping_network(z), theirs.mapping_network(z)))
    return checks, our_avg


def field_checks(
    ours: TriplaneGenerator, theirs: torch.nn.Module, ws: torch.Tensor, fixed: torch.Generator
) -> list[Check]:
    """The triplanes and palette for fixed per-layer ws, and the sampler at fixed points (some outside the box)."""
    checks: list[Check] = []
    with torch.no_grad():
        their_planes = theirs.synthesis_network(ws[:, :14])
        our_field = ours(ws)
        checks.append(compare("triplanes", our_field.planes, their_planes.view(1, 3, 32, 256, 256)))
        checks.append(compare("palette", our_field.palette, theirs.texture_mapper(ws[:, 14])))

    points = (torch.rand(1, 4096, 3, generator=fixed) * 2 - 1) * 3.3
    their_sampler = theirs(None, ws, ["sampler"])["sampler"]
    their_samples = their_sampler(points.clone(), ["sigma", "rgb", "normals", "semantics"])
    our_samples = our_field.sample(points.clone(), normals=True, semantics=True)
    for name in ("sigma", "rgb", "normals", "semantics"):
        ref = their_samples[name].reshape(getattr(our_samples, name).shape)
        checks.append(compare(f"sampler.{name}", getattr(our_samples, name), ref))
    with torch.no_grad():
        plain = our_field.sample(points.clone())  # the differentiable path
        their_plain = their_sampler(points.clone(), ["sigma", "rgb"])
        checks.append(compare("sampler.sigma (no normals)", plain.sigma, their_plain["sigma"]))
    return checks


def fork_camera(pose_utils: types.ModuleType) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(cam2world, focal, center)`` as the fork makes them: flipped camera, K normalised by the crop."""
    focal_px, crop_side = 192.0, 128.0
    principal = torch.tensor([64.0 - 3.84, 64.0 + 3.84])  # px, in a crop centred at (64, 64)
    center = ((principal - crop_side / 2) / crop_side + 0.5).unsqueeze(0)  # K[:2, 2] / S + 0.5
    focal_norm = torch.tensor([focal_px / crop_side])
    quat = F.normalize(torch.tensor([[0.9, 0.2, -0.3, 0.1]]), dim=-1)
    cam2world, focal = pose_utils.pose_to_matrix(
        torch.log(2 * focal_norm - 1),
        torch.tensor([[0.05, -0.03]]),
        torch.tensor([3.0 / 4.5]),
        quat,
        camera_flipped=True,
    )
    return cam2world, focal, center


def render_pair(
    pair: Pair, res: int, randomize: bool, normals: bool, semantics: bool, coords: bool, label: str
) -> list[Check]:
    """Both renders at ``res`` after the same seed: the outputs, the RNG state afterwards, and the alpha's range."""
    checks: list[Check] = []
    torch.manual_seed(pair.seed + 3)
    ref = pair.fork_render(
        pair.theirs,
        res,
        res,
        pair.cam2world,
        pair.focal,
        pair.center,
        None,
        pair.ws,
        64,
        randomize=randomize,
        compute_normals=normals,
        compute_semantics=semantics,
        compute_coords=coords,
    )
    their_rng = torch.get_rng_state()
    torch.manual_seed(pair.seed + 3)
    out = rendering.render(
        pair.ours,
        pair.ws,
        pair.cam2world,
        pair.focal,
        pair.center,
        res,
        res,
        randomize=randomize,
        compute_normals=normals,
        compute_semantics=semantics,
        compute_coords=coords,
    )
    same_rng = bool(torch.equal(their_rng, torch.get_rng_state()))
    checks.append(Check(f"{label}.rng_state_after", "", 0.0 if same_rng else math.nan, 0.0, 0.0, same_rng))
    checks.append(compare(f"{label}.rgb", out.rgb, ref[0]))
    checks.append(compare(f"{label}.depth", out.depth, ref[1]))
    checks.append(compare(f"{label}.alpha", out.alpha, ref[2]))
    if normals:
        checks.append(compare(f"{label}.normals", out.normals, ref[3]))
    if coords:  # the fork returns the coordinate map in the semantics slot
        checks.append(compare(f"{label}.coords", out.coords, ref[4]))
    elif semantics:
        checks.append(compare(f"{label}.semantics", out.semantics, ref[4]))
    lo, hi = out.alpha.min().item(), out.alpha.max().item()
    visible = lo < 0.05 and hi > 0.95
    print(
        f"  {label}: alpha in [{lo:.3g}, {hi:.3g}], {100 * (out.alpha > 0.5).float().mean().item():.0f}% of pixels "
        f"> 0.5 -> {'non-degenerate' if visible else 'DEGENERATE'}"
    )
    checks.append(Check(f"{label}.alpha_non_degenerate", f"[{lo:.3g}, {hi:.3g}]", 0.0, 0.0, 0.0, visible))
    return checks


def gradient_pair(pair: Pair, res: int, detach_camera: bool, label: str) -> list[Check]:
    """The gradients of a fixed random projection of rgb, alpha and depth w.r.t. ws and cam2world, both sides."""
    weights = torch.Generator().manual_seed(pair.seed + 4)
    proj_rgb = torch.randn(1, res, res, 3, generator=weights)
    proj_alpha = torch.randn(1, res, res, generator=weights)
    proj_depth = torch.randn(1, res, res, generator=weights)

    def objective(rgb: torch.Tensor, depth: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
        return (rgb * proj_rgb).sum() + (alpha * proj_alpha).sum() + 0.1 * (depth * proj_depth).sum()

    grads = []
    for side in ("theirs", "ours"):
        ws_leaf = pair.ws.clone().requires_grad_()
        cam_leaf = pair.cam2world.clone().requires_grad_()
        torch.manual_seed(pair.seed + 5)
        if side == "theirs":
            out = pair.fork_render(
                pair.theirs,
                res,
                res,
                cam_leaf,
                pair.focal,
                pair.center,
                None,
                ws_leaf,
                64,
                force_no_cam_grad=detach_camera,
            )
            rgb, depth, alpha = out[0], out[1], out[2]
        else:
            out = rendering.render(
                pair.ours, ws_leaf, cam_leaf, pair.focal, pair.center, res, res, detach_camera=detach_camera
            )
            rgb, depth, alpha = out.rgb, out.depth, out.alpha
        loss = objective(rgb, depth, alpha)
        loss.backward()
        grads.append((loss.detach(), ws_leaf.grad, cam_leaf.grad))
    (ref_loss, ref_ws, ref_cam), (our_loss, our_ws, our_cam) = grads
    return [
        compare(f"{label}.objective", our_loss, ref_loss),
        compare(f"{label}.d/dws", our_ws, ref_ws, rtol=GRAD_RTOL),
        compare(f"{label}.d/dcam2world", our_cam, ref_cam, rtol=GRAD_RTOL),
    ]


def report(checks: list[Check], started: float) -> int:
    """Print the table of checks and the verdict; 1 if any check failed."""
    print(f"\n{'array':34s} {'shape':22s} {'max abs':>10s} {'max rel':>10s} {'tol':>10s}  result")
    for check in checks:
        print(
            f"{check.name:34s} {check.shape:22s} {check.max_abs:10.3g} {check.max_rel:10.3g} {check.tol:10.3g}  "
            f"{'PASS' if check.ok else 'FAIL'}"
        )
    failed = [check.name for check in checks if not check.ok]
    print(f"\nparity: {len(checks) - len(failed)} of {len(checks)} checks pass ({time.time() - started:.0f} s)")
    if failed:
        print("FAILED: " + ", ".join(failed))
        return 1
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fork", type=Path, required=True, help="directory with the authors' models/ and lib/")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="skip the 128x128 gradient")
    args = parser.parse_args()
    started = time.time()

    fork_generator, _, pose_utils, fork_render = load_fork(args.fork.resolve())
    ours, theirs, layout = build_generators(fork_generator, args.seed)
    checks: list[Check] = [layout]

    fixed = torch.Generator().manual_seed(args.seed + 2)
    mapping, our_avg = mapping_checks(ours, theirs, args.seed, fixed)
    checks += mapping
    ws = (our_avg + 0.3 * torch.randn(1, 15, 512, generator=fixed)).contiguous()
    checks += field_checks(ours, theirs, ws, fixed)

    cam2world, focal, center = fork_camera(pose_utils)
    pair = Pair(ours, theirs, fork_render, ws, cam2world, focal, center, args.seed)
    checks += render_pair(pair, 32, True, True, True, False, "render32")
    checks += render_pair(pair, 32, False, False, False, True, "render32_fixed")
    checks += render_pair(pair, 128, True, True, True, False, "render128")
    checks += gradient_pair(pair, 32, False, "grad32")
    checks += gradient_pair(pair, 32, True, "grad32_detach_camera")
    if not args.quick:
        checks += gradient_pair(pair, 128, False, "grad128")
    return report(checks, started)


if __name__ == "__main__":
    sys.exit(main())
