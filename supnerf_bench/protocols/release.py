"""``supbench run --protocol release``: the authors' released checkpoints, run as their code runs them.

The release's pipeline (:mod:`supnerf_bench.models.release.pipeline`) works on full images: an
image, an occupancy mask (1 target, 0 another instance, -1 none), a lidar depth map, ``K`` and
the projected ground-truth box. An object table row holds the square crop around the target
instead, so each object's full-size inputs are rebuilt from its row:

* image: the crop pasted at ``crop_box``. Every pixel that is not the target is set to white by
  the release before anything reads it, so what lies outside the crop never matters.
* occupancy: the crop's labels (0 background -> -1, 1 target -> 1, 2 unknown -> 0), -1 outside
  the crop. The target mask lies wholly inside the crop; an occluder pixel that is inside the
  release's render ROI but outside the crop counts as background here (the crop's margin is the
  release's ROI margin, so this is a band of at most a few pixels).
* depth map: the row's ``lidar_uvz`` at pixel ``(int(u), int(v))`` (the nearest return where
  two fall on one pixel). These are the returns inside the target mask and inside the box with
  its bottom 10 % removed; the release takes every return inside the mask, so its DE here is on
  the toolkit's point set.
* box: ``box2d_gt`` (the projected box extent) truncated to integers, as the release casts it.

Iterations: ``iteration`` k is the number of AdamW steps after FF in both protocols;
``release_iteration`` is the release's loop index of the same state (SUP-NeRF: 3 for FF, 4 + k
after k steps, so the paper's "50it" is k = 46; AutoRF: k).

Metrics: the pipeline returns its renders at the recorded loop indices; the predictor hands them to
the one evaluator (:mod:`supnerf_bench.evaluation.evaluator`) as estimates with the release
convention's inputs, which scores both the toolkit's metrics (SPEC 6) and the release's logged ones
(channel-summed PSNR, DE of ray distance against lidar z-depth).

Start poses: each object's own (:func:`~supnerf_bench.evaluation.starts.decide_starts`): the true
pose, its matched detection, or the release's random start for that object, drawn from its own
seed whatever the rest of its batch does (an unmatched object under ``--init detections`` starts
exactly as under ``--init random``).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from supnerf_bench.evaluation.estimates import BatchEstimates, IterationEstimate, ReleaseConventionInputs
from supnerf_bench.evaluation.evaluator import score_iteration
from supnerf_bench.evaluation.metrics import psnr_foreground
from supnerf_bench.evaluation.seeds import object_seed
from supnerf_bench.evaluation.starts import StartPose
from supnerf_bench.fileio import CheckpointFile
from supnerf_bench.models.data import ObjectTable
from supnerf_bench.models.release import (
    ReleaseInputs,
    ReleaseProtocolConfig,
    ReleaseRun,
    iteration_after_steps,
    run_release_protocol,
)
from supnerf_bench.protocols.base import Predictor, Progress, Protocol, load_run_table, resolve_init, resolve_iterations

# The release's ROI margin per dataset (nuScenes 5 px; KITTI and Waymo 15 px).
ROI_MARGIN = {"nuscenes": 5, "kitti": 15, "waymo": 15}
# Default record for the release protocol: its FF and the loop indices 20 and 50 of the paper.
RELEASE_RECORD_INDICES = (20, 50)


def default_steps(arch: str, reg_iters: int = 3) -> tuple[int, tuple[int, ...]]:
    """(iterations, record) in AdamW steps after FF that reach the paper's loop indices 20 and 50."""
    cfg = ReleaseProtocolConfig.paper(arch)
    steps = [0] + [
        next(k for k in range(idx + 1) if iteration_after_steps(cfg, k) >= idx) for idx in RELEASE_RECORD_INDICES
    ]
    return max(steps), tuple(steps)


