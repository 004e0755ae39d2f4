#!/usr/bin/env python3
"""The authors' SUP-NeRF test-time loop and our release protocol, timed side by side on the CPU.

    python benchmarks/authors_release_loop.py --authors-code DIR --dataroot NUSC_ROOT --checkpoint CKPT
        [--objects 4] [--iters 46] [--threads 2] [--workers 2] [--table TABLE] [--work DIR] [--seed 0]
        [--json OUT.json]

``DIR`` is a work tree of the authors' release (github abhi1kumar/SUP-NeRF; its ``src/``,
``jsonfiles/`` and ``data/NuScenes/data_splits_nusc.py`` are read, nothing is copied into this
repository and nothing in ``DIR`` is written or edited). ``NUSC_ROOT`` is a nuScenes-format
dataroot with the Mask R-CNN masks in the authors' layout (``pred_instance/<camera>/<image>.json``
and ``_<k>.png``), e.g. the synthetic world of ``supbench synth --out W --datasets nuscenes
--pred-instance`` (``W/nuscenes``). ``CKPT`` is a checkpoint in the release's format (e.g.
``../shared/release/make_state_dict.py --arch supnerf``).

What runs, all on the CPU, in one invocation (one measurement window; the machine's load average
is printed before and after):

1. theirs: ``OptimizerNuScenes.optimize_objs_w_pose_unified`` (``src/optimizer_nuscenes.py``),
   built as ``optimize_nuscenes.py`` builds it with its defaults (``jsonfiles/supnerf.nusc.vehicle.
   car.json``; ``NuScenesData(..., split='val', add_pose_err=2, init_rot_err=0.0, init_trans_err=0.2,
   rand_angle_lim=0, pred_box2d=0)``; ``OptimizerNuScenes(gpu, dataset, hpams, model_epoch=39,
   code_level=2, opt_pose=1, reg_iters=3, save_freq=1000)``), except ``vis=0`` (the script's
   default 1 writes PNGs of the first and last iterations) and ``optimize.num_opts`` = ``K + 5``:
   loop indices 0-3 render the initial pose and the 3 refiner poses without a step, every later
   index renders, back-propagates and steps, and index ``K + 4`` renders the state after ``K`` AdamW
   steps, which is what ``--iters K`` records on our side (docs/official-checkpoints.md,
   "Iterations"; our loop also runs indices ``0..K+4``, stepping ``K + 1`` times like theirs).
   ``torch.set_num_threads(T)`` in a process of its own (also ``OMP_NUM_THREADS=T``).
2. ours, one process: ``supbench run --method supnerf --protocol release --checkpoint CKPT --data
   TABLE --objects INDEX --iters K --record 0,K --workers 1 --batch-size 1`` with
   ``OMP_NUM_THREADS=T`` (one object at a time, as their loop).
3. ours, ``--workers W`` (default 2) processes of one thread each (the configuration the issue
   compares; its thread budget is W).

Seconds per object: each side's evaluation loop over the N objects divided by N, after the model
is built and the checkpoint loaded. Theirs: wall time of ``optimize_objs_w_pose_unified`` (which
includes their ``DataLoader`` reading each object's image, masks and lidar); ours: ``run.json``'s
``seconds_per_object`` (the driver's loop, including reading each object from the table and, with
workers, starting them). The set-up of both (their devkit tables and index, our table) is printed
beside it, not in the ratio.

Same objects: the candidates are our table's ``objects_index.json`` pairs (sample_annotation token,
camera), shuffled with ``--seed``; their ``NuScenesData`` builds its own index file for the
instances of the candidates (its ``preprocess_dataset``: their mask association and filters), and
the first ``N`` candidates their index accepts are the objects of both sides, in that order (ours
gets them as ``--objects INDEX``). Without ``--table`` the table is curated first (``supbench
curate nuscenes --dataroot NUSC_ROOT --split val``).

Files their data class needs that a dataroot does not have, and how they are provided (in a
working folder, ``--work`` or a temporary one, which is their process's working directory):
- ``data/NuScenes/nusc.<version>.val.vehicle.car.json`` (their index of valid samples, opened
  relative to the working directory; the release ships only the real mini/trainval ones): written
  by their own ``preprocess_dataset``, restricted to the candidates' instances (shim 6 below);
- ``<model_dir>/epoch_39.pth``: a symbolic link to ``CKPT`` in ``<work>/authors/checkpoint``;
  their optimiser's result folder (``test_nuscenes_...``, one ``codes+poses.pth``) goes there too;
- ``pred_det3d``: only read with ``add_pose_err=3``, not here.

What the harness changes in their code, all at run time, nothing in ``DIR`` edited (each shim is
below with the reason):
1. ``optimizer_nuscenes.torch``: a proxy of ``torch`` whose ``device('cuda:<gpu>')`` is the CPU
   (their ``__init__`` hard-codes ``torch.device('cuda:' + str(gpu))``; everything else they put on
   a device goes through ``self.device``);
2. ``pytorch3d.transforms.rotation_conversions``: not in ``.venv`` (a compiled extension tied to one
   torch build, no pure and cheap install); our own ``axis_angle_to_matrix`` /
   ``matrix_to_axis_angle``, written from the maths of pytorch3d's quaternion route, pytorch3d <=
   0.7.5 behaviour (no quaternion standardisation), the default of our release protocol too; the
   other functions of that module are not called by this loop and raise if they are;
3. ``skimage.metrics.structural_similarity``, ``imageio``, ``cityscapesscripts.helpers.labels``:
   imported at module level but not called on this path (SSIM is only in ``log_compute_ssim``,
   imageio only writes visualisations, which ``vis=0`` turns off, and the Cityscapes labels are
   never used): stand-ins that raise if called, so nothing is installed;
4. ``Resize`` in their ``utils`` and ``optimizer_nuscenes``: ``antialias=False``, the behaviour of the
   README's torchvision 0.13.1 on tensors (0.29 antialiases by default) and of our release protocol;
5. ``OptimizerNuScenes.dataloader`` wrapped to time each object (``next()`` = their
   ``__getitem__``; between two ``next()`` = the object's loop);
6. ``NuScenesData.preprocess_dataset`` given only the candidates' instances (their whole split
   would be every car instance; same code, fewer instances).

Prints one table (CPU, objects, iterations, threads, seconds per object, ratios). Figures measured
with it, and how far the machine's load moved them: docs/speed-and-scale.md, "The authors' loop,
side by side".
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHILD_FLAG = "--_authors-child"
REG_ITERS = 3  # optimize_nuscenes.py's --reg_iters default


# ----------------------------------------------------------------------------------------------
# The authors' side (runs in a process of its own: their modules and shims never meet ours).
# ----------------------------------------------------------------------------------------------


def _rotation_conversions_module(torch):
    """Shim 2: ``pytorch3d.transforms.rotation_conversions`` with the two functions this loop calls.

    Written from the maths (axis-angle -> unit quaternion -> matrix; matrix -> the best-conditioned
    of the four quaternion candidates -> axis-angle), not from pytorch3d's code. No standardisation
    of the quaternion's sign: pytorch3d <= 0.7.5 (PyPI's newest), so norms in (pi, 2 pi) can occur,
    which matters because their refiner adds rotation vectors.
    """
    mod = types.ModuleType("pytorch3d.transforms.rotation_conversions")

    def sin_half_over(angle, half):
        # sin(angle / 2) / angle, with its Taylor series near 0
        small = angle.abs() < 1e-6
        return torch.where(small, 0.5 - angle * angle / 48.0, torch.sin(half) / torch.where(small, 1.0, angle))

    def axis_angle_to_matrix(v):
        angle = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
        half = 0.5 * angle
        q = torch.cat([torch.cos(half), v * sin_half_over(angle, half)], dim=-1)
        w, x, y, z = q.unbind(-1)
        s = 2.0 / (q * q).sum(-1)
        m = [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w),
             s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w),
             s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)]  # fmt: skip
        return torch.stack(m, dim=-1).reshape(v.shape[:-1] + (3, 3))

    def matrix_to_axis_angle(R):
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = R.reshape(R.shape[:-2] + (9,)).unbind(-1)
        sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
        pos = sq > 0
        q_abs = torch.where(pos, torch.sqrt(torch.where(pos, sq, 1.0)), 0.0)  # 2|w|, 2|x|, 2|y|, 2|z|
        rows = [
            [q_abs[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01],
            [m21 - m12, q_abs[..., 1] ** 2, m10 + m01, m02 + m20],
            [m02 - m20, m10 + m01, q_abs[..., 2] ** 2, m12 + m21],
            [m10 - m01, m20 + m02, m21 + m12, q_abs[..., 3] ** 2],
        ]
        cand = torch.stack([torch.stack(r, -1) for r in rows], -2) / (2.0 * q_abs[..., None].clamp(min=0.1))
        pick = torch.nn.functional.one_hot(q_abs.argmax(-1), 4).to(cand.dtype)
        q = (cand * pick[..., None]).sum(-2)  # q or -q: whichever the kept candidate gives
        norm = torch.linalg.vector_norm(q[..., 1:], dim=-1, keepdim=True)
        half = torch.atan2(norm, q[..., :1])
        return q[..., 1:] / sin_half_over(2.0 * half, half)

    def not_on_this_path(name):
        def f(*_a, **_k):
            raise NotImplementedError(f"harness stand-in: pytorch3d {name} is not called by the loop timed here")

        return f

    mod.axis_angle_to_matrix = axis_angle_to_matrix
    mod.matrix_to_axis_angle = matrix_to_axis_angle
    for name in ("matrix_to_euler_angles", "euler_angles_to_matrix", "matrix_to_quaternion", "quaternion_to_matrix"):
        setattr(mod, name, not_on_this_path(name))
    return mod


def _install_missing_module_shims(torch) -> list[str]:
    """Shims 2 and 3: modules their files import that this environment lacks (sys.modules entries)."""
    import importlib.util

    def stub(name, **attrs):
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        sys.modules[name] = mod
        return mod

    def refuse(what):
        def f(*_a, **_k):
            raise NotImplementedError(f"harness stand-in: {what} is not installed and not called by this loop")

        return f

    installed = []
    if importlib.util.find_spec("pytorch3d") is None:
        # Shim 2: imported by optimizer_nuscenes; axis-angle <-> matrix are on the timed path.
        rc = _rotation_conversions_module(torch)
        p3d, tr = stub("pytorch3d"), stub("pytorch3d.transforms", rotation_conversions=rc)
        p3d.transforms = tr
        sys.modules[rc.__name__] = rc
        installed.append("pytorch3d.transforms.rotation_conversions (our axis_angle_to_matrix, matrix_to_axis_angle)")
    if importlib.util.find_spec("skimage") is None:
        # Shim 3: SSIM is only computed by log_compute_ssim, which optimize_objs_w_pose_unified never calls.
        sk = stub("skimage")
        sk.metrics = stub("skimage.metrics", structural_similarity=refuse("skimage.metrics.structural_similarity"))
        installed.append("skimage.metrics (stand-in, never called)")
    if importlib.util.find_spec("imageio") is None:
        # Shim 3: imageio only writes visualisation PNGs (save_img*), off with vis=0.
        stub("imageio", imwrite=refuse("imageio.imwrite"), imread=refuse("imageio.imread"))
        installed.append("imageio (stand-in, never called: vis=0)")
    if importlib.util.find_spec("cityscapesscripts") is None:
        # Shim 3: data_nuscenes imports name2label / trainId2label and never uses them.
        cs = stub("cityscapesscripts")
        cs.helpers = stub("cityscapesscripts.helpers")
        cs.helpers.labels = stub("cityscapesscripts.helpers.labels", name2label={}, trainId2label={})
        installed.append("cityscapesscripts.helpers.labels (stand-in, never used)")
    return installed


class _CpuDeviceTorch(types.ModuleType):
    """Shim 1: ``torch`` as their optimiser module sees it, with ``device('cuda...')`` = the CPU.

    ``OptimizerNuScenes.__init__`` sets ``self.device = torch.device('cuda:' + str(gpu))`` and moves
    the model and every tensor with ``.to(self.device)``; everything else is torch itself.
    """

    def __init__(self, real):
        super().__init__(real.__name__)
        self._real = real

    def __getattr__(self, name):
        return getattr(self._real, name)

    def device(self, spec, *args):
        if isinstance(spec, str) and spec.startswith("cuda"):
            return self._real.device("cpu")
        return self._real.device(spec, *args)


class _TimedLoader:
    """Shim 5: their DataLoader, with the time of each ``next()`` (= ``__getitem__``) and between them."""

    def __init__(self, loader):
        self.loader = loader
        self.stamps: list[tuple[float, float]] = []  # (before next(), after next()) per object
        self.end = None

    def __len__(self):
        return len(self.loader)

    def __iter__(self):
        it = iter(self.loader)
        while True:
            t0 = time.perf_counter()
            try:
                batch = next(it)
            except StopIteration:
                self.end = t0
                return
            self.stamps.append((t0, time.perf_counter()))
            yield batch

    def per_object(self) -> list[dict]:
        out = []
        for i, (before, after) in enumerate(self.stamps):
            done = self.stamps[i + 1][0] if i + 1 < len(self.stamps) else self.end
            out.append({"load_s": after - before, "loop_s": done - after, "total_s": done - before})
        return out


def _import_authors(spec: dict, torch: object) -> tuple[object, object, Path, list[str]]:
    """Their modules imported from ``--authors-code`` with the shims in place: (data_nuscenes,
    optimizer_nuscenes, the checkpoint folder their hpams point to, the shims installed)."""
    import functools

    code = Path(spec["authors_code"]).resolve()
    work = Path(spec["work"]).resolve()
    shims = _install_missing_module_shims(torch)
    # Their optimize_nuscenes.py puts src/ on sys.path; data_nuscenes imports data.NuScenes from the root.
    sys.path[:0] = [str(code / "src"), str(code)]
    (work / "data" / "NuScenes").mkdir(parents=True, exist_ok=True)
    ckpt_dir = work / "checkpoint"
    ckpt_dir.mkdir(exist_ok=True)
    link = ckpt_dir / "epoch_39.pth"  # optimize_nuscenes.py's --model_epoch default
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(Path(spec["checkpoint"]).resolve())
    os.chdir(work)  # their index file is opened relative to the working directory

    import data_nuscenes
    import optimizer_nuscenes
    import utils as authors_utils

    if not str(Path(optimizer_nuscenes.__file__).resolve()).startswith(str(code)):
        raise RuntimeError(f"imported {optimizer_nuscenes.__file__}, not the one in {code}")
    optimizer_nuscenes.torch = _CpuDeviceTorch(torch)  # shim 1
    # Shim 4: torchvision 0.13.1's tensor Resize (the README's pin) did not antialias; 0.29 does by default.
    for mod in (authors_utils, optimizer_nuscenes):
        mod.Resize = functools.partial(mod.Resize, antialias=False)
    return data_nuscenes, optimizer_nuscenes, ckpt_dir, shims


def _authors_hpams(spec: dict, ckpt_dir: Path) -> dict:
    """Their SUP-NeRF nuScenes hyper-parameters, pointed at our checkpoint, dataroot and iterations."""
    with open(Path(spec["authors_code"]).resolve() / "jsonfiles" / "supnerf.nusc.vehicle.car.json") as f:
        hpams = json.load(f)
    hpams["model_dir"] = str(ckpt_dir)
    hpams["dataset"]["test_data_dir"] = spec["dataroot"]
    # Loop indices 0..K+4: 0-3 render the initial and the 3 refiner poses, 4.. step; index K+4 renders the
    # state after K steps (our --iters K, recorded there) and steps once more, as our loop does.
    hpams["optimize"]["num_opts"] = spec["iters"] + REG_ITERS + 2
    return hpams


def _authors_dataset(spec: dict, data_nuscenes: object, hpams: dict) -> tuple[object, list, list, float]:
    """Their dataset over the first ``--objects`` candidates that their index accepts too: (dataset, the
    objects chosen, the candidates it rejected, seconds)."""
    # Shim 6: their preprocess_dataset over the candidates' instances only.
    candidates = [tuple(p) for p in spec["candidates"]]
    wanted_instances: set[str] = set()
    preprocess = data_nuscenes.NuScenesData.preprocess_dataset

    def preprocess_candidates(self, nusc_cat, split, instance_all, nusc_version, subset_file):
        return preprocess(self, nusc_cat, split, [i for i in instance_all if i["token"] in wanted_instances],
                          nusc_version, subset_file)  # fmt: skip

    data_nuscenes.NuScenesData.preprocess_dataset = preprocess_candidates

    version, dataroot = spec["version"], spec["dataroot"]
    t_setup = time.perf_counter()
    # The devkit tables, read once to name the candidates' instances (their class reads them again).
    from nuscenes.nuscenes import NuScenes

    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    ann_instance = {a["token"]: a["instance_token"] for a in nusc.sample_annotation}
    del nusc
    n, chunk = spec["objects"], max(2 * spec["objects"], 8)
    wanted_instances.update(ann_instance[a] for a, _ in candidates[:chunk])
    subset_file = f"data/NuScenes/nusc.{version}.val.{hpams['dataset']['nusc_cat']}.json"
    if os.path.exists(subset_file):
        os.remove(subset_file)  # a fresh index for these candidates
    dataset = data_nuscenes.NuScenesData(
        hpams,
        dataroot,
        os.path.join(dataroot, "pred_instance"),  # --seg_source instance
        version,
        split="val",
        debug=False,
        add_pose_err=2,
        init_rot_err=0.0,
        init_trans_err=0.2,
        rand_angle_lim=0,
        det3d_path=os.path.join(dataroot, "pred_det3d"),
        pred_box2d=0,
        num_subset=1,
        id_subset=0,
    )
    start = chunk
    while True:
        accepted = {tuple(s) for s in dataset.all_valid_samples}
        chosen = [p for p in candidates[:start] if p in accepted][:n]
        if len(chosen) == n or start >= len(candidates):
            break
        more = {ann_instance[a] for a, _ in candidates[start : start + chunk]} - wanted_instances
        wanted_instances.clear()
        wanted_instances.update(more)
        start += chunk
        if more:
            dataset.preprocess_dataset(dataset.nusc_cat, "val", dataset.nusc.instance, version, subset_file)
    if len(chosen) < n:
        raise SystemExit(f"their index accepts only {len(chosen)} of our {len(candidates)} candidates")
    dataset.all_valid_samples = [list(p) for p in chosen]
    dataset.lenids = len(chosen)
    rejected = [p for p in candidates[:start] if p not in accepted]
    return dataset, chosen, rejected, time.perf_counter() - t_setup


def _authors_optimizer(optimizer_nuscenes: object, dataset: object, hpams: dict) -> tuple[object, float]:
    """Their ``OptimizerNuScenes`` as optimize_nuscenes.py builds it for SUP-NeRF (opt_pose 1), on the CPU."""
    t_build = time.perf_counter()
    optimizer = optimizer_nuscenes.OptimizerNuScenes(
        0,
        dataset,
        hpams,
        model_epoch=39,
        code_level=2,
        opt_pose=1,
        reg_iters=REG_ITERS,
        opt_multiview=False,
        pred_wlh=0,
        cross_eval_folder=None,
        num_workers=0,
        shuffle=False,
        save_postfix="_nuscenes_opt_pose_1_poss_err_full_reg_iters_3",
        save_freq=1000,
        vis=0,
    )
    build_s = time.perf_counter() - t_build
    assert optimizer.device.type == "cpu" and next(optimizer.model.parameters()).device.type == "cpu"
    return optimizer, build_s


def _time_their_loop(optimizer: object, chosen: list) -> tuple[list[dict], float]:
    """Their ``optimize_objs_w_pose_unified`` timed per object: (a row per object, the loop's seconds)."""
    import numpy as np

    timed = _TimedLoader(optimizer.dataloader)
    optimizer.dataloader = timed
    t0 = time.perf_counter()
    optimizer.optimize_objs_w_pose_unified()  # what optimizer.run() calls for supnerf, opt_pose=1
    loop_s = time.perf_counter() - t0
    per = timed.per_object()
    for (ann, cam), row in zip(chosen, per):
        key = f"{ann}_{cam}"
        row.update(object=[ann, cam], loop_iterations=len(optimizer.psnr_eval[key]),
                   psnr_ff=float(optimizer.psnr_eval[key][REG_ITERS]), psnr_last=float(optimizer.psnr_eval[key][-1]),
                   rot_err_deg_last=float(np.degrees(optimizer.R_eval[key][-1])),
                   trans_err_last=float(optimizer.T_eval[key][-1]))  # fmt: skip
    return per, loop_s


def authors_child(spec: dict) -> dict:
    """Build their dataset and optimiser as optimize_nuscenes.py does and time their loop."""
    import numpy as np
    import torch

    torch.set_num_threads(spec["threads"])
    random.seed(spec["seed"])  # get_random_pose2 (add_pose_err=2) draws with python's random
    np.random.seed(spec["seed"])  # preprocess_dataset permutes the cameras with numpy
    torch.manual_seed(spec["seed"])  # the sample jitter of every render

    data_nuscenes, optimizer_nuscenes, ckpt_dir, shims = _import_authors(spec, torch)
    hpams = _authors_hpams(spec, ckpt_dir)
    dataset, chosen, rejected, setup_data_s = _authors_dataset(spec, data_nuscenes, hpams)
    optimizer, build_s = _authors_optimizer(optimizer_nuscenes, dataset, hpams)
    per, loop_s = _time_their_loop(optimizer, chosen)
    return {
        "objects": [list(p) for p in chosen],
        "rejected_candidates": [list(p) for p in rejected],
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "num_opts": hpams["optimize"]["num_opts"],
        "setup_data_s": setup_data_s,
        "build_and_load_s": build_s,
        "loop_s": loop_s,
        "per_object": per,
        "shims": shims,
        "result_folder": optimizer.save_dir,
    }


# ----------------------------------------------------------------------------------------------
# The parent: objects, both sides, one table.
# ----------------------------------------------------------------------------------------------


def _version_of(dataroot: Path, version: str | None) -> str:
    if version:
        return version
    found = sorted(p.name for p in dataroot.iterdir() if p.is_dir() and p.name.startswith("v1.0-"))
    if len(found) != 1:
        raise SystemExit(f"--version: {dataroot} has {found or 'no v1.0-* folder'}; name one")
    return found[0]


def _threads_env(threads: int) -> dict:
    env = dict(os.environ)
    for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[k] = str(threads)
    return env


def _supbench(*args: str, env: dict | None = None) -> float:
    """``supbench ARGS`` (this checkout's CLI); returns the wall seconds of the command."""
    cmd = [sys.executable, "-m", "supnerf_bench.cli", *args]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env=env)
    return time.perf_counter() - t0


