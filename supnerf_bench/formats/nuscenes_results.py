"""The nuScenes detection-results format (what mmdet3d's FCOS3D writes and the devkit's DetectionEval reads).

``{"meta": {...}, "results": {sample_token: [box, ...]}}``, each box with ``translation`` (metres,
global frame), ``size`` (w, l, h), ``rotation`` (a unit quaternion w, x, y, z), ``velocity``,
``detection_name``, ``detection_score`` and ``attribute_name``. The synthetic world writes its
simulated detections in it, the run stage reads start poses from it, the export writes a run's
refined boxes in it: one definition of a box record for all three.
"""

from __future__ import annotations

import math

import numpy as np

from supnerf_bench.geometry import matrix_to_quaternion

FLOAT32_MAX = float(np.finfo(np.float32).max)


def results_meta(**extra: object) -> dict:
    """The ``meta`` of a detection-results file from camera images alone (the devkit's modality flags),
    then ``extra`` (what the writer records of itself)."""
    return {
        "use_camera": True,
        "use_lidar": False,
        "use_radar": False,
        "use_map": False,
        "use_external": False,
        **extra,
    }


DETECTION_NAMES = {"car": "car", "truck": "truck", "pedestrian": "pedestrian"}


def detection_record(centre, R, wlh, score: float, kind: str, token: str, velocity=(0.0, 0.0)) -> dict:
    """One box in the nuScenes detection-results format."""
    name = DETECTION_NAMES[kind]
    moving = float(np.linalg.norm(velocity)) > 0.1
    attr = (
        ("pedestrian.moving" if moving else "pedestrian.standing")
        if name == "pedestrian"
        else ("vehicle.moving" if moving else "vehicle.parked")
    )
    return {
        "sample_token": token,
        "translation": np.asarray(centre).tolist(),
        "size": np.asarray(wlh).tolist(),
        "rotation": matrix_to_quaternion(R).tolist(),
        "velocity": list(velocity),
        "detection_name": name,
        "detection_score": score,
        "attribute_name": attr,
    }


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
        if any(abs(x) > FLOAT32_MAX for x in v):
            raise ValueError(f"{where}: {key} {v!r} is beyond float32's range (the models compute in float32)")
    if not 0.99 < math.sqrt(sum(x * x for x in box["rotation"])) < 1.01:
        raise ValueError(f"{where}: rotation {box['rotation']} is not a unit quaternion (w, x, y, z)")
