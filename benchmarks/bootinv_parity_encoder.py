#!/usr/bin/env python3
"""Parity of BootInv's encoder, PnP and VGG LPIPS (supnerf_bench.methods.bootinv) with the authors' code.

    python benchmarks/bootinv_parity_encoder.py --fork /tmp/nfi --seed 0 [--fork-deps /work/forkdeps] [--threads 1]

``--fork``: the SUP-NeRF fork of nerf-from-image (its ``models/``, ``lib/`` and
``eval_nusc_persp.py`` are imported or read from there; nothing of it is copied). ``--fork-deps``:
a folder holding the ``lpips`` package (and ``skimage``, which the fork's ``lib/metrics.py``
imports), for the LPIPS rows.

Weights are deterministic stand-ins, the same state dict loaded with ``strict=True`` into both
implementations: the encoder's is PyTorch's default initialisation under ``torch.manual_seed(seed)``
with its last layer rescaled so that the coordinates spread over about +-1 and 40 % of the
pixels have a mask probability above the PnP's 0.9 threshold (so that the PnP rows see a real
foreground); the LPIPS ones are :func:`supnerf_bench.methods.bootinv.lpips.write_standin_lpips_weights`.
No weights are fetched: the ``lpips`` package is made to build its VGG16 without torchvision's
ImageNet weights, and every download function of torch.hub is replaced by one that fails.

The input is a 128x128 crop of a synthetic car-like image (white background, a body, a cabin with
windows, two wheels) and its mask, composited as the fork's nuScenes loader does.

Rows (``max rel`` = ``max|ours - theirs| / max|theirs|``; each row says whether its tolerance bounds
``max abs`` or ``max rel``):

* encoder input, coordinates, mask probabilities and logits, ws, rescaled coordinates;
* PnP (a): coordinates of a box ray-cast from a known pose through a known normalised K: ours vs
  the authors' ``compute_pose_pnp_new`` / ``estimate_poses_batch_new``, and each vs the known pose;
* PnP (b): the stand-in encoder's own output through each side's wrapper, and both solvers on the
  same coordinates;
* LPIPS distance (``[-1, 1]`` and ``normalize=True`` inputs) and its gradient with respect to the first image.

Prints the table, a few measurements (encoder time at 128x128, parameter count, SQPnP time, the
half-pixel grid effect), and exits 1 if a row fails.
"""

from __future__ import annotations

import argparse
import ast
import functools
import math
import sys
import tempfile
import time
import types
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from supnerf_bench.methods.bootinv.encoder import (
    NocsEncoder,
    encoder_input_from_crop,
    rescale_coordinates,
    standin_state_dict,
    strip_data_parallel_prefix,
)
from supnerf_bench.methods.bootinv.lpips import load_vgg_lpips, write_standin_lpips_weights
from supnerf_bench.methods.bootinv.pnp import (
    FLIP_YZ,
    PnPConfig,
    box_coordinate_map,
    pixel_grid,
    pose_from_coordinates,
    solve_pnp,
)

SIZE = 128
# A nuScenes-like camera (focal 1266 px) seen through a 180-pixel square crop, normalised as the fork's
# loader normalises K: principal point relative to the crop centre, everything divided by the crop size.
CROP_PIXELS = 180.0
K_NORMALISED = np.array(
    [
        [1266.4 / CROP_PIXELS, 0.0, (816.3 - 700.0) / CROP_PIXELS],
        [0.0, 1266.4 / CROP_PIXELS, (491.5 - 520.0) / CROP_PIXELS],
        [0, 0, 1],
    ],
    dtype=np.float32,
)
BOX_HALF_EXTENT = np.array([0.9, 0.38, 0.33])  # a car in the nuScenes scene's units (range 3.0)


@dataclass
class Row:
    name: str
    shape: str
    max_abs: float
    max_rel: float
    tolerance: str
    passed: bool


ROWS: list[Row] = []
NOTES: list[str] = []


def _arrays(value: torch.Tensor | np.ndarray | float) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().double().numpy()
    return np.asarray(value, dtype=np.float64)