def _run_ours(args, table: Path, index: Path, out: Path, workers: int, threads: int) -> dict:
    import shutil

    shutil.rmtree(out, ignore_errors=True)  # a folder of an earlier run would be resumed, not timed
    cli = [
        "run", "--method", "supnerf", "--protocol", "release", "--checkpoint", str(Path(args.checkpoint).resolve()),
        "--data", str(table), "--objects", str(index), "--iters", str(args.iters), "--record", f"0,{args.iters}",
        "--seed", str(args.seed), "--workers", str(workers), "--batch-size", "1", "--device", "cpu",
        "--out", str(out), "--quiet",
    ]  # fmt: skip
    wall = _supbench(*cli, env=_threads_env(threads))
    run = json.loads((out / "run.json").read_text())
    if run["objects_this_run"] != args.objects:
        raise SystemExit(f"{out}: ran {run['objects_this_run']} objects, not {args.objects}")
    import pyarrow.parquet as pq

    rows = [r for p in sorted((out / "results").glob("part-*.parquet")) for r in pq.read_table(p).to_pylist()]
    # Each object's own seconds (its batch's start to the render after K steps; with workers, side by side).
    own = {r["object_id"]: r["seconds"] for r in rows if r["iteration"] == args.iters}
    return {"seconds": run["seconds"], "seconds_per_object": run["seconds_per_object"], "command_wall_s": wall,
            "command": "supbench " + " ".join(cli), "objects": sorted(own), "object_seconds": own,
            "threads_per_process": threads, "workers": workers}  # fmt: skip


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f}, {five:.2f}, {fifteen:.2f}"