def row_to_full_inputs(table: ObjectTable, i: int) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Image ``[H, W, 3]`` float32 in [0, 1], occupancy ``[H, W]`` in {-1, 0, 1}, depth ``[H, W]`` of
    row ``i``."""
    r = table.rows[i]
    h, w = (int(v) for v in r["image_hw"])
    rgb, occ = table.crops(i)
    x0, y0, x1, y1 = (int(v) for v in r["crop_box"])
    image = np.ones((h, w, 3), dtype=np.float32)
    labels = np.full((h, w), -1.0, dtype=np.float32)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if sx1 > sx0 and sy1 > sy0:
        image[sy0:sy1, sx0:sx1] = rgb[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0].astype(np.float32) / 255.0
        crop_occ = occ[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0]
        labels[sy0:sy1, sx0:sx1] = np.select([crop_occ == 1, crop_occ == 2], [1.0, 0.0], -1.0)
    depth = np.zeros((h, w), dtype=np.float32)
    uvz = np.asarray(r["lidar_uvz"], dtype=np.float32).reshape(-1, 3)
    if len(uvz):
        u, v = uvz[:, 0].astype(np.int64), uvz[:, 1].astype(np.int64)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (uvz[:, 2] > 0)
        # Farthest first, so that the nearest return on a pixel is written last and kept.
        order = np.argsort(-uvz[ok, 2], kind="stable")
        depth[v[ok][order], u[ok][order]] = uvz[ok, 2][order]
    return torch.from_numpy(image), torch.from_numpy(labels), depth


def release_inputs(table: ObjectTable, indices: list[int], pose_init: list[np.ndarray | None]) -> ReleaseInputs:
    """The release's dataset sample for the table rows ``indices`` (see the module docstring)."""
    images, masks, depths = [], [], []
    for i in indices:
        img, occ, depth = row_to_full_inputs(table, i)
        images.append(img)
        masks.append(occ)
        depths.append(depth)
    rows = [table.rows[i] for i in indices]

    def stack(key: str, shape: tuple[int, ...]) -> torch.Tensor:
        return torch.tensor(np.array([np.reshape(r[key], shape) for r in rows]), dtype=torch.float32)

    R, T = stack("R_o2c", (3, 3)), stack("T_o2c", (3,))
    pose_gt = torch.cat([R, T.unsqueeze(-1)], dim=-1)
    init = None
    if any(p is not None for p in pose_init):
        if not all(p is not None for p in pose_init):
            raise ValueError("pose_init: give a start pose for every object of a batch, or none")
        init = torch.tensor(np.stack(pose_init), dtype=torch.float32)
    box = np.trunc(np.array([r["box2d_gt"] for r in rows], dtype=np.float64)).astype(np.int64)
    return ReleaseInputs(
        images=images,
        masks_occ=masks,
        depth_maps=depths,
        K=stack("K", (3, 3)),
        box2d=box,
        wlh=stack("wlh", (3,)),
        pose_gt=pose_gt,
        pose_init=init,
    )


def toolkit_psnr(rgb: torch.Tensor, rgb_tgt: torch.Tensor, occ: torch.Tensor) -> np.ndarray:
    """The toolkit's PSNR ``[B]`` (SPEC 6) of release renders ``[B, R, 3]``: per-channel mean squared
    error over the target pixels (``occ [B, R]`` > 0), as
    :func:`~supnerf_bench.evaluation.metrics.psnr_foreground`."""
    return psnr_foreground(rgb.detach().double(), rgb_tgt.double(), occ > 0).cpu().numpy()


def iteration_estimates(
    run: ReleaseRun, iters: list[int], steps: dict[int, int] | None = None
) -> list[IterationEstimate]:
    """The estimates of a :class:`ReleaseRun` at its loop indices ``iters`` (renders kept there), with the
    release convention's inputs; ``steps``: loop index -> the AdamW steps after FF it is recorded as
    (default: the loop index)."""
    out = []
    for it in iters:
        r, o2c = run.renders[it], run.o2c[it]
        out.append(
            IterationEstimate(
                iteration=int(it if steps is None else steps[it]),
                seconds=0.0,
                R_o2c=o2c[:, :, :3],
                T_o2c=o2c[:, :, 3],
                shape_code=run.shape[it],
                texture_code=run.texture[it],
                rgb=r.rgb,
                rgb_target=run.rgb_tgt,
                foreground=run.occ_tgt > 0,
                lidar_depth=list(r.lidar_z_depth),
                lidar_z=list(run.lidar_z),
                release=ReleaseConventionInputs(int(it), run.occ_tgt, list(r.lidar_ray_depth)),
            )
        )
    return out


