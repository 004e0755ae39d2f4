"""The one evaluator: a predictor's estimates (:mod:`~supnerf_bench.evaluation.estimates`) scored into result rows.

Every protocol's batch goes through :func:`score_batch`, so a row means the same whichever method
or protocol made it: PSNR, DE, RE and TE in the toolkit's definitions (SPEC 6,
:mod:`~supnerf_bench.evaluation.metrics`) for all, and, where the predictor gives their inputs, the
paper's (the authors' release's) definitions beside them, which then fill the ``reported_*`` columns
(:class:`~supnerf_bench.evaluation.rows.ResultRow`).

Arithmetic: the toolkit's metrics in float64 of the estimates (float32 values widen exactly), against
the true pose rounded to float32 as every model reads it; the release's in its own float32, as its
code logs them. The device-side parts of one recorded iteration are read back to the host in one copy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from supnerf_bench.evaluation.estimates import BatchEstimates, CrossViewEstimate, IterationEstimate
from supnerf_bench.evaluation.metrics import (
    depth_error_at_points,
    psnr_foreground,
    psnr_from_mse_release,
    release_depth_error,
    release_psnr_mse,
    release_rotation_error_rad,
    release_translation_error_m,
    rotation_error_deg,
    translation_error_m,
)
from supnerf_bench.evaluation.rows import ResultRow

Render = tuple[dict, int, np.ndarray, np.ndarray]  # (table row, iteration, rgb [G*G, 3], depth [G*G])


@dataclass
class IterationScores:
    """The metrics of ``B`` objects at one recorded iteration, each ``[B]`` float64 on the host.

    Toolkit convention (SPEC 6): ``psnr`` (dB, per-channel mean over the foreground),
    ``depth_error_sum`` (m, over ``depth_points`` lidar points), ``depth_error`` (their mean; NaN
    without points), ``rot_error_deg``, ``trans_error_m``. The release's (``None`` where the predictor
    gives no release inputs): ``psnr_release`` (channel-summed), ``rot_error_rad_release``,
    ``trans_error_release`` (its float32 arithmetic), ``depth_error_release`` (ray distance vs lidar z).
    """

    psnr: np.ndarray
    depth_error_sum: np.ndarray
    depth_points: np.ndarray
    depth_error: np.ndarray
    rot_error_deg: np.ndarray
    trans_error_m: np.ndarray
    psnr_release: np.ndarray | None = None
    rot_error_rad_release: np.ndarray | None = None
    trans_error_release: np.ndarray | None = None
    depth_error_release: np.ndarray | None = None


def true_poses(rows: list[dict], device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """The rows' true poses ``R [B, 3, 3]``, ``T [B, 3]``, rounded to float32 as every model reads them."""
    R = torch.tensor(np.array([np.reshape(r["R_o2c"], (3, 3)) for r in rows]), dtype=torch.float32, device=device)
    T = torch.tensor(np.array([np.reshape(r["T_o2c"], (3,)) for r in rows]), dtype=torch.float32, device=device)
    return R, T


@torch.no_grad()
def score_iteration(est: IterationEstimate, R_true: torch.Tensor, T_true: torch.Tensor) -> IterationScores:
    """Both conventions' metrics of one recorded iteration (see the module docstring)."""
    B = est.R_o2c.shape[0]
    dev = est.R_o2c.device
    R_true, T_true = R_true.to(dev), T_true.to(dev)
    counts = [len(z) for z in est.lidar_z]
    rel = est.release
    parts = [
        psnr_foreground(est.rgb.detach().double(), est.rgb_target.double(), est.foreground),
        rotation_error_deg(est.R_o2c.double(), R_true.double()),
        translation_error_m(est.T_o2c.double(), T_true.double()),
        *(d.detach().reshape(-1).double() for d in est.lidar_depth),
    ]
    if rel is not None:
        # The release's float32 values (its logs), widened exactly for the one host copy.
        parts += [
            release_psnr_mse(est.rgb.detach(), est.rgb_target, rel.occupancy).double(),
            release_rotation_error_rad(est.R_o2c, R_true).double(),
            release_translation_error_m(est.T_o2c, T_true).double(),
            *(d.detach().reshape(-1).double() for d in rel.ray_depth),
        ]
    host = torch.cat([p.reshape(-1) for p in parts]).cpu().numpy()
    psnr, re_deg, te = (host[i * B : (i + 1) * B] for i in range(3))
    at = 3 * B
    depths = np.split(host[at : at + sum(counts)], np.cumsum(counts)[:-1])
    de = [depth_error_at_points(d, z) for d, z in zip(depths, est.lidar_z)]
    scores = IterationScores(
        psnr=psnr,
        depth_error_sum=np.asarray([s for s, _ in de], dtype=np.float64),
        depth_points=np.asarray(counts, dtype=np.int64),
        # sum / count, as a table's DE is point-weighted (NaN without points).
        depth_error=np.asarray([s / n if n else np.nan for (s, _), n in zip(de, counts)], dtype=np.float64),
        rot_error_deg=re_deg,
        trans_error_m=te,
    )
    if rel is not None:
        at += sum(counts)
        mse, re_rad, te_rel = (host[at + i * B : at + (i + 1) * B] for i in range(3))
        ray = np.split(host[at + 3 * B :], np.cumsum(counts)[:-1])
        scores.psnr_release = psnr_from_mse_release(mse)
        scores.rot_error_rad_release = re_rad
        scores.trans_error_release = te_rel
        scores.depth_error_release = np.asarray(
            [release_depth_error(d.astype(np.float32), z) for d, z in zip(ray, est.lidar_z)], dtype=np.float64
        )
    return scores


