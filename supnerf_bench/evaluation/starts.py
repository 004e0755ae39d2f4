"""Start poses: the one rule of which pose each object starts from, and the detections it reads.

Two inputs: the authors' per-image ``pred_det3d`` folder (:mod:`supnerf_bench.formats.pred_det3d`),
or a nuScenes detection-results JSON (what mmdet3d's FCOS3D writes:
``{"meta": ..., "results": {sample_token: [box, ...]}}``, boxes in the global
frame) and matches each object view to the detection of its sample whose centre
is nearest to the object's true centre, within ``max_distance`` metres (nuScenes'
2 m matching threshold by default).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from supnerf_bench.formats.nuscenes_results import check_detection
from supnerf_bench.formats.pred_det3d import PredDet3d, find_pred_det3d, load_pred_det3d, pose_from_yaw
from supnerf_bench.geometry import invert_transform, pose_in_frame, quaternion_to_matrix


def load_detections(path: str | Path) -> dict[str, list[dict]] | PredDet3d:
    """``{sample_token: [detection, ...]}`` (or ``{image_path: [...]}`` for camera-frame detections),
    or, where ``path`` is a folder, the authors' per-image ``pred_det3d`` layout
    (:func:`supnerf_bench.formats.pred_det3d.load_pred_det3d`: the folder itself or a dataroot holding it).

    The whole file is checked here, before a run writes anything: a missing file, malformed JSON,
    ``results`` that is not an object of lists, no detection at all, or a detection without a
    string ``detection_name``, three finite ``translation`` values and a unit ``rotation``
    quaternion (w, x, y, z) raises ``ValueError`` (``FileNotFoundError``) naming the file and the
    record.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"detections file {path} not found")
    if path.is_dir():
        return load_pred_det3d(path)
    if not path.is_file():
        raise ValueError(f"--detections {path}: not a file")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: malformed JSON: {exc.msg} (line {exc.lineno})") from exc
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a JSON text file ({exc})") from None
    if isinstance(data, dict) and "results" not in data and "boxes_yaw" in data:
        raise ValueError(
            f"{path}: one image's pred_det3d file: pass its folder (<dataroot>/pred_det3d) to --detections"
        )
    if not isinstance(data, dict) or "results" not in data:
        raise ValueError(f"{path}: not a nuScenes detection-results file (no 'results')")
    results = data["results"]
    if not isinstance(results, dict):
        raise ValueError(
            f"{path}: 'results' is a {type(results).__name__}, not an object of sample token (or "
            "image path) -> list of detections"
        )
    for key, boxes in results.items():
        if not isinstance(boxes, list):
            raise ValueError(f"{path}: results[{key!r}] is a {type(boxes).__name__}, not a list of detections")
        for i, box in enumerate(boxes):
            check_detection(box, f"{path}: results[{key!r}][{i}]")
    if not any(results.values()):
        raise ValueError(
            f"{path}: 'results' holds no detection: --init detections would start every object from the random pose"
        )
    return results


def detections_sha256(path: str | Path) -> str:
    """The fingerprint of ``--detections`` for ``run_settings.json``: a file's SHA-256, or for a
    ``pred_det3d`` folder the SHA-256 of its listing (each ``<CHANNEL>/<image>.json`` with its SHA-256,
    sorted; for KITTI's ``training/pred`` each ``<frame>.txt`` and the ``calib/<frame>.txt`` that places
    its boxes), so that a run is never resumed with other detections."""
    import hashlib

    from supnerf_bench.fileio import sha256_file

    found = find_pred_det3d(path)
    if found is None:
        return sha256_file(Path(path))
    folder, kind = found
    # Regular files only: a named pipe among them would block the read forever.
    files = sorted(f for f in (folder.glob("*.txt") if kind == "kitti" else folder.glob("*/*.json")) if f.is_file())
    if kind == "kitti":
        # KITTI's boxes are placed with the frame's calibration (training/calib/<frame>.txt): it decides the
        # start poses as much as the boxes do, so a calibration changed between a kill and the rerun is a
        # different input.
        calib = folder.parent / "calib"
        files += [calib / f"{f.stem}.txt" for f in files if (calib / f"{f.stem}.txt").is_file()]
    listing = sorted(f"{f.relative_to(folder.parent).as_posix()}\t{sha256_file(f)}\n" for f in files)
    return hashlib.sha256("".join(listing).encode()).hexdigest()


MatchRule = Literal["centre", "mask-iou"]
MATCH_RULES: tuple[str, ...] = get_args(MatchRule)


