"""The report's "as detections" tables: runs exported as boxes and scored by the nuScenes devkit.

Input: the metrics files that ``supbench evaluate-detections`` writes (``supbench report
--detection-eval FILE ...``), one per results file and scope. One table per scope (dataset
version, eval set, and either all ground truth or the annotations of one object table); a row per
file: a run at one iteration (``SUP-NeRF 50it``, from the results file's ``meta.supbench``), or the
input detector (``FCOS3D (simulated)`` when its meta says ``simulated``). Detector rows come first:
they are the baseline the refinement starts from.

Columns: the devkit's car AP (mean over its 0.5, 1, 2, 4 m thresholds), ATE (m), ASE, AOE (rad),
AVE (m/s), AAE and car NDS (the devkit's NDS formula on cars), then, on all ground truth, the devkit's
all-class mAP and NDS. ASE, AVE, AAE and both NDS are not ranked: exported runs use the ground-truth
size (ASE 0 by construction) and estimate no motion. What the caption says of the detector rows
comes from their own files: the simulated detector's true velocity and the note on simulated rows
only where a row is the synthetic world's simulated file (its ``meta.simulated``), else the file is
named (:func:`detector_sentences`).
"""

from __future__ import annotations

import math
from pathlib import Path

from supnerf_bench.fileio import read_json
from supnerf_bench.report.collect import METHOD_LABELS, ReportError
from supnerf_bench.report.tables import Column, Row, Table, _mark_best, format_value

KIND = "supbench.detection_eval"
# (title, key in the metrics file, ranking, decimals): car metrics, then the devkit's all-class ones.
COLUMNS = (
    ("car AP", ("car", "ap"), "higher", 3),
    ("ATE (m)", ("car", "trans_err"), "lower", 3),
    ("ASE", ("car", "scale_err"), None, 3),
    ("AOE (rad)", ("car", "orient_err"), "lower", 3),
    ("AVE (m/s)", ("car", "vel_err"), None, 3),
    ("AAE", ("car", "attr_err"), None, 3),
    ("car NDS", ("car", "nds"), None, 3),
    ("mAP", ("mean_ap",), "higher", 3),
    ("NDS", ("nd_score",), None, 3),
)
# Over the devkit's ten classes: shown for the "all" scope only (a restricted set holds cars only).
ALL_CLASSES = ("mAP", "NDS")


def load_detection_eval(path: str | Path) -> dict:
    """One metrics file of ``supbench evaluate-detections``; anything else raises naming the file."""
    path = Path(path)
    if not path.is_file():
        raise ReportError(f"--detection-eval {path}: no such file")
    data = read_json(path, ReportError, label="--detection-eval ")
    if not isinstance(data, dict) or data.get("kind") != KIND:
        raise ReportError(
            f"--detection-eval {path}: not a metrics file of `supbench evaluate-detections` (no kind {KIND!r})"
        )
    return data


def row_label(data: dict) -> tuple[str, bool]:
    """The row label of a metrics file and whether it is a detector (baseline) row."""
    meta = data.get("results_meta") or {}
    ours = meta.get("supbench") or {}
    if ours.get("source") == "run":
        method = METHOD_LABELS.get(ours.get("method"), ours.get("method") or "run")
        return f"{method} {ours.get('iteration_name', ours.get('iteration'))}", False
    name = Path(data["results"]).stem
    if meta.get("simulated"):
        return ("FCOS3D (simulated)" if "fcos3d" in name.lower() else f"{name} (simulated)"), True
    return name, True


def detector_sentences(detectors: list[tuple[str, dict]]) -> tuple[str, str]:
    """What the caption says of the detector rows ``(label, metrics file)``, from their own files: the
    clause on their velocity and the sentence on simulated rows (``("", "")`` without detector rows).

    A row is the synthetic world's simulated detector only when its results file says so
    (``meta.simulated``, which the world's writer sets); any other detections are named by their row
    label (the file's name), never called FCOS3D."""
    simulated = [label for label, d in detectors if (d.get("results_meta") or {}).get("simulated")]
    given = [label for label, d in detectors if not (d.get("results_meta") or {}).get("simulated")]
    velocity, rows = "", ""
    if simulated:
        velocity = "; the simulated detector carries the true velocity"
        rows = (
            " Rows labelled simulated: the input detector, simulated (ground truth plus noise calibrated to FCOS3D), "
            "not FCOS3D itself."
        )
    if given:
        velocity += f"; {', '.join(given)}: the velocities of the detections file as given"
    return velocity, rows


