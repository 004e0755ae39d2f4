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

Their aggregation over a results table is :mod:`supnerf_bench.bench.summary`.
"""

from __future__ import annotations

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

