"""Parity of the toolkit's BootInv pipeline with the fork's own run (a reference of bootinv_reference.py).

    python benchmarks/bootinv_parity.py --reference benchmarks/reference/bootinv_nuscenes_pnp.npz

Rebuilds the stand-in weights the reference was made with (its ``meta_json``'s seed) and runs the
toolkit's modules on the reference's inputs, stage by stage, each from the fork's own input to that
stage (so that a difference is located where it arises):

* crop: :func:`~supnerf_bench.methods.bootinv.inputs.crop_sample` of the row's full-size inputs against
  the fork's ``NuScenesDataset`` crop (its own functions, run by the reference harness);
* encoder: the input made from the fork's crop, the NOCS map, the mask and the latent;
* PnP: the world-to-camera pose from the fork's rescaled coordinates and mask;
* start parameters (``matrix_to_pose``) of the fork's start camera;
* the inversion: :func:`~supnerf_bench.methods.bootinv.inversion.invert` from the fork's start, the
  torch generator set before each render to the fork's state at the same render: the render at
  iteration 0, and after each Adam step the loss, the gradients and the parameters;
* the fork's metrics at iteration 0 (its printed line) against
  :mod:`~supnerf_bench.methods.bootinv.fork_metrics` of the toolkit's render.

Tolerances (float32 on both sides, the same kernels in the same order: 0 is expected and found on
this CPU; the bounds admit ulp-level reduction-order changes of another BLAS): values 1e-5 relative
to their magnitude (the encoder's 1e-4: see ``ENCODER_RTOL``); the loss and gradients
after a step 1e-4 relative, the parameters after a step 1e-4 relative or 1e-3, a tenth of the latent's
step, whichever is larger (Adam divides by the root of the squared gradient, which amplifies an ulp
of the gradient where it is tiny: ``PARAM_ATOL``); the PnP
pose 1e-6 (float64 solve on identical float32 inputs); the crop exactly (the same OpenCV calls).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from numpy.lib.npyio import NpzFile

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from supnerf_bench.methods.bootinv import encoder as bootinv_encoder  # noqa: E402
from supnerf_bench.methods.bootinv import generator as bootinv_generator  # noqa: E402
from supnerf_bench.methods.bootinv.checkpoint import ENCODER_SEED_OFFSET, LPIPS_SEED_OFFSET  # noqa: E402
from supnerf_bench.methods.bootinv.fork_metrics import fork_depth_error, fork_pose_errors, fork_psnr  # noqa: E402
from supnerf_bench.methods.bootinv.inputs import crop_sample  # noqa: E402
from supnerf_bench.methods.bootinv.inversion import InversionConfig, InversionState, invert  # noqa: E402
from supnerf_bench.methods.bootinv.lpips import VggLpips, load_vgg_lpips, write_standin_lpips_weights  # noqa: E402
from supnerf_bench.methods.bootinv.pnp import pose_from_coordinates  # noqa: E402
from supnerf_bench.methods.bootinv.pose import matrix_to_pose  # noqa: E402
from supnerf_bench.methods.bootinv.rendering import RenderConfig  # noqa: E402

VALUE_RTOL = 1e-5
# The encoder is 52 transformer blocks deep: a different split of its float32 reductions over threads
# (the reference ran in another process) moves its outputs by ~1e-5 of their range; single-threaded
# both sides agree exactly (benchmarks/bootinv_parity_encoder.py).
ENCODER_RTOL = 1e-4
STEP_RTOL = 1e-4
# Adam's step of an element is lr * m / (sqrt(v) + eps): where the gradient is within a few ulps of eps,
# an ulp of the gradient moves that element's step by a part of lr (the latent's effective lr is 1e-2).
# Measured on the AVX-512 EPYC of 2026-12-25 (another BLAS path than the reference's): gradients within
# 7e-7, parameters after the first two steps within 1.35e-4; the bound is a tenth of one step.
PARAM_ATOL = 1e-3
POSE_ATOL = 1e-6


@dataclass
class Row:
    name: str
    shape: tuple
    max_abs: float
    tol: float
    ok: bool


def compare(name: str, ours, ref, rtol: float = VALUE_RTOL, atol: float | None = None) -> Row:
    a = np.asarray(ours.detach().cpu() if isinstance(ours, torch.Tensor) else ours, dtype=np.float64)
    b = np.asarray(ref, dtype=np.float64)
    if a.shape != b.shape and a.size == b.size == 1:
        a = a.reshape(b.shape)  # a scalar kept as [1] on one side, 0-d on the other
    if a.shape != b.shape:
        return Row(name, b.shape, float("nan"), 0.0, False)
    diff = float(np.max(np.abs(a - b))) if a.size else 0.0
    tol = atol if atol is not None else rtol * max(1.0, float(np.max(np.abs(b))) if b.size else 1.0)
    return Row(name, b.shape, diff, tol, bool(diff <= tol or (np.isnan(a).all() and np.isnan(b).all())))


def standin_models(seed: int, folder: Path):
    gen = bootinv_generator.TriplaneGenerator()
    gen.load_state_dict(bootinv_generator.standin_state_dict(seed), strict=True)
    gen.eval().requires_grad_(False)
    enc = bootinv_encoder.NocsEncoder()
    enc.load_state_dict(bootinv_encoder.standin_state_dict(seed + ENCODER_SEED_OFFSET), strict=True)
    enc.eval().requires_grad_(False)
    files = write_standin_lpips_weights(folder, seed=seed + LPIPS_SEED_OFFSET)
    return gen, enc, load_vgg_lpips(files.vgg16_path, files.lin_path)


def lpips_chunks(ref) -> list[np.ndarray]:
    sizes, values = ref["lpips_batch"].reshape(-1).astype(int), ref["lpips_value"].reshape(-1)
    out, at = [], 0
    for n in sizes:
        out.append(values[at : at + n])
        at += n
    return out


def _tensor(ref: NpzFile, key: str) -> torch.Tensor:
    """One array of the reference as a tensor."""
    return torch.from_numpy(np.asarray(ref[key]))


def crop_rows(ref: NpzFile) -> list[Row]:
    """The toolkit's crop of the row's full-size inputs against the fork's (exactly)."""
    crop = crop_sample(ref["in_image"], ref["in_occupancy"], ref["in_depth"], ref["in_K"], ref["in_box2d"], size=128)
    return [
        compare("crop image", crop.image, ref["crop_img_batch"], atol=0.0),
        compare("crop mask", crop.mask, ref["crop_mask_batch"], atol=0.0),
        compare("crop depth", crop.depth, ref["crop_depth_batch"], atol=0.0),
        compare("crop K", crop.K, ref["crop_K_batch"], atol=0.0),
    ]


