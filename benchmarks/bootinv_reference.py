"""Reference outputs of the SUP-NeRF authors' BootInv evaluation, run from their fork, for parity tests.

    python benchmarks/bootinv_reference.py --fork /tmp/nfi --fork-deps /work/forkdeps \
        --table data/demo/curated/nuscenes-val --out benchmarks/reference/bootinv_nuscenes.npz

``--fork``: a checkout (or plain copy) of yuliangguo/nerf-from-image; ``--fork-deps``: a folder with the
packages its modules import that the toolkit does not install (``lpips``, ``scikit-image``,
``imageio``, ``pycocotools``: ``pip install --target DIR --no-deps ...``). Nothing of theirs is copied
here: their script ``eval_nusc_persp.py`` runs as its own ``__main__`` (:func:`runpy.run_path`), with
only what it needs to run on this machine:

* a stand-in ``NuScenesDataset`` yielding the objects of ``--table`` with the keys of theirs
  (``img_batch``, ``mask_batch``, ``depth_batch``, ``K_batch``, ``cam_poses``, ...), its crop made by
  their own ``CustomDataset.square_bbox`` / ``crop`` / ``resize_img`` from the row's full-size inputs;
* deterministic stand-in checkpoints in their layout
  (:func:`supnerf_bench.methods.bootinv.checkpoint.write_standin_root`) in a temporary ``root_path``,
  the working directory (their script reads ``coords_checkpoints/...`` relative to it, and writes
  into its ``outputs/``);
* their ``torch.load`` of the GAN checkpoint run with ``argparse.Namespace`` allowlisted (torch >= 2.6
  loads ``weights_only`` by default, which their code predates);
* ``lpips.LPIPS(net='vgg')`` built without torchvision's download, then given the stand-in VGG16 and
  linear heads; ``torch.cuda.device`` made a no-op (their script enters it even on the CPU); stubs for
  ``pytorch_fid`` and ``torch.utils.tensorboard``, which their imports name and the run never uses.

Recorded by wrapping their library functions (never changing them): the encoder's output, the PnP
pose, the start parameters (``matrix_to_pose``), every ``pose_to_matrix`` call and the torch RNG state
at it, every volume rendering's output, the LPIPS values, and after each Adam step the parameters and
their gradients; their printed metrics at iteration 0. ``--steps N`` stops after N Adam steps (an
exception from the wrapped ``Adam.step``); ``--steps 50`` runs their whole loop and also stores the
metrics of their report at 0, 20 and 50. The arrays are described in the file's ``meta_json``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import runpy
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from supnerf_bench.methods.bootinv.checkpoint import (  # noqa: E402
    LPIPS_LIN_FILE,
    VGG_FILE,
    StandinSpec,
    write_standin_root,
)
from supnerf_bench.methods.bootinv.pose import o2c_to_cam2world  # noqa: E402
from supnerf_bench.models.data import ObjectTable  # noqa: E402
from supnerf_bench.protocols.release import row_to_full_inputs  # noqa: E402


class StopHarness(Exception):
    """Raised from the wrapped Adam step once the steps asked for are recorded."""


def _stub_modules() -> None:
    fid = types.ModuleType("pytorch_fid")
    inception = types.ModuleType("pytorch_fid.inception")
    inception.InceptionV3 = object  # named by their lib/fid.py, never built by the evaluation
    fid.inception = inception
    sys.modules.setdefault("pytorch_fid", fid)
    sys.modules.setdefault("pytorch_fid.inception", inception)
    tb = types.ModuleType("torch.utils.tensorboard")
    tb.SummaryWriter = object
    sys.modules["torch.utils.tensorboard"] = tb
    torch.utils.tensorboard = tb  # type: ignore[attr-defined]


def full_inputs(table: ObjectTable, i: int) -> dict[str, np.ndarray]:
    r = table.rows[i]
    image, labels, depth = row_to_full_inputs(table, i)
    return {
        "image": image.numpy(),
        "occupancy": labels.numpy(),
        "depth": depth,
        "K": np.reshape(r["K"], (3, 3)).astype(np.float64),
        "box2d": np.asarray(r["box2d_gt"], dtype=np.float64),
        "R_o2c": np.reshape(r["R_o2c"], (3, 3)),
        "T_o2c": np.reshape(r["T_o2c"], (3,)),
    }


def their_sample(datasets_mod, inp: dict[str, np.ndarray], size: int = 128) -> dict[str, torch.Tensor]:
    """The sample their NuScenesDataset.__getitem__ hands the loop, its crop by their own functions
    (the statements of their ``__getitem__``'s BootInv part, in order, on the row's full inputs)."""
    cd = datasets_mod.CustomDataset
    bbox = cd.square_bbox(list(inp["box2d"]))
    K = inp["K"].copy()
    img = cd.crop(inp["image"].astype(np.float32).copy(), bbox, bgval=1)
    mask = cd.crop((inp["occupancy"] > 0).astype(np.float32)[:, :, None], bbox, bgval=0)
    depth = cd.crop(inp["depth"].copy()[:, :, None], bbox, bgval=-1)
    K[0, 2] -= (bbox[0] + bbox[2]) / 2
    K[1, 2] -= (bbox[1] + bbox[3]) / 2
    side = float(max(img.shape[0], img.shape[1]))
    img, _ = cd.resize_img(img, size / side)
    import cv2

    mask = cv2.resize(mask, (size, size), interpolation=cv2.INTER_NEAREST)
    depth = cv2.resize(depth, (size, size), interpolation=cv2.INTER_NEAREST)
    K[0, :] /= side
    K[1, :] /= side
    img = np.transpose(img, (2, 0, 1))
    m = mask[None]
    img = (img * m - (m - 1)) * 2 - 1
    R, T = inp["R_o2c"], inp["T_o2c"]
    cam_pose = np.concatenate([R.T, -(R.T @ T)[:, None]], axis=1)
    return {
        "img_batch": torch.FloatTensor(img).permute(1, 2, 0),
        "mask_batch": torch.FloatTensor(mask.squeeze()),
        "depth_batch": torch.FloatTensor(depth),
        "K_batch": torch.FloatTensor(K),
        "bbox_batch": torch.FloatTensor(bbox),
        "cam_poses": torch.from_numpy(cam_pose.astype(np.float32)),
    }


class Recorder:
    def __init__(self, steps: int) -> None:
        self.steps = steps
        self.arrays: dict[str, list[np.ndarray]] = {}
        self.adam_steps = 0

    def add(self, name: str, value) -> None:
        if isinstance(value, torch.Tensor):
            value = value.detach().cpu().numpy()
        # A copy: their loop scales some outputs in place afterwards (the coordinates by 3.0 / 1.4).
        self.arrays.setdefault(name, []).append(np.array(value, copy=True))


def _wrap_encoder(rec: Recorder, encoder: types.ModuleType) -> None:
    """Record the encoder's RNG state and mode at entry, its input and its three outputs."""
    enc_forward = encoder.BootstrapEncoder.forward

    def forward(self, x):
        rec.add("enc_rng_state", torch.get_rng_state())  # their encoder runs in training mode: drop path draws
        rec.add("enc_training", np.asarray(self.training))
        out = enc_forward(self, x)
        rec.add("enc_input", x)
        for name, v in zip(("enc_coords", "enc_mask", "enc_w"), out):
            rec.add(name, v)
        return out

    encoder.BootstrapEncoder.forward = forward