def compare(name: str, ours, theirs, tol: float, kind: str = "rel") -> None:
    """One row: ``kind`` "rel" bounds ``max|ours - theirs| / max|theirs|``, "abs" bounds ``max|ours - theirs|``."""
    a, b = _arrays(ours), _arrays(theirs)
    if a.shape != b.shape:
        ROWS.append(Row(name, f"{a.shape} vs {b.shape}", math.nan, math.nan, f"{kind} {tol:.0e}", False))
        return
    both_nan = np.isnan(a) & np.isnan(b)
    diff = np.where(both_nan, 0.0, np.abs(a - b))
    max_abs = float(np.nanmax(diff)) if diff.size else 0.0
    if np.isnan(diff).any():
        max_abs = math.inf
    scale = float(np.nanmax(np.abs(b))) if b.size else 0.0
    max_rel = max_abs / scale if scale > 0 else (0.0 if max_abs == 0 else math.inf)
    passed = (max_rel if kind == "rel" else max_abs) <= tol
    ROWS.append(Row(name, "x".join(map(str, a.shape)) or "scalar", max_abs, max_rel, f"{kind} {tol:.0e}", passed))


def check(name: str, passed: bool, detail: str = "") -> None:
    ROWS.append(Row(name, detail, math.nan, math.nan, "exact", bool(passed)))


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1.0, 1.0)))


# --- the fork ---------------------------------------------------------------------------------


def fork_constants(fork: Path) -> dict[str, float]:
    """The evaluation's constants, read from ``eval_nusc_persp.py`` (not restated here)."""
    tree = ast.parse((fork / "eval_nusc_persp.py").read_text())
    found: dict[str, float] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            name = node.targets[0].id
            if name == "p3d_scene_range" and isinstance(node.value, ast.Constant):
                found["trained_scene_range"] = float(node.value.value)
            if name == "dataset_config" and isinstance(node.value, ast.Dict):
                for key, value in zip(node.value.keys, node.value.values):
                    if isinstance(key, ast.Constant) and key.value == "scene_range":
                        found["scene_range"] = float(value.value)
        if isinstance(node, ast.AugAssign) and getattr(node.target, "id", "") == "coord_regressor_img":
            if isinstance(node.value, ast.BinOp) and isinstance(node.value.right, ast.Constant):
                found["background_shift"] = float(node.value.right.value)
    missing = {"trained_scene_range", "scene_range", "background_shift"} - set(found)
    if missing:
        raise SystemExit(f"{fork}/eval_nusc_persp.py: could not find {sorted(missing)}")
    return found


def fork_function(fork: Path, name: str, namespace: dict) -> object:
    """A top-level function of ``eval_nusc_persp.py``, compiled alone (importing the script would need its
    whole environment: nuScenes, tensorboard, ...)."""
    path = fork / "eval_nusc_persp.py"
    tree = ast.parse(path.read_text())
    node = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == name)
    module = ast.Module(body=[node], type_ignores=[])
    exec(compile(module, str(path), "exec"), namespace)
    return namespace[name]


def block_downloads() -> None:
    def refuse(*args, **kwargs):
        raise RuntimeError("parity harness: a weights download was attempted")

    torch.hub.load_state_dict_from_url = refuse
    torch.hub.download_url_to_file = refuse


# --- inputs -----------------------------------------------------------------------------------


def car_crop(size: int = SIZE) -> tuple[torch.Tensor, torch.Tensor]:
    """``crop [1, size, size, 3]`` in ``[-1, 1]`` on white, ``mask [1, size, size]`` in {0, 1}: a side view of a car."""
    v, u = np.mgrid[0:size, 0:size].astype(np.float64) / size
    body = (u > 0.1) & (u < 0.9) & (v > 0.45) & (v < 0.74)
    cabin = (v > 0.28) & (v <= 0.45) & (u > 0.28 + (0.45 - v) * 0.6) & (u < 0.76 - (0.45 - v) * 0.4)
    wheels = [(np.hypot(u - cu, v - 0.74) < 0.1) for cu in (0.28, 0.72)]
    window = (
        cabin & (v > 0.31) & (np.abs(u - 0.52) > 0.015) & (u > 0.3 + (0.45 - v) * 0.6) & (u < 0.74 - (0.45 - v) * 0.4)
    )
    rgb = np.ones((size, size, 3))
    rgb[body | cabin] = np.stack([0.75 - 0.3 * v, 0.12 + 0.2 * u, 0.15 + 0.1 * v], -1)[body | cabin]
    rgb[window] = [0.25, 0.32, 0.4]
    for wheel in wheels:
        rgb[wheel] = [0.06, 0.06, 0.07]
    mask = (body | cabin | wheels[0] | wheels[1]).astype(np.float64)
    rgb = rgb * mask[..., None] + (1 - mask[..., None])  # composited on white, as the fork's loader does
    crop = torch.from_numpy(rgb * 2 - 1).float()[None]
    return crop, torch.from_numpy(mask).float()[None]


