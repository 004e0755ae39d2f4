"""The release's test-time pipeline (``optimize_nuscenes.py --add_pose_err 2 --reg_iter 3``), step by step.

Every step of FORMAT.md secs. 4-7 is a small function here, in the release's float32 arithmetic
and order of operations, batched over ``B`` independent objects; :func:`run_release_protocol`
chains them. Conventions (FORMAT.md sec. 1): camera x right / y down / z forward, pixels as
integers without a half-pixel offset; object frame x forward / y left / z up (nuScenes box);
``O2C = [R | T]`` (``X_cam = R X_obj + T``), ``C2O = [R^T | -R^T T]``.

Choices where the release leaves room (each stated once here):

* **BatchNorm.** The release runs its encoder in training mode on one image at a time. Here each
  object is normalised with its own statistics (:class:`~.network.ReleaseBatchNorm2d`
  ``"per_sample"``), the loaded running statistics are left untouched (the release overwrites
  them in place, which changes no output), and the encoder runs ``encoder_chunk`` = 1 image per
  call by default: oneDNN picks different convolution kernels for different batch sizes (last-bit
  differences, ~2e-6), and the encoder is < 1 % of the run time, so one image per call is what
  makes a batch of ``B`` objects give every object bit-for-bit its one-object result.
* **pytorch3d.** ``standardize_quaternion=False`` (default) = pytorch3d <= 0.7.5, the behaviour
  of the reference's ``ref_poses`` and of the newest PyPI wheel (0.7.4); ``True`` = >= 0.7.6.
* **Randomness.** Each object owns its generators: a ``random.Random(seed)`` for the random start
  (the release's python ``random`` draws, in its order) and a ``torch.Generator`` seeded with
  ``seed`` for the sample jitter (one ``rand(64)`` per render, shared by all rays of that render,
  first the render's, then the depth metric's), so results do not depend on the batch.
* **Decoder batching.** Rays of several objects are decoded together with a per-ray code index;
  the decoder's MLP is row-wise, so this is the release's computation per object. Bit-exact
  batching also needs each object's tensors to fill whole SIMD blocks of torch's elementwise
  kernels (softplus, sin, exp round differently in the scalar tail of a tensor): true whenever
  ``n_samples`` is a multiple of 64 (the release's 64), else equal to ~1e-7. The small pose
  operations (refiner, axis-angle) run per object for the same reason.
  ``render_chunk`` objects go through the decoder (forward and backward) at a time, which bounds
  memory (about 1.3 GB of activations per object at 1024 rays x 64 samples).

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
import random
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from supnerf_bench.models.pose_ops import geodesic_angle_deg
from supnerf_bench.models.release.network import BNMode, EncoderOutput, ReleaseModel
from supnerf_bench.models.release.rotations import axis_angle_to_matrix, matrix_to_axis_angle

# Orientation of an upright car heading along the camera's +z axis (FORMAT.md sec. 1).
R_UNIT = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])

# nuScenes Box.corners() order: x = l/2 * X_SIGNS, y = w/2 * Y_SIGNS, z = h/2 * Z_SIGNS.
X_SIGNS = (1, 1, 1, 1, -1, -1, -1, -1)
Y_SIGNS = (1, -1, -1, 1, 1, -1, -1, 1)
Z_SIGNS = (1, 1, -1, -1, 1, 1, -1, -1)


# --------------------------------------------------------------------------- configuration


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


# --------------------------------------------------------------------------- ROI and crops


def process_roi(box2d: np.ndarray | torch.Tensor, H: int, W: int, margin: int, sq_pad: bool) -> np.ndarray:
    """The release's ``roi_process``: ``[x0, y0, x1, y1]`` int box -> int32 ROI ``(4,)``.

    ``box +- margin``; with ``sq_pad`` the shorter side grows to the longer about the centre, the
    float results stored back into int32 (truncation toward zero); then clipped to
    ``x0, y0 >= 0``, ``x1 <= W - 1``, ``y1 <= H - 1``.
    """
    roi = np.asarray(box2d, dtype=np.int64).reshape(4).copy()
    roi[:2] -= margin
    roi[2:] += margin
    if sq_pad:
        cx = np.float32(roi[0] + roi[2]) / np.float32(2)
        cy = np.float32(roi[1] + roi[3]) / np.float32(2)
        half = np.float32(max(roi[2] - roi[0], roi[3] - roi[1])) / np.float32(2)
        roi = np.trunc(np.array([cx - half, cy - half, cx + half, cy + half], dtype=np.float32)).astype(np.int64)
    roi[0] = max(roi[0], 0)
    roi[1] = max(roi[1], 0)
    roi[2] = min(roi[2], W - 1)
    roi[3] = min(roi[3], H - 1)
    return roi.astype(np.int32)


def masked_crop(image: torch.Tensor, mask_occ: torch.Tensor, roi: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """``image [H, W, 3]`` in [0, 1], ``mask_occ [H, W]`` (1 target, 0 unknown, -1 background) ->
    ``crop [h, w, 3]`` (``img[y0:y1, x0:x1]``, every pixel with mask <= 0 set to white) and
    ``mask [h, w]``."""
    x0, y0, x1, y1 = (int(v) for v in roi)
    img = image[y0:y1, x0:x1]
    m = mask_occ[y0:y1, x0:x1].unsqueeze(-1)
    # The release's own arithmetic: img * (m > 0) + (m <= 0).
    return img * (m > 0) + (m <= 0), m[..., 0]


def _resize(x: torch.Tensor, size: tuple[int, int], antialias: bool) -> torch.Tensor:
    """torchvision ``Resize`` on a ``[N, C, h, w]`` float tensor: bilinear, ``align_corners=False``."""
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=antialias)


def preprocess_img_square(crop: torch.Tensor, size: int = 128, antialias: bool = False) -> torch.Tensor:
    """The release's ``preprocess_img_square``: ``crop [h, w, 3]`` -> ``[3, size, size]``.

    The longest side is resized to ``size`` (``new = int(side * size / max_side)``) and the
    result placed at ``int(size/2 - new/2)`` on a white canvas.
    """
    h, w = crop.shape[:2]
    ratio = size / max(h, w)
    nh, nw = int(h * ratio), int(w * ratio)
    img = _resize(crop.permute(2, 0, 1).unsqueeze(0), (nh, nw), antialias)[0]
    out = torch.ones((3, size, size), dtype=torch.float32)
    ys, xs = int(size / 2 - nh / 2), int(size / 2 - nw / 2)
    out[:, ys:ys + nh, xs:xs + nw] = img
    return out


def resize_targets(crop: torch.Tensor, mask: torch.Tensor, size: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    """Render targets of ``render_rays_v2``: ``crop [h, w, 3]``, ``mask [h, w]`` ->
    ``rgb [size*size, 3]`` and ``occ [size*size]`` (bilinear; the mask cast to int, truncating,
    so only exact +-1 survive). Row-major: ray ``k`` is grid row ``k // size``, column ``k % size``."""
    rgb = _resize(crop.permute(2, 0, 1).unsqueeze(0), (size, size), False)[0].permute(1, 2, 0).reshape(-1, 3)
    occ = _resize(mask[None, None], (size, size), False)[0, 0].to(torch.int32).to(torch.float32)
    return rgb, occ.reshape(-1)


