"""Simulated monocular 3D detections standing in for FCOS3D (always labelled as simulated).

One noise model for every dataset: the centre moves along the viewing ray by a depth error
that grows with distance (0.2 m + 3.5 % of the distance, one sigma) and sideways by 0.15 m;
the heading turns about the object's up axis by about 7 degrees, with a rare (2.5 %) front/back
flip; sizes scale by about 4 %; 5 % of objects are missed. Mean errors come out near FCOS3D's
on nuScenes (about 10 degrees, 0.85 m), the figures the paper's AutoRF+FCOS3D row starts from.

nuScenes-synth writes them per sample in the global frame (the nuScenes detection-results
format); KITTI-synth and Waymo-synth per image in that camera's frame, as a monocular detector
run on each image would give them (``meta.frame == "camera"``, results keyed by image path).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from supnerf_bench.fileio import atomic_write_text
from supnerf_bench.formats.nuscenes_results import DETECTION_NAMES, detection_record, results_meta

SIMULATED_NOTE = (
    "SIMULATED monocular 3D detections standing in for FCOS3D: ground-truth boxes with noise "
    "calibrated to FCOS3D's errors on nuScenes (about 10 deg, 0.85 m)."
)


def _rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def perturb_box(
    centre: np.ndarray, R: np.ndarray, wlh: np.ndarray, viewer: np.ndarray, up: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """A noisy copy of a box (``centre [3]``, rotation ``R [3,3]``, ``wlh [3]``) seen from ``viewer [3]``,
    all in one frame whose vertical is ``up [3]``; ``None`` when the detector misses it."""
    u_miss, u_flip, u_score = rng.random(3)
    gauss = rng.standard_normal(4)
    if u_miss < 0.05:
        return None
    up = up / np.linalg.norm(up)
    ray = centre - viewer
    ray = ray - up * (ray @ up)  # the depth error lies in the ground plane
    dist = float(np.linalg.norm(ray))
    ray = ray / max(dist, 1e-6)
    lateral = np.cross(up, ray)
    new_centre = centre + ray * gauss[0] * (0.2 + 0.035 * dist) + lateral * gauss[1] * 0.15
    yaw = np.radians(7.0) * gauss[2] + (np.pi if u_flip < 0.025 else 0.0)
    new_R = _rotation_about(up, yaw) @ R
    return new_centre, new_R, wlh * (1.0 + 0.04 * gauss[3]), round(float(0.3 + 0.65 * u_score), 4)


def write_detections(path: str | Path, results: dict[str, list[dict]], frame: str) -> Path:
    """The detection-results JSON, ``meta`` marking it simulated and naming its frame."""
    meta = results_meta(simulated=True, frame=frame, description=SIMULATED_NOTE)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_text(path, json.dumps({"meta": meta, "results": results}, sort_keys=True))


def camera_frame_detections(truth_rows: list[dict], seed: int) -> dict[str, list[dict]]:
    """Per-image detections in the camera frame from generator truth rows
    (``image``, ``kind``, ``R_o2c``, ``T_o2c``, ``wlh``; OpenCV camera: up is -y)."""
    results: dict[str, list[dict]] = {}
    for row in truth_rows:
        results.setdefault(row["image"], [])
        if row["kind"] not in DETECTION_NAMES:
            continue
        rng = np.random.default_rng(np.random.SeedSequence([seed, 4242, *row["image"].encode(), row["actor_id"]]))
        noisy = perturb_box(
            np.asarray(row["T_o2c"]),
            np.asarray(row["R_o2c"]).reshape(3, 3),
            np.asarray(row["wlh"]),
            np.zeros(3),
            np.array([0.0, -1.0, 0.0]),
            rng,
        )
        if noisy is not None:
            results[row["image"]].append(detection_record(*noisy, row["kind"], row["image"]))
    return results
