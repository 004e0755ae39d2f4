"""Start codes and poses of the release pipeline (FORMAT.md sec. 5): the encoder, the random start
(``--add_pose_err 2``) and SUP-NeRF's pose refiner.

Conventions (FORMAT.md sec. 1): camera x right / y down / z forward; object frame x forward /
y left / z up (nuScenes box); ``O2C = [R | T]`` (``X_cam = R X_obj + T``), ``C2O = [R^T | -R^T T]``.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np
import torch

from supnerf_bench.models.release.config import ReleaseProtocolConfig
from supnerf_bench.models.release.network import BNMode, EncoderOutput, ReleaseModel
from supnerf_bench.models.release.rotations import axis_angle_to_matrix, matrix_to_axis_angle

# Orientation of an upright car heading along the camera's +z axis (FORMAT.md sec. 1).
R_UNIT = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])

# nuScenes Box.corners() order: x = l/2 * X_SIGNS, y = w/2 * Y_SIGNS, z = h/2 * Z_SIGNS.
X_SIGNS = (1, 1, 1, 1, -1, -1, -1, -1)
Y_SIGNS = (1, -1, -1, 1, 1, -1, -1, 1)
Z_SIGNS = (1, 1, -1, -1, 1, 1, -1, -1)


def encode_objects(
    model: ReleaseModel, enc_in: torch.Tensor, bn_mode: BNMode = "per_sample", chunk: int = 1
) -> EncoderOutput:
    """``enc_in [B, 3, 128, 128]`` -> codes, ``chunk`` images per encoder call (no gradients)."""
    parts = []
    with torch.no_grad():
        for s in range(0, enc_in.shape[0], max(1, chunk)):
            parts.append(model.encode(enc_in[s : s + max(1, chunk)], bn_mode))

    def cat(i: int) -> torch.Tensor | None:
        return None if parts[0][i] is None else torch.cat([p[i] for p in parts])

    return EncoderOutput(cat(0), cat(1), cat(2), cat(3))


def initial_codes(
    arch: str, enc: EncoderOutput, mean_shape: torch.Tensor, mean_texture: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Test-time start codes ``[B, 256]``: SUP-NeRF ``(encoder + mean embedding) / 2``;
    AutoRF-mix the encoder's codes as they are."""
    if arch == "supnerf":
        return (enc.shape + mean_shape) / 2, (enc.texture + mean_texture) / 2
    return enc.shape.clone(), enc.texture.clone()


# --------------------------------------------------------------------------- poses


def random_start_pose(
    K: np.ndarray,
    box2d: np.ndarray,
    rng: random.Random,
    yaw_lim: float = math.pi,
    angle_lim: float = 0.0,
    trans_lim: float = 0.3,
    depth_fix: float = 20.0,
) -> np.ndarray:
    """The release's ``get_random_pose2`` (``--add_pose_err 2``): float32 O2C ``[3, 4]``.

    Draws (in this order, from ``rng``): ``u = cx + U(-t w, t w)``, ``v = cy + U(-t h, t h)`` with
    (cx, cy, w, h) of the raw int box, ``yaw ~ U(-yaw_lim, yaw_lim)``, three ``U(-a, a)`` for a
    rotation vector. ``T = K^-1 [u Z, v Z, Z]`` with ``Z = depth_fix``,
    ``R = R_unit @ R_rand @ R_yaw`` (yaw about the object's z axis).
    """
    x0, y0, x1, y1 = (float(v) for v in np.asarray(box2d).reshape(4))
    w, h = np.float32(x1 - x0), np.float32(y1 - y0)
    lim_u, lim_v = w * np.float32(trans_lim), h * np.float32(trans_lim)
    u = np.float32((x0 + x1) / 2) + np.float32(rng.uniform(-lim_u, lim_u))
    v = np.float32((y0 + y1) / 2) + np.float32(rng.uniform(-lim_v, lim_v))
    yaw = rng.uniform(-yaw_lim, yaw_lim)
    rv = np.array([rng.uniform(-angle_lim, angle_lim) for _ in range(3)])
    Kp = np.eye(4)
    Kp[:3, :3] = np.asarray(K, dtype=np.float64)
    T = (np.linalg.inv(Kp) @ np.array([u * depth_fix, v * depth_fix, depth_fix, 1.0]))[:3]
    # The release builds R_yaw in float32.
    c, s = np.float32(math.cos(yaw)), np.float32(math.sin(yaw))
    R_yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=np.float32).astype(np.float64)
    R = R_UNIT @ _rotvec_to_matrix64(rv) @ R_yaw
    return np.concatenate([R, T[:, None]], axis=1).astype(np.float32)