@dataclass
class ReleaseMetrics:
    """The metrics of a :class:`~supnerf_bench.models.release.ReleaseRun` at the loop indices ``iters [I]``,
    as the one evaluator scores them (:func:`~supnerf_bench.evaluation.evaluator.score_iteration`).

    Toolkit convention (SPEC 6): ``psnr`` (per-channel mean), ``rot_err_deg``, ``depth_err_z`` (mean
    |z-depth - lidar z|, m) and ``depth_err_z_sum``; the release's: ``psnr_release`` (channel-summed),
    ``rot_err_rad``, ``trans_err`` (m, its float32 arithmetic, as it logs it), ``depth_err_release``
    (|ray distance - lidar z|). All ``[I, B]`` float64; ``lidar_count [B]`` lidar points per object.
    """

    iters: np.ndarray
    psnr: np.ndarray
    rot_err_deg: np.ndarray
    trans_err: np.ndarray
    depth_err_z: np.ndarray
    depth_err_z_sum: np.ndarray
    psnr_release: np.ndarray
    rot_err_rad: np.ndarray
    depth_err_release: np.ndarray
    lidar_count: np.ndarray

    def index(self, it: int) -> int:
        """Row of loop index ``it``."""
        return int(np.flatnonzero(self.iters == it)[0])


def release_metrics(run: ReleaseRun, iters: list[int] | None = None) -> ReleaseMetrics:
    """Both conventions' metrics of ``run`` at the loop indices ``iters`` (default: every kept render)."""
    iters = sorted(run.renders) if iters is None else list(iters)
    R_true, T_true = run.pose_gt[:, :, :3], run.pose_gt[:, :, 3]
    scores = [score_iteration(e, R_true, T_true) for e in iteration_estimates(run, iters)]
    B = run.o2c.shape[1]

    def stack(name: str) -> np.ndarray:
        return np.stack([getattr(m, name) for m in scores]) if scores else np.zeros((0, B))

    return ReleaseMetrics(
        iters=np.asarray(iters, dtype=np.int64),
        psnr=stack("psnr"),
        rot_err_deg=stack("rot_error_deg"),
        trans_err=stack("trans_error_release"),
        depth_err_z=stack("depth_error"),
        depth_err_z_sum=stack("depth_error_sum"),
        psnr_release=stack("psnr_release"),
        rot_err_rad=stack("rot_error_rad_release"),
        depth_err_release=stack("depth_error_release"),
        lidar_count=run.lidar_count,
    )


RELEASE_ARCH = {"supnerf": "supnerf", "autorf": "autorfmix", "autorf-fcos": "autorfmix"}


def release_precision(cfg: Any) -> str:
    """``--precision`` of a release run (default float32; ``auto`` by the hardware, tf32 on a CUDA device
    without bf16); ``tf32`` needs a CUDA device."""
    from supnerf_bench.hardware import resolve_precision

    precision = resolve_precision(cfg.toolkit.precision, cfg.common.device, tf32=True)
    if precision == "tf32" and not str(cfg.common.device).startswith("cuda"):
        raise ValueError(
            f"--precision tf32: TensorFloat-32 is a CUDA matmul mode (got --device {cfg.common.device}); "
            "on the CPU use float32 (exact) or bfloat16"
        )
    return precision


