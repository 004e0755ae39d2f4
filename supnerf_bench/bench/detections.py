"""Initial poses from a monocular 3D detector (``autorf-fcos``).

Reads a nuScenes detection-results JSON (what mmdet3d's FCOS3D writes:
``{"meta": ..., "results": {sample_token: [box, ...]}}``, boxes in the global
frame) and matches each object view to the detection of its sample whose centre
is nearest to the object's true centre, within ``max_distance`` metres (nuScenes'
2 m matching threshold by default).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from supnerf_bench.geometry import invert_transform, pose_in_frame, quaternion_to_matrix


def load_detections(path: str | Path) -> dict[str, list[dict]]:
    """``{sample_token: [detection, ...]}``; a missing or malformed file raises naming it."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"detections file {path} not found")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: malformed JSON: {exc.msg} (line {exc.lineno})") from exc
    if not isinstance(data, dict) or "results" not in data:
        raise ValueError(f"{path}: not a nuScenes detection-results file (no 'results')")
    return data["results"]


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
