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

The release protocol reports each also in the authors' release's convention (``release_*``
below: channel-summed PSNR, ray-distance DE, its float32 RE / TE); both are computed from the
renders its pipeline returns, by :func:`supnerf_bench.protocols.release.release_metrics`.

Their aggregation over a results table is :mod:`supnerf_bench.evaluation.summary`.
"""

from __future__ import annotations

import numpy as np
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


# --------------------------------------------------------------------------- the release's conventions
# What the authors' release logs (its paper's numbers), from the renders of its pipeline
# (:mod:`supnerf_bench.models.release.pipeline`), each in the release's own arithmetic.


def release_psnr_mse(pred: torch.Tensor, target: torch.Tensor, occ: torch.Tensor) -> torch.Tensor:
    """The squared error behind :func:`release_psnr`, ``[B]`` float32 on the inputs' device: the
    channel-summed squared error averaged over target pixels (``occ [B, N] > 0``)."""
    m = occ.clamp(min=0).unsqueeze(-1)
    return ((pred - target) ** 2 * m).sum((-2, -1)) / (m.sum((-2, -1)) + 1e-9)


def psnr_from_mse_release(mse: np.ndarray) -> np.ndarray:
    """``-10 log10(mse)`` in float64 on the host, as the release logs it (``mse`` 0 gives inf)."""
    with np.errstate(divide="ignore"):
        return -10 * np.log(np.asarray(mse, dtype=np.float64)) / np.log(10)


def release_psnr(pred: torch.Tensor, target: torch.Tensor, occ: torch.Tensor) -> np.ndarray:
    """The release's logged PSNR ``[B]`` (float64): ``-10 log10`` of the channel-summed squared
    error averaged over target pixels (``occ [B, N] > 0``) - about 4.77 dB below
    :func:`psnr_foreground`'s per-channel mean. ``pred, target [B, N, 3]`` float32."""
    return psnr_from_mse_release(release_psnr_mse(pred, target, occ).detach().double().cpu().numpy())


def release_rotation_error_rad(R: torch.Tensor, R_gt: torch.Tensor) -> torch.Tensor:
    """The release's ``rot_dist``: ``acos((tr(R R_gt^T) - 1) / 2)``, trace clamped to [-1, 3]; ``[B]``
    in the input's precision (the release: float32)."""
    tr = torch.diagonal(R @ R_gt.transpose(-1, -2), dim1=-2, dim2=-1).sum(-1)
    return torch.acos((tr.clamp(-1, 3) - 1) / 2)


def release_translation_error_m(T: torch.Tensor, T_gt: torch.Tensor) -> torch.Tensor:
    """The release's translation error ``sqrt(sum((T - T_gt)^2))`` ``[B]`` of ``[B, 3]`` centres, in
    the input's precision (float32; :func:`translation_error_m` is the toolkit's norm)."""
    return torch.sqrt(torch.sum((T - T_gt) ** 2, -1))


def depth_error_at_points(depth: np.ndarray, lidar_z: np.ndarray) -> tuple[float, float]:
    """DE of one object at its ``P`` lidar points (``depth, lidar_z [P]``): ``(sum, mean)`` of
    ``|depth - lidar_z|`` in float64; ``(0, NaN)`` without points. Toolkit convention when ``depth``
    is the rendered z-depth (:func:`depth_error_sums`, one object, unpadded)."""
    if not len(lidar_z):
        return 0.0, float("nan")
    err = np.abs(np.asarray(depth).astype(np.float64) - lidar_z)
    return float(err.sum()), float(err.mean())


def release_depth_error(ray_depth: np.ndarray, lidar_z: np.ndarray) -> float:
    """The release's logged DE of one object: ``sum|ray distance - lidar z| / (P + 1e-8)`` in its
    float32 arithmetic (ray distance against z-depth: the release's convention); NaN without points."""
    if not len(lidar_z):
        return float("nan")
    return float(np.sum(np.abs(ray_depth - lidar_z)) / (len(lidar_z) + 1e-8))