# --------------------------------------------------------------------------- encoder and codes


def encode_objects(model: ReleaseModel, enc_in: torch.Tensor, bn_mode: BNMode = "per_sample",
                   chunk: int = 1) -> EncoderOutput:
    """``enc_in [B, 3, 128, 128]`` -> codes, ``chunk`` images per encoder call (no gradients)."""
    parts = []
    with torch.no_grad():
        for s in range(0, enc_in.shape[0], max(1, chunk)):
            parts.append(model.encode(enc_in[s:s + max(1, chunk)], bn_mode))
    def cat(i: int) -> torch.Tensor | None:
        return None if parts[0][i] is None else torch.cat([p[i] for p in parts])
    return EncoderOutput(cat(0), cat(1), cat(2), cat(3))


def initial_codes(arch: str, enc: EncoderOutput, mean_shape: torch.Tensor,
                  mean_texture: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Test-time start codes ``[B, 256]``: SUP-NeRF ``(encoder + mean embedding) / 2``;
    AutoRF-mix the encoder's codes as they are."""
    if arch == "supnerf":
        return (enc.shape + mean_shape) / 2, (enc.texture + mean_texture) / 2
    return enc.shape.clone(), enc.texture.clone()


# --------------------------------------------------------------------------- poses


def random_start_pose(K: np.ndarray, box2d: np.ndarray, rng: random.Random, yaw_lim: float = math.pi,
                      angle_lim: float = 0.0, trans_lim: float = 0.3, depth_fix: float = 20.0) -> np.ndarray:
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
    sx = torch.tensor(X_SIGNS, dtype=wlh.dtype).view(1, 1, 8)
    sy = torch.tensor(Y_SIGNS, dtype=wlh.dtype).view(1, 1, 8)
    sz = torch.tensor(Z_SIGNS, dtype=wlh.dtype).view(1, 1, 8)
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


def refiner_step(model: ReleaseModel, pose_code: torch.Tensor, pose: torch.Tensor, wlh: torch.Tensor,
                 roi: torch.Tensor, K: torch.Tensor, K_inv: torch.Tensor,
                 standardize: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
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


def run_refiner(model: ReleaseModel, pose_code: torch.Tensor, pose0: torch.Tensor, wlh: torch.Tensor,
                roi: torch.Tensor, K: torch.Tensor, iters: int = 3, standardize: bool = False) -> RefinerTrace:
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
            traces.append((torch.stack(poses), torch.stack(uvs) if uvs else torch.zeros(0, 1, 16),
                           torch.stack(raws) if raws else torch.zeros(0, 1, 6)))
    return RefinerTrace(*(torch.cat([t[i] for t in traces], dim=1) for i in range(3)))


# --------------------------------------------------------------------------- rays and rendering


def _rays_from_pixels(K: torch.Tensor, c2o: torch.Tensor, i: torch.Tensor,
                      j: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pixels ``i (x), j (y) [N]`` of one camera -> origin ``[3]``, unit object-frame directions
    ``[N, 3]`` and ``1 / ||d_cam||`` ``[N]`` (the camera-z of a unit ray, for z-depth)."""
    dirs = torch.stack([(i - K[0, 2]) / K[0, 0], (j - K[1, 2]) / K[1, 1], torch.ones_like(i)], -1)
    # The release's sum(dirs[..., None, :] * R, -1), i.e. R @ d.
    d = torch.sum(dirs[..., None, :] * c2o[:3, :3], -1)
    return c2o[:3, 3], d / torch.norm(d, dim=-1, keepdim=True), 1.0 / torch.norm(dirs, dim=-1)


def grid_pixels(roi: np.ndarray, n: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    """``n x n`` pixel grid over ``roi``: ``u = linspace(x0, x1 - 1, n)``, ``v = linspace(y0, y1 - 1,
    n)``, row-major (v slow, u fast): ``x [n*n]``, ``y [n*n]``."""
    x0, y0, x1, y1 = (float(v) for v in roi)
    u = torch.linspace(x0, x1 - 1, n)
    v = torch.linspace(y0, y1 - 1, n)
    return u.repeat(n), v.repeat_interleave(n)


def grid_rays(K: torch.Tensor, c2o: torch.Tensor, roi: np.ndarray,
              n: int = 32) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``get_rays`` with ``uv_steps = [n, n]`` for one object: origin ``[3]``, directions
    ``[n*n, 3]``, ``1/||d_cam|| [n*n]``."""
    x, y = grid_pixels(roi, n)
    return _rays_from_pixels(K, c2o, x, y)


def pixel_rays(K: torch.Tensor, c2o: torch.Tensor, x: np.ndarray,
               y: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``get_rays_specified`` at integer full-image pixels ``x, y [P]``."""
    return _rays_from_pixels(K, c2o, torch.from_numpy(np.asarray(x, dtype=np.int64)),
                             torch.from_numpy(np.asarray(y, dtype=np.int64)))


def near_far(c2o: torch.Tensor, diag: float) -> tuple[float, float]:
    """``||t_c2o|| -+ diag / 2`` in float64 (python floats: no gradient flows through them)."""
    dist = float(np.linalg.norm(np.asarray(c2o[:3, 3].detach().cpu().tolist(), dtype=np.float64)))
    half = float(np.float32(diag)) / 2
    return dist - half, dist + half


def stratified_depths(near: float, far: float, u: torch.Tensor) -> torch.Tensor:
    """``z_k = linspace(near + d, far - d, N)_k + u_k d`` with ``d = (far - near) / (2N)``, ``u [N]``
    in [0, 1): the release's ``sample_from_rays``, ``[N]`` float32."""
    n = u.shape[0]
    d = (far - near) / (2 * n)
    return torch.linspace(near + d, far - d, n) + u * ((far - near) / (2 * n))


def to_decoder_frame(x: torch.Tensor, diag: float | None = None) -> torch.Tensor:
    """Object-frame ``[..., 3]`` -> decoder frame ``(-y, x, z)`` (divided by ``diag`` if given)."""
    if diag is not None:
        x = x / np.float32(diag)
    return torch.stack([-x[..., 1], x[..., 0], x[..., 2]], dim=-1)


def volume_rendering2(sigma: torch.Tensor, rgb: torch.Tensor,
                      z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The release's ``volume_rendering2``: ``sigma [R, S, 1]``, ``rgb [R, S, 3]``, ``z [R, S]``
    (ray distances) -> ``rgb [R, 3]``, ``depth [R]`` (expected ray distance), ``acc_trans [R]``
    (transmittance in front of the last sample).

    ``delta = [z_{k+1} - z_k, 1e10]``, ``alpha = 1 - exp(-relu(sigma) delta)``,
    ``T_k = prod_{j<k} (1 - alpha_j + 1e-10)``, ``w = alpha T``; no background compositing.
    """
    deltas = torch.cat([z[..., 1:] - z[..., :-1], torch.full_like(z[..., :1], 1e10)], -1)
    alphas = 1 - torch.exp(-torch.relu(sigma).squeeze(-1) * deltas)
    trans = torch.cat([torch.ones_like(alphas[..., :1]), 1 - alphas + 1e-10], -1)
    acc = torch.cumprod(trans, -1)[..., :-1]
    w = alphas * acc
    return torch.sum(w.unsqueeze(-1) * rgb, -2), torch.sum(w * z, -1), acc[..., -1]


def render_rays(model: ReleaseModel, origin: torch.Tensor, dirs: torch.Tensor, z: torch.Tensor,
                diag: torch.Tensor, shape_code: torch.Tensor, texture_code: torch.Tensor,
                owner: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Render rays of several objects at once.

    Args:
        origin: ``[R, 3]`` ray origins (object frame, metres); dirs ``[R, 3]`` unit directions.
        z: ``[R, S]`` sample distances along each ray (the release: one ``[S]`` row per render).
        diag: ``[R]`` the owning object's ``||wlh||``.
        shape_code, texture_code: ``[B, 256]``; owner ``[R]`` long, each ray's object.

    Returns:
        ``rgb [R, 3]``, ``depth [R]``, ``acc_trans [R]`` (:func:`volume_rendering2`).
    """
    xyz = origin.unsqueeze(-2) + dirs.unsqueeze(-2) * z.unsqueeze(-1)
    xyz = xyz / diag.view(-1, 1, 1)
    vd = dirs.unsqueeze(-2).expand(xyz.shape)
    out = model.decode(to_decoder_frame(xyz), to_decoder_frame(vd), shape_code, texture_code, owner)
    return volume_rendering2(out.sigma, out.rgb, z)


# --------------------------------------------------------------------------- loss and metrics


def release_loss(rgb: torch.Tensor, rgb_tgt: torch.Tensor, occ: torch.Tensor,
                 acc_trans: torch.Tensor, occ_coef: float = 0.1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The release's loss per object: ``rgb, rgb_tgt [B, R, 3]``, ``occ, acc_trans [B, R]`` ->
    ``(L, L_rgb, L_occ)`` each ``[B]``.

    ``L_rgb = sum((rgb - tgt)^2 |occ|) / (sum |occ| + 1e-9)`` (channels summed, divided by the
    pixel count; unknown pixels excluded), ``L_occ = sum(exp(-occ (0.5 - acc_trans)) |occ|) /
    (sum |occ| + 1e-9)``, ``L = L_rgb + occ_coef L_occ``.
    """
    a = occ.abs().unsqueeze(-1)
    n = a.sum((-2, -1)) + 1e-9
    l_rgb = ((rgb - rgb_tgt) ** 2 * a).sum((-2, -1)) / n
    l_occ = (torch.exp(-occ.unsqueeze(-1) * (0.5 - acc_trans.unsqueeze(-1))) * a).sum((-2, -1)) / n
    return l_rgb + occ_coef * l_occ, l_rgb, l_occ


def release_psnr(rgb: torch.Tensor, rgb_tgt: torch.Tensor, occ: torch.Tensor) -> np.ndarray:
    """The release's logged PSNR ``[B]`` (float64): ``-10 log10`` of the channel-summed squared
    error averaged over target pixels (``occ > 0``) - about 4.77 dB below a per-channel mean."""
    m = occ.clamp(min=0).unsqueeze(-1)
    mse = ((rgb - rgb_tgt) ** 2 * m).sum((-2, -1)) / (m.sum((-2, -1)) + 1e-9)
    with np.errstate(divide="ignore"):
        return -10 * np.log(mse.detach().double().cpu().numpy()) / np.log(10)


def rotation_error_rad(R: torch.Tensor, R_gt: torch.Tensor) -> torch.Tensor:
    """The release's ``rot_dist``: ``acos((tr(R R_gt^T) - 1) / 2)``, trace clamped to [-1, 3]; ``[B]``."""
    tr = torch.diagonal(R @ R_gt.transpose(-1, -2), dim1=-2, dim2=-1).sum(-1)
    return torch.acos((tr.clamp(-1, 3) - 1) / 2)


def lidar_pixels(depth_map: np.ndarray, mask_occ: np.ndarray, roi: np.ndarray) -> tuple[np.ndarray, ...]:
    """Lidar pixels of the target inside ``roi``: ``(x, y, z)`` with ``x, y`` relative to the ROI's
    top-left (``np.where`` order: row-major) and the lidar z-depth ``z`` (float32)."""
    x0, y0, x1, y1 = (int(v) for v in roi)
    d = np.asarray(depth_map)[y0:y1, x0:x1]
    m = np.asarray(mask_occ)[y0:y1, x0:x1]
    yv, xv = np.where(np.logical_and(d > 0, m > 0))
    return xv, yv, d[yv, xv].astype(np.float32)


# --------------------------------------------------------------------------- inputs and results


@dataclass
class ReleaseInputs:
    """``B`` objects as the release's dataset hands them to the optimiser.

    Attributes:
        images: ``B`` float32 ``[H, W, 3]`` in [0, 1] (uint8 / 255); sizes may differ.
        masks_occ: ``B`` ``[H, W]``: 1 target, 0 other instance (unknown), -1 no instance.
        depth_maps: ``B`` ``[H, W]`` lidar camera z-depth (0 = none), or ``None`` (no DE).
        K: ``[B, 3, 3]``; box2d ``[B, 4]`` int (projected GT box extent); wlh ``[B, 3]`` (w, l, h).
        pose_gt: ``[B, 3, 4]`` O2C ground truth (for RE / TE).
        pose_init: ``[B, 3, 4]`` O2C start pose, or ``None``: the release's random start
            (``--add_pose_err 2``) from each object's seed.
    """

    images: list[torch.Tensor]
    masks_occ: list[torch.Tensor]
    depth_maps: list[np.ndarray] | None
    K: torch.Tensor
    box2d: np.ndarray
    wlh: torch.Tensor
    pose_gt: torch.Tensor
    pose_init: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.images)

    def subset(self, idx: list[int]) -> ReleaseInputs:
        """The objects ``idx``, in that order."""
        return ReleaseInputs(
            [self.images[i] for i in idx], [self.masks_occ[i] for i in idx],
            None if self.depth_maps is None else [self.depth_maps[i] for i in idx],
            self.K[idx], np.asarray(self.box2d)[idx], self.wlh[idx], self.pose_gt[idx],
            None if self.pose_init is None else self.pose_init[idx])


@dataclass
class ReleaseRun:
    """What :func:`run_release_protocol` returns: ``N`` loop iterations of ``B`` objects.

    Per iteration (before that iteration's step): ``c2o, o2c [N, B, 3, 4]`` (the rendered pose;
    ``o2c`` is the inverse of ``c2o``, as the release evaluates it), ``shape, texture [N, B, 256]``,
    ``z_vals, depth_z_vals [N, B, S]``, ``loss, loss_rgb, loss_occ [N, B]``, ``n_steps [N]`` (AdamW
    steps taken before the render). Release metrics: ``psnr_release`` (dB, channel-summed),
    ``rot_err_rad``, ``trans_err`` (m), ``depth_err_release`` (m, |ray distance - lidar z|), all
    ``[N, B]``. Toolkit metrics: ``psnr`` (per-channel mean), ``rot_err_deg``, ``depth_err_z``
    (|z-depth - lidar z|, mean) with ``depth_err_z_sum [N, B]`` and ``lidar_count [B]``.
    Optimiser trace: ``step_iters [k]``, ``opt_shape/opt_texture [k+1, B, 256]``, ``opt_rotvec,
    opt_trans [k+1, B, 3]`` (index 0 = start, j = after step j), ``grad_* [k, B, ...]``.
    Set-up: ``roi_enc, roi_render [B, 4]``, ``enc_in [B, 3, 128, 128]``, ``enc`` codes,
    ``rgb_tgt [B, R, 3]``, ``occ_tgt [B, R]``, ``refiner`` (SUP-NeRF), ``pose_init [B, 3, 4]``,
    ``lidar_xy`` (B arrays ``[P_b, 2]``, ROI-relative). ``renders`` (if asked): ``rgb [N, B, R, 3]``,
    ``depth, acc_trans [N, B, R]``, ``depth_pred`` (N lists of B ``[P_b]`` arrays).
    """

    cfg: ReleaseProtocolConfig
    c2o: torch.Tensor
    o2c: torch.Tensor
    shape: torch.Tensor
    texture: torch.Tensor
    z_vals: torch.Tensor
    depth_z_vals: torch.Tensor
    loss: torch.Tensor
    loss_rgb: torch.Tensor
    loss_occ: torch.Tensor
    n_steps: np.ndarray
    psnr_release: np.ndarray
    rot_err_rad: np.ndarray
    trans_err: np.ndarray
    depth_err_release: np.ndarray
    psnr: np.ndarray
    rot_err_deg: np.ndarray
    depth_err_z: np.ndarray
    depth_err_z_sum: np.ndarray
    lidar_count: np.ndarray
    step_iters: np.ndarray
    opt_shape: torch.Tensor
    opt_texture: torch.Tensor
    opt_rotvec: torch.Tensor
    opt_trans: torch.Tensor
    grad_shape: torch.Tensor
    grad_texture: torch.Tensor
    grad_rotvec: torch.Tensor
    grad_trans: torch.Tensor
    roi_enc: np.ndarray
    roi_render: np.ndarray
    enc_in: torch.Tensor
    enc: EncoderOutput
    rgb_tgt: torch.Tensor
    occ_tgt: torch.Tensor
    pose_init: torch.Tensor
    refiner: RefinerTrace | None
    lidar_xy: list[np.ndarray]
    renders: dict[str, Any] = field(default_factory=dict)

    def final_codes(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Codes after the last step ``[B, 256]`` each."""
        return self.opt_shape[-1], self.opt_texture[-1]


# --------------------------------------------------------------------------- the loop


def _adamw(cfg: ReleaseProtocolConfig, params: list[torch.Tensor], lrs: list[float]) -> torch.optim.AdamW:
    return torch.optim.AdamW([{"params": [p], "lr": lr} for p, lr in zip(params, lrs)],
                             weight_decay=cfg.weight_decay)


def run_release_protocol(
    model: ReleaseModel,
    mean_shape: torch.Tensor,
    mean_texture: torch.Tensor,
    inputs: ReleaseInputs,
    cfg: ReleaseProtocolConfig,
    seeds: list[int] | None = None,
    z_vals: torch.Tensor | None = None,
    depth_z_vals: torch.Tensor | None = None,
    record_renders: bool = False,
    enc_in: torch.Tensor | None = None,
    enc: EncoderOutput | None = None,
    toolkit_psnr: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], np.ndarray] | None = None,
) -> ReleaseRun:
    """The release's test-time pipeline for ``B`` objects at once (results independent of ``B``).

    Args:
        model: a release network (:func:`~.checkpoint.load_release_checkpoint`); its weights are
            not changed.
        mean_shape, mean_texture: ``[1, 256]`` mean training codes (SUP-NeRF's start codes).
        inputs: the objects.
        cfg: protocol settings; ``cfg.arch`` must match the model.
        seeds: per-object seeds of the random start and of the sample jitter (default ``0..B-1``).
        z_vals: ``[N, B, S]`` sample distances of each render, replacing the jitter (e.g. a
            reference's recorded ones); ``depth_z_vals`` likewise for the depth-metric renders.
        record_renders: keep every render's rgb / depth / acc_trans (memory ``N B R``).
        enc_in: ``[B, 3, 128, 128]`` encoder inputs to use instead of the ones built from the
            images (e.g. a reference's recorded tensor; ``ReleaseRun.enc_in`` keeps the built ones).
        enc: encoder outputs to use instead of running the encoder (e.g. a reference's).
        toolkit_psnr: ``(rgb [B, R, 3], rgb_tgt [B, R, 3], occ [B, R]) -> [B]``, the toolkit's PSNR
            (the benchmark stage passes its own definition; the models stage does not import it).
            ``None``: ``ReleaseRun.psnr`` is NaN.

    Returns:
        :class:`ReleaseRun` (see there; iteration indexing in the module docstring).
    """
    if cfg.arch != model.cfg.arch:
        raise ValueError(f"protocol for {cfg.arch!r}, model is {model.cfg.arch!r}")
    B = len(inputs)
    N, S, G = cfg.num_iters, cfg.n_samples, cfg.render_im_sz
    R_per = G * G
    seeds = list(range(B)) if seeds is None else list(seeds)
    if len(seeds) != B:
        raise ValueError(f"{len(seeds)} seeds for {B} objects")
    for p in model.parameters():
        p.requires_grad_(False)
    K = inputs.K.to(torch.float32)
    wlh = inputs.wlh.to(torch.float32)
    diag = [float(np.linalg.norm(wlh[b].numpy()).astype(np.float32)) for b in range(B)]
    pose_gt = inputs.pose_gt.to(torch.float32)

    # ---- ROIs, crops, encoder inputs, render targets, lidar pixels
    roi_enc, roi_ren, enc_list, tgt_rgb, tgt_occ, lidar = [], [], [], [], [], []
    for b in range(B):
        img = inputs.images[b].to(torch.float32)
        mask = inputs.masks_occ[b].to(torch.float32)
        H, W = img.shape[:2]
        r2 = process_roi(inputs.box2d[b], H, W, cfg.roi_margin, sq_pad=True)
        # SUP-NeRF crops its encoder input without squaring the ROI; AutoRF-mix uses the square one.
        r1 = process_roi(inputs.box2d[b], H, W, cfg.roi_margin, sq_pad=False) if cfg.arch == "supnerf" else r2
        crop1, _ = masked_crop(img, mask, r1)
        enc_list.append(preprocess_img_square(crop1, cfg.in_img_sz, cfg.antialias))
        crop2, m2 = masked_crop(img, mask, r2)
        rgb_t, occ_t = resize_targets(crop2, m2, G)
        tgt_rgb.append(rgb_t)
        tgt_occ.append(occ_t)
        roi_enc.append(r1)
        roi_ren.append(r2)
        if inputs.depth_maps is not None:
            lidar.append(lidar_pixels(inputs.depth_maps[b], mask.numpy(), r2))
        else:
            lidar.append((np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)))
    enc_in_t = torch.stack(enc_list)
    rgb_tgt = torch.stack(tgt_rgb)
    occ_tgt = torch.stack(tgt_occ)
    roi_enc_a, roi_ren_a = np.stack(roi_enc), np.stack(roi_ren)

    # ---- encoder, start codes, start pose, refiner
    if enc is None:
        enc = encode_objects(model, enc_in_t if enc_in is None else enc_in.to(torch.float32), cfg.bn_mode,
                             cfg.encoder_chunk)
    shape0, texture0 = initial_codes(cfg.arch, enc, mean_shape.to(torch.float32), mean_texture.to(torch.float32))
    if inputs.pose_init is not None:
        pose_init = inputs.pose_init.to(torch.float32)
    else:
        pose_init = torch.stack([
            torch.from_numpy(random_start_pose(K[b].numpy(), inputs.box2d[b], random.Random(seeds[b]), cfg.yaw_lim,
                                               cfg.angle_lim, cfg.trans_lim, cfg.depth_fix)) for b in range(B)])
    trace = None
    if cfg.arch == "supnerf":
        trace = run_refiner(model, enc.pose, pose_init, wlh, torch.from_numpy(roi_enc_a.astype(np.int64)), K,
                            cfg.n_refiner_iters, cfg.standardize_quaternion)
        start = trace.poses[-1]
    else:
        start = pose_init
    shape = shape0.detach().clone().requires_grad_()
    texture = texture0.detach().clone().requires_grad_()
    rotvec = torch.cat([matrix_to_axis_angle(start[b:b + 1, :, :3], cfg.standardize_quaternion)
                        for b in range(B)]).detach().clone().requires_grad_()
    trans = start[:, :, 3].detach().clone().requires_grad_()
    lrs = [cfg.lr_shape, cfg.lr_texture, cfg.lr_pose, cfg.lr_pose]
    params = [shape, texture, rotvec, trans]
    opt = _adamw(cfg, params, lrs)

    gens = [torch.Generator().manual_seed(int(s)) for s in seeds]
    grid = [grid_pixels(roi_ren_a[b], G) for b in range(B)]
    owner_all = torch.arange(B).repeat_interleave(R_per)
    diag_t = torch.tensor(diag, dtype=torch.float32)

    rec: dict[str, list] = {k: [] for k in (
        "c2o", "o2c", "shape", "texture", "z", "dz", "loss", "loss_rgb", "loss_occ", "psnr_rel", "re", "te",
        "de_rel", "psnr", "re_deg", "dez", "dez_sum", "rgb", "depth", "acc", "depth_pred", "n_steps")}
    opt_rec: dict[str, list] = {"shape": [shape.detach().clone()], "texture": [texture.detach().clone()],
                                "rotvec": [rotvec.detach().clone()], "trans": [trans.detach().clone()],
                                "g_shape": [], "g_texture": [], "g_rotvec": [], "g_trans": [], "iters": []}
    n_steps = 0
    lr_now = list(lrs)
    for it in range(N):
        stepping = it >= cfg.first_step_iter
        opt.zero_grad(set_to_none=True)
        def pose_of(lo: int, hi: int) -> torch.Tensor:
            """C2O rendered at this iteration for objects ``lo:hi`` (a fresh graph per call)."""
            if cfg.arch == "supnerf" and it <= cfg.n_refiner_iters:
                o2c_used = trace.poses[it, lo:hi]
            else:
                # Per object: sin/cos of a 1-element tensor vs the same element in a longer one can
                # take different (vectorised / scalar) kernel paths.
                R_obj = torch.cat([axis_angle_to_matrix(rotvec[b:b + 1]) for b in range(lo, hi)])
                o2c_used = torch.cat([R_obj, trans[lo:hi].unsqueeze(-1)], dim=-1)
            return invert_pose(o2c_used)

        with torch.no_grad():
            c2o = pose_of(0, B)
        # One jitter per render and object, drawn from that object's generator.
        zs = []
        for b in range(B):
            near, far = near_far(c2o[b], diag[b])
            u = torch.rand(S, generator=gens[b])
            zs.append(z_vals[it, b].to(torch.float32) if z_vals is not None else stratified_depths(near, far, u))
        z_it = torch.stack(zs)
        outs_rgb, outs_depth, outs_acc = [], [], []
        losses, l_rgbs, l_occs = [], [], []
        ch = max(1, cfg.render_chunk)
        for s in range(0, B, ch):
            e = min(B, s + ch)
            with torch.set_grad_enabled(stepping):
                # The pose -> rays part is rebuilt per chunk: each chunk's backward frees its graph.
                c2o_c = pose_of(s, e)
                origins, dirs = [], []
                for b in range(s, e):
                    o, d, _ = _rays_from_pixels(K[b], c2o_c[b - s], *grid[b])
                    origins.append(o.expand(R_per, 3))
                    dirs.append(d)
                sl = slice(s * R_per, e * R_per)
                rgb_c, depth_c, acc_c = render_rays(model, torch.cat(origins), torch.cat(dirs),
                                                    z_it[s:e].repeat_interleave(R_per, dim=0),
                                                    diag_t[owner_all[sl]], shape[s:e], texture[s:e],
                                                    owner_all[sl] - s)
                rgb_c = rgb_c.view(e - s, R_per, 3)
                depth_c = depth_c.view(e - s, R_per)
                acc_c = acc_c.view(e - s, R_per)
                L, L_rgb, L_occ = release_loss(rgb_c, rgb_tgt[s:e], occ_tgt[s:e], acc_c, cfg.loss_occ_coef)
                if stepping:
                    # Objects are independent: the sum's gradient is each object's own gradient.
                    L.sum().backward()
            outs_rgb.append(rgb_c.detach())
            outs_depth.append(depth_c.detach())
            outs_acc.append(acc_c.detach())
            losses.append(L.detach())
            l_rgbs.append(L_rgb.detach())
            l_occs.append(L_occ.detach())
        rgb = torch.cat(outs_rgb)
        depth = torch.cat(outs_depth)
        acc = torch.cat(outs_acc)
        c2o = c2o.detach()
        o2c_eval = invert_pose(c2o)
        rec["c2o"].append(c2o)
        rec["o2c"].append(o2c_eval)
        rec["shape"].append(shape.detach().clone())
        rec["texture"].append(texture.detach().clone())
        rec["z"].append(z_it.detach())
        rec["loss"].append(torch.cat(losses))
        rec["loss_rgb"].append(torch.cat(l_rgbs))
        rec["loss_occ"].append(torch.cat(l_occs))
        rec["n_steps"].append(n_steps)
        rec["psnr_rel"].append(release_psnr(rgb, rgb_tgt, occ_tgt))
        rec["psnr"].append(toolkit_psnr(rgb, rgb_tgt, occ_tgt) if toolkit_psnr is not None
                           else np.full(B, np.nan))
        re = rotation_error_rad(o2c_eval[:, :, :3], pose_gt[:, :, :3])
        rec["re"].append(re.numpy().astype(np.float64))
        # The toolkit's RE (the same function bench.metrics uses), in float64.
        rec["re_deg"].append(geodesic_angle_deg(o2c_eval[:, :, :3].double(), pose_gt[:, :, :3].double()).numpy())
        rec["te"].append(torch.sqrt(torch.sum((o2c_eval[:, :, 3] - pose_gt[:, :, 3]) ** 2, -1)).numpy()
                         .astype(np.float64))

        # ---- depth metric: a separate render at the lidar pixels, with its own jitter
        dzs, de_rel, dez, dez_sum, dpreds = [], [], [], [], []
        with torch.no_grad():
            o_l, d_l, z_l, inv_l, own_l = [], [], [], [], []
            for b in range(B):
                near, far = near_far(c2o[b], diag[b])
                u = torch.rand(S, generator=gens[b])
                zb = (depth_z_vals[it, b].to(torch.float32) if depth_z_vals is not None
                      else stratified_depths(near, far, u))
                dzs.append(zb)
                xv, yv, _ = lidar[b]
                if len(xv):
                    o, d, inv = pixel_rays(K[b], c2o[b], xv + int(roi_ren_a[b, 0]), yv + int(roi_ren_a[b, 1]))
                    o_l.append(o.expand(len(xv), 3))
                    d_l.append(d)
                    inv_l.append(inv)
                    z_l.append(zb.expand(len(xv), S))
                    own_l.append(torch.full((len(xv),), b, dtype=torch.long))
            if o_l:
                own = torch.cat(own_l)
                _, dpred, _ = render_rays(model, torch.cat(o_l), torch.cat(d_l), torch.cat(z_l), diag_t[own],
                                          shape.detach(), texture.detach(), own)
                zdepth = dpred * torch.cat(inv_l)
            for b in range(B):
                xv, _, lz = lidar[b]
                if len(xv):
                    sel = own == b
                    pb = dpred[sel].numpy()
                    err = np.abs(pb - lz)
                    de_rel.append(np.sum(err) / (len(lz) + 1e-8))
                    ez = np.abs(zdepth[sel].numpy().astype(np.float64) - lz)
                    dez_sum.append(float(ez.sum()))
                    dez.append(float(ez.mean()))
                    dpreds.append(pb)
                else:
                    de_rel.append(float("nan"))
                    dez_sum.append(0.0)
                    dez.append(float("nan"))
                    dpreds.append(np.zeros(0, np.float32))
        rec["dz"].append(torch.stack(dzs))
        rec["de_rel"].append(np.asarray(de_rel, dtype=np.float64))
        rec["dez"].append(np.asarray(dez))
        rec["dez_sum"].append(np.asarray(dez_sum))
        if record_renders:
            rec["rgb"].append(rgb)
            rec["depth"].append(depth)
            rec["acc"].append(acc)
            rec["depth_pred"].append(dpreds)

        if stepping:
            for name, p in zip(("g_shape", "g_texture", "g_rotvec", "g_trans"), params):
                opt_rec[name].append(p.grad.detach().clone())
            opt.step()
            n_steps += 1
            opt_rec["iters"].append(it)
            for name, p in zip(("shape", "texture", "rotvec", "trans"), params):
                opt_rec[name].append(p.detach().clone())
        if (it + 1) % cfg.lr_half_interval == 0:
            # The release rebuilds AdamW (fresh moments) with rates scaled by 2^-(iters // interval).
            lr_now = [lr * 2.0 ** (-((it + 1) // cfg.lr_half_interval)) for lr in lr_now]
            opt = _adamw(cfg, params, lr_now)

    def stack_or_empty(xs: list[torch.Tensor], like: torch.Tensor) -> torch.Tensor:
        return torch.stack(xs) if xs else like.new_zeros((0,) + tuple(like.shape))

    renders: dict[str, Any] = {}
    if record_renders:
        renders = {"rgb": torch.stack(rec["rgb"]), "depth": torch.stack(rec["depth"]),
                   "acc_trans": torch.stack(rec["acc"]), "depth_pred": rec["depth_pred"]}
    return ReleaseRun(
        cfg=cfg,
        c2o=torch.stack(rec["c2o"]), o2c=torch.stack(rec["o2c"]),
        shape=torch.stack(rec["shape"]), texture=torch.stack(rec["texture"]),
        z_vals=torch.stack(rec["z"]), depth_z_vals=torch.stack(rec["dz"]),
        loss=torch.stack(rec["loss"]), loss_rgb=torch.stack(rec["loss_rgb"]), loss_occ=torch.stack(rec["loss_occ"]),
        n_steps=np.asarray(rec["n_steps"], dtype=np.int64),
        psnr_release=np.stack(rec["psnr_rel"]), rot_err_rad=np.stack(rec["re"]), trans_err=np.stack(rec["te"]),
        depth_err_release=np.stack(rec["de_rel"]),
        psnr=np.stack(rec["psnr"]), rot_err_deg=np.stack(rec["re_deg"]), depth_err_z=np.stack(rec["dez"]),
        depth_err_z_sum=np.stack(rec["dez_sum"]),
        lidar_count=np.asarray([len(lidar[b][0]) for b in range(B)], dtype=np.int64),
        step_iters=np.asarray(opt_rec["iters"], dtype=np.int64),
        opt_shape=torch.stack(opt_rec["shape"]), opt_texture=torch.stack(opt_rec["texture"]),
        opt_rotvec=torch.stack(opt_rec["rotvec"]), opt_trans=torch.stack(opt_rec["trans"]),
        grad_shape=stack_or_empty(opt_rec["g_shape"], shape), grad_texture=stack_or_empty(opt_rec["g_texture"], texture),
        grad_rotvec=stack_or_empty(opt_rec["g_rotvec"], rotvec), grad_trans=stack_or_empty(opt_rec["g_trans"], trans),
        roi_enc=roi_enc_a, roi_render=roi_ren_a, enc_in=enc_in_t, enc=enc,
        rgb_tgt=rgb_tgt, occ_tgt=occ_tgt, pose_init=pose_init, refiner=trace,
        lidar_xy=[np.stack([lidar[b][0], lidar[b][1]], axis=1).astype(np.int32) for b in range(B)],
        renders=renders,
    )
