"""Controlled test-time variants of ``supbench run``: the options the claims experiments need.

Every option here changes results, so every non-default value enters the run's settings
fingerprint (``run_settings.json``): a run resumed with other variants is refused. Defaults
reproduce the plain runner exactly.

* Initial-pose perturbation (with ``--init gt``): ``--init-rotation-deg X`` rotates the true
  pose by exactly ``X`` degrees, about the object's vertical axis (``--init-axis vertical``, a
  yaw: ``R0 = R_gt @ R_z(+-X)``, the sign drawn per object) or about a random axis
  (``--init-axis random``: ``R0 = exp(X a) @ R_gt`` with ``a`` uniform on the sphere, per object);
  ``--init-depth-ratio R`` moves the true centre along its viewing ray, ``T0 = R T_gt``.
* Pose parametrisation of test-time optimisation: ``--pose-frame o2c|c2o`` (the paper's
  appendix, setups (i)-(ii)) and ``--pose-translation absolute|relative`` (setup (v): the
  centre's image position in ROI units and the log of a depth ratio instead of metres).
* ``--intrinsics-scale A``: the camera's focal length times ``A`` (principal point kept), applied to
  the object table at load time. A pinhole image under ``K' = diag(A, A, 1)`` about the principal
  point is exactly the old image scaled by ``A`` about that point, so the crop, its ROI and the lidar
  pixels are transformed consistently and the crops resampled (a change of image resolution at the
  same field of view is the same transformation).
* ``--box-code roi|pixels``: the refiner's box code as trained (corners minus the ROI centre,
  divided by the ROI size) or, as a test-time ablation, in pixels of the object's native camera
  (divided by the ROI size the object has at ``--intrinsics-scale 1``; so identical at scale 1),
  which is what a refiner fed un-normalised corners would see when the camera changes.
* ``--encoder-bn running|per-image``: BatchNorm with the checkpoint's running statistics (the
  toolkit) or with the statistics of each single input image (the authors' release never calls
  ``.eval()``; ``release/FORMAT.md`` section 4).
* ``--refiner-rotation-update compose|additive``: ``R <- exp(2 pi d) R`` (the paper's text) or
  ``R <- exp(log(R) + 2 pi d)`` (the release adds rotation vectors; FORMAT.md section 5).
* ``--depth-metric z|ray``: DE of rendered z-depth against lidar z-depth (SPEC 6) or of the
  rendered ray distance against lidar z-depth (the release's convention).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from supnerf_bench.models.data import ObjectTable, decode_png
from supnerf_bench.models.pose_ops import axis_angle_to_matrix

if TYPE_CHECKING:  # the variants are declared in supnerf_bench.protocols.toolkit_options
    from supnerf_bench.protocols.toolkit_options import TestTimeVariants


def perturbed_initial_poses(
    R_gt: torch.Tensor, T_gt: torch.Tensor, object_ids: list[str], seed: int, variants: TestTimeVariants
) -> tuple[torch.Tensor, torch.Tensor]:
    """The true poses ``R_gt [B, 3, 3]``, ``T_gt [B, 3]`` perturbed as ``variants`` says.

    Rotation: exactly ``init_rotation_deg`` degrees of geodesic error. ``vertical``: about the
    object's own up axis (box z), ``R0 = R_gt @ R_z(s X)`` with the sign ``s = +-1`` drawn per
    object; ``random``: ``R0 = exp(X a) @ R_gt`` with ``a`` uniform on the unit sphere, per object.
    Depth: ``T0 = init_depth_ratio * T_gt`` (the same viewing ray, that ratio of the distance).
    The draws depend on ``seed`` and the object id only, not on the batch.
    """
    from supnerf_bench.evaluation.seeds import object_seed

    R0, T0 = R_gt.clone(), T_gt.clone()
    if variants.init_rotation_deg is not None:
        angle = math.radians(variants.init_rotation_deg)
        for b, oid in enumerate(object_ids):
            g = np.random.default_rng(object_seed(seed, "init-perturbation:" + oid, "seed-sequence"))
            if (variants.init_axis or "vertical") == "vertical":
                sign = 1.0 if g.random() < 0.5 else -1.0
                rz = axis_angle_to_matrix(torch.tensor([0.0, 0.0, sign * angle], dtype=torch.float64))
                R0[b] = (R_gt[b].double() @ rz).to(R0.dtype)
            else:
                a = g.normal(size=3)
                a = a / np.linalg.norm(a)
                rot = axis_angle_to_matrix(torch.tensor(a * angle, dtype=torch.float64))
                R0[b] = (rot @ R_gt[b].double()).to(R0.dtype)
    if variants.init_depth_ratio is not None:
        T0 = T0 * float(variants.init_depth_ratio)
    return R0, T0


def scale_intrinsics(table: ObjectTable, scale: float) -> None:
    """Transform every row of ``table`` (in memory) to a camera whose focal length is ``scale`` times its own.

    With the principal point ``c`` kept, a pixel ``p`` moves to ``c + scale (p - c)``: ``K``'s focal
    lengths, the square crop box (its corner moves, its side becomes ``round(scale * side)`` pixels),
    the lidar pixels and the image size follow; the RGB crop is resampled (area when shrinking,
    linear when growing) and the occupancy crop by nearest neighbour. ``intrinsics_scale`` is
    recorded in each row (the ``--box-code pixels`` ablation reads it).
    """
    for i, r in enumerate(table.rows):
        K = np.asarray(r["K"], dtype=np.float64).reshape(3, 3)
        c = K[:2, 2]
        x0, y0, x1, _ = (float(v) for v in r["crop_box"])
        side = x1 - x0
        new_side = max(1, int(round(scale * side)))
        nx0, ny0 = c + scale * (np.array([x0, y0]) - c)
        K2 = K.copy()
        K2[0, 0] *= scale
        K2[1, 1] *= scale
        K2[0, 1] *= scale
        rgb = decode_png(r["rgb_png"], cv2.IMREAD_COLOR)[:, :, ::-1]
        occ = decode_png(r["occ_png"], cv2.IMREAD_UNCHANGED)
        interp = cv2.INTER_AREA if new_side < rgb.shape[0] else cv2.INTER_LINEAR
        rgb2 = cv2.resize(np.ascontiguousarray(rgb), (new_side, new_side), interpolation=interp)
        occ2 = cv2.resize(occ, (new_side, new_side), interpolation=cv2.INTER_NEAREST)
        uvz = np.asarray(r["lidar_uvz"], dtype=np.float64).reshape(-1, 3).copy()
        uvz[:, :2] = c + scale * (uvz[:, :2] - c)
        r["K"] = K2.reshape(-1).tolist()
        r["crop_box"] = [float(nx0), float(ny0), float(nx0 + new_side), float(ny0 + new_side)]
        r["lidar_uvz"] = uvz.reshape(-1).tolist()
        if r.get("image_hw") is not None:
            r["image_hw"] = [int(round(scale * float(v))) for v in r["image_hw"]]
        r["intrinsics_scale"] = float(scale)
        table._crops[i] = (np.ascontiguousarray(rgb2), occ2)


def native_roi_scale(table: ObjectTable, indices: list[int], roi: torch.Tensor) -> torch.Tensor:
    """``[B]`` the ROI size each object would have under its native camera (``--box-code pixels``)."""
    size = (roi[:, 2:] - roi[:, :2]).max(dim=-1).values
    a = torch.tensor(
        [float(table.rows[int(i)].get("intrinsics_scale", 1.0)) for i in indices], dtype=roi.dtype, device=roi.device
    )
    return size / a