def standin_encoder(seed: int, image: torch.Tensor) -> NocsEncoder:
    """The package's stand-in weights, calibrated on this script's crop (see the module docstring)."""
    encoder = NocsEncoder().eval()
    encoder.load_state_dict(standin_state_dict(seed, image), strict=True)
    return encoder


def known_pose() -> np.ndarray:
    """OpenCV world-to-camera of the box: yawed, pitched slightly down, centred in the crop at depth 12."""
    rotation = cv2.Rodrigues(np.array([0.18, 0.0, 0.0]))[0] @ cv2.Rodrigues(np.array([0.0, 0.7, 0.0]))[0]
    depth = 12.0
    K = K_NORMALISED.astype(np.float64)
    centre = np.array([-K[0, 2] * depth / K[0, 0], -K[1, 2] * depth / K[1, 1], depth])
    world2cam = np.eye(4)
    world2cam[:3, :3] = rotation
    world2cam[:3, 3] = centre
    return world2cam


# --- the checks -------------------------------------------------------------------------------


def encoder_rows(fork: Path, seed: int, constants: dict[str, float]) -> dict:
    from models import encoder as authors_encoder

    crop, mask = car_crop()
    ours_input = encoder_input_from_crop(crop, mask, shift=constants["background_shift"])
    # The fork's step, restated from its description: channels first, then the background shift.
    reference_input = crop.permute(0, 3, 1, 2).clone()
    reference_input += (mask.unsqueeze(1) - 1) * constants["background_shift"]
    compare("encoder input", ours_input, reference_input, 0.0, "abs")

    ours = standin_encoder(seed, ours_input)
    theirs = authors_encoder.BootstrapEncoder(512, True, True, False, pretrained=False).eval()
    state = ours.state_dict()
    their_state = theirs.state_dict()
    same_layout = list(state) == list(their_state) and all(
        state[k].shape == their_state[k].shape and state[k].dtype == their_state[k].dtype for k in state
    )
    check("state_dict keys/shapes/dtypes", same_layout, f"{len(state)} entries")
    # As the fork's checkpoint holds it: an nn.DataParallel state dict, loaded strictly after stripping.
    as_saved = {f"module.{key}": value for key, value in state.items()}
    theirs.load_state_dict(strip_data_parallel_prefix(as_saved), strict=True)

    their_maps: list[torch.Tensor] = []
    theirs.post.register_forward_hook(lambda module, args, output: their_maps.append(output))
    with torch.no_grad():
        start = time.perf_counter()
        out = ours(ours_input)
        seconds = time.perf_counter() - start
        coords, probabilities, w = theirs(reference_input)
    ws = torch.zeros(1, 15, 512)
    ws.data[:] = w  # how the evaluation puts the regressed latent into its style vectors
    NOTES.append(f"encoder forward, 1x3x{SIZE}x{SIZE}, this CPU, {torch.get_num_threads()} thread(s): {seconds:.2f} s")
    NOTES.append(f"encoder parameters: {sum(p.numel() for p in ours.parameters()):,}")
    NOTES.append(f"stand-in mask: {int((out.mask > 0.9).sum())} of {SIZE * SIZE} pixels above 0.9")

    # Tolerances: the same float32 operations in the same order on the same CPU: bit-identical is
    # expected; 1e-5 of the tensor's scale leaves room only for a different kernel choice (oneDNN
    # picks convolution algorithms by shape and thread count), far below any effect on the PnP.
    compare("encoder coords", out.coords, coords, 1e-5)
    compare("encoder mask probabilities", out.mask, probabilities, 1e-5)
    compare("encoder mask logits", out.mask_logits, their_maps[0][:, 3], 1e-5)
    compare("encoder ws", out.ws, ws, 1e-5)
    ours_scene = rescale_coordinates(out.coords, constants["scene_range"], constants["trained_scene_range"])
    their_scene = coords.clone()
    their_scene *= constants["scene_range"] / constants["trained_scene_range"]
    compare("coords rescaled 3.0/1.4", ours_scene, their_scene, 1e-5)
    return {"ours": (ours_scene, out.mask), "theirs": (their_scene, probabilities)}


