"""What a predictor hands the evaluator: per-object estimates of one batch at each recorded iteration.

A protocol (:mod:`supnerf_bench.protocols`) predicts; it never computes a metric. For each recorded
iteration it gives the pose and codes of every object of the batch, and the renders the metrics
need: the colours it rendered at the target pixels beside their observed values and foreground,
the depths it rendered at the lidar points beside the lidar's z-depths, and, where the protocol
supports the paper's (release) convention, its extra inputs. :mod:`~supnerf_bench.evaluation.evaluator`
scores them, for every protocol alike.

Tensors may live on any device and in float32 or float64: the evaluator widens them to float64
(exact) on the host, so the metrics do not depend on where they were computed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass
class ReleaseConventionInputs:
    """The inputs of the paper's (authors' release) metric definitions, for one recorded iteration.

    ``loop_index``: the release's own loop index of the state (SUP-NeRF: FF = 3, 4 + k after k
    steps); ``occupancy [B, N]`` the release's target occupancy at the ``N`` target pixels (> 0:
    target); ``ray_depth``: per object ``[P_b]`` the rendered distance along the ray at the lidar
    points (float32, the release's arithmetic). All in the release's float32.
    """

    loop_index: int
    occupancy: torch.Tensor
    ray_depth: list[torch.Tensor]


@dataclass
class IterationEstimate:
    """The ``B`` objects of a batch at one recorded iteration.

    * ``iteration``: AdamW steps of test-time optimisation after FF (0: FF);
    * ``seconds``: the batch's time from its start to the end of this iteration (all objects);
    * ``R_o2c [B, 3, 3]``, ``T_o2c [B, 3]`` (metres): the estimated object-to-camera pose;
    * ``shape_code [B, Cs]``, ``texture_code [B, Ct]``: the latent codes;
    * ``rgb [B, N, 3]`` rendered at the target pixels, ``rgb_target [B, N, 3]`` their observed
      colours, both in [0, 1]; ``foreground [B, N]`` bool, the target mask's pixels;
    * ``lidar_depth``: per object ``[P_b]`` the rendered depth at its lidar points, in the DE
      convention of the run (z-depth; ray distance under ``--depth-metric ray``); ``lidar_z``: per
      object ``[P_b]`` the lidar z-depths (metres);
    * ``release``: the paper's convention's inputs (:class:`ReleaseConventionInputs`), where the
      protocol supports it;
    * ``grid_rgb [B, G*G, 3]``, ``grid_depth [B, G*G]``: the square ROI render kept for the report's
      pages (``None`` where the protocol keeps none).
    """

    iteration: int
    seconds: float
    R_o2c: torch.Tensor
    T_o2c: torch.Tensor
    shape_code: torch.Tensor
    texture_code: torch.Tensor
    rgb: torch.Tensor
    rgb_target: torch.Tensor
    foreground: torch.Tensor
    lidar_depth: list[torch.Tensor]
    lidar_z: list[np.ndarray]
    release: ReleaseConventionInputs | None = None
    grid_rgb: np.ndarray | None = None
    grid_depth: np.ndarray | None = None


@dataclass
class BatchEstimates:
    """A predictor's output for one batch: the recorded iterations in order, and per object
    ``starts`` (:class:`~supnerf_bench.evaluation.starts.StartPose`: where it started and why)."""

    iterations: list[IterationEstimate]
    starts: list = field(default_factory=list)


@dataclass
class CrossViewEstimate:
    """The codes of one view of an instance rendered into the other views ``targets`` with their true
    poses (PSNR-C, DE-C): one :class:`IterationEstimate`-like render per target view (``rgb``,
    ``rgb_target``, ``foreground``, ``lidar_depth``, ``lidar_z`` over the target views)."""

    instance_id: str
    iteration: int
    source_object_id: str
    target_object_ids: list[str]
    rendered: IterationEstimate
