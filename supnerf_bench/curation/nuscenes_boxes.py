"""The annotated boxes seen by one nuScenes camera, all boxes at once.

This is the devkit's ``NuScenes.get_sample_data(sd, box_vis_level=BoxVisibility.ANY,
selected_anntokens=anns)`` followed by ``box_in_image(box, K, (W, H), vis_level=BoxVisibility.ALL)``
per kept box, with the per-box Python loops (pyquaternion objects built, rotated and converted to
matrices) replaced by numpy on ``[N, ...]`` arrays:

- the global -> ego -> camera transform of the centres and orientations
  (``Box.translate``/``Box.rotate`` with the inverse ego and sensor rotations),
- the 8 corners of ``Box.corners`` (same corner order),
- the projection of ``view_points(corners, K, normalize=True)`` (divided by the third row of ``K p``),
- the visibility rules of ``box_in_image``: a corner is *visible* when ``0 < u < W``, ``0 < v < H``
  and its depth ``z > 1``; a box is *in front* when every corner has ``z > 0.1``; ANY = in front and
  some corner visible, ALL = in front and every corner visible.

Bit-identity with the devkit. The vectorised floats differ from pyquaternion's in the last bits, so
they only decide what is far from a threshold: every comparison is three-valued (surely true, surely
false, or within a tolerance of its threshold, ``TOL`` times the magnitudes involved, about 10^4 times
the worst rounding difference of the two routes), and a box whose decision is not sure is decided
by the devkit's own ``box_in_image`` on the devkit's own box. The stored pose of each kept box
(``R_o2c`` = the devkit box's ``orientation.rotation_matrix``, ``T_o2c`` = its ``center``) is
computed by the devkit's own operations for the kept boxes only (a fraction of the annotations).
A camera goes the devkit's way entirely (same result, same errors) where the vectorised route could
differ: an annotation whose translation, rotation or size is not 3, 4, 3 plain floats, a pose,
calibration or image size that is not plain numbers, a sensor that is not a camera (the devkit then
keeps every box), or a zero ego or sensor rotation (which pyquaternion refuses to invert).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Relative tolerance of a decision: a value within TOL * (its magnitude scale) of a threshold is
# decided by the devkit. The two routes differ by about 1e-13 of that scale at most.
TOL = 1e-9

# Box.corners: signs of the corner offsets along x (length), y (width) and z (height), [3, 8].
CORNER_SIGNS = np.array(
    [
        [1, 1, 1, 1, -1, -1, -1, -1],
        [1, -1, -1, 1, 1, -1, -1, 1],
        [1, 1, -1, -1, 1, 1, -1, -1],
    ],
    dtype=np.float64,
)


@dataclass
class AnnotationArrays:
    """The annotations of one sample as arrays (global frame, as recorded).

    ``tokens``: N annotation tokens; ``center [N, 3]``; ``rotation [N, 4]`` quaternions ``(w, x, y, z)``
    (not normalised); ``wlh [N, 3]``. ``plain`` is False when some record is not three/four/three
    plain floats: the vectorised route then leaves the sample's cameras to the devkit.
    """

    tokens: list[str]
    center: np.ndarray
    rotation: np.ndarray
    wlh: np.ndarray
    plain: bool


@dataclass
class CameraBoxes:
    """The kept boxes (ANY) of one camera, in annotation order, in the camera frame.

    ``tokens``: M annotation tokens; ``R_o2c [M, 3, 3]``; ``T_o2c [M, 3]``; ``wlh [M, 3]``;
    ``fully_in_image [M]`` bool (the devkit's ALL rule with the integer image size).
    """

    tokens: list[str]
    R_o2c: np.ndarray
    T_o2c: np.ndarray
    wlh: np.ndarray
    fully_in_image: np.ndarray


def _plain(values, n: int, kinds: tuple = (float,)) -> bool:
    """Whether ``values`` is a list of ``n`` numbers of exactly the types ``kinds`` (JSON's floats)."""
    return isinstance(values, list) and len(values) == n and all(type(v) in kinds for v in values)


def annotation_arrays(nusc, tokens: list[str]) -> AnnotationArrays:
    """The ``sample_annotation`` records of ``tokens`` as arrays (see :class:`AnnotationArrays`)."""
    records = [nusc.get("sample_annotation", t) for t in tokens]
    plain = all(_plain(r["translation"], 3) and _plain(r["rotation"], 4) and _plain(r["size"], 3) for r in records)
    if not plain or not records:
        empty = np.zeros((0, 3))
        return AnnotationArrays(list(tokens), empty, np.zeros((0, 4)), empty, plain)
    return AnnotationArrays(
        list(tokens),
        np.array([r["translation"] for r in records], dtype=np.float64),
        np.array([r["rotation"] for r in records], dtype=np.float64),
        np.array([r["size"] for r in records], dtype=np.float64),
        plain,
    )


def quaternion_matrices(q: np.ndarray) -> np.ndarray:
    """``[..., 3, 3]`` rotations of quaternions ``q [..., 4]`` ``(w, x, y, z)``, normalised first
    (a zero quaternion gives NaN)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def boxes_in_camera(
    center: np.ndarray, rotation: np.ndarray, pose: dict, cs: dict
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Global boxes (``center [N, 3]``, quaternions ``rotation [N, 4]``) in the camera frame of an
    ``ego_pose`` record ``pose`` and a ``calibrated_sensor`` record ``cs``, as ``get_sample_data``
    moves them: translate by ``-t_ego``, rotate by ``q_ego^-1``, translate by ``-t_cs``, rotate by
    ``q_cs^-1``. Returns ``center [N, 3]``, ``R [N, 3, 3]`` and ``scale [N]``, the magnitude
    (metres) that bounds the rounding of both routes: ``|c - t_ego|_1 + |t_cs|_1``."""
    t_ego = np.asarray(pose["translation"], dtype=np.float64)
    t_cs = np.asarray(cs["translation"], dtype=np.float64)
    ego_from_world = quaternion_matrices(np.asarray(pose["rotation"], dtype=np.float64)).T
    cam_from_ego = quaternion_matrices(np.asarray(cs["rotation"], dtype=np.float64)).T
    rel = center + (-t_ego)
    cam_center = (rel @ ego_from_world.T - t_cs) @ cam_from_ego.T
    R = (cam_from_ego @ ego_from_world) @ quaternion_matrices(rotation)
    scale = np.abs(rel).sum(axis=1) + np.abs(t_cs).sum()
    return cam_center, R, scale


def box_corners(center: np.ndarray, R: np.ndarray, wlh: np.ndarray) -> np.ndarray:
    """``[N, 3, 8]`` corners of boxes ``center [N, 3]``, ``R [N, 3, 3]``, ``wlh [N, 3]``, in the order of
    the devkit's ``Box.corners`` (first four facing forward, +x)."""
    half = wlh[:, [1, 0, 2]] / 2  # l, w, h
    offsets = half[:, :, None] * CORNER_SIGNS[None]
    return R @ offsets + center[:, :, None]


def project_corners(corners: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``uv [N, 2, 8]`` of corners ``[N, 3, 8]`` through ``K [3, 3]``, as ``view_points(...,
    normalize=True)`` makes them (``K p`` divided by its third row, not by the depth ``z``), and that
    third row ``w [N, 8]`` (a zero or negative ``w`` gives inf/NaN or mirrored pixels, as there)."""
    proj = np.einsum("ij,njk->nik", K, corners)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        return proj[:, :2] / proj[:, 2:3], proj[:, 2]


def _above(x: np.ndarray, t: float, tol: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x > t`` three-valued: (surely true, surely false); both False within ``tol`` or for NaN."""
    return x > t + tol, x <= t - tol


def _below(x: np.ndarray, t: float, tol: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x < t`` three-valued, as :func:`_above`."""
    return x < t - tol, x >= t + tol


def box_visibility(
    corners: np.ndarray, K: np.ndarray, imsize: tuple, scale: np.ndarray, level: str
) -> tuple[np.ndarray, np.ndarray]:
    """The devkit's ``box_in_image`` rule ``level`` (``"any"`` or ``"all"``) for boxes ``corners
    [N, 3, 8]`` (camera frame), intrinsics ``K [3, 3]`` and ``imsize = (W, H)``, three-valued:
    ``(surely_true [N], surely_false [N])``; a box with neither is within rounding of a threshold.
    ``scale [N]`` bounds the magnitude of the coordinates (see :func:`boxes_in_camera`)."""
    width, height = imsize
    scale = (1.0 + 2.0 * scale)[:, None]
    z = corners[:, 2, :]
    uv, w = project_corners(corners, K)
    u, v = uv[:, 0], uv[:, 1]
    k_uv, k_w = np.abs(K[:2]).sum(), np.abs(K[2]).sum()
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        # z = p_z; u = (K_0 . p) / (K_2 . p): with p off by ~1e-13 * scale, u is off by about
        # 1e-13 * ((|K_0| + |u| |K_2|) * scale / |w| + |u|); the same for v.
        tol_z = TOL * scale
        mag = np.abs(u) + np.abs(v)
        tol_uv = TOL * ((k_uv + mag * k_w) * scale / np.abs(w) + mag + 1.0)
        tests = [
            _above(u, 0, tol_uv),
            _below(u, width, tol_uv),
            _below(v, height, tol_uv),
            _above(v, 0, tol_uv),
            _above(z, 1, tol_z),
        ]
        front_true, front_false = _above(z, 0.1, tol_z)
    vis_true = np.logical_and.reduce([t for t, _ in tests])
    vis_false = np.logical_or.reduce([f for _, f in tests])
    if level == "any":
        seen_true, seen_false = vis_true.any(axis=1), vis_false.all(axis=1)
    elif level == "all":
        seen_true, seen_false = vis_true.all(axis=1), vis_false.any(axis=1)
    else:
        raise ValueError(f"level {level!r} is not 'any' or 'all'")
    return front_true.all(axis=1) & seen_true, front_false.any(axis=1) | seen_false


class DevkitMoves:
    """The floats of ``get_sample_data``'s box moves into one camera (global -> ego -> camera), made by
    pyquaternion's own products and matrices, as ``Box.translate``/``Box.rotate`` make them.

    Left out, as they change none of those floats: the ``Box`` objects, the velocity that
    ``Box.rotate`` also rotates, and the remaking of the camera's two inverse rotations per box (made
    once here: ``Box.rotate`` reads ``q.rotation_matrix`` first, which normalises ``q`` in place, and
    then multiplies by the normalised ``q``, as :meth:`move` does).
    """

    def __init__(self, pose: dict, cs: dict):
        from pyquaternion import Quaternion

        self.steps = []
        for record in (pose, cs):
            q = Quaternion(record["rotation"]).inverse
            rotation = q.rotation_matrix  # normalises q
            self.steps.append((-np.array(record["translation"]), rotation, q))

    def move(self, record: dict):
        """``(orientation, center)`` of a ``sample_annotation`` record in the camera frame: a
        pyquaternion ``Quaternion`` and ``[3]``, the devkit box's ``orientation`` and ``center``."""
        from pyquaternion import Quaternion

        center = np.array(record["translation"])  # Box.__init__
        orientation = Quaternion(record["rotation"])  # NuScenes.get_box
        for translation, rotation, q in self.steps:
            center += translation  # Box.translate
            center = np.dot(rotation, center)  # Box.rotate
            orientation = q * orientation
        return orientation, center

    def box(self, record: dict):
        """The devkit's ``Box`` of ``record`` in the camera frame."""
        from nuscenes.utils.data_classes import Box

        orientation, center = self.move(record)
        return Box(center, record["size"], orientation, name=record["category_name"], token=record["token"])


def _stack(boxes: list, full: list[bool]) -> CameraBoxes:
    """:class:`CameraBoxes` of devkit boxes (their floats unchanged)."""
    return CameraBoxes(
        tokens=[b.token for b in boxes],
        R_o2c=np.array([b.orientation.rotation_matrix for b in boxes], dtype=np.float64).reshape(-1, 3, 3),
        T_o2c=np.array([b.center for b in boxes], dtype=np.float64).reshape(-1, 3),
        wlh=np.array([b.wlh for b in boxes], dtype=np.float64).reshape(-1, 3),
        fully_in_image=np.array(full, dtype=bool),
    )


def devkit_camera_boxes(nusc, sd: dict, tokens: list[str], K: np.ndarray, hw: tuple[int, int]) -> CameraBoxes:
    """The reference route: the devkit's ``get_sample_data`` (ANY) and ``box_in_image`` (ALL) per box."""
    from nuscenes.utils.geometry_utils import BoxVisibility, box_in_image

    _, boxes, _ = nusc.get_sample_data(sd["token"], box_vis_level=BoxVisibility.ANY, selected_anntokens=tokens)
    full = [bool(box_in_image(b, K, (hw[1], hw[0]), vis_level=BoxVisibility.ALL)) for b in boxes]
    return _stack(boxes, full)


def _vectorisable(nusc, sd: dict, cs: dict, pose: dict, arrays: AnnotationArrays) -> bool:
    """Whether the vectorised route reproduces the devkit for this camera (else it runs the devkit's)."""
    if not arrays.plain or nusc.get("sensor", cs["sensor_token"])["modality"] != "camera":
        return False
    numbers = (int, float)
    if not all(type(sd[k]) in numbers for k in ("width", "height")):
        return False
    for record in (pose, cs):
        if not (_plain(record["translation"], 3, numbers) and _plain(record["rotation"], 4, numbers)):
            return False
    rotations = np.asarray([pose["rotation"], cs["rotation"]], dtype=np.float64)
    # pyquaternion refuses to invert a zero quaternion (and the sum of squares underflows first).
    return bool(np.all(np.einsum("ij,ij->i", rotations, rotations) > 1e-200))


def camera_boxes(nusc, sd: dict, arrays: AnnotationArrays, K: np.ndarray, hw: tuple[int, int]) -> CameraBoxes:
    """The devkit's kept boxes of camera ``sd`` (see the module docstring), from the sample's
    annotations ``arrays`` and the camera's checked intrinsics ``K [3, 3]`` and ``hw = (H, W)``."""
    from nuscenes.utils.geometry_utils import BoxVisibility, box_in_image

    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    nusc.get_sample_data_path(sd["token"])  # what get_sample_data looks up first
    if not _vectorisable(nusc, sd, cs, pose, arrays):
        return devkit_camera_boxes(nusc, sd, arrays.tokens, K, hw)
    center, R, scale = boxes_in_camera(arrays.center, arrays.rotation, pose, cs)
    corners = box_corners(center, R, arrays.wlh)
    scale = scale + np.abs(arrays.wlh).sum(axis=1)
    K_devkit = np.array(cs["camera_intrinsic"])
    any_true, any_false = box_visibility(corners, K_devkit, (sd["width"], sd["height"]), scale, "any")
    all_true, all_false = box_visibility(corners, K, (hw[1], hw[0]), scale, "all")
    moves = DevkitMoves(pose, cs)
    kept, full = [], []
    for i in np.flatnonzero(~any_false):
        record = nusc.get("sample_annotation", arrays.tokens[i])
        if any_true[i] and (all_true[i] or all_false[i]):
            orientation, center = moves.move(record)
            full_i = bool(all_true[i])
        else:  # within rounding of a threshold: the devkit's box_in_image decides
            box = moves.box(record)
            if not any_true[i] and not box_in_image(box, K_devkit, (sd["width"], sd["height"]), BoxVisibility.ANY):
                continue
            orientation, center = box.orientation, box.center
            full_i = (
                bool(all_true[i])
                if all_true[i] or all_false[i]
                else bool(box_in_image(box, K, (hw[1], hw[0]), BoxVisibility.ALL))
            )
        kept.append((record["token"], orientation.rotation_matrix, center, record["size"]))
        full.append(full_i)
    return CameraBoxes(
        tokens=[k[0] for k in kept],
        R_o2c=np.array([k[1] for k in kept], dtype=np.float64).reshape(-1, 3, 3),
        T_o2c=np.array([k[2] for k in kept], dtype=np.float64).reshape(-1, 3),
        wlh=np.array([k[3] for k in kept], dtype=np.float64).reshape(-1, 3),
        fully_in_image=np.array(full, dtype=bool),
    )
