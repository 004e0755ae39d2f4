"""Axis-angle <-> rotation matrix by pytorch3d's quaternion route, in both of its behaviours.

The release converts rotations with ``pytorch3d.transforms`` (``matrix_to_axis_angle`` and
``axis_angle_to_matrix``), and its pose refiner *adds* rotation vectors (FORMAT.md sec. 5), so the
result depends on which of the two equivalent axis-angle vectors the conversion returns:

* pytorch3d <= 0.7.5 does not standardise the quaternion of ``matrix_to_quaternion``: whichever
  of ``q`` / ``-q`` its candidate selection yields is converted, so rotation vectors with norms in
  ``(pi, 2 pi)`` occur (``standardize=False``, the behaviour of the reference's ``ref_poses``);
* pytorch3d >= 0.7.6 flips the quaternion to a non-negative real part first, so norms are
  ``<= pi`` (``standardize=True``).

Written from the maths of that route (axis-angle -> unit quaternion -> matrix; matrix -> the
best-conditioned of four quaternion candidates -> axis-angle), so that values and gradients follow
the same formulas, not from pytorch3d's code; pytorch3d itself is not a dependency.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# Below this angle the ``sin(t/2)/t`` factor is replaced by its Taylor series (as pytorch3d does).
_SMALL = 1e-6


def _half_sin_over_angle(angle: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """``sin(angle/2) / angle`` with a series near 0; ``angle, half [..., 1]``."""
    small = angle.abs() < _SMALL
    safe = torch.where(small, torch.ones_like(angle), angle)
    return torch.where(small, 0.5 - angle * angle / 48.0, torch.sin(half) / safe)


def axis_angle_to_quaternion(rotvec: torch.Tensor) -> torch.Tensor:
    """``[..., 3]`` rotation vectors -> ``[..., 4]`` unit quaternions ``(w, x, y, z)``."""
    angle = torch.linalg.vector_norm(rotvec, dim=-1, keepdim=True)
    half = 0.5 * angle
    return torch.cat([torch.cos(half), rotvec * _half_sin_over_angle(angle, half)], dim=-1)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """``[..., 4]`` quaternions ``(w, x, y, z)`` (any norm) -> ``[..., 3, 3]`` rotation matrices."""
    r, i, j, k = q.unbind(-1)
    two_s = 2.0 / (q * q).sum(-1)
    m = torch.stack(
        (
            1 - two_s * (j * j + k * k),
            two_s * (i * j - k * r),
            two_s * (i * k + j * r),
            two_s * (i * j + k * r),
            1 - two_s * (i * i + k * k),
            two_s * (j * k - i * r),
            two_s * (i * k - j * r),
            two_s * (j * k + i * r),
            1 - two_s * (i * i + j * j),
        ),
        dim=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def _sqrt_positive(x: torch.Tensor) -> torch.Tensor:
    """``sqrt(max(x, 0))`` with a zero (not NaN) gradient where ``x <= 0``."""
    pos = x > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, x, torch.ones_like(x))), torch.zeros_like(x))


def matrix_to_quaternion(R: torch.Tensor, standardize: bool = False) -> torch.Tensor:
    """``[..., 3, 3]`` rotations -> ``[..., 4]`` quaternions ``(w, x, y, z)``.

    Four candidates are formed, each dividing by one of ``2|w|, 2|x|, 2|y|, 2|z|`` (floored at
    0.1), and the one with the largest divisor is kept: its sign is whatever that division gives,
    hence ``q`` or ``-q``. ``standardize`` then makes ``w >= 0`` (pytorch3d >= 0.7.6).
    """
    m = R.reshape(R.shape[:-2] + (9,))
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m.unbind(-1)
    q_abs = _sqrt_positive(
        torch.stack(
            [
                1.0 + m00 + m11 + m22,
                1.0 + m00 - m11 - m22,
                1.0 - m00 + m11 - m22,
                1.0 - m00 - m11 + m22,
            ],
            dim=-1,
        )
    )
    cand = torch.stack(
        [
            torch.stack([q_abs[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01], dim=-1),
            torch.stack([m21 - m12, q_abs[..., 1] ** 2, m10 + m01, m02 + m20], dim=-1),
            torch.stack([m02 - m20, m10 + m01, q_abs[..., 2] ** 2, m12 + m21], dim=-1),
            torch.stack([m10 - m01, m20 + m02, m21 + m12, q_abs[..., 3] ** 2], dim=-1),
        ],
        dim=-2,
    )
    floor = torch.tensor(0.1, dtype=q_abs.dtype, device=q_abs.device)
    cand = cand / (2.0 * q_abs[..., None].maximum(floor))
    pick = F.one_hot(q_abs.argmax(dim=-1), num_classes=4).to(cand.dtype)
    q = (cand * pick[..., None]).sum(-2)
    if standardize:
        q = torch.where(q[..., :1] < 0, -q, q)
    return q


def quaternion_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """``[..., 4]`` unit quaternions -> ``[..., 3]`` rotation vectors (``atan2`` form).

    For ``w < 0`` this returns a vector of norm ``> pi``: no standardisation happens here.
    """
    norms = torch.linalg.vector_norm(q[..., 1:], dim=-1, keepdim=True)
    half = torch.atan2(norms, q[..., :1])
    angle = 2.0 * half
    return q[..., 1:] / _half_sin_over_angle(angle, half)


def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """``[..., 3]`` rotation vectors -> ``[..., 3, 3]`` matrices, via the unit quaternion."""
    return quaternion_to_matrix(axis_angle_to_quaternion(rotvec))


def matrix_to_axis_angle(R: torch.Tensor, standardize: bool = False) -> torch.Tensor:
    """``[..., 3, 3]`` rotations -> ``[..., 3]`` rotation vectors (see the module docstring)."""
    return quaternion_to_axis_angle(matrix_to_quaternion(R, standardize=standardize))