def _row(
    r: dict,
    b: int,
    est: IterationEstimate,
    m: IterationScores,
    host: tuple[np.ndarray, ...],
    labels: tuple[str, str, bool],
) -> ResultRow:
    """Object ``b`` (table row ``r``) of one scored iteration as a result row; ``host``: the iteration's
    ``R [B, 3, 3]``, ``T [B, 3]`` (float64) and codes ``[B, C]`` (float32) read to the host once;
    ``labels``: (method, protocol, whether its detection matched)."""
    R, T, shape, texture = host
    method, protocol, matched = labels
    n = int(m.depth_points[b])
    values = dict(
        method=method,
        dataset=r["dataset"],
        split=r["split"],
        object_id=r["object_id"],
        instance_id=r["instance_id"],
        iteration=int(est.iteration),
        psnr=float(m.psnr[b]),
        depth_error=float(m.depth_error[b]),
        depth_error_sum=float(m.depth_error_sum[b]),
        depth_points=n,
        rot_error_deg=float(m.rot_error_deg[b]),
        trans_error_m=float(m.trans_error_m[b]),
        R_o2c=R[b].reshape(9).tolist(),
        T_o2c=T[b].reshape(3).tolist(),
        seconds=float(est.seconds) / est.R_o2c.shape[0],
        init_matched=matched,
        shape_code=[float(v) for v in shape[b]],
        texture_code=[float(v) for v in texture[b]],
        protocol=protocol,
    )
    if est.release is None:
        return ResultRow.reported_as_toolkit(**values)
    return ResultRow.reported_as_release(
        **values,
        release_iteration=int(est.release.loop_index),
        psnr_release=float(m.psnr_release[b]),
        depth_error_release=float(m.depth_error_release[b]) if n else float("nan"),
    )


def score_batch(
    rows: list[dict],
    estimates: BatchEstimates,
    method: str,
    protocol: str,
    render_ids: frozenset[str] = frozenset(),
) -> tuple[list[ResultRow], list[Render]]:
    """Result rows of one batch (the table ``rows`` its predictor saw, in order), at each recorded iteration,
    and the renders of the objects in ``render_ids`` at FF and at the last recorded iteration."""
    R_true, T_true = true_poses(rows)
    last = max(e.iteration for e in estimates.iterations) if estimates.iterations else 0
    matched = [s.matched for s in estimates.starts] or [True] * len(rows)
    out, renders = [], []
    for est in estimates.iterations:
        m = score_iteration(est, R_true, T_true)
        # Read to the host once per iteration (the rows read them object by object); the estimate is left as given.
        host = (
            est.R_o2c.detach().double().cpu().numpy(),
            est.T_o2c.detach().double().cpu().numpy(),
            est.shape_code.detach().float().cpu().numpy(),
            est.texture_code.detach().float().cpu().numpy(),
        )
        for b, r in enumerate(rows):
            out.append(_row(r, b, est, m, host, (method, protocol, matched[b])))
            keep = est.grid_rgb is not None and (est.iteration == 0 or est.iteration == last)
            if keep and r["object_id"] in render_ids:
                renders.append((r, est.iteration, est.grid_rgb[b], est.grid_depth[b]))
    return out, renders


def score_cross_view(view: CrossViewEstimate, target_rows: list[dict], method: str) -> list[dict]:
    """The cross-view rows (``CROSS_VIEW_SCHEMA``) of one source view's codes rendered into ``target_rows``."""
    est = view.rendered
    R_true, T_true = true_poses(target_rows)
    m = score_iteration(est, R_true, T_true)
    return [
        {
            "method": method,
            "instance_id": view.instance_id,
            "source_object_id": view.source_object_id,
            "target_object_id": dst,
            "iteration": int(view.iteration),
            "psnr": float(m.psnr[t]),
            "depth_error_sum": float(m.depth_error_sum[t]),
            "depth_points": int(m.depth_points[t]),
        }
        for t, dst in enumerate(view.target_object_ids)
    ]