def _wrap_pnp(rec: Recorder, pose_estimation: types.ModuleType) -> None:
    """Record the PnP's coordinates, mask, world-to-camera pose and error."""
    pnp = pose_estimation.compute_pose_pnp_new

    def compute_pose_pnp_new(coords, masks, intrinsics, refine=True):
        out = pnp(coords, masks, intrinsics, refine)
        rec.add("pnp_coords", coords)
        rec.add("pnp_mask", masks)
        rec.add("pnp_world2cam", out[0])
        rec.add("pnp_error", out[1])
        return out

    pose_estimation.compute_pose_pnp_new = compute_pose_pnp_new


def _wrap_pose_utils(rec: Recorder, pose_utils: types.ModuleType) -> None:
    """Record the start parameters (``matrix_to_pose``) and every ``pose_to_matrix`` call with the RNG state at it."""
    m2p = pose_utils.matrix_to_pose

    def matrix_to_pose(tform_cam2world, focal_length, camera_flipped):
        out = m2p(tform_cam2world, focal_length, camera_flipped)
        rec.add("start_cam2world", tform_cam2world)
        for name, v in zip(("start_z0", "start_t2", "start_s", "start_q"), out):
            rec.add(name, v)
        return out

    pose_utils.matrix_to_pose = matrix_to_pose

    p2m = pose_utils.pose_to_matrix

    def pose_to_matrix(z0, t2, s, q, camera_flipped):
        rec.add("call_rng_state", torch.get_rng_state())
        out = p2m(z0, t2, s, q, camera_flipped)
        rec.add("call_cam2world", out[0])
        rec.add("call_focal", out[1])
        return out

    pose_utils.pose_to_matrix = pose_to_matrix


