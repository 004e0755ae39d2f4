"""The metrics of SPEC 6, per object and iteration (torch, batched).

* PSNR on the foreground (target mask) pixels of the rendered ROI grid; colours in [0, 1].
  A render equal to its target has infinite PSNR: the mean squared error is floored at
  ``MSE_FLOOR`` (1e-10), so such an object scores 100 dB instead of breaking the means.
* DE: |rendered camera z-depth - lidar z-depth| at the lidar points of the target mask (the
  box's bottom 10 % removed by curation). z-depth against z-depth (the authors' release
  compares ray distance with z-depth). Aggregated point-weighted: per object we keep the sum
  and the count, and a table's DE is sum of sums over sum of counts.
* RE: geodesic angle between predicted and true rotation, degrees.
* TE: distance between predicted and true box centres, metres.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import torch

from supnerf_bench.models.pose_ops import geodesic_angle_deg

MSE_FLOOR = 1e-10


def psnr_foreground(pred: torch.Tensor, target: torch.Tensor, fg: torch.Tensor) -> torch.Tensor:
    """``[B]`` PSNR (dB) over foreground rays: ``pred, target [B, N, 3]`` in [0, 1], ``fg [B, N]`` bool.

    Objects without a foreground ray get NaN.
    """
    se = ((pred - target) ** 2).mean(-1) * fg
    n = fg.sum(-1)
    mse = se.sum(-1) / n.clamp(min=1)
    out = -10.0 * torch.log10(mse.clamp(min=MSE_FLOOR))
    return torch.where(n > 0, out, torch.full_like(out, float("nan")))


def depth_error_sums(depth_at_points: torch.Tensor, lidar_z: torch.Tensor, valid: torch.Tensor):
    """Sum and count of |depth - lidar| per object: ``[B, P]`` inputs, ``valid [B, P]`` bool."""
    err = (depth_at_points - lidar_z).abs() * valid
    return err.sum(-1), valid.sum(-1)


def rotation_error_deg(R_pred: torch.Tensor, R_true: torch.Tensor) -> torch.Tensor:
    """``[B]`` geodesic rotation error in degrees of ``[B, 3, 3]`` rotations."""
    return geodesic_angle_deg(R_pred, R_true)


def translation_error_m(T_pred: torch.Tensor, T_true: torch.Tensor) -> torch.Tensor:
    """``[B]`` Euclidean distance of ``[B, 3]`` box centres, metres."""
    return torch.linalg.norm(T_pred - T_true, dim=-1)


def summarise_results(
    results: pd.DataFrame, cross_view: pd.DataFrame | None = None
) -> dict[int, dict[str, float]]:
    """Per recorded iteration of a results table (and its cross-view table): the table's metrics.

    PSNR, RE, TE and seconds are means over objects; DE is point-weighted (sum of per-object error
    sums over the sum of lidar points); PSNR-C is the mean over off-diagonal view pairs and DE-C is
    point-weighted over them. A DE with no lidar point at all is NaN, not 0: there is nothing to
    measure. The runner's ``run.json`` and the report both aggregate with this function.
    """
    summary: dict[int, dict[str, float]] = {}
    for k, g in results.groupby("iteration"):
        points = int(g.depth_points.sum())
        summary[int(k)] = {
            "objects": int(len(g)),
            "psnr": float(g.psnr.mean()),
            "depth_error": float(g.depth_error_sum.sum() / points) if points else math.nan,
            "rot_error_deg": float(g.rot_error_deg.mean()),
            "trans_error_m": float(g.trans_error_m.mean()),
            "seconds": float(g.seconds.mean()),
        }
        if "psnr_release" in g and g.psnr_release.notna().any():
            # The paper's conventions, as the release's collect_eval_results aggregates them.
            p = g.psnr_release.astype(float)
            de = (g.depth_error_release.astype(float) * g.depth_points).fillna(0.0)
            summary[int(k)].update({
                "psnr_release": float(p.where(np.isfinite(p) & (p > 0), 0.0).mean()),
                "depth_error_release": float(de.sum() / points) if points else math.nan,
                "release_iteration": int(g.release_iteration.iloc[0]),
            })
    if cross_view is not None and len(cross_view):
        for k, g in cross_view.groupby("iteration"):
            points = int(g.depth_points.sum())
            summary.setdefault(int(k), {}).update(
                {
                    "psnr_c": float(g.psnr.mean()),
                    "depth_error_c": float(g.depth_error_sum.sum() / points) if points else math.nan,
                    "pairs": int(len(g)),
                }
            )
    return summary
