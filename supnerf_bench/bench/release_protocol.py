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

Metrics: the pipeline returns its renders at the recorded loop indices; :func:`release_metrics`
computes from them the toolkit's metrics (:mod:`supnerf_bench.bench.metrics`, SPEC 6) and the
release's logged ones (channel-summed PSNR, DE of ray distance against lidar z-depth).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from supnerf_bench.bench.detections import resolve_start_poses
from supnerf_bench.bench.metrics import (
    depth_error_at_points,
    psnr_foreground,
    psnr_from_mse_release,
    release_depth_error,
    release_psnr_mse,
    release_rotation_error_rad,
    release_translation_error_m,
    rotation_error_deg,
)
from supnerf_bench.bench.run_folder import ResultRow
from supnerf_bench.bench.seeds import object_seed
from supnerf_bench.models.data import ObjectTable
from supnerf_bench.models.release import (
    ReleaseCheckpoint,
    ReleaseInputs,
    ReleaseProtocolConfig,
    ReleaseRun,
    iteration_after_steps,
    run_release_protocol,
)
from supnerf_bench.models.release.refiner import R_UNIT

# The release's ROI margin per dataset (nuScenes 5 px; KITTI and Waymo 15 px).
ROI_MARGIN = {"nuscenes": 5, "kitti": 15, "waymo": 15}
# Default record for the release protocol: its FF and the loop indices 20 and 50 of the paper.
RELEASE_RECORD_INDICES = (20, 50)


@dataclass
class ReleaseContext:
    """A loaded release run: checkpoint, protocol settings, the table and the detections."""

    ckpt: ReleaseCheckpoint
    cfg: ReleaseProtocolConfig
    table: ObjectTable
    dets: dict | None
    iters: int
    record: tuple[int, ...]
    init: str
    method: str
    seed: int
    precision: str = "float32"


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


def release_inputs(table: ObjectTable, chunk: list[int], pose_init: list[np.ndarray | None]) -> ReleaseInputs:
    """The release's dataset sample for the table rows ``chunk`` (see the module docstring)."""
    images, masks, depths = [], [], []
    for i in chunk:
        img, occ, depth = row_to_full_inputs(table, i)
        images.append(img)
        masks.append(occ)
        depths.append(depth)
    rows = [table.rows[i] for i in chunk]

    def stack(key: str, shape: tuple[int, ...]) -> torch.Tensor:
        return torch.tensor(np.array([np.reshape(r[key], shape) for r in rows]), dtype=torch.float32)

    R, T = stack("R_o2c", (3, 3)), stack("T_o2c", (3,))
    pose_gt = torch.cat([R, T.unsqueeze(-1)], dim=-1)
    init = None
    if any(p is not None for p in pose_init):
        if not all(p is not None for p in pose_init):
            raise ValueError("pose_init: give a start pose for every object of a chunk, or none")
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
    :func:`~supnerf_bench.bench.metrics.psnr_foreground`."""
    return psnr_foreground(rgb.detach().double(), rgb_tgt.double(), occ > 0).cpu().numpy()


@dataclass
class ReleaseMetrics:
    """The metrics of a :class:`~supnerf_bench.models.release.ReleaseRun` at the loop indices ``iters [I]``.

    Toolkit convention (SPEC 6): ``psnr`` (per-channel mean), ``rot_err_deg``, ``trans_err`` (m),
    ``depth_err_z`` (mean |z-depth - lidar z|, m) and ``depth_err_z_sum``; the release's:
    ``psnr_release`` (channel-summed), ``rot_err_rad``, ``depth_err_release`` (|ray distance -
    lidar z|). All ``[I, B]`` float64; ``lidar_count [B]`` lidar points per object.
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
    """Both conventions' metrics of ``run`` at the loop indices ``iters`` (default: every kept render).

    Per recorded iteration the device-side parts (PSNRs' squared errors, RE, TE, the rendered
    depths at the lidar pixels) are computed where the run's tensors are, and read back to the host
    in one copy; the rest is the host arithmetic of :mod:`~supnerf_bench.bench.metrics` (the
    release's numpy sums). On the CPU the copy is a no-op and every value is unchanged.
    """
    iters = sorted(run.renders) if iters is None else list(iters)
    gt = run.pose_gt
    counts = [len(z) for z in run.lidar_z]
    rows: dict[str, list] = {
        k: []
        for k in (
            "psnr",
            "rot_err_deg",
            "trans_err",
            "depth_err_z",
            "depth_err_z_sum",
            "psnr_release",
            "rot_err_rad",
            "depth_err_release",
        )
    }
    for it in iters:
        r, o2c = run.renders[it], run.o2c[it]
        with torch.no_grad():
            # float32 values widened to float64 are exact, so one float64 copy carries them all.
            parts = [
                psnr_foreground(r.rgb.detach().double(), run.rgb_tgt.double(), run.occ_tgt > 0),
                release_psnr_mse(r.rgb.detach(), run.rgb_tgt, run.occ_tgt).double(),
                rotation_error_deg(o2c[:, :, :3].double(), gt[:, :, :3].double()),
                # The release's float32 RE / TE (its logs); TE is one value for both conventions.
                release_rotation_error_rad(o2c[:, :, :3], gt[:, :, :3]).double(),
                release_translation_error_m(o2c[:, :, 3], gt[:, :, 3]).double(),
                *(d.detach().double() for d in r.lidar_z_depth),
                *(d.detach().double() for d in r.lidar_ray_depth),
            ]
            host = torch.cat([p.reshape(-1) for p in parts]).cpu().numpy()
        B = len(counts)
        psnr, mse, re_deg, re_rad, te = (host[i * B : (i + 1) * B] for i in range(5))
        lidar = np.split(host[5 * B :], np.cumsum(counts + counts)[:-1])
        z_depth, ray_depth = lidar[:B], [d.astype(np.float32) for d in lidar[B:]]
        rows["psnr"].append(psnr)
        rows["psnr_release"].append(psnr_from_mse_release(mse))
        rows["rot_err_deg"].append(re_deg)
        rows["rot_err_rad"].append(re_rad)
        rows["trans_err"].append(te)
        de_z = [depth_error_at_points(d, z) for d, z in zip(z_depth, run.lidar_z)]
        rows["depth_err_z_sum"].append(np.asarray([s for s, _ in de_z]))
        rows["depth_err_z"].append(np.asarray([m for _, m in de_z]))
        rows["depth_err_release"].append(
            np.asarray([release_depth_error(d, z) for d, z in zip(ray_depth, run.lidar_z)], dtype=np.float64)
        )
    B = run.o2c.shape[1]
    return ReleaseMetrics(
        iters=np.asarray(iters, dtype=np.int64),
        lidar_count=run.lidar_count,
        **{k: np.stack(v) if v else np.zeros((0, B)) for k, v in rows.items()},
    )


