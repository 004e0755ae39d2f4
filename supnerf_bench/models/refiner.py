"""SUP-NeRF iterative pose refiner (paper sec. 3 "Pose Estimation Module", SPEC section 5).

Each iteration projects the 8 corners of the box (fixed size ``wlh``) under the current O2C pose,
normalises them by the ROI (:func:`~supnerf_bench.models.pose_ops.normalised_box_code`, which cancels
the focal length), encodes them with an MLP into a box code, concatenates the image's pose code and
regresses a 6-d update applied by :func:`~supnerf_bench.models.pose_ops.apply_pose_update`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from supnerf_bench.models.pose_ops import apply_pose_update, normalised_box_code, project_box_corners

# Std of the last layer's initial weights: small, so an untrained refiner barely moves the pose.
_LAST_LAYER_INIT_STD = 1e-3


@dataclass
class RefinerConfig:
    """Configuration of :class:`PoseRefiner`.

    Attributes:
        code_dim: size of the encoder's pose code.
        hidden: width of every MLP layer (256 in the paper).
        iterations: refinement steps run by ``forward`` (3 in the paper, training and test).
    """

    code_dim: int = 256
    hidden: int = 256
    iterations: int = 3


class PoseRefiner(nn.Module):
    """Box code + pose code -> pose update, iterated from an initial O2C pose."""

    def __init__(self, config: RefinerConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or RefinerConfig()
        # ``compose`` (the paper: ``R <- exp(dr) R``) or ``additive`` (the release: rotation vectors
        # added; :func:`~supnerf_bench.models.pose_ops.apply_pose_update`). A test-time setting, not
        # part of the saved configuration (so checkpoints and resumed trainings are unaffected).
        self.rotation_update = "compose"
        h = config.hidden
        self.box_mlp = nn.Sequential(nn.Linear(16, h), nn.ReLU(inplace=True), nn.Linear(h, h), nn.ReLU(inplace=True))
        self.update_mlp = nn.Sequential(
            nn.Linear(h + config.code_dim, h),
            nn.ReLU(inplace=True),
            nn.Linear(h, h),
            nn.ReLU(inplace=True),
            nn.Linear(h, 6),
        )
        last = self.update_mlp[-1]
        nn.init.normal_(last.weight, std=_LAST_LAYER_INIT_STD)
        nn.init.zeros_(last.bias)

    def predict_delta(
        self,
        pose_code: torch.Tensor,
        corners_uv: torch.Tensor,
        roi: torch.Tensor,
        code_scale: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``[B, code_dim]`` pose code, ``[B, 8, 2]`` current corners, ``[B, 4]`` ROI -> ``[B, 6]`` update.

        ``code_scale [B]``: divide the corners by this instead of the ROI size (test-time ablation).
        """
        box_code = self.box_mlp(normalised_box_code(corners_uv, roi, code_scale))
        return self.update_mlp(torch.cat([box_code, pose_code], dim=-1))

    def step(
        self,
        pose_code: torch.Tensor,
        R: torch.Tensor,
        T: torch.Tensor,
        K: torch.Tensor,
        roi: torch.Tensor,
        wlh: torch.Tensor,
        code_scale: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One refinement step.

        Args:
            pose_code: ``[B, code_dim]``; R: ``[B, 3, 3]`` and T: ``[B, 3]`` current O2C pose;
            K: ``[B, 3, 3]``; roi: ``[B, 4]`` ``x0, y0, x1, y1``; wlh: ``[B, 3]`` box size (kept fixed);
            code_scale: ``[B]`` or None, the unit of the box code and of the image-plane shift
            (default: the ROI size).

        Returns:
            The new ``R [B, 3, 3]``, ``T [B, 3]`` and the corners projected under it ``[B, 8, 2]`` (pixels).
        """
        corners_uv = project_box_corners(wlh, R, T, K)
        delta = self.predict_delta(pose_code, corners_uv, roi, code_scale)
        R_new, T_new = apply_pose_update(R, T, K, roi, delta, code_scale, self.rotation_update)
        return R_new, T_new, project_box_corners(wlh, R_new, T_new, K)

    def forward(
        self,
        pose_code: torch.Tensor,
        R0: torch.Tensor,
        T0: torch.Tensor,
        K: torch.Tensor,
        roi: torch.Tensor,
        wlh: torch.Tensor,
        iterations: int | None = None,
        code_scale: torch.Tensor | None = None,
    ) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Run ``iterations`` (default ``config.iterations``) steps from ``(R0, T0)`` (``code_scale``: see ``step``).

        Returns:
            One ``(R [B,3,3], T [B,3], corners_uv [B,8,2])`` per iteration, in order; the training loss
            supervises every iteration's corners.
        """
        n = self.config.iterations if iterations is None else iterations
        R, T = R0, T0
        out: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        for _ in range(n):
            R, T, corners_uv = self.step(pose_code, R, T, K, roi, wlh, code_scale)
            out.append((R, T, corners_uv))
        return out
