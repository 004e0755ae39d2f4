"""Initial poses from a monocular 3D detector (``autorf-fcos``).

Two inputs: the authors' per-image ``pred_det3d`` folder (:mod:`supnerf_bench.bench.pred_det3d`),
or a nuScenes detection-results JSON (what mmdet3d's FCOS3D writes:
``{"meta": ..., "results": {sample_token: [box, ...]}}``, boxes in the global
frame) and matches each object view to the detection of its sample whose centre
is nearest to the object's true centre, within ``max_distance`` metres (nuScenes'
2 m matching threshold by default).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from supnerf_bench.bench.pred_det3d import PredDet3d, find_pred_det3d, load_pred_det3d, match_pred_det3d
from supnerf_bench.geometry import invert_transform, pose_in_frame, quaternion_to_matrix


def load_detections(path: str | Path) -> dict[str, list[dict]] | PredDet3d:
    """``{sample_token: [detection, ...]}`` (or ``{image_path: [...]}`` for camera-frame detections),
    or, where ``path`` is a folder, the authors' per-image ``pred_det3d`` layout
    (:func:`supnerf_bench.bench.pred_det3d.load_pred_det3d`: the folder itself or a dataroot holding it).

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
    sorted), so that a run is never resumed with other detections."""
    import hashlib

    from supnerf_bench.fileio import sha256_file

    found = find_pred_det3d(path)
    if found is None:
        return sha256_file(Path(path))
    folder, kind = found
    files = folder.glob("*.txt") if kind == "kitti" else folder.glob("*/*.json")
    listing = sorted(f"{f.relative_to(folder).as_posix()}\t{sha256_file(f)}\n" for f in files)
    return hashlib.sha256("".join(listing).encode()).hexdigest()


def check_detection(box: object, where: str) -> None:
    """One detection of a results file: what :func:`match_detections` reads of it, valid (else ``ValueError``)."""
    if not isinstance(box, dict):
        raise ValueError(f"{where}: not a detection object")
    if not isinstance(box.get("detection_name"), str):
        raise ValueError(f"{where}: detection_name {box.get('detection_name')!r} is not a class name")
    for key, n in (("translation", 3), ("rotation", 4)):
        v = box.get(key)
        if (
            not isinstance(v, list)
            or len(v) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
        ):
            raise ValueError(f"{where}: {key} must be {n} finite numbers, got {v!r}")
    if not 0.99 < math.sqrt(sum(x * x for x in box["rotation"])) < 1.01:
        raise ValueError(f"{where}: rotation {box['rotation']} is not a unit quaternion (w, x, y, z)")


def match_detections(
    rows: list[dict], detections: dict[str, list[dict]], max_distance: float = 2.0, names: tuple[str, ...] = ("car",)
) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Per row (an object-table row), the matched detection as ``(R_o2c [3,3], T_o2c [3])`` or ``None``."""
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
        true_centre = world_from_cam[:3, :3] @ np.asarray(r["T_o2c"]) + world_from_cam[:3, 3]
        best, best_d = None, max_distance
        for det in candidates:
            if det.get("detection_name") not in names:
                continue
            d = float(np.linalg.norm(np.asarray(det["translation"]) - true_centre))
            if d <= best_d:
                best, best_d = det, d
        if best is None:
            out.append(None)
            continue
        out.append(pose_in_frame(cam_from_world, quaternion_to_matrix(best["rotation"]), best["translation"]))
    return out


def resolve_start_poses(
    rows: list[dict],
    init: str,
    dets: dict | PredDet3d | None,
) -> tuple[list[tuple[np.ndarray, np.ndarray] | None], list[bool]]:
    """Per object, the start pose ``(R_o2c [3, 3], T_o2c [3])`` that ``init`` names, and whether it was found.

    ``gt``: the true pose; ``detections``: the matched detection (None where none matched: the
    protocol's own start applies and the object is counted in ``run.json``): by centre distance
    for a results file (:func:`match_detections`), by the release's mask association for a
    ``pred_det3d`` folder (:func:`supnerf_bench.bench.pred_det3d.match_pred_det3d`); ``random``: None
    everywhere (each protocol draws its own random start, with its own per-object seeds).
    """
    if init == "gt":
        return [(np.reshape(r["R_o2c"], (3, 3)), np.reshape(r["T_o2c"], (3,))) for r in rows], [True] * len(rows)
    if init == "detections":
        found = match_pred_det3d(rows, dets) if isinstance(dets, PredDet3d) else match_detections(rows, dets or {})
        return found, [m is not None for m in found]
    return [None] * len(rows), [True] * len(rows)
