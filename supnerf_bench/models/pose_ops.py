"""Differentiable (torch) twins of :mod:`supnerf_bench.geometry`, plus the SUP-NeRF pose operations.

Everything here follows the conventions of :mod:`supnerf_bench.geometry` exactly:

* camera frame OpenCV (x right, y down, z forward), pixels ``(u, v)``;
* object (box) frame: origin at the box centre, x forward (length), y left (width), z up;
  sizes ``wlh = (width, length, height)``;
* poses are object-to-camera (O2C): ``p_cam = R_o2c @ p_obj + T_o2c``;
* box corners in nuScenes' ``Box.corners()`` order (the same sign table as ``geometry.box_corners``).

``box_corners_torch`` / ``project_box_corners`` agree with ``geometry.box_corners`` +
``geometry.project_points`` (tested), except that points with ``z <= 0`` are not set to nan here:
gradients must flow, so callers keep depths positive.

The refiner-specific pieces (``normalised_box_code``, ``sample_initial_pose``, ``apply_pose_update``)
reproduce the authors' release as described in SPEC section 5.
"""

from __future__ import annotations

import math

import torch

from supnerf_bench.geometry import _CORNER_SIGNS

# Below this angle (radians) the closed forms lose precision, so Taylor series take over.
_SMALL_ANGLE = 1e-4

# Bounds of the refiner's per-step depth ratio ``1 + delta[5]``. The release leaves it free; a ratio
# at or below zero puts the box behind the camera, where the projected corners (and the loss) blow
# up and wreck the encoder mid-training. A factor of 5 either way per step is far more than any
# trained update needs.
DEPTH_RATIO_RANGE = (0.2, 5.0)

# Zero-yaw orientation of ``sample_initial_pose``: an upright car driving straight away from the
# camera (seen from behind). Columns are the object axes in the camera frame:
# object x (front) -> camera +z, object y (left) -> camera -x, object z (up) -> camera -y.
BASE_O2C_ROTATION = torch.tensor(
    [
        [0.0, -1.0, 0.0],
        [0.0, 0.0, -1.0],
        [1.0, 0.0, 0.0],
    ],
    dtype=torch.float64,
)


# --------------------------------------------------------------------------- rotations


def _skew(v: torch.Tensor) -> torch.Tensor:
    """``[..., 3] -> [..., 3, 3]`` cross-product matrix ``[v]_x``."""
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack(
        [
            torch.stack([zero, -z, y], dim=-1),
            torch.stack([z, zero, -x], dim=-1),
            torch.stack([-y, x, zero], dim=-1),
        ],
        dim=-2,
    )