def _method_and_iteration(data: dict) -> tuple[str, int]:
    ours = (data.get("results_meta") or {}).get("supbench") or {}
    iteration = ours.get("iteration")
    return str(ours.get("method") or ""), iteration if isinstance(iteration, int) else -1


def _scope_key(data: dict) -> tuple:
    r = data.get("restrict") or {}
    return data.get("version"), data.get("eval_set"), data.get("scope"), r.get("fingerprint")


def _value(data: dict, key: tuple[str, ...]) -> float | None:
    v: object = data
    for k in key:
        v = v.get(k) if isinstance(v, dict) else None
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def detection_tables(paths: list[str | Path]) -> list[Table]:
    """The "as detections" tables of the metrics files ``paths`` (module docstring)."""
    files = [(Path(p), load_detection_eval(p)) for p in paths]
    scopes: dict[tuple, list[tuple[Path, dict]]] = {}
    for path, data in files:
        scopes.setdefault(_scope_key(data), []).append((path, data))
    tables = []
    for (version, eval_set, scope, fingerprint), entries in scopes.items():
        labelled = [(row_label(d), p, d) for p, d in entries]
        counts: dict[str, int] = {}
        for (label, _), _, _ in labelled:
            counts[label] = counts.get(label, 0) + 1
        # Detector rows first, then runs by method and iteration (FF before 20it before 50it).
        labelled.sort(key=lambda e: (not e[0][1], _method_and_iteration(e[2]), e[0][0]))
        shown = [c for c in COLUMNS if scope != "restricted" or c[0] not in ALL_CLASSES]
        columns = [Column(t, better) for t, _, better, _ in shown] + [Column("cars (pred / GT)")]
        rows, numbers = [], []
        for (label, _), path, d in labelled:
            vals = [_value(d, key) for _, key, _, _ in shown]
            vals = [None if v is None else round(v, dec) for v, (_, _, _, dec) in zip(vals, shown)]
            cells = [[(format_value(v, dec), False)] for v, (_, _, _, dec) in zip(vals, shown)]
            car = d.get("car") or {}
            cells.append([(f"{car.get('predicted_boxes', '-')} / {car.get('ground_truth_boxes', '-')}", False)])
            rows.append(Row(label if counts[label] == 1 else f"{label} [{path}]", cells))
            numbers.append([[v] for v in vals] + [[None]])
        _mark_best(rows, columns, numbers)
        restrict = entries[0][1].get("restrict") or {}
        if scope == "restricted":
            whose = ("evaluated by the run " if restrict.get("kind") == "run" else "of ") + str(restrict.get("table"))
            where = (
                f"the annotations {whose} ({restrict.get('annotations_in_eval_set')} in "
                f"{eval_set}; ground truth filtered, predictions on objects outside the set not counted)"
            )
            name = f"detections_{eval_set}_restricted_{fingerprint}"
        else:
            where = f"all ground truth of {eval_set}"
            name = f"detections_{eval_set}_all"
        detectors = [(label, d) for (label, is_detector), _, d in labelled if is_detector]
        caption = (
            f"Refined poses exported as nuScenes detection results (`supbench export`) and scored by the nuScenes "
            f"devkit's DetectionEval (detection_cvpr_2019) on {where}, {version}. car AP: mean over the 0.5, 1, 2 "
            "and 4 m centre-distance thresholds; TP errors at 2 m; car NDS: the devkit's NDS formula on the car class. "
            + ("mAP and NDS: the devkit's, over its ten classes. " if scope != "restricted" else "")
            + "Exported runs use the ground-truth box size (the paper's protocol), so their ASE is 0 by construction, "
            "and velocity 0 (no motion estimate), so their AVE and AAE measure the scene's motion"
            + detector_sentences(detectors)[0]
            + ". ASE, AVE, AAE and the NDS columns that include them are therefore not "
            "ranked. Score of an exported box: one minus the foreground colour MSE of its render."
            + detector_sentences(detectors)[1]
            + " The devkit's AP is 0 and its TP errors 1 when recall stays below 10 % (an export of a few "
            "objects against many annotations). Bold: the best measured value of each ranked column."
        )
        notes = [f"{label}: {path}" for (label, _), path, _ in labelled]
        tables.append(
            Table(name.replace("-", "_"), f"As detections: {where.split(' (')[0]}", caption, columns, rows, notes)
        )
    return tables