def encoder_rows(ref: NpzFile, enc: bootinv_encoder.NocsEncoder, image: torch.Tensor, mask: torch.Tensor) -> list[Row]:
    """The encoder's input made from the fork's crop, and its outputs on the fork's input."""
    t = partial(_tensor, ref)
    x = bootinv_encoder.encoder_input_from_crop(image, mask)
    rows = [compare("encoder input", x, ref["enc_input"][0])]
    # The fork never puts its encoder in eval mode: its stochastic depth draws from torch's generator.
    enc.train(bool(ref["enc_training"][0]) if "enc_training" in ref.files else False)
    if "enc_rng_state" in ref.files:
        torch.set_rng_state(torch.from_numpy(ref["enc_rng_state"][0]))
    with torch.no_grad():
        out = enc(t("enc_input")[0])
    return rows + [
        compare("encoder coords", out.coords, ref["enc_coords"][0], rtol=ENCODER_RTOL),
        compare("encoder mask", out.mask, ref["enc_mask"][0], rtol=ENCODER_RTOL),
        # Theirs returns one latent; the loop broadcasts it into the 15 the generator takes.
        compare("encoder ws", out.ws, np.broadcast_to(ref["enc_w"][0], out.ws.shape)),
    ]


def pose_rows(ref: NpzFile, K: torch.Tensor, start: torch.Tensor, focal: torch.Tensor) -> list[Row]:
    """The PnP pose from the fork's coordinates and mask, and the start parameters of its start camera."""
    t = partial(_tensor, ref)
    pnp = pose_from_coordinates(t("pnp_coords")[0], t("pnp_mask")[0].float(), K)
    rows = [compare("PnP world2cam", pnp.world2cam, ref["pnp_world2cam"][0], atol=POSE_ATOL)]
    ours = matrix_to_pose(start, focal)
    for name, a in zip(("z0", "t2", "s", "q"), ours):
        rows.append(compare(f"start {name}", a, ref[f"start_{name}"][0]))
    return rows