def axis_angle_to_matrix(v: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula: rotation vector ``[..., 3]`` (axis * angle, radians) -> ``[..., 3, 3]``.

    Uses Taylor expansions of ``sin(t)/t`` and ``(1 - cos t)/t^2`` near ``t = 0`` so both the value
    and the gradient are finite at and around the identity.
    """
    theta2 = (v * v).sum(dim=-1)
    small = theta2 < _SMALL_ANGLE**2
    # sqrt has an infinite derivative at 0: feed it a dummy value where the Taylor branch is used.
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2.where(~small, 1.0))
    k = _skew(v)
    eye = torch.eye(3, dtype=v.dtype, device=v.device).expand(k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3]`` rotation -> ``[..., 4]`` unit quaternion ``(w, x, y, z)`` with ``w >= 0``.

    Picks, per matrix, the best-conditioned of the four classic formulas (the one dividing by the
    largest of ``|w|, |x|, |y|, |z|``), so it is accurate for every angle including pi.
    """
    m = R
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    q_abs = torch.sqrt(
        torch.clamp(
            torch.stack(
                [
                    1.0 + m00 + m11 + m22,
                    1.0 + m00 - m11 - m22,
                    1.0 - m00 + m11 - m22,
                    1.0 - m00 - m11 + m22,
                ],
                dim=-1,
            ),
            min=0.0,
        )
    )  # 2 |w|, 2 |x|, 2 |y|, 2 |z|
    candidates = torch.stack(
        [
            torch.stack([q_abs[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01], dim=-1),
            torch.stack([m21 - m12, q_abs[..., 1] ** 2, m10 + m01, m02 + m20], dim=-1),
            torch.stack([m02 - m20, m10 + m01, q_abs[..., 2] ** 2, m12 + m21], dim=-1),
            torch.stack([m10 - m01, m20 + m02, m21 + m12, q_abs[..., 3] ** 2], dim=-1),
        ],
        dim=-2,
    )  # row i = 4 * q * q_i
    # The floor only guards the rows that are never selected against division by zero.
    candidates = candidates / (2.0 * q_abs[..., None].clamp(min=0.1))
    best = q_abs.argmax(dim=-1)
    q = torch.gather(candidates, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3]`` rotation -> rotation vector ``[..., 3]`` with angle in ``[0, pi]``.

    Goes through the quaternion (stable near pi, where ``R - R^T`` vanishes) and uses
    ``angle = 2 atan2(|xyz|, w)`` with a Taylor expansion near 0.
    """
    q = matrix_to_quaternion(R)
    xyz = q[..., 1:]
    sin_half = xyz.norm(dim=-1)
    half = torch.atan2(sin_half, q[..., 0])
    angle = 2.0 * half
    small = angle.abs() < _SMALL_ANGLE
    # v = xyz * angle / sin(angle / 2); the ratio tends to 2 (+ angle^2 / 12) near 0.
    ratio = torch.where(small, 2.0 + angle**2 / 12.0, angle / sin_half.where(~small, 1.0))
    return xyz * ratio[..., None]


def geodesic_angle_deg(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Rotation error in degrees between ``[B, 3, 3]`` rotations -> ``[B]``.

    ``acos((trace(R1^T R2) - 1) / 2)`` with the cosine clamped to ``[-1, 1]`` (rounding pushes it
    slightly outside). Meant as a metric: its gradient is infinite at zero error.
    """
    trace = (R1 * R2).sum(dim=(-2, -1))  # = trace(R1^T R2)
    cos = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.acos(cos))


def geodesic_angle(R1: torch.Tensor, R2: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Rotation angle in radians between ``[B, 3, 3]`` rotations -> ``[B]`` in ``[0, pi]``, for losses.

    ``atan2(sin, cos)`` of the relative rotation ``M = R1^T R2``: ``cos = (trace(M) - 1) / 2`` and
    ``sin = |vee(M - M^T)| / 2``, so its gradient has unit size at every angle but exactly 0 and pi
    (where ``acos`` of :func:`geodesic_angle_deg` blows up at 0). Why a loss needs it: a corner distance
    under a yaw error ``a`` grows as the chord ``2 r sin(a / 2)``, whose slope ``r cos(a / 2)`` fades to
    nothing at a front/back flip, so a flipped pose barely feels the corner loss; this angle's does not.
    """
    M = R1.transpose(-1, -2) @ R2
    cos = (M.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    skew = torch.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], dim=-1)
    sin = torch.sqrt((skew**2).sum(-1) + eps) / 2.0
    return torch.atan2(sin, cos)


# --------------------------------------------------------------------------- frames


def o2c_to_c2o(R_o2c: torch.Tensor, T_o2c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Object pose in the camera frame -> camera pose in the object frame (paper appendix).

    ``R_c2o = R_o2c^T``, ``T_c2o = -R_o2c^T T_o2c``; ``[..., 3, 3]``, ``[..., 3]`` in and out.
    """
    R_c2o = R_o2c.transpose(-1, -2)
    T_c2o = -(R_c2o @ T_o2c[..., None])[..., 0]
    return R_c2o, T_c2o


def c2o_to_o2c(R_c2o: torch.Tensor, T_c2o: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of :func:`o2c_to_c2o`: ``R_o2c = R_c2o^T``, ``T_o2c = -R_c2o^T T_c2o``."""
    return o2c_to_c2o(R_c2o, T_c2o)  # a rigid inverse has the same form both ways


# --------------------------------------------------------------------------- boxes and projection


def box_corners_torch(wlh: torch.Tensor) -> torch.Tensor:
    """``[B, 3]`` sizes (width, length, height) -> ``[B, 8, 3]`` corners in the box frame.

    nuScenes ``Box.corners()`` order, identical to ``geometry.box_corners``.
    """
    signs = torch.as_tensor(_CORNER_SIGNS, dtype=wlh.dtype, device=wlh.device)
    half_lwh = torch.stack([wlh[..., 1], wlh[..., 0], wlh[..., 2]], dim=-1) / 2.0  # box x, y, z extents
    return signs * half_lwh[..., None, :]


def project_points_torch(points_cam: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pinhole projection ``[B, N, 3]`` camera-frame points with ``[B, 3, 3]`` K -> ``[B, N, 2]`` uv."""
    hom = points_cam @ K.transpose(-1, -2)
    return hom[..., :2] / hom[..., 2:3]


def project_box_corners(wlh: torch.Tensor, R_o2c: torch.Tensor, T_o2c: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Project the 8 corners of boxes posed by ``(R_o2c [B,3,3], T_o2c [B,3])`` -> ``uv [B, 8, 2]``.

    Args:
        wlh: ``[B, 3]`` box sizes.
        R_o2c: ``[B, 3, 3]`` object-to-camera rotations.
        T_o2c: ``[B, 3]`` box centres in the camera frame (metres).
        K: ``[B, 3, 3]`` intrinsics.
    """
    corners_cam = box_corners_torch(wlh) @ R_o2c.transpose(-1, -2) + T_o2c[..., None, :]
    return project_points_torch(corners_cam, K)


def _roi_centre_and_scale(roi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``[B, 4]`` ROI ``x0, y0, x1, y1`` -> centre ``[B, 2]`` and scale ``max(w, h)`` ``[B]``."""
    centre = (roi[..., :2] + roi[..., 2:]) / 2.0
    size = roi[..., 2:] - roi[..., :2]
    return centre, size.max(dim=-1).values


def normalised_box_code(corners_uv: torch.Tensor, roi: torch.Tensor, scale: torch.Tensor | None = None) -> torch.Tensor:
    """``[B, 8, 2]`` projected corners -> ``[B, 16]`` in ROI units: ``(uv - ROI centre) / max(w, h)``.

    The ordering is ``u0, v0, u1, v1, ...`` (corner-major). Dividing by the ROI size cancels the
    focal length, which is what makes the refiner independent of the camera. ``scale [B]``
    replaces the divisor (a test-time ablation: corners in pixels of a fixed camera).
    """
    centre, roi_scale = _roi_centre_and_scale(roi)
    scale = roi_scale if scale is None else scale
    code = (corners_uv - centre[..., None, :]) / scale[..., None, None]
    return code.flatten(start_dim=-2)


def unnormalise_box_code(code: torch.Tensor, roi: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`normalised_box_code`: ``[B, 16]`` -> ``[B, 8, 2]`` pixels."""
    centre, scale = _roi_centre_and_scale(roi)
    return code.unflatten(-1, (8, 2)) * scale[..., None, None] + centre[..., None, :]


# --------------------------------------------------------------------------- SUP-NeRF pose ops


def _backproject(u: torch.Tensor, v: torch.Tensor, Z: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """``T = K^-1 [u Z, v Z, Z]`` for ``[B]`` pixel coordinates and depths -> ``[B, 3]``."""
    rhs = torch.stack([u * Z, v * Z, Z], dim=-1)
    return torch.linalg.solve(K, rhs[..., None])[..., 0]


def _rotation_about_axis(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """``[3]`` unit axis and ``[B]`` angles -> ``[B, 3, 3]``."""
    return axis_angle_to_matrix(angle[..., None] * axis)


def sample_initial_pose(
    roi: torch.Tensor, K: torch.Tensor, generator: torch.Generator, train: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """The authors' random initial pose (SPEC section 5).

    * Orientation: ``R = R_tilt @ R_yaw(yaw) @ BASE_O2C_ROTATION`` where ``BASE_O2C_ROTATION`` is an
      upright car facing away from the camera (object up = camera -y, front = camera +z),
      ``R_yaw`` rotates about camera -y (= the object's up axis, so it is the usual
      counter-clockwise-from-above yaw) by ``yaw ~ U[-pi, pi]``, and ``R_tilt`` is a pitch about
      camera x times a roll about camera z, each ``~ U[-pi/9, pi/9]`` in training and 0 at test.
    * Translation: projected centre ``(u, v) = ROI centre + U[-0.3, 0.3] * (ROI w, h)``, depth
      ``Z = 20`` m, ``T = K^-1 [u Z, v Z, Z]``.

    Args:
        roi: ``[B, 4]`` ``x0, y0, x1, y1`` in pixels.
        K: ``[B, 3, 3]`` intrinsics.
        generator: the only source of randomness (on ``roi``'s device), for reproducibility.
        train: whether to add the pitch / roll perturbation.

    Returns:
        ``R_o2c [B, 3, 3]`` and ``T_o2c [B, 3]`` in ``roi``'s dtype and device.
    """
    B = roi.shape[0]
    kw = {"dtype": roi.dtype, "device": roi.device}

    def uniform(lo: float, hi: float, n: int) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(B, n, generator=generator, **kw)

    yaw = uniform(-math.pi, math.pi, 1)[:, 0]
    centre_jitter = uniform(-0.3, 0.3, 2)
    tilt = uniform(-math.pi / 9.0, math.pi / 9.0, 2) if train else torch.zeros(B, 2, **kw)

    down = torch.tensor([0.0, -1.0, 0.0], **kw)
    R = _rotation_about_axis(down, yaw) @ BASE_O2C_ROTATION.to(**kw)
    pitch = _rotation_about_axis(torch.tensor([1.0, 0.0, 0.0], **kw), tilt[:, 0])
    roll = _rotation_about_axis(torch.tensor([0.0, 0.0, 1.0], **kw), tilt[:, 1])
    R = pitch @ roll @ R

    centre, _ = _roi_centre_and_scale(roi)
    size = roi[:, 2:] - roi[:, :2]
    uv = centre + centre_jitter * size
    Z = torch.full((B,), 20.0, **kw)
    return R, _backproject(uv[:, 0], uv[:, 1], Z, K)


def apply_pose_update(
    R: torch.Tensor,
    T: torch.Tensor,
    K: torch.Tensor,
    roi: torch.Tensor,
    delta: torch.Tensor,
    scale: torch.Tensor | None = None,
    rotation_update: str = "compose",
) -> tuple[torch.Tensor, torch.Tensor]:
    """The authors' refiner update of an O2C pose (SPEC section 5).

    * ``R <- exp(2 pi delta[0:3]) @ R``: left multiplication, i.e. a rotation in the camera frame;
      the ``2 pi`` lets a network output of order 1 span every orientation.
    * ``(u, v)`` = projection of ``T``; ``u += delta[3] * s``, ``v += delta[4] * s`` with
      ``s = max(ROI w, h)``: shifts in ROI units, independent of the focal length.
    * ``Z <- Z * (1 + delta[5])``, the ratio clamped to :data:`DEPTH_RATIO_RANGE`;
      ``T = K^-1 [u Z, v Z, Z]``.

    ``rotation_update="additive"`` is the release's variant (FORMAT.md section 5): the rotation
    vectors are added, ``R <- exp(log(R) + 2 pi delta[0:3])``, which is not a composition.
    ``scale [B]`` replaces the ROI size of the image-plane shift (the ``--box-code pixels`` ablation).

    Args:
        R: ``[B, 3, 3]``; T: ``[B, 3]``; K: ``[B, 3, 3]``; roi: ``[B, 4]``; delta: ``[B, 6]``.

    Returns:
        The updated ``R [B, 3, 3]`` and ``T [B, 3]``.
    """
    if rotation_update == "compose":
        R_new = axis_angle_to_matrix(2.0 * math.pi * delta[:, 0:3]) @ R
    elif rotation_update == "additive":
        R_new = axis_angle_to_matrix(matrix_to_axis_angle(R) + 2.0 * math.pi * delta[:, 0:3])
    else:
        raise ValueError(f"rotation_update {rotation_update!r}: compose or additive")
    if scale is None:
        _, scale = _roi_centre_and_scale(roi)
    uv = project_points_torch(T[:, None, :], K)[:, 0]
    u = uv[:, 0] + delta[:, 3] * scale
    v = uv[:, 1] + delta[:, 4] * scale
    Z = T[:, 2] * (1.0 + delta[:, 5]).clamp(*DEPTH_RATIO_RANGE)
    return R_new, _backproject(u, v, Z, K)


def backproject(u: torch.Tensor, v: torch.Tensor, Z: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """``T = K^-1 [u Z, v Z, Z]`` for ``[B]`` pixel coordinates and depths -> ``[B, 3]`` (public alias)."""
    return _backproject(u, v, Z, K)


def roi_scale(roi: torch.Tensor) -> torch.Tensor:
    """``[B, 4]`` ROI -> ``[B]`` its size ``max(w, h)``, the refiner's unit of image-plane shifts."""
    return _roi_centre_and_scale(roi)[1]


def pose_with_parts(
    R: torch.Tensor, T: torch.Tensor, R_true: torch.Tensor, T_true: torch.Tensor, K: torch.Tensor
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The three poses of a disentangled corner loss (Simonelli et al., ICCV 2019), in the refiner's
    own parameters: ``(R, T_true)``, the true pose with the predicted image-plane centre ``(u, v)``
    at the true depth, and the true pose with the predicted depth ``Z`` at the true ``(u, v)``.

    Each keeps one group of the prediction and takes the rest from the truth, so a corner loss on it
    moves that group only. Why: with the plain loss, while the rotation is still wrong, pushing the
    box away (shrinking all corners to their centre) lowers the loss, and the refiner learns that.

    Args:
        R, T: ``[B, 3, 3]``, ``[B, 3]`` predicted O2C pose; R_true, T_true: the true one; K: ``[B, 3, 3]``.
    """
    uv = project_points_torch(T[:, None, :], K)[:, 0]
    uv_true = project_points_torch(T_true[:, None, :], K)[:, 0]
    T_uv = _backproject(uv[:, 0], uv[:, 1], T_true[:, 2], K)
    T_z = _backproject(uv_true[:, 0], uv_true[:, 1], T[:, 2], K)
    return [(R, T_true), (R_true, T_uv), (R_true, T_z)]