def _wrap_renderer(rec: Recorder, nerf_utils: types.ModuleType) -> None:
    """Record every volume rendering's rgb, ray depth, alpha and (when computed) normals."""
    rvd = nerf_utils.render_volume_density

    def render_volume_density(*a, **kw):
        out = rvd(*a, **kw)
        rec.add("render_rgb", out[0])
        rec.add("render_ray_depth", out[1])
        rec.add("render_alpha", out[2])
        if out[3] is not None:
            rec.add("render_normals", out[3])
        return out

    nerf_utils.render_volume_density = render_volume_density


def _wrap_lpips(rec: Recorder, metrics: types.ModuleType, vgg: Path, lin: Path) -> None:
    """Build their LPIPS offline with the stand-in VGG16 and heads; record its batch sizes and values."""
    import lpips  # type: ignore[import-not-found]

    vgg16 = lpips.pretrained_networks.tv.vgg16  # torchvision.models' own, kept before it is replaced

    def vgg16_offline(*a, **kw):  # lpips asks torchvision for ImageNet weights: build without them
        kw.pop("pretrained", None)
        kw.pop("weights", None)
        return vgg16(weights=None)

    lpips.pretrained_networks.tv.vgg16 = vgg16_offline
    lp_init = metrics.LPIPSLoss.__init__

    def lpips_init(self):
        lp_init(self)
        feats = torch.load(vgg, weights_only=True)
        # lpips' vgg16 keeps torchvision's features in five slices with the layer indices unchanged.
        net = self.lpips.net
        own = {}
        for name, slice_ in ((f"slice{k}", getattr(net, f"slice{k}")) for k in range(1, 6)):
            for key in slice_.state_dict():
                own[f"{name}.{key}"] = feats[f"features.{key}"]
        net.load_state_dict(own, strict=True)
        lins = torch.load(lin, weights_only=True)
        self.lpips.load_state_dict({**self.lpips.state_dict(), **lins}, strict=True)

    metrics.LPIPSLoss.__init__ = lpips_init
    lp_forward = metrics.LPIPSLoss.forward

    def lpips_forward(self, in0, in1=None, normalize=False, reduction="none"):
        out = lp_forward(self, in0, in1, normalize, reduction)
        rec.add("lpips_batch", np.asarray(in0.shape[0]))
        rec.add("lpips_value", out.detach().reshape(-1))
        return out

    metrics.LPIPSLoss.forward = lpips_forward