class ReleasePredictor(Predictor):
    """An authors' checkpoint on an object table, run as their code runs it (module docstring)."""

    conventions: ClassVar[dict[str, str]] = {
        "iteration": "AdamW steps of test-time optimisation after FF (0: FF), as the toolkit counts",
        "release_iteration": "the release's own loop index of the same state (SUP-NeRF: FF = 3, 4 + k after k steps)",
        "metrics": "psnr, depth_error*: the toolkit's definitions; psnr_release, depth_error_release: the paper's "
        "(PSNR of the channel-summed squared error, DE of ray distance against lidar z-depth)",
        "reported": "metric_convention paper: reported_iteration is the loop index (FF: 0), reported_psnr "
        "psnr_release with non-positive or infinite values counted 0 and reported_depth_error_sum "
        "depth_error_release times depth_points, as the release's collect_eval_results aggregates them",
    }

    def __init__(self, cfg: Any, checkpoint: CheckpointFile) -> None:
        from supnerf_bench.models.release import load_release_checkpoint

        c = cfg.common
        self.ckpt = load_release_checkpoint(
            checkpoint.path, arch=RELEASE_ARCH[c.method], trust=c.trust_checkpoint, loaded=checkpoint, device=c.device
        )
        pcfg = replace(
            ReleaseProtocolConfig.paper(self.ckpt.arch), standardize_quaternion=cfg.release.standardize_quaternion
        )
        self.iters, self.record = resolve_iterations(cfg, *default_steps(self.ckpt.arch))
        self.pcfg = replace(pcfg, num_iters=iteration_after_steps(pcfg, self.iters) + 1)
        self.init, self.detections = resolve_init(cfg, "detections" if c.method == "autorf-fcos" else "random")
        self.table = load_run_table(cfg)
        self.method, self.seed, self.precision = c.method, c.seed, release_precision(cfg)
        from supnerf_bench.hardware import precision_warning

        self.warning = precision_warning(self.precision, c.device)

    def describe(self, objects: int, done: int, cfg: Any) -> str:
        return (
            f"run {cfg.common.method} (release protocol, {self.ckpt.arch} checkpoint) on {objects} objects of "
            f"{cfg.common.data} ({done} already done), FF + {self.iters} AdamW steps (release loop "
            f"iterations 0..{self.pcfg.num_iters - 1}), init {self.init}, device {cfg.common.device}, "
            f"precision {self.precision}"
        )

    def resolved(self) -> dict:
        protocol_cfg = {k: v for k, v in asdict(self.pcfg).items() if k not in ("render_chunk", "encoder_chunk")}
        return {**super().resolved(), "release": protocol_cfg, "precision": self.precision}

    def model_card(self) -> dict:
        return {"method": self.method, "arch": self.ckpt.arch, "config_sections": None, "parameters": None}

    def run_fields(self) -> dict:
        return {"release_iterations": {str(k): iteration_after_steps(self.pcfg, k) for k in self.record}}

    def start_poses(self, rows: list[dict], starts: list[StartPose], seeds: list[int], cfg) -> list[np.ndarray] | None:
        """``[3, 4]`` O2C start poses for the release's loop, or None for its own random starts when every
        object starts at random (the release's path, bit for bit); a random start among given ones is the
        same draw of that object's seed (:func:`~supnerf_bench.models.release.refiner.start_poses`)."""
        from supnerf_bench.models.release.refiner import start_poses

        if all(s.R is None for s in starts):
            return None
        out = []
        for r, s, seed in zip(rows, starts, seeds):
            if s.R is not None:
                out.append(s.o2c)
                continue
            K = torch.tensor(np.reshape(r["K"], (1, 3, 3)), dtype=torch.float32)
            box = np.trunc(np.array([r["box2d_gt"]], dtype=np.float64)).astype(np.int64)
            out.append(start_poses(K, box, None, [seed], cfg)[0].numpy().astype(np.float64))
        return out

    def predict(self, indices: list[int], starts: list[StartPose], progress: Progress | None = None) -> BatchEstimates:
        rows = [self.table.rows[i] for i in indices]
        t0 = time.perf_counter()
        cfg = self.pcfg
        dataset = rows[0]["dataset"]
        if dataset in ROI_MARGIN and cfg.roi_margin != ROI_MARGIN[dataset]:
            cfg = replace(cfg, roi_margin=ROI_MARGIN[dataset])
        seeds = [object_seed(self.seed, r["object_id"], "sha256") for r in rows]
        inputs = release_inputs(self.table, indices, self.start_poses(rows, starts, seeds, cfg) or [None] * len(rows))
        loop_index = {k: iteration_after_steps(cfg, k) for k in self.record}
        recorded_loop = set(loop_index.values())
        device = next(self.ckpt.model.parameters()).device
        stamps: dict[int, float] = {}

        def on_iteration(it: int) -> None:
            if it in recorded_loop:
                if device.type == "cuda":  # the time of work done, not of work queued
                    torch.cuda.synchronize(device)
                stamps[it] = time.perf_counter()
            if progress is not None:
                progress((it + 1) / cfg.num_iters)

        # Only the recorded iterations' renders are kept (and their depth metric rendered).
        run = run_release_protocol(
            self.ckpt.model,
            self.ckpt.mean_shape,
            self.ckpt.mean_texture,
            inputs,
            cfg,
            seeds=seeds,
            keep_renders=recorded_loop,
            precision=self.precision,
            on_iteration=on_iteration,
        )
        steps = {it: k for k, it in loop_index.items()}
        estimates = iteration_estimates(run, [loop_index[k] for k in self.record], steps)
        for e in estimates:
            e.seconds = stamps[loop_index[e.iteration]] - t0
        return BatchEstimates(estimates, list(starts))