def _pnp_known_pose(pose_estimation: types.ModuleType, estimate: Callable, K: torch.Tensor) -> None:
    """PnP (a): coordinates of a box ray-cast from a known pose, ours vs the authors' and each vs the truth."""
    # The coordinates are float32 like the encoder's, made with K's float32 values.
    truth_cv = known_pose()
    coords64, hit = box_coordinate_map(BOX_HALF_EXTENT, truth_cv, K_NORMALISED.astype(np.float64), SIZE, SIZE)
    coords = torch.from_numpy(coords64).float()[None]
    mask = torch.from_numpy(hit.astype(np.float32))[None]
    NOTES.append(f"PnP (a): the box covers {int(hit.sum())} pixels")
    ours = pose_from_coordinates(coords, mask, K)
    their_w2c, their_errors = pose_estimation.compute_pose_pnp_new(coords.numpy(), (mask > 0.9).numpy(), K)
    their_c2w, _ = estimate(coords, mask, K)
    # The same float64 arrays through the same OpenCV calls: equal to the last bit.
    compare("PnP (a) world2cam vs authors", ours.world2cam, their_w2c, 0.0, "abs")
    compare("PnP (a) errors vs authors", ours.errors, their_errors, 0.0, "abs")
    compare("PnP (a) cam2world vs authors' wrapper", ours.cam2world(), their_c2w, 1e-6)
    truth = FLIP_YZ @ truth_cv
    # Against the known pose: the coordinates' float32 rounding (6e-8 relative, on values up to ~1)
    # and K's are the only errors; the solve amplifies them by the conditioning of a 12-unit-deep
    # box, ~1e-6 at most: 1e-5 bounds it with room.
    for label, w2c in (("ours", ours.world2cam[0]), ("authors", their_w2c[0])):
        angle = rotation_angle(w2c[:3, :3], truth[:3, :3])
        ROWS.append(
            Row(f"PnP (a) {label} vs truth: rotation (rad)", "3x3", angle, math.nan, "abs 1e-05", angle <= 1e-5)
        )
        compare(f"PnP (a) {label} vs truth: translation", w2c[:3, 3], truth[:3, 3], 1e-5)
    _half_pixel_note(truth_cv, truth)


def _half_pixel_note(truth_cv: np.ndarray, truth: np.ndarray) -> None:
    """The half-pixel quirk of the grid, measured: coordinates sampled at pixel centres, solved on the authors' grid."""
    centred64, centred_hit = box_coordinate_map(
        BOX_HALF_EXTENT, truth_cv, K_NORMALISED.astype(np.float64), SIZE, SIZE, pixel_offset=0.5
    )
    on_authors_grid = solve_pnp(centred64[None], centred_hit[None], K_NORMALISED)
    shift = on_authors_grid.world2cam[0, :3, 3] - truth[:3, 3]
    NOTES.append(
        "half-pixel grid (pixel-centre coordinates solved on the authors' grid): translation off by "
        f"{np.array2string(shift, precision=4)} ({np.linalg.norm(shift) / np.linalg.norm(truth[:3, 3]):.2e} of its "
        f"length; expected 0.5/{SIZE} * depth / focal = {0.5 / SIZE * 12.0 / K_NORMALISED[0, 0]:.4f} sideways)"
    )


