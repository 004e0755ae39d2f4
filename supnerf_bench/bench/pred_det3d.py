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
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from supnerf_bench.synth.pred_det3d import PRED_DET3D, REQUIRED_KEYS, pose_from_yaw, pred_det3d_location


class PredDet3dError(ValueError):
    """A ``pred_det3d`` folder (or one of its files) that cannot be read as the authors' layout."""


@dataclass
class PredDet3d:
    """The boxes of a ``pred_det3d`` folder, by ``(channel, file stem)``.

    Each value holds ``classes`` (list of str), ``corners_3d [N, 8, 3]``, ``boxes_center [N, 3]``
    and ``boxes_yaw [N]`` (radians), camera frame of that image.
    """

    folder: Path
    images: dict[tuple[str, str], dict] = field(default_factory=dict)

    def boxes_of(self, row: dict) -> dict | None:
        """The boxes of a row's image, or None where the folder has no file for it."""
        return self.images.get(pred_det3d_location(row["image_path"], row["camera"]))


def find_pred_det3d(path: str | Path) -> Path | None:
    """The ``pred_det3d`` folder that ``--detections PATH`` names, or None where PATH is not a folder.

    PATH may be the folder itself (``.../pred_det3d``, or any folder of ``<CHANNEL>/<image>.json``)
    or a dataroot holding ``pred_det3d/``.
    """
    path = Path(path)
    if not path.is_dir():
        return None
    return path / PRED_DET3D if (path / PRED_DET3D).is_dir() else path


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
    """Every ``<CHANNEL>/<stem>.json`` of a ``pred_det3d`` folder (see :func:`find_pred_det3d`), checked.

    A folder with no such file raises :class:`PredDet3dError` (a wrong folder would otherwise
    start every object from the random pose).
    """
    folder = find_pred_det3d(path)
    if folder is None:
        raise PredDet3dError(f"--detections {path}: not a folder")
    out = PredDet3d(folder)
    inside = folder.resolve()
    for channel in sorted(p for p in folder.iterdir() if p.is_dir()):
        for f in sorted(channel.glob("*.json")):
            if not f.resolve().is_relative_to(inside):
                raise PredDet3dError(f"{f}: a link to {f.resolve()}, outside the --detections folder {folder}")
            if f.is_file():
                out.images[(channel.name, f.stem)] = read_image_file(f)
    if not out.images:
        raise PredDet3dError(
            f"--detections {path}: no pred_det3d file (<CHANNEL>/<image>.json) in {folder}; "
            "expected the authors' layout <dataroot>/pred_det3d/<CHANNEL>/<image>.json"
        )
    return out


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
        iou = box_iou(mask_extent, projected_extent(boxes["corners_3d"][i], K))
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
        out.append(pose_from_yaw(boxes["boxes_yaw"][best], boxes["boxes_center"][best]))
    return out