def evaluate_release_chunk(
    ctx: ReleaseContext, chunk: list[int], progress: Callable[[float], None] | None = None
) -> list[ResultRow]:
    """The release protocol on the table rows ``chunk`` as one batch: result rows at ``ctx.record``.

    A row's ``seconds`` is the batch's time from its start to the end of that row's recorded
    iteration, per object (FF's row: the encoder, the refiner and FF's render; the last one: the
    whole batch). ``progress`` is called with the share of the batch's loop done, in ``(0, 1]``.
    """
    rows = [ctx.table.rows[i] for i in chunk]
    t0 = time.perf_counter()
    found, matched = resolve_start_poses(rows, ctx.init, ctx.dets)
    starts = [None if s is None else np.concatenate([s[0], np.reshape(s[1], (3, 1))], axis=1) for s in found]
    if ctx.init == "detections" and any(s is not None for s in starts):
        # Unmatched objects start where a random start would put them: at the ROI centre, 20 m
        # deep, facing the camera (the release has no such object: its FCOS3D list is matched
        # beforehand); they are counted in run.json. With no match at all, every object takes the
        # release's own random start.
        starts = [_fallback_start(r) if s is None else s for s, r in zip(starts, rows)]
    inputs = release_inputs(ctx.table, chunk, starts)
    dataset = rows[0]["dataset"]
    cfg = ctx.cfg
    if dataset in ROI_MARGIN and cfg.roi_margin != ROI_MARGIN[dataset]:
        from dataclasses import replace

        cfg = replace(cfg, roi_margin=ROI_MARGIN[dataset])
    seeds = [object_seed(ctx.seed, r["object_id"], "release") for r in rows]
    loop_index = {k: iteration_after_steps(cfg, k) for k in ctx.record}
    recorded_loop = set(loop_index.values())
    device = next(ctx.ckpt.model.parameters()).device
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
        ctx.ckpt.model,
        ctx.ckpt.mean_shape,
        ctx.ckpt.mean_texture,
        inputs,
        cfg,
        seeds=seeds,
        keep_renders=recorded_loop,
        precision=ctx.precision,
        on_iteration=on_iteration,
    )
    m = release_metrics(run)
    # The rows read poses and codes one by one: from one host copy of the run.
    run = run.to_host()
    out = []
    for k in ctx.record:
        it = loop_index[k]
        j = m.index(it)
        secs = (stamps[it] - t0) / len(rows)
        for b, r in enumerate(rows):
            n = int(m.lidar_count[b])
            o2c = run.o2c[it, b].numpy().astype(np.float64)
            out.append(
                ResultRow.reported_as_release(
                    method=ctx.method,
                    dataset=r["dataset"],
                    split=r["split"],
                    object_id=r["object_id"],
                    instance_id=r["instance_id"],
                    iteration=int(k),
                    psnr=float(m.psnr[j, b]),
                    depth_error=float(m.depth_err_z_sum[j, b] / n) if n else float("nan"),
                    depth_error_sum=float(m.depth_err_z_sum[j, b]),
                    depth_points=n,
                    rot_error_deg=float(m.rot_err_deg[j, b]),
                    trans_error_m=float(m.trans_err[j, b]),
                    R_o2c=o2c[:, :3].ravel().tolist(),
                    T_o2c=o2c[:, 3].tolist(),
                    seconds=secs,
                    init_matched=matched[b],
                    shape_code=run.shape[it, b].tolist(),
                    texture_code=run.texture[it, b].tolist(),
                    protocol="release",
                    release_iteration=it,
                    psnr_release=float(m.psnr_release[j, b]),
                    depth_error_release=float(m.depth_err_release[j, b]) if n else float("nan"),
                )
            )
    return out


def _fallback_start(row: dict) -> np.ndarray:
    K = np.reshape(row["K"], (3, 3))
    x0, y0, x1, y1 = (float(v) for v in row["box2d_gt"])
    centre = np.linalg.inv(K) @ np.array([(x0 + x1) / 2 * 20.0, (y0 + y1) / 2 * 20.0, 20.0])
    return np.concatenate([R_UNIT, centre[:, None]], axis=1)