def _pnp_encoder_output(pose_estimation: types.ModuleType, estimate: Callable, K: torch.Tensor, encoded: dict) -> None:
    """PnP (b): the stand-in encoder's output, each side through its own wrapper, and both solvers on the same
    coordinates."""
    ours_coords, ours_mask = encoded["ours"]
    their_coords, their_mask = encoded["theirs"]
    start = time.perf_counter()
    ours_b = pose_from_coordinates(ours_coords, ours_mask, K)
    ours_seconds = time.perf_counter() - start
    their_c2w_b, _ = estimate(their_coords, their_mask, K)
    check("PnP (b) same skip decision", (ours_b is None) == (their_c2w_b is None), f"skipped: {ours_b is None}")
    if ours_b is not None and their_c2w_b is not None:
        their_w2c_b, their_errors_b = pose_estimation.compute_pose_pnp_new(
            their_coords.numpy(), (their_mask > 0.9).numpy(), K
        )
        # Bit-identical encoder outputs make bit-identical PnP inputs; were the encoder off by its
        # 1e-5 tolerance, an ill-conditioned solve on random coordinates could move by more, which is
        # why the next two rows also give both solvers the same coordinates.
        compare("PnP (b) world2cam vs authors", ours_b.world2cam, their_w2c_b, 1e-9, "abs")
        compare("PnP (b) errors vs authors", ours_b.errors, their_errors_b, 1e-9, "abs")
        compare("PnP (b) cam2world vs authors' wrapper", ours_b.cam2world(), their_c2w_b, 1e-6)
        same_w2c, same_errors = pose_estimation.compute_pose_pnp_new(ours_coords.numpy(), (ours_mask > 0.9).numpy(), K)
        compare("PnP (b) same coords: world2cam", ours_b.world2cam, same_w2c, 0.0, "abs")
        compare("PnP (b) same coords: errors", ours_b.errors, same_errors, 0.0, "abs")
        NOTES.append(
            f"PnP (b): reprojection error {ours_b.errors[0]:.4f} crop widths, failed={bool(ours_b.failed[0])}, "
            f"solve {ours_seconds * 1e3:.1f} ms"
        )


def _sqpnp_retry_note(encoded: dict) -> None:
    """The authors' 5000 SQPnP retries when no candidate is in front: the time of one solve, times 5000."""
    ours_coords, ours_mask = encoded["ours"]
    points = ours_coords[0].reshape(-1, 3).double().numpy()[(ours_mask[0] > 0.9).flatten().numpy()]
    grid = pixel_grid(SIZE, SIZE)[(ours_mask[0] > 0.9).flatten().numpy()]
    start = time.perf_counter()
    for _ in range(20):
        cv2.solvePnPGeneric(points, grid, K_NORMALISED.astype(np.float64), None, flags=cv2.SOLVEPNP_SQPNP)
    one = (time.perf_counter() - start) / 20
    NOTES.append(
        f"SQPnP on {len(points)} points: {one * 1e3:.2f} ms, so the authors' 5000 retries cost {one * 5000:.1f} s "
        f"per crop with no candidate in front (the solve is deterministic: PnPConfig's default, "
        f"sqpnp_attempts={PnPConfig().sqpnp_attempts}, gives the same pose)"
    )


def pnp_rows(fork: Path, encoded: dict) -> None:
    """The PnP rows: (a) a known pose, (b) the stand-in encoder's output; and the notes on the grid and retries."""
    from lib import pose_estimation, pose_utils

    estimate = fork_function(
        fork, "estimate_poses_batch_new", {"pose_estimation": pose_estimation, "pose_utils": pose_utils, "torch": torch}
    )
    K = torch.from_numpy(K_NORMALISED)[None]
    _pnp_known_pose(pose_estimation, estimate, K)
    _pnp_encoder_output(pose_estimation, estimate, K, encoded)
    _sqpnp_retry_note(encoded)


