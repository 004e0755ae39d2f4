"""The paper's ablation pose modules: a direct MLP pose and corners + PnP.

* ``direct``: an MLP on the pose code predicts one update (the refiner's 6 numbers) from a
  fixed canonical pose (zero yaw, centred in the ROI, Z = 20 m), without the box code: a
  one-shot regression in the same output space as the refiner, trained with the same
  corner loss.
* ``pnp``: the encoder's direct corner head gives the 8 projected corners; OpenCV's
  ``solvePnP`` on the box of known size turns them into a pose. The paper finds it
  fragile when corners are missed or swapped.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import nn

from supnerf_bench.geometry import box_corners
from supnerf_bench.models.pose_ops import (
    BASE_O2C_ROTATION,
    apply_pose_update,
    project_box_corners,
    unnormalise_box_code,
)


def canonical_pose(roi: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Zero yaw, centred in the ROI, 20 m away: ``R [B,3,3]``, ``T [B,3]``."""
    R = BASE_O2C_ROTATION.to(roi).expand(roi.shape[0], 3, 3).clone()
    centre = torch.stack([(roi[:, 0] + roi[:, 2]) / 2, (roi[:, 1] + roi[:, 3]) / 2, torch.ones_like(roi[:, 0])], -1)
    T = torch.linalg.solve(K, (centre * 20.0)[..., None])[..., 0]
    return R, T.to(roi)


class DirectPoseHead(nn.Module):
    """Pose code ``[B, C]`` -> pose, one update from the canonical pose."""

    def __init__(self, code_dim: int, hidden: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(code_dim, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, 6),
        )
        nn.init.normal_(self.mlp[-1].weight, std=1e-3)
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(
        self, pose_code: torch.Tensor, K: torch.Tensor, roi: torch.Tensor, wlh: torch.Tensor
    ) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        R0, T0 = canonical_pose(roi, K)
        R, T = apply_pose_update(R0, T0, K, roi, self.mlp(pose_code))
        return [(R, T, project_box_corners(wlh, R, T, K))]


def pnp_from_corners(
    corner_code: torch.Tensor, roi: torch.Tensor, K: torch.Tensor, wlh: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose of boxes ``wlh [B, 3]`` whose projected corners the encoder predicted (``[B, 16]`` ROI units)."""
    uv = unnormalise_box_code(corner_code.detach(), roi).cpu().numpy().astype(np.float64)
    Rs, Ts = [], []
    for b in range(uv.shape[0]):
        obj = box_corners(wlh[b].detach().cpu().numpy().astype(np.float64))
        ok, rvec, tvec = cv2.solvePnP(
            obj, uv[b], K[b].detach().cpu().numpy().astype(np.float64), None, flags=cv2.SOLVEPNP_ITERATIVE
        )
        if not ok:
            rvec, tvec = np.zeros(3), np.array([0.0, 0.0, 20.0])
        Rs.append(cv2.Rodrigues(rvec)[0])
        Ts.append(np.asarray(tvec).reshape(3))
    return (
        torch.as_tensor(np.stack(Rs), dtype=corner_code.dtype, device=corner_code.device),
        torch.as_tensor(np.stack(Ts), dtype=corner_code.dtype, device=corner_code.device),
    )