def match_detections(
    rows: list[dict],
    detections: dict[str, list[dict]],
    max_distance: float = 2.0,
    names: tuple[str, ...] = ("car",),
    rule: str = "centre",
) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Per row (an object-table row), the matched detection as ``(R_o2c [3,3], T_o2c [3])`` or ``None``.

    ``rule``: ``centre``, the detection of the row's sample whose centre is nearest the object's true
    centre, within ``max_distance`` metres (nuScenes' matching); ``mask-iou``, the authors' association
    (their ``get_associate_box_3d``): the detection whose projected box has the highest IoU (above 0)
    with the extent of the object's target mask, which uses no ground truth.
    """
    out: list[tuple[np.ndarray, np.ndarray] | None] = []
    for r in rows:
        if r.get("world_from_camera") is None:
            # Camera-frame detections (a monocular detector per image): keyed by the image.
            world_from_cam = np.eye(4)
            candidates = detections.get(r["image_path"], [])
        else:
            world_from_cam = np.asarray(r["world_from_camera"], dtype=np.float64).reshape(4, 4)
            candidates = detections.get(r["frame_id"], [])
        cam_from_world = invert_transform(world_from_cam)
        candidates = [d for d in candidates if d.get("detection_name") in names]

        def pose(det: dict, cam_from_world: np.ndarray = cam_from_world) -> tuple[np.ndarray, np.ndarray]:
            return pose_in_frame(cam_from_world, quaternion_to_matrix(det["rotation"]), det["translation"])

        if rule == "mask-iou":
            best = _best_by_mask_iou(r, candidates, pose)
        else:
            true_centre = world_from_cam[:3, :3] @ np.asarray(r["T_o2c"]) + world_from_cam[:3, 3]
            best, best_d = None, max_distance
            for i, det in enumerate(candidates):
                d = float(np.linalg.norm(np.asarray(det["translation"]) - true_centre))
                if d <= best_d:
                    best, best_d = i, d
        # Only the chosen detection is turned into a camera-frame pose (the centre rule compares centres).
        out.append(None if best is None else pose(candidates[best]))
    return out


def _best_by_mask_iou(row: dict, candidates: list[dict], pose) -> int | None:
    """Index of the candidate whose projected box overlaps the row's target mask extent most (None: none does);
    ``pose(detection)``: its camera-frame ``(R, T)``."""
    from supnerf_bench.curation.views import box_iou
    from supnerf_bench.geometry import box_corners

    extent = target_mask_extent(row)
    if extent is None:
        return None
    best, best_iou = None, 0.0
    for i, det in enumerate(candidates):
        size = det.get("size")
        if not isinstance(size, list) or len(size) != 3:
            continue
        R, T = pose(det)
        corners = box_corners(np.asarray(size, dtype=np.float64), R, T)
        if np.any(corners[:, 2] <= 0.1):  # partly behind the camera: no image extent
            continue
        iou = box_iou(extent, projected_extent(corners, row["K"]))
        if iou > best_iou:
            best, best_iou = i, iou
    return best


@dataclass(frozen=True)
class StartPose:
    """Where one object's FF starts, decided for that object alone (never by the other objects of its batch).

    ``source``: ``"gt"`` (the true pose), ``"detection"`` (the matched detection), ``"random"`` (the
    protocol's random start for this object, drawn from a seed of the run's seed and the object's id) or
    ``"pose-network"`` (the FF pose of a separately trained pose network, which the predictor computes
    from the object's random start); ``R [3, 3]``, ``T [3]``: the pose where ``source`` gives one (None
    for ``random`` and ``pose-network``);
    ``matched``: False only for an object that ``--init detections`` found no detection for (it then
    starts from its random pose, is counted in ``run.json`` and marked in its rows).
    """

    source: str
    R: np.ndarray | None = None
    T: np.ndarray | None = None
    matched: bool = True

    @property
    def o2c(self) -> np.ndarray | None:
        """``[3, 4]`` ``[R | T]``, or None for a random start."""
        return None if self.R is None else np.concatenate([self.R, np.reshape(self.T, (3, 1))], axis=1)


def decide_starts(
    rows: list[dict], init: str, dets: dict | PredDet3d | None, match_radius: float = 2.0, match_rule: str = "centre"
) -> list[StartPose]:
    """The one start-pose rule, per object (so a result never depends on the batch or the worker count).

    ``gt``: the true pose; ``detections``: the matched detection, by centre distance for a results file
    (:func:`match_detections`: ``match_rule`` centre, within ``match_radius`` metres, or mask-iou, the
    authors' association) or by the release's mask association for a ``pred_det3d`` folder
    (:func:`match_pred_det3d`); an object without a match starts from its own random start, exactly as
    under ``--init random``; ``random``: every object from its random start (each protocol draws it
    with its own per-object seed, :mod:`~supnerf_bench.evaluation.seeds`).
    """
    if init == "gt":
        return [StartPose("gt", np.reshape(r["R_o2c"], (3, 3)), np.reshape(r["T_o2c"], (3,))) for r in rows]
    if init == "detections":
        if isinstance(dets, PredDet3d):
            found = match_pred_det3d(rows, dets)
        else:
            found = match_detections(rows, dets or {}, max_distance=match_radius, rule=match_rule)
        return [StartPose("random", matched=False) if f is None else StartPose("detection", *f) for f in found]
    if init in ("random", "pose-network"):  # a pose network's start is the predictor's (from the random one)
        return [StartPose(init) for _ in rows]
    raise ValueError(f"--init {init!r}: choose random, detections, gt or pose-network")


# --- the release's association of the authors' per-image boxes (pred_det3d) ---------------------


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