def lpips_rows(seed: int) -> None:
    try:
        import lpips
        from lib import metrics
    except ImportError as exc:
        check("LPIPS: authors' module importable", False, f"{exc}; pass --fork-deps (lpips, skimage)")
        return
    block_downloads()
    # The authors' LPIPSLoss builds lpips.LPIPS(net='vgg'), which would fetch torchvision's VGG16:
    # building it with a random trunk instead, which the stand-in weights then replace.
    metrics.lpips.LPIPS = functools.partial(lpips.LPIPS, pnet_rand=True, verbose=False)
    theirs = metrics.LPIPSLoss()
    with tempfile.TemporaryDirectory() as folder:
        files = write_standin_lpips_weights(folder, seed)
        ours = load_vgg_lpips(files.vgg16_path, files.lin_path)
        vgg = torch.load(files.vgg16_path, weights_only=True)
        lin = torch.load(files.lin_path, weights_only=True)
    state = theirs.lpips.state_dict()
    slices = [range(0, 4), range(4, 9), range(9, 16), range(16, 23), range(23, 30)]
    replaced = set()
    for key, value in vgg.items():
        _, index, name = key.split(".")
        number = next(n for n, indices in enumerate(slices, 1) if int(index) in indices)
        target = f"net.slice{number}.{index}.{name}"
        state[target] = value
        replaced.add(target)
    for key, value in lin.items():
        # The package registers each head twice (lin<k> and lins.<k>, one parameter): both names get it.
        for name in (key, key.replace("lin", "lins.", 1)):
            state[name] = value
            replaced.add(name)
    theirs.lpips.load_state_dict(state, strict=True)
    untouched = sorted(set(state) - replaced)
    check("LPIPS: stand-in covers the authors' weights", untouched == ["scaling_layer.scale", "scaling_layer.shift"])

    crop, _ = car_crop()
    image_a = crop.permute(0, 3, 1, 2).contiguous()
    # A second image: the car moved 3 pixels right and recoloured, so the distance has something to measure.
    image_b = torch.roll(image_a, shifts=3, dims=3) * torch.tensor([0.8, 1.0, 1.1]).view(1, 3, 1, 1)
    image_b = image_b.clamp(-1, 1)
    ours_a = image_a.clone().requires_grad_(True)
    their_a = image_a.clone().requires_grad_(True)
    ours_distance = ours(ours_a, image_b)
    their_distance = theirs(their_a, image_b)
    ours_distance.sum().backward()
    their_distance.sum().backward()
    # Same convolutions, reductions and autograd order: bit-identical expected; 1e-5 of the scale as for
    # the encoder (a kernel choice by thread count could change the last bits).
    compare("LPIPS distance", ours_distance, their_distance[:, 0], 1e-5)
    compare("LPIPS gradient wrt image_a", ours_a.grad, their_a.grad, 1e-5)
    with torch.no_grad():
        compare(
            "LPIPS distance, normalize=True",
            ours((image_a + 1) / 2, (image_b + 1) / 2, normalize=True),
            theirs((image_a + 1) / 2, (image_b + 1) / 2, normalize=True)[:, 0],
            1e-5,
        )
        compare("LPIPS of an image with itself", ours(image_a, image_a), theirs(image_a, image_a)[:, 0], 0.0, "abs")
    NOTES.append(f"LPIPS (stand-in weights) between the two images: {float(ours_distance.detach()):.5f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fork", required=True, type=Path, help="the SUP-NeRF fork of nerf-from-image")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fork-deps", default=None, help="folder with the lpips package (and skimage)")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch intra-op threads (1: two threads on shared cores run ~20x slower)"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    fork = args.fork.resolve()
    if not (fork / "models" / "encoder.py").is_file():
        parser.error(f"--fork {fork}: no models/encoder.py there")
    # The fork's top-level packages (models, lib) must win over anything of the same name.
    sys.path.insert(0, str(fork))
    if args.fork_deps:
        sys.path.insert(1, str(Path(args.fork_deps).resolve()))
    start = time.perf_counter()
    constants = fork_constants(fork)
    NOTES.append(
        "fork constants: scene_range {scene_range}, trained scene range {trained_scene_range}, "
        "background shift {background_shift}".format(**constants)
    )
    encoded = encoder_rows(fork, args.seed, constants)
    pnp_rows(fork, encoded)
    lpips_rows(args.seed)

    print(f"\n{'name':44} {'shape':>16} {'max abs':>10} {'max rel':>10} {'tolerance':>10}  result")
    for row in ROWS:
        print(
            f"{row.name:44} {row.shape:>16} {row.max_abs:10.3g} {row.max_rel:10.3g} {row.tolerance:>10}  "
            f"{'PASS' if row.passed else 'FAIL'}"
        )
    print()
    for note in NOTES:
        print(f"- {note}")
    failed = [row.name for row in ROWS if not row.passed]
    seconds = time.perf_counter() - start
    print(f"\nparity: {len(ROWS) - len(failed)} of {len(ROWS)} rows within tolerance ({seconds:.0f} s)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