class ReleaseProtocol(Protocol):
    """The authors' released checkpoints, run as their code runs them (module docstring).

    Runs on ``--device cpu``, ``cuda`` or ``cuda:N`` (on the CPU bit for bit the release's
    arithmetic) with ``--precision float32`` (default), ``bfloat16`` (autocast of the decoder) or
    ``tf32`` (CUDA only).
    """

    name = "release"
    label = " (release)"
    foreign_hint = "; the release protocol has the release's fixed settings"

    def recognises(self, checkpoint: CheckpointFile) -> bool:
        from supnerf_bench.models.release import is_release_checkpoint

        return is_release_checkpoint(checkpoint.content)

    def check(self, cfg: Any) -> None:
        super().check(cfg)
        release_precision(cfg)  # tf32 off CUDA: refused before anything is loaded

    def load(self, cfg: Any, checkpoint: CheckpointFile) -> ReleasePredictor:
        return ReleasePredictor(cfg, checkpoint)

    def default_workers(self, cfg: Any, cores: int) -> int | None:
        # The release's loop gains nothing from batching on a CPU: its gain there is in the cores.
        return cores if cfg.common.engine == "local" and cfg.common.device == "cpu" else None

    def batch_size(self, cfg: Any, size: int) -> int:
        # One object per batch with CPU workers, so that parts (and the bar) advance object by object.
        c = cfg.common
        return 1 if c.engine == "local" and (c.workers or 1) > 1 and c.device == "cpu" else size

    def load_model(self, path: Path, trust: bool = False, loaded: CheckpointFile | None = None) -> Any:
        from supnerf_bench.models.release import load_release_checkpoint

        return load_release_checkpoint(path, trust=trust, loaded=loaded).model.eval()

    def field(self, model: Any, shape_code: np.ndarray, texture_code: np.ndarray, wlh: np.ndarray, sampling: str):
        from supnerf_bench.protocols.release_fields import release_field

        return release_field(model, shape_code, texture_code, wlh)

    def render_views(self, model: Any, codes: tuple[np.ndarray, np.ndarray], wlh: np.ndarray, cameras: tuple, **kw):
        from supnerf_bench.protocols.release_fields import render_release_views

        R, T, K, size = cameras
        return render_release_views(model, *codes, wlh, R, T, K, size)