def _wrap_adam(rec: Recorder) -> None:
    """Record each Adam step's gradients and parameters after it; stop once ``rec.steps`` are recorded (< 50)."""
    adam_step = torch.optim.Adam.step

    def step(self, *a, **kw):
        for g, group in enumerate(self.param_groups):
            for j, p in enumerate(group["params"]):
                rec.add(f"grad_{j}", p.grad if p.grad is not None else torch.zeros_like(p))
        out = adam_step(self, *a, **kw)
        for group in self.param_groups:
            for j, p in enumerate(group["params"]):
                rec.add(f"after_step_{j}", p)
        rec.adam_steps += 1
        if rec.adam_steps >= rec.steps and rec.steps < 50:
            raise StopHarness
        return out

    torch.optim.Adam.step = step


def _disable_cuda_device() -> None:
    """Make ``torch.cuda.device`` a no-op context (their script enters it even on the CPU)."""

    class NoDevice(contextlib.nullcontext):
        def __init__(self, *a, **kw):
            super().__init__()

    torch.cuda.device = NoDevice  # type: ignore[misc]


def install_wrappers(rec: Recorder, vgg: Path, lin: Path) -> None:
    """Wrap their library functions to record (their behaviour unchanged)."""
    from lib import metrics, nerf_utils, pose_estimation, pose_utils  # type: ignore[import-not-found]

    from models import encoder  # type: ignore[import-not-found]

    _wrap_encoder(rec, encoder)
    _wrap_pnp(rec, pose_estimation)
    _wrap_pose_utils(rec, pose_utils)
    _wrap_renderer(rec, nerf_utils)
    _wrap_lpips(rec, metrics, vgg, lin)
    _wrap_adam(rec)
    _disable_cuda_device()


def _parse_args() -> argparse.Namespace:
    """The command line."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fork", type=Path, required=True)
    ap.add_argument("--fork-deps", type=Path, default=None)
    ap.add_argument("--table", type=Path, required=True)
    ap.add_argument("--object", type=int, default=0, help="row of the table (sorted by object_id)")
    ap.add_argument("--init", default="pnp", choices=("pnp", "gt"))
    ap.add_argument("--freeze-pose", action="store_true")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0, help="stand-in weights' seed")
    ap.add_argument("--out", type=Path, required=True)
    return ap.parse_args()


def standin_dataset(row: dict, sample: dict) -> type[torch.utils.data.Dataset]:
    """A stand-in for their ``NuScenesDataset``: the one object ``row``, yielding ``sample``."""

    class StandInDataset(torch.utils.data.Dataset):
        def __init__(self, *args, **kw):
            self.all_valid_samples = [[row["object_id"], "CAM"]]
            self.anntokens_per_ins = {row["instance_id"]: [[row["object_id"], "CAM"]]}

        def __len__(self):
            return 1

        def __getitem__(self, idx):
            return sample

    return StandInDataset


def run_their_evaluation(fork: Path, work: Path, argv: list[str]) -> tuple[str, float, bool]:
    """Their ``eval_nusc_persp.py`` as ``__main__`` in ``work`` with ``argv``: its printed log, the
    seconds it ran, and whether the wrapped Adam step stopped it early."""
    sys.argv = argv
    cwd = os.getcwd()
    os.chdir(work)
    out = io.StringIO()
    t0 = time.perf_counter()
    stopped = False
    try:
        # torch >= 2.6 loads with weights_only by default: their checkpoint's args need the allowlist.
        with contextlib.redirect_stdout(out), torch.serialization.safe_globals([argparse.Namespace]):
            runpy.run_path(str(fork / "eval_nusc_persp.py"), run_name="__main__")
    except StopHarness:
        stopped = True
    finally:
        os.chdir(cwd)
    seconds = time.perf_counter() - t0
    return out.getvalue(), seconds, stopped


def printed_metrics(log: str) -> dict[int, list[float]]:
    """Their printed metrics per iteration: psnr, depth error, rot error, trans error."""
    metrics = {}
    for m in re.finditer(
        r"it(\d+): psnr: ([-\d.eE+na]+), depth error: ([-\d.eE+na]+), rot error: "
        r"([-\d.eE+na]+), trans error: ([-\d.eE+na]+)",
        log,
    ):
        metrics[int(m.group(1))] = [float(m.group(k)) for k in range(2, 6)]
    return metrics


def reference_arrays(
    inp: dict[str, np.ndarray], sample: dict, rec: Recorder, metrics: dict[int, list[float]]
) -> dict[str, np.ndarray]:
    """The file's arrays (without ``meta_json``): inputs, crop, ground-truth camera, recordings, metrics."""
    arrays = {f"in_{k}": np.asarray(v) for k, v in inp.items()}
    arrays.update({f"crop_{k}": v.numpy() for k, v in sample.items() if isinstance(v, torch.Tensor)})
    arrays["gt_cam2world"] = o2c_to_cam2world(
        torch.tensor(inp["R_o2c"][None]), torch.tensor(inp["T_o2c"][None])
    ).numpy()
    for k, v in rec.arrays.items():
        arrays[k] = np.stack(v) if len({x.shape for x in v}) == 1 else np.concatenate([x.reshape(-1) for x in v])
    for it, vals in metrics.items():
        arrays[f"metrics_it{it}"] = np.asarray(vals)
    return arrays