def start_poses(
    K: torch.Tensor, box2d: np.ndarray, pose_init: torch.Tensor | None, seeds: list[int], cfg: ReleaseProtocolConfig
) -> torch.Tensor:
    """O2C start poses ``[B, 3, 4]`` float32 on ``K``'s device: ``pose_init`` if given, else each
    object's random start (:func:`random_start_pose` from ``random.Random(seed)``, host arithmetic
    on a host copy of ``K``, once before the loop)."""
    if pose_init is not None:
        return pose_init.to(device=K.device, dtype=torch.float32)
    K_host = K.detach().cpu()
    poses = [
        random_start_pose(
            K_host[b].numpy(), box2d[b], random.Random(s), cfg.yaw_lim, cfg.angle_lim, cfg.trans_lim, cfg.depth_fix
        )
        for b, s in enumerate(seeds)
    ]
    return torch.stack([torch.from_numpy(p) for p in poses]).to(K.device)


def _rotvec_to_matrix64(rv: np.ndarray) -> np.ndarray:
    """Rodrigues' formula in float64 (``scipy``'s ``from_rotvec`` for the release's small angles)."""
    theta = float(np.linalg.norm(rv))
    if theta < 1e-12:
        return np.eye(3)
    k = rv / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * Kx + (1 - math.cos(theta)) * (Kx @ Kx)


def invert_pose(pose: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 4]`` ``[R | T]`` -> ``[R^T | -R^T T]`` (O2C <-> C2O), the release's arithmetic."""
    Rt = pose[..., :3].transpose(-1, -2)
    return torch.cat([Rt, -Rt @ pose[..., 3:]], dim=-1)


def box_corners(pose: torch.Tensor, wlh: torch.Tensor) -> torch.Tensor:
    """``pose [B, 3, 4]`` O2C, ``wlh [B, 3]`` -> camera-frame corners ``[B, 3, 8]`` (nuScenes order)."""
    w, l, h = wlh[:, 0:1, None], wlh[:, 1:2, None], wlh[:, 2:3, None]
    sx = torch.tensor(X_SIGNS, dtype=wlh.dtype, device=wlh.device).view(1, 1, 8)
    sy = torch.tensor(Y_SIGNS, dtype=wlh.dtype, device=wlh.device).view(1, 1, 8)
    sz = torch.tensor(Z_SIGNS, dtype=wlh.dtype, device=wlh.device).view(1, 1, 8)
    c = torch.cat([l / 2 * sx, w / 2 * sy, h / 2 * sz], dim=1)
    return pose[:, :, :3] @ c + pose[:, :, 3:]