def inversion_rows(
    ref: NpzFile,
    meta: dict,
    gen: bootinv_generator.TriplaneGenerator,
    lpips: VggLpips,
    image: torch.Tensor,
    K: torch.Tensor,
    start: torch.Tensor,
    focal: torch.Tensor,
    steps: int | None,
) -> tuple[list[Row], list[InversionState]]:
    """The inversion from the fork's start, the RNG set to the fork's state before each render: a row
    per step's loss, gradients and parameters; and the recorded iterations."""
    t = partial(_tensor, ref)
    rows: list[Row] = []
    states = ref["call_rng_state"]
    n_steps = int(meta["adam_steps"]) if steps is None else min(steps, int(meta["adam_steps"]))
    frozen = "--no_optimize_pose" in meta["argv"]
    cfg = InversionConfig(steps=n_steps, record=(0,), optimise_pose=not frozen)
    # Call 0 is the FF evaluation's pose_to_matrix, then one per step (no evaluation before step 20).
    rng_at = {("record", 0): 0, **{("step", k): 1 + k for k in range(n_steps)}}

    def before_render(kind: str, it: int) -> None:
        torch.set_rng_state(torch.from_numpy(states[rng_at[(kind, it)]]))

    chunks = lpips_chunks(ref)  # [FF eval], then per step [loss over 16, monitor]
    n_params = 4 if not frozen else 1

    def after_step(it: int, loss: float, params: list[torch.Tensor], grads: list[torch.Tensor]) -> None:
        rows.append(compare(f"step {it} loss", loss, chunks[1 + 2 * it].mean(), rtol=STEP_RTOL))
        for j in range(n_params):
            rows.append(compare(f"step {it} grad {j}", grads[j], ref[f"grad_{j}"][it], rtol=STEP_RTOL))
            want = ref[f"after_step_{j}"][it]
            tol = max(PARAM_ATOL, STEP_RTOL * max(1.0, float(np.max(np.abs(want)))))
            rows.append(compare(f"step {it} param {j}", params[j], want, atol=tol))

    recorded = invert(
        gen,
        lpips,
        image,
        (K[:, :2, 2] + 0.5),
        t("enc_w")[0].expand(-1, 15, -1).contiguous(),
        start,
        focal,
        cfg,
        RenderConfig(),
        before_render=before_render,
        after_step=after_step,
    )
    return rows, recorded


def ff_rows(ref: NpzFile, recorded: list[InversionState], image: torch.Tensor, mask: torch.Tensor) -> list[Row]:
    """The render at iteration 0, and the fork's printed metrics there against the toolkit's of that render."""
    t = partial(_tensor, ref)
    ff = recorded[0].render
    rows = [
        compare("FF render rgb", ff.rgb, ref["render_rgb"][0]),
        compare("FF render alpha", ff.alpha, ref["render_alpha"][0]),
        compare("FF render ray distance", ff.ray_distance, ref["render_ray_depth"][0]),
    ]
    if "render_normals" in ref.files:
        rows.append(compare("FF render normals", ff.normals, ref["render_normals"][0]))
    if "metrics_it0" in ref.files:
        psnr = fork_psnr(ff.rgb, image, mask)
        de = fork_depth_error(ff.depth, t("crop_depth_batch")[None], mask)
        re, te = fork_pose_errors(recorded[0].cam2world, t("gt_cam2world").float())
        mine = torch.stack([psnr[0], de[0], re[0], te[0]])
        rows.append(compare("FF metrics (psnr, DE, RE, TE)", mine, ref["metrics_it0"], rtol=STEP_RTOL))
    return rows


def run_parity(reference: Path, steps: int | None = None, log=print) -> list[Row]:
    """Every stage of the toolkit's pipeline against the reference, each from the fork's input to it;
    logs one line per row."""
    ref = np.load(reference)
    meta = json.loads(str(ref["meta_json"]))
    t = partial(_tensor, ref)

    rows = crop_rows(ref)
    with tempfile.TemporaryDirectory() as tmp:
        gen, enc, lpips = standin_models(int(meta["standin_seed"]), Path(tmp))
    image, mask = t("crop_img_batch")[None], t("crop_mask_batch")[None]
    rows += encoder_rows(ref, enc, image, mask)
    K = t("crop_K_batch")[None]
    start = t("start_cam2world")[0]
    focal = K[:, 0, 0]
    rows += pose_rows(ref, K, start, focal)
    step_rows, recorded = inversion_rows(ref, meta, gen, lpips, image, K, start, focal, steps)
    rows += step_rows
    rows += ff_rows(ref, recorded, image, mask)
    for r in rows:
        log(f"{r.name:34s} {str(r.shape):>18s} {r.max_abs:11.3g} {r.tol:10.3g}  {'PASS' if r.ok else 'FAIL'}")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reference", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=None, help="Adam steps to compare (default: all recorded)")
    a = ap.parse_args(argv)
    print(f"{'array':34s} {'shape':>18s} {'max abs':>11s} {'tolerance':>10s}  result")
    rows = run_parity(a.reference, a.steps)
    ok = sum(r.ok for r in rows)
    print(f"parity: {ok} of {len(rows)} arrays within tolerance")
    return 0 if ok == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
