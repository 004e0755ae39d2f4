"""The release protocol's settings and its iteration indexing.

Iteration indexing (``ReleaseRun.n_steps``): loop iteration ``i`` renders, logs its metrics, then
(maybe) takes one AdamW step. SUP-NeRF: iterations ``0..reg_iters`` render the refiner's poses
(initial, after refiner iteration 1, 2, 3) with the initial codes and take no step; iteration
``reg_iters + 1`` renders the same pose as ``reg_iters`` (through axis-angle) and takes the first
step. AutoRF-mix steps from iteration 0. So the release's "FF" is index ``reg_iters`` (SUP-NeRF)
or 0 (AutoRF), and its "50it" is loop index 50, which for SUP-NeRF comes after only 46 steps.
:func:`iteration_after_steps` maps "k AdamW steps after FF" (the toolkit's count) to the loop index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from supnerf_bench.models.release.network import BNMode


@dataclass(frozen=True)
class ReleaseProtocolConfig:
    """The release's test-time settings (``jsonfiles/<arch>.nusc.vehicle.car.json`` + run flags).

    Attributes:
        arch: ``"supnerf"`` or ``"autorfmix"``.
        num_iters: loop iterations (``optimize.num_opts``, 100 in the release's configs).
        reg_iters: SUP-NeRF refiner iterations (``--reg_iter 3``); unused by AutoRF-mix.
        roi_margin: pixels added on every side of the box (5 nuScenes, 15 KITTI / Waymo).
        in_img_sz: encoder input side.
        render_im_sz: side of the rendered ray grid over the square ROI.
        n_samples: samples per ray.
        lr_shape, lr_texture, lr_pose: AdamW learning rates (pose: both axis-angle and T).
        weight_decay: AdamW weight decay (the torch default the release relies on).
        lr_half_interval: the release rebuilds AdamW with halved rates every this many iterations.
        loss_occ_coef: weight of the occupancy loss.
        antialias: antialiased encoder resize (torchvision >= 0.17's default; the release's
            torchvision 0.13.1 does not antialias tensors: ``False``).
        standardize_quaternion: pytorch3d >= 0.7.6 behaviour (see the module docstring).
        bn_mode: encoder BatchNorm statistics (``"per_sample"`` = the release).
        encoder_chunk: images per encoder call (1: bit-exact batching; see the module docstring).
        render_chunk: objects per decoder forward / backward (memory bound).
        yaw_lim, angle_lim, trans_lim, depth_fix: the random start (``get_random_pose2``).
    """

    arch: str = "supnerf"
    num_iters: int = 100
    reg_iters: int = 3
    roi_margin: int = 5
    in_img_sz: int = 128
    render_im_sz: int = 32
    n_samples: int = 64
    lr_shape: float = 0.02
    lr_texture: float = 0.02
    lr_pose: float = 0.01
    weight_decay: float = 0.01
    lr_half_interval: int = 1000
    loss_occ_coef: float = 0.1
    antialias: bool = False
    standardize_quaternion: bool = False
    bn_mode: BNMode = "per_sample"
    encoder_chunk: int = 1
    render_chunk: int = 4
    yaw_lim: float = math.pi
    angle_lim: float = 0.0
    trans_lim: float = 0.3
    depth_fix: float = 20.0

    @classmethod
    def paper(cls, arch: str, **overrides: Any) -> ReleaseProtocolConfig:
        """The release's nuScenes test configuration for ``arch`` (``overrides`` replace fields)."""
        base = cls(arch=arch, reg_iters=3 if arch == "supnerf" else 0)
        return replace(base, **overrides)

    @property
    def n_refiner_iters(self) -> int:
        """Refiner iterations actually run (0 for AutoRF-mix)."""
        return self.reg_iters if self.arch == "supnerf" else 0

    @property
    def first_step_iter(self) -> int:
        """Loop index of the first AdamW step (SUP-NeRF ``reg_iters + 1``, AutoRF-mix 0)."""
        return self.reg_iters + 1 if self.arch == "supnerf" else 0


def iteration_after_steps(cfg: ReleaseProtocolConfig, k: int) -> int:
    """Loop index whose render follows exactly ``k`` AdamW steps (``k = 0``: the release's FF)."""
    if k < 0:
        raise ValueError(f"{k} steps")
    if cfg.arch == "supnerf":
        # Iteration reg_iters + 1 renders FF's pose again and takes step 1; after k steps comes
        # iteration reg_iters + 1 + k.
        return cfg.reg_iters if k == 0 else cfg.reg_iters + 1 + k
    return k