def format_table(args, cpu: str, started: str, load_before: str, load_after: str, theirs: dict, ours1: dict,
                 oursw: dict) -> list[str]:  # fmt: skip
    """The printed table (and the lines under it) from the three measurements."""
    t_theirs = theirs["loop_s"] / args.objects
    lines = [
        f"# the authors' loop and ours, side by side ({started}; load average before {load_before}, "
        f"after {load_after})",
        f"CPU: {cpu}",
        f"objects: {args.objects} ({', '.join(f'{a[:8]}/{c}' for a, c in theirs['objects'])}); "
        f"iterations: FF + {args.iters} AdamW steps (their num_opts {theirs['num_opts']}); "
        f"threads: {args.threads}; torch {theirs['torch']}",
        "",
        "| loop | processes x threads | s per object | theirs / this |",
        "|---|---|---|---|",
        f"| theirs: optimize_objs_w_pose_unified | 1 x {theirs['threads']} | {t_theirs:.1f} | 1.00x |",
        f"| ours: supbench run --protocol release --workers 1 | 1 x {args.threads} | "
        f"{ours1['seconds_per_object']:.1f} | {t_theirs / ours1['seconds_per_object']:.2f}x |",
        f"| ours: supbench run --protocol release --workers {args.workers} | {args.workers} x 1 | "
        f"{oursw['seconds_per_object']:.1f} | {t_theirs / oursw['seconds_per_object']:.2f}x |",
        "",
        "theirs per object (s, data + loop): " + ", ".join(f"{r['total_s']:.1f}" for r in theirs["per_object"])
        + f"; their set-up (devkit, index of {len(theirs['objects']) + len(theirs['rejected_candidates'])} "
        f"candidates) {theirs['setup_data_s']:.1f} s, model + checkpoint {theirs['build_and_load_s']:.1f} s",
        "ours per object (s, each object's own time; the workers' run side by side): "
        + ", ".join(f"{ours1['object_seconds'][f'{a}_{c}']:.1f}" for a, c in theirs["objects"])
        + " (workers 1); "
        + ", ".join(f"{oursw['object_seconds'][f'{a}_{c}']:.1f}" for a, c in theirs["objects"])
        + f" (workers {args.workers})",
        f"our command wall time (start-up, load, loop): {ours1['command_wall_s']:.1f} s (workers 1), "
        f"{oursw['command_wall_s']:.1f} s (workers {args.workers}); theirs {theirs['command_wall_s']:.1f} s",
        f"candidates their index rejected: {len(theirs['rejected_candidates'])}; shims: {'; '.join(theirs['shims'])}",
    ]  # fmt: skip
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--authors-code", required=True, help="work tree of the authors' release (read only)")
    ap.add_argument("--dataroot", required=True, help="nuScenes-format dataroot with pred_instance/")
    ap.add_argument("--version", default=None, help="devkit version folder (default: the dataroot's only v1.0-*)")
    ap.add_argument("--checkpoint", required=True, help="a checkpoint in the release's format")
    ap.add_argument("--objects", type=int, default=4)
    ap.add_argument("--iters", type=int, default=46, help="AdamW steps after FF (theirs: num_opts = iters + 5)")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 2, help="torch threads of theirs and ours")
    ap.add_argument("--workers", type=int, default=2, help="our second configuration: N processes, one thread each")
    ap.add_argument("--table", default=None, help="our object table of the dataroot's val split (default: curate)")
    ap.add_argument("--work", default=None, help="working folder (default: a temporary one, removed)")
    ap.add_argument("--seed", type=int, default=0, help="candidate order, their random starts, our --seed")
    ap.add_argument("--json", default=None, help="also write every figure here")
    args = ap.parse_args(argv)
    if min(args.objects, args.iters, args.threads, args.workers) < 1:
        ap.error("--objects, --iters, --threads and --workers must be >= 1")
    sys.path.insert(0, str(ROOT))
    from supnerf_bench.hardware import cpu_description

    code = Path(args.authors_code).resolve()
    if not (code / "src" / "optimizer_nuscenes.py").is_file():
        ap.error(f"--authors-code {code}: no src/optimizer_nuscenes.py")
    if code == ROOT or ROOT in code.parents:
        ap.error("--authors-code: their work tree must live outside this repository")
    dataroot = Path(args.dataroot).resolve()
    version = _version_of(dataroot, args.version)
    tmp = None if args.work else tempfile.TemporaryDirectory(prefix="authors-loop-")
    work = Path(args.work or tmp.name).resolve()
    work.mkdir(parents=True, exist_ok=True)
    load_before = _load()
    started = time.strftime("%Y-%m-%d %H:%M:%S")

    table = Path(args.table).resolve() if args.table else work / "table"
    if not args.table and not (table / "objects_index.json").is_file():
        _supbench("curate", "nuscenes", "--dataroot", str(dataroot), "--version", version, "--split", "val",
                  "--out", str(table), "--quiet")  # fmt: skip
    pairs = [tuple(p) for p in json.loads((table / "objects_index.json").read_text())["all_valid_samples"]]
    random.Random(args.seed).shuffle(pairs)

    # 1. theirs, in a fresh process (their sys.path, modules and shims stay there)
    spec = {"authors_code": str(code), "dataroot": str(dataroot), "version": version,
            "checkpoint": str(Path(args.checkpoint).resolve()), "objects": args.objects, "iters": args.iters,
            "threads": args.threads, "seed": args.seed, "candidates": pairs, "work": str(work / "authors")}  # fmt: skip
    (work / "authors").mkdir(exist_ok=True)
    (work / "authors_spec.json").write_text(json.dumps(spec))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, __file__, CHILD_FLAG, str(work / "authors_spec.json")], check=True,
                   env=_threads_env(args.threads))  # fmt: skip
    theirs = json.loads((work / "authors_result.json").read_text())
    theirs["command_wall_s"] = time.perf_counter() - t0
    index = work / "objects.json"
    index.write_text(json.dumps({"all_valid_samples": theirs["objects"]}, indent=1))

    # 2-3. ours on the same objects, iterations and thread budget
    ours1 = _run_ours(args, table, index, work / "ours-1", 1, args.threads)
    oursw = _run_ours(args, table, index, work / f"ours-{args.workers}w", args.workers, 1)
    if not ours1["objects"] == oursw["objects"] == sorted(f"{a}_{c}" for a, c in theirs["objects"]):
        raise SystemExit(f"other objects: theirs {theirs['objects']}, ours {ours1['objects']} {oursw['objects']}")
    load_after = _load()

    t_theirs = theirs["loop_s"] / args.objects
    cpu = cpu_description()
    print("\n".join(format_table(args, cpu, started, load_before, load_after, theirs, ours1, oursw)))
    if args.json:
        record = {"started": started, "load_before": load_before, "load_after": load_after, "cpu": cpu,
                  "objects": args.objects, "iters": args.iters, "threads": args.threads, "theirs": theirs,
                  "ours_one_process": ours1, f"ours_{args.workers}_workers": oursw,
                  "ratio_one_process": t_theirs / ours1["seconds_per_object"],
                  "ratio_workers": t_theirs / oursw["seconds_per_object"]}  # fmt: skip
        Path(args.json).write_text(json.dumps(record, indent=1))
    if tmp is not None:
        tmp.cleanup()
    return 0


def child_or_main(flag: str, child, main_fn, result_name: str) -> int:
    """``argv == [flag, SPEC.json]``: run ``child(spec)`` (the authors' side, in its own process) and write
    its result beside the spec as ``result_name``; otherwise the harness's ``main_fn()``."""
    if len(sys.argv) == 3 and sys.argv[1] == flag:
        spec_path = Path(sys.argv[2])
        result = child(json.loads(spec_path.read_text()))
        (spec_path.parent / result_name).write_text(json.dumps(result, indent=1))
        return 0
    return main_fn()


if __name__ == "__main__":
    raise SystemExit(child_or_main(CHILD_FLAG, authors_child, main, "authors_result.json"))