def project(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """``points [B, 3, N]`` camera frame, ``K [B, 3, 3]`` -> pixels ``[B, 2, N]``."""
    p = K @ points
    return p[:, :2] / p[:, 2:3]


def normalize_by_roi(uv: torch.Tensor, roi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``uv [B, 2, 8]`` pixels, ``roi [B, 4]`` int -> ``([B, 16]`` = ``[u0..u7, v0..v7]`` minus the
    ROI centre over ``s = max(ROI w, h)``, ``s [B]``)."""
    w = roi[:, 2] - roi[:, 0]
    h = roi[:, 3] - roi[:, 1]
    c = torch.stack([(roi[:, 2] + roi[:, 0]) / 2, (roi[:, 3] + roi[:, 1]) / 2], dim=1).to(uv.dtype)
    s = torch.maximum(w, h)
    out = (uv - c[:, :, None]) / s.view(-1, 1, 1)
    return out.reshape(uv.shape[0], -1), s


@dataclass
class RefinerTrace:
    """Poses of the refiner: ``poses [iters+1, B, 3, 4]`` O2C (initial first), ``box_uv
    [iters, B, 16]`` (its normalised-corner input per iteration), ``delta_raw [iters, B, 6]``."""

    poses: torch.Tensor
    box_uv: torch.Tensor
    delta_raw: torch.Tensor


def refiner_step(
    model: ReleaseModel,
    pose_code: torch.Tensor,
    pose: torch.Tensor,
    wlh: torch.Tensor,
    roi: torch.Tensor,
    K: torch.Tensor,
    K_inv: torch.Tensor,
    standardize: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One ``fw_pose_one_step`` (FORMAT.md sec. 5): ``pose [B, 3, 4]`` -> (new pose, box input
    ``[B, 16]``, raw update ``[B, 6]``). ``roi`` is the encoder ROI; ``standardize`` picks the
    pytorch3d behaviour of ``matrix_to_axis_angle``."""
    uv = project(box_corners(pose, wlh), K)
    box_uv, s = normalize_by_roi(uv, roi)
    raw = model.pose_update(pose_code, box_uv)
    d = raw.clone()
    d[:, :3] = d[:, :3] * (torch.pi * 2)
    d[:, 3:5] = d[:, 3:5] * s.unsqueeze(-1)
    d[:, 5] = d[:, 5] + 1
    # Additive update of the rotation vector, not a composition of rotations.
    R = axis_angle_to_matrix(matrix_to_axis_angle(pose[:, :, :3], standardize) + d[:, :3])
    T = pose[:, :, 3:]
    p = K @ T
    u = p[:, 0] / p[:, 2] + d[:, 3:4]
    v = p[:, 1] / p[:, 2] + d[:, 4:5]
    Z = T[:, 2] * d[:, 5:]
    T_new = K_inv @ torch.cat([u * Z, v * Z, Z], dim=1).unsqueeze(-1)
    return torch.cat([R, T_new], dim=2), box_uv, raw


def run_refiner(
    model: ReleaseModel,
    pose_code: torch.Tensor,
    pose0: torch.Tensor,
    wlh: torch.Tensor,
    roi: torch.Tensor,
    K: torch.Tensor,
    iters: int = 3,
    standardize: bool = False,
) -> RefinerTrace:
    """``fw_pose_update`` from ``pose0 [B, 3, 4]`` for ``iters`` iterations (no gradients).

    Runs one object at a time: the refiner is tiny, and a one-row matrix product can round
    differently from the same row inside a larger batch, so this keeps batched runs bit-exact.
    """
    B = pose0.shape[0]
    traces = []
    with torch.no_grad():
        for b in range(B):
            sl = slice(b, b + 1)
            K_inv = torch.linalg.inv(K[sl])
            p = pose0[sl]
            poses, uvs, raws = [p], [], []
            for _ in range(iters):
                p, uv, raw = refiner_step(model, pose_code[sl], p, wlh[sl], roi[sl], K[sl], K_inv, standardize)
                poses.append(p)
                uvs.append(uv)
                raws.append(raw)
            traces.append(
                (
                    torch.stack(poses),
                    torch.stack(uvs) if uvs else pose0.new_zeros(0, 1, 16),
                    torch.stack(raws) if raws else pose0.new_zeros(0, 1, 6),
                )
            )
    return RefinerTrace(*(torch.cat([t[i] for t in traces], dim=1) for i in range(3)))
