"""Initial poses from the authors' per-image FCOS3D outputs (the ``pred_det3d`` layout).

The layout and its pose rule are described in :mod:`supnerf_bench.synth.pred_det3d` (which
writes it for the synthetic world). The association of a box to an object view follows the
release's ``get_associate_box_3d`` (``src/data_nuscenes.py``): among the image's boxes of the
target class (``car``), the one whose projected corners' extent has the highest IoU with the
extent of the target's instance mask wins, ties to the first; no box with an IoU above 0 leaves
the view without a start (counted as unmatched in ``run.json``). The mask extent is the release's:
the first and last pixel index holding the mask, in x and in y (inclusive indices), here read
from the row's occupancy crop (``occ_png`` value 1 placed at ``crop_box``), which is the target
mask the curation kept, at full image resolution. The projection divides by the camera depth as
the devkit's ``view_points(..., normalize=True)`` does.

A folder is checked whole when it is loaded, before a run writes anything: a file that is not
JSON, lacks a key the release reads, or holds lists of unequal lengths or non-finite numbers
raises :class:`PredDet3dError` naming the file and the record. Files are only ever looked up
by the rows' own image names inside the folder (no path from a file or a row is followed).

KITTI's layout (``training/pred/<frame>.txt``, the KITTI label format, ``src/data_kitti.py``'s
``get_associate_box_3d``) is read too: the same association with the label's 2D box in place of
projected corners, class ``Car`` (compared in lower case), and the pose of the label
(:func:`supnerf_bench.formats.kitti.label_to_pose`) moved into camera 2 by the frame's calibration.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from supnerf_bench.synth.pred_det3d import PRED_DET3D, REQUIRED_KEYS, pose_from_yaw, pred_det3d_location

KITTI_CAMERA = "image_2"


class PredDet3dError(ValueError):
    """A ``pred_det3d`` folder (or one of its files) that cannot be read as the authors' layout."""


@dataclass
class PredDet3d:
    """The boxes of a ``pred_det3d`` folder, by ``(channel, file stem)``.

    Each value holds ``classes`` (list of str) and, for the JSON layout (``kind == "json"``),
    ``corners_3d [N, 8, 3]``, ``boxes_center [N, 3]`` and ``boxes_yaw [N]`` (radians), camera frame
    of that image; for the KITTI layout (``"kitti"``) ``boxes2d [N, 4]`` and the poses ``R [N, 3, 3]``,
    ``T [N, 3]``.
    """

    folder: Path
    kind: str = "json"
    images: dict[tuple[str, str], dict] = field(default_factory=dict)

    def boxes_of(self, row: dict) -> dict | None:
        """The boxes of a row's image, or None where the folder has no file for it."""
        return self.images.get(pred_det3d_location(row["image_path"], row["camera"]))


def find_pred_det3d(path: str | Path) -> tuple[Path, str] | None:
    """The detections folder that ``--detections PATH`` names and its kind, or None where PATH is not a folder.

    ``json``: the per-image JSON layout, PATH being the folder itself (``.../pred_det3d``, or any
    folder of ``<CHANNEL>/<image>.json``) or a dataroot holding ``pred_det3d/`` (preferred where a
    dataroot holds both). ``kitti``: the authors' KITTI layout, PATH being a KITTI root holding
    ``training/pred/`` or that ``pred`` folder itself (beside ``calib/``).
    """
    path = Path(path)
    if not path.is_dir():
        return None
    if (path / PRED_DET3D).is_dir():
        return path / PRED_DET3D, "json"
    if (path / "training" / "pred").is_dir():
        return path / "training" / "pred", "kitti"
    if path.name == "pred" and (path.parent / "calib").is_dir() and any(path.glob("*.txt")):
        return path, "kitti"
    if (path / "validation" / "pred").is_dir():
        raise PredDet3dError(
            f"--detections {path}: validation/pred is the authors' Waymo layout, whose files are numbered by "
            "their own KITTI-format conversion of Waymo (frame indices the v2 files do not carry): it cannot be "
            "matched to a v2 object table; give a pred_det3d/<CHANNEL>/<segment>_<timestamp>.json folder"
        )
    return path, "json"