def reference_meta(
    a: argparse.Namespace, fork: Path, argv: list[str], row: dict, rec: Recorder, stopped: bool, seconds: float
) -> dict:
    """The file's ``meta_json``: how the run was made, and what its arrays are."""
    return {
        "fork": str(fork),
        "argv": argv[1:],
        "table": str(a.table),
        "object_id": row["object_id"],
        "standin_seed": a.seed,
        "adam_steps": rec.adam_steps,
        "stopped_early": stopped,
        "seconds": seconds,
        "torch": torch.__version__,
        "arrays": {
            "call_*": "every pose_to_matrix call in order (0: FF evaluation, then one per Adam step while no "
            "evaluation intervenes), with the torch RNG state at its entry",
            "render_*": "every render_volume_density call in order (per call: coarse+fine merged), ray depth",
            "grad_j / after_step_j": "per Adam step, the gradient and the value of its j-th parameter "
            "(z, q, s, t2; z alone with the pose frozen)",
            "metrics_itK": "their printed psnr, depth error, rot error (deg), trans error at iteration K",
        },
    }


def main() -> None:
    a = _parse_args()

    fork = a.fork.resolve()
    for p in [fork] + ([a.fork_deps.resolve()] if a.fork_deps else []):
        sys.path.insert(0, str(p))
    _stub_modules()
    from data import datasets as their_datasets  # type: ignore[import-not-found]

    table = ObjectTable(a.table)
    inp = full_inputs(table, a.object)
    sample = their_sample(their_datasets, inp)
    row = table.rows[a.object]
    sample.update(
        {"instoken": row["instance_id"], "anntoken": row["object_id"], "cam_ids": "CAM", "wlh": torch.zeros(3)}
    )

    their_datasets.NuScenesDataset = standin_dataset(row, sample)
    rec = Recorder(a.steps)
    work = Path(tempfile.mkdtemp(prefix="bootinv-ref-"))
    write_standin_root(work, StandinSpec(seed=a.seed))
    (work / "outputs").mkdir()  # their script makes its run folder with os.mkdir inside it
    install_wrappers(rec, work / "lpips" / VGG_FILE, work / "lpips" / LPIPS_LIN_FILE)
    argv = ["eval_nusc_persp.py", "--resume_from", "g_p3d_car_pretrained", "--root_path", str(work)]
    argv += ["--gpus", "0", "--init_pose_type", a.init] + (["--no_optimize_pose"] if a.freeze_pose else [])
    log, seconds, stopped = run_their_evaluation(fork, work, argv)
    metrics = printed_metrics(log)
    arrays = reference_arrays(inp, sample, rec, metrics)
    meta = reference_meta(a, fork, argv, row, rec, stopped, seconds)
    arrays["meta_json"] = np.asarray(json.dumps(meta))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(a.out, **arrays)
    print(f"{a.out}: {len(arrays)} arrays, {rec.adam_steps} Adam steps in {seconds:.1f} s; metrics {metrics}")


if __name__ == "__main__":
    main()