def _numbers(value, shape: tuple[int, ...], where: str, key: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise PredDet3dError(f"{where}: {key} is not a list of numbers") from None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise PredDet3dError(f"{where}: {key} must be {list(shape)} finite numbers, got shape {list(arr.shape)}")
    return arr


def read_image_file(path: Path) -> dict:
    """One image's JSON, checked: the keys the release reads, parallel lists, finite numbers."""
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise PredDet3dError(f"{path}: malformed JSON: {exc.msg} (line {exc.lineno})") from None
    except UnicodeDecodeError:
        raise PredDet3dError(f"{path}: not a JSON text file") from None
    if not isinstance(data, dict):
        raise PredDet3dError(f"{path}: not a pred_det3d object (a {type(data).__name__})")
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise PredDet3dError(f"{path}: missing key {missing[0]!r} (a pred_det3d file holds {', '.join(REQUIRED_KEYS)})")
    lists = {k: data[k] for k in REQUIRED_KEYS}
    bad = [k for k, v in lists.items() if not isinstance(v, list)]
    if bad:
        raise PredDet3dError(f"{path}: {bad[0]} is a {type(lists[bad[0]]).__name__}, not a list (one entry per box)")
    n = len(lists["classes"])
    for k, v in lists.items():
        if len(v) != n:
            raise PredDet3dError(f"{path}: {k} has {len(v)} entries, classes has {n}")
    for i, name in enumerate(lists["classes"]):
        if not isinstance(name, str):
            raise PredDet3dError(f"{path}: box {i}: classes[{i}] {name!r} is not a class name")
    return {
        "classes": list(lists["classes"]),
        "corners_3d": _numbers(lists["corners_3d"], (n, 8, 3), str(path), "corners_3d"),
        "boxes_center": _numbers(lists["boxes_center"], (n, 3), str(path), "boxes_center"),
        "boxes_yaw": _numbers(lists["boxes_yaw"], (n,), str(path), "boxes_yaw"),
    }


def load_pred_det3d(path: str | Path) -> PredDet3d:
    """Every file of a detections folder (see :func:`find_pred_det3d`), checked.

    A folder with no such file raises :class:`PredDet3dError` (a wrong folder would otherwise
    start every object from the random pose).
    """
    found = find_pred_det3d(path)
    if found is None:
        raise PredDet3dError(f"--detections {path}: not a folder")
    folder, kind = found
    out = PredDet3d(folder, kind)
    inside = folder.resolve()
    files = sorted(folder.glob("*.txt")) if kind == "kitti" else sorted(folder.glob("*/*.json"))
    for f in files:
        if not f.resolve().is_relative_to(inside):
            raise PredDet3dError(f"{f}: a link to {f.resolve()}, outside the --detections folder {folder}")
        if not f.is_file():
            continue
        if kind == "kitti":
            out.images[(KITTI_CAMERA, f.stem)] = read_kitti_pred(f)
        else:
            out.images[(f.parent.name, f.stem)] = read_image_file(f)
    if not out.images:
        expected = "<frame>.txt" if kind == "kitti" else "<CHANNEL>/<image>.json"
        raise PredDet3dError(
            f"--detections {path}: no detections file ({expected}) in {folder}; expected the authors' layout "
            "<dataroot>/pred_det3d/<CHANNEL>/<image>.json (or KITTI's training/pred/<frame>.txt)"
        )
    return out


def read_kitti_pred(path: Path) -> dict:
    """One frame of the authors' KITTI layout: classes (lower case), 2D boxes ``[N, 4]`` and the
    start poses ``R [N, 3, 3]``, ``T [N, 3]`` (box centre, camera 2), from the label lines and the
    frame's ``../calib/<frame>.txt`` (``src/data_kitti.py``'s rule, in our box convention)."""
    from supnerf_bench.formats.kitti import label_to_pose, read_calib, read_labels

    try:
        labels = read_labels(path)
    except (ValueError, UnicodeDecodeError) as exc:
        raise PredDet3dError(str(exc) if str(path) in str(exc) else f"{path}: {exc}") from None
    calib_path = path.parent.parent / "calib" / f"{path.stem}.txt"
    try:
        offset = read_calib(calib_path).cam_from_rect(2)[:3, 3] if labels else np.zeros(3)
    except (OSError, ValueError) as exc:
        raise PredDet3dError(f"{calib_path}: the calibration of {path} cannot be read ({exc})") from None
    poses = [label_to_pose(lab) for lab in labels]
    n = len(labels)
    return {
        "classes": [lab.type.lower() for lab in labels],
        "boxes2d": np.array([lab.bbox for lab in labels], dtype=np.float64).reshape(n, 4),
        "R": np.array([p[0] for p in poses], dtype=np.float64).reshape(n, 3, 3),
        "T": np.array([p[1] + offset for p in poses], dtype=np.float64).reshape(n, 3),
    }


def target_mask_extent(row: dict) -> np.ndarray | None:
    """``[4]`` inclusive pixel extent ``min_x, min_y, max_x, max_y`` of a row's target mask, full image."""
    from supnerf_bench.models.data import decode_png

    occ = decode_png(row["occ_png"])
    ys, xs = np.nonzero(occ == 1)
    if len(xs) == 0:
        return None
    x0, y0 = int(row["crop_box"][0]), int(row["crop_box"][1])
    return np.array([xs.min() + x0, ys.min() + y0, xs.max() + x0, ys.max() + y0], dtype=np.float64)


def projected_extent(corners: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``[4]`` extent of ``[8, 3]`` camera-frame corners divided by their depth (``view_points`` normalised)."""
    hom = corners @ np.asarray(K, dtype=np.float64).reshape(3, 3).T
    uv = hom[:, :2] / hom[:, 2:3]
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def associate_box(
    boxes: dict, mask_extent: np.ndarray, K: np.ndarray, names: tuple[str, ...] = ("car",)
) -> tuple[int, float]:
    """Index of the box of a class in ``names`` with the highest IoU (above 0) with ``mask_extent``, and that IoU;
    ``(-1, 0.0)`` where none overlaps (the release's ``get_associate_box_3d``)."""
    from supnerf_bench.curation.views import box_iou

    best, best_iou = -1, 0.0
    for i, cls in enumerate(boxes["classes"]):
        if cls not in names:
            continue
        # KITTI's files carry the 2D box the release compares; the JSON layout its 3D corners.
        other = boxes["boxes2d"][i] if "boxes2d" in boxes else projected_extent(boxes["corners_3d"][i], K)
        iou = box_iou(mask_extent, other)
        if iou > best_iou:
            best, best_iou = i, iou
    return best, best_iou


def match_pred_det3d(
    rows: list[dict], dets: PredDet3d, names: tuple[str, ...] = ("car",)
) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Per row, the associated box's start pose ``(R_o2c [3, 3], T_o2c [3])`` (:func:`pose_from_yaw`) or None."""
    out: list[tuple[np.ndarray, np.ndarray] | None] = []
    for r in rows:
        boxes = dets.boxes_of(r)
        extent = target_mask_extent(r) if boxes is not None else None
        best, iou = (-1, 0.0) if extent is None else associate_box(boxes, extent, r["K"], names)
        if best < 0 or not iou > 0 or not math.isfinite(iou):
            out.append(None)
            continue
        if "R" in boxes:
            out.append((boxes["R"][best], boxes["T"][best]))
        else:
            out.append(pose_from_yaw(boxes["boxes_yaw"][best], boxes["boxes_center"][best]))
    return out
