"""``supbench evaluate-detections``: the nuScenes devkit's ``DetectionEval`` on a detection-results file.

Two scopes, both with the devkit's own loading, filtering (class ranges, boxes without lidar or
radar points, bike racks), centre-distance matching and metrics (config ``detection_cvpr_2019``):

* **all** (no ``--restrict``): every ground-truth box of the eval set, as the devkit scores a
  submission. The car row (AP, ATE, ASE, AOE, AVE, AAE) and the all-class mAP and NDS are kept.
* **restricted** (``--restrict TABLE``): the annotations of an object table only (or, given a
  ``supbench run`` folder, of the table rows that run evaluated: its ``--limit`` sample). The ground truth
  is cut to the table's annotations (cars) in the samples that hold at least one of them;
  predictions of those samples are kept (cars only), except those whose nearest annotation of the
  sample (any class, centre distance in the ground plane, the devkit's ``center_distance``) is not
  in the table and lies within the devkit's largest matching threshold (4 m): they belong to
  objects outside the table (don't-care), and counting them as false positives would score a
  complete detector below one that sees the table's objects only.

The devkit wants every sample of the eval set in the results; an auto-labeler writes boxes for the
samples it labelled. Samples of the eval set that the file lacks are given no boxes (counted as
``padded_samples``); samples of the file outside the eval set are left out (counted); a sample the
dataset does not hold is an error. The devkit's inputs are prepared in a temporary folder, and the
metrics file is written atomically.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from supnerf_bench import __version__
from supnerf_bench.fileio import atomic_write_text, read_json, refuse_out_in_inputs, sha256_file

DEVKIT_CONFIG = "detection_cvpr_2019"
DONT_CARE_DISTANCE_M = 4.0  # the devkit's largest centre-distance matching threshold
TP_ERRORS = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
BOX_LISTS = {"translation": 3, "size": 3, "rotation": 4, "velocity": 2}


class DetectionEvalError(ValueError):
    """An evaluation input that cannot be used; the message names the file and the record."""


def read_detection_results(path: str | Path) -> dict:
    """A nuScenes detection-results file, checked against the devkit's format.

    ``{"meta": {...}, "results": {sample_token: [box, ...]}}`` with each box holding
    ``sample_token`` (its key), ``translation [3]``, ``size [3]`` (w, l, h, positive),
    ``rotation [4]`` (w, x, y, z), ``velocity [2]``, ``detection_name`` (a devkit class),
    ``detection_score`` and ``attribute_name`` (a devkit attribute or ``""``), all finite.
    Anything else raises :class:`DetectionEvalError` naming the file and the record.
    """
    from nuscenes.eval.detection.constants import ATTRIBUTE_NAMES, DETECTION_NAMES

    path = Path(path)
    if not path.is_file():
        raise DetectionEvalError(f"results file {path} not found")
    data = read_json(path, DetectionEvalError)
    if (
        not isinstance(data, dict)
        or not isinstance(data.get("results"), dict)
        or not isinstance(data.get("meta"), dict)
    ):
        raise DetectionEvalError(
            f"{path}: not nuScenes detection results (a 'meta' object and a 'results' object "
            "of sample_token -> list of boxes)"
        )
    if data["meta"].get("frame") == "camera":
        raise DetectionEvalError(
            f"{path}: boxes in the camera frame keyed by image (meta.frame 'camera'), not "
            "nuScenes detection results in the global frame"
        )
    for token, boxes in data["results"].items():
        if not isinstance(boxes, list):
            raise DetectionEvalError(f"{path}: results[{token!r}] is not a list of boxes")
        for i, box in enumerate(boxes):
            where = f"{path}: results[{token!r}][{i}]"
            if not isinstance(box, dict):
                raise DetectionEvalError(f"{where}: not a box object")
            missing = [
                k
                for k in ("sample_token", *BOX_LISTS, "detection_name", "detection_score", "attribute_name")
                if k not in box
            ]
            if missing:
                raise DetectionEvalError(f"{where}: missing {', '.join(missing)}")
            if box["sample_token"] != token:
                raise DetectionEvalError(f"{where}: sample_token {box['sample_token']!r} differs from its key")
            for key, n in BOX_LISTS.items():
                v = box[key]
                if (
                    not isinstance(v, list)
                    or len(v) != n
                    or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)
                ):
                    raise DetectionEvalError(f"{where}: {key} must be {n} finite numbers, got {v!r}")
            if min(box["size"]) <= 0:
                raise DetectionEvalError(f"{where}: size {box['size']} must be positive")
            if not 0.99 < math.sqrt(sum(x * x for x in box["rotation"])) < 1.01:
                raise DetectionEvalError(f"{where}: rotation {box['rotation']} is not a unit quaternion")
            if box["detection_name"] not in DETECTION_NAMES:
                raise DetectionEvalError(
                    f"{where}: detection_name {box['detection_name']!r} is not a nuScenes detection class"
                )
            score = box["detection_score"]
            if not isinstance(score, (int, float)) or not math.isfinite(score):
                raise DetectionEvalError(f"{where}: detection_score {score!r} is not a finite number")
            if box["attribute_name"] not in (*ATTRIBUTE_NAMES, ""):
                raise DetectionEvalError(
                    f"{where}: attribute_name {box['attribute_name']!r} is not a nuScenes attribute"
                )
    return data


def eval_set_samples(nusc, eval_set: str) -> list[str]:
    """The sample tokens of the scenes of ``eval_set`` (a devkit split, or one of ``<version>/splits.json``)."""
    from nuscenes.utils.splits import get_scenes_of_split, is_predefined_split

    version = nusc.version
    needs = {
        "train": "trainval",
        "val": "trainval",
        "train_detect": "trainval",
        "train_track": "trainval",
        "mini_train": "mini",
        "mini_val": "mini",
        "test": "test",
    }
    if is_predefined_split(eval_set) and not version.endswith(needs[eval_set]):
        raise DetectionEvalError(
            f"--eval-set {eval_set}: the devkit scores it on a version ending in '{needs[eval_set]}', not {version!r}"
        )
    custom = _custom_splits(nusc)
    if not is_predefined_split(eval_set) and eval_set not in custom:
        # The valid names here: the devkit's splits of this version, then <version>/splits.json's.
        valid = [name for name, ending in needs.items() if version.endswith(ending)] + sorted(custom)
        raise DetectionEvalError(
            f"--eval-set {eval_set}: not a split of {version}; choose from {', '.join(valid) or 'none'}"
            + ("" if custom else f" (no {version}/splits.json for custom splits)")
        )
    try:
        scenes = set(get_scenes_of_split(eval_set, nusc))
    except (ValueError, KeyError, OSError) as exc:
        raise DetectionEvalError(f"--eval-set {eval_set}: {exc}") from None
    names = {s["token"]: s["name"] for s in nusc.scene}
    samples = [s["token"] for s in nusc.sample if names[s["scene_token"]] in scenes]
    if not samples:
        raise DetectionEvalError(f"--eval-set {eval_set}: none of its scenes is in {nusc.dataroot} {version}")
    return samples


def _custom_splits(nusc) -> dict:
    """The custom splits of ``<dataroot>/<version>/splits.json`` (what the devkit reads), or {} without one."""
    path = Path(nusc.dataroot) / nusc.version / "splits.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _restrict_rows(path: Path) -> tuple[dict, list[dict], str]:
    """Manifest, rows and kind (``table`` or ``run``) of a ``--restrict`` folder."""
    from supnerf_bench.curation.table import read_manifest, read_object_table
    from supnerf_bench.export.detections import ExportError, read_run, run_table
    from supnerf_bench.run.folder import RUN_SETTINGS

    columns = ["dataset", "ann_token", "frame_id", "object_id"]
    try:
        if (path / RUN_SETTINGS).is_file():
            # A run folder: the table rows that run evaluated (any recorded iteration).
            info, settings, results = read_run(path)
            _, manifest, by_id = run_table(path, info, settings, columns=columns)
            evaluated = set(results.column("object_id").to_pylist())
            return manifest, [r for oid, r in sorted(by_id.items()) if oid in evaluated], "run"
        return read_manifest(path), read_object_table(path, columns).to_pylist(), "table"
    except (FileNotFoundError, ValueError) as exc:
        message = str(exc) if isinstance(exc, ExportError) else f"{path}: {exc}"
        raise DetectionEvalError(f"--restrict {message}") from None


def restricted_annotations(nusc, table: str | Path) -> tuple[set[str], dict]:
    """The annotation tokens of an object table, or of the objects a ``supbench run`` folder evaluated,
    checked to belong to ``nusc``; and what identifies them (``fingerprint``: of the annotations)."""
    manifest, rows, kind = _restrict_rows(Path(table))
    other = sorted({r["dataset"] for r in rows} - {"nuscenes"})
    if other or manifest.get("dataset", "nuscenes") != "nuscenes":
        raise DetectionEvalError(
            f"--restrict {table}: a table of {', '.join(other) or manifest.get('dataset')}, not nuScenes"
        )
    tokens = set()
    for r in rows:
        try:
            ann = nusc.get("sample_annotation", r["ann_token"])
        except KeyError:
            raise DetectionEvalError(
                f"--restrict {table} [{r['object_id']}]: annotation {r['ann_token']!r} is not in {nusc.dataroot} "
                f"{nusc.version}: a table of another dataset or version"
            ) from None
        if ann["sample_token"] != r["frame_id"]:
            raise DetectionEvalError(
                f"--restrict {table} [{r['object_id']}]: annotation {r['ann_token']!r} belongs "
                f"to sample {ann['sample_token']}, the table says {r['frame_id']}"
            )
        tokens.add(r["ann_token"])
    fingerprint = hashlib.sha256("\n".join(sorted(tokens)).encode()).hexdigest()
    return tokens, {
        "table": str(table),
        "kind": kind,
        "fingerprint": fingerprint[:12],
        "views": len(rows),
        "annotations": len(tokens),
    }


def _box_key(translation, size) -> tuple[float, ...]:
    # GT boxes of the devkit carry their annotation's translation and size unchanged: the key finds
    # the annotation of each (two annotations of one sample never share both).
    return tuple(float(x) for x in (*translation, *size))


def _restrict(nusc, ev, tokens: set[str]) -> dict:
    """Cut ``ev``'s ground truth and predictions to the annotations ``tokens`` (module docstring)."""
    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.common.utils import center_distance

    gt, pred = EvalBoxes(), EvalBoxes()
    dropped = 0
    samples = [s for s in ev.sample_tokens if any(a in tokens for a in nusc.get("sample", s)["anns"])]
    for s in samples:
        anns = [nusc.get("sample_annotation", a) for a in nusc.get("sample", s)["anns"]]
        keep = {_box_key(a["translation"], a["size"]) for a in anns if a["token"] in tokens}
        gt.add_boxes(
            s, [b for b in ev.gt_boxes[s] if b.detection_name == "car" and _box_key(b.translation, b.size) in keep]
        )
        kept = []
        for b in ev.pred_boxes[s]:
            if b.detection_name != "car":
                continue
            if anns:
                dists = [center_distance(b, _Centre(a["translation"])) for a in anns]
                nearest = int(np.argmin(dists))
                if anns[nearest]["token"] not in tokens and dists[nearest] < DONT_CARE_DISTANCE_M:
                    dropped += 1
                    continue
            kept.append(b)
        pred.add_boxes(s, kept)
    ev.gt_boxes, ev.pred_boxes, ev.sample_tokens = gt, pred, gt.sample_tokens
    return {"samples": len(samples), "dont_care_predictions": dropped}


class _Centre:
    """What the devkit's ``center_distance`` reads of a box: its translation."""

    def __init__(self, translation) -> None:
        self.translation = translation


def evaluate_detections(
    results: str | Path,
    dataroot: str | Path,
    version: str | None,
    eval_set: str,
    restrict: str | Path | None = None,
    out: str | Path | None = None,
) -> dict:
    """The devkit's detection metrics of ``results`` (all ground truth, or ``restrict``'s annotations).

    ``version`` None: the one ``supbench curate`` takes (``NuScenesDataset.detect_version``).

    Writes them to ``out`` (default: beside ``results``, ``<stem>.eval-<eval_set>[-restricted].json``)
    and returns them: ``car`` (``ap``, ``ap_by_distance``, the TP errors), ``mean_ap``, ``nd_score``,
    the counts of boxes evaluated, the results file's ``meta`` and the scope.
    """

    from supnerf_bench.datasets.base import CurationError
    from supnerf_bench.datasets.nuscenes import open_nuscenes

    results = Path(results)
    data = read_detection_results(results)
    if version is None:
        from supnerf_bench.datasets.registry import get_source

        try:
            version = get_source("nuscenes").detect_version(Path(dataroot))
        except CurationError as exc:
            raise DetectionEvalError(f"{exc} (or give --version)") from None
    out = (
        Path(out)
        if out is not None
        else results.with_name(f"{results.stem}.eval-{eval_set}{'-restricted' if restrict else ''}.json")
    )
    if out.is_dir():
        raise DetectionEvalError(f"--out {out}: is a folder; give the metrics file to write")
    # Never over what is read: --out equal to --detections would replace the results with their metrics.
    # Of the dataroot, the version folder holds what the devkit reads (its tables); results files such
    # as the simulated detections may sit elsewhere in the dataroot, and their default metrics beside them.
    refuse_out_in_inputs(
        out, {"--detections": results, "--restrict": restrict, "--dataroot/--version": Path(dataroot) / version}
    )
    try:
        nusc = open_nuscenes(str(dataroot), version)
    except CurationError as exc:
        raise DetectionEvalError(str(exc)) from None
    samples = eval_set_samples(nusc, eval_set)
    in_set = set(samples)
    unknown = [s for s in data["results"] if not _has_sample(nusc, s)]
    if unknown:
        raise DetectionEvalError(
            f"{results}: sample {unknown[0]!r} ({len(unknown)} in all) is not in {dataroot} "
            f"{version}: results of another dataset or version"
        )
    outside = [s for s in data["results"] if s not in in_set]
    if len(outside) == len(data["results"]):
        raise DetectionEvalError(f"{results}: none of its {len(outside)} samples is in --eval-set {eval_set}")
    tokens, scope = (None, None) if restrict is None else restricted_annotations(nusc, restrict)
    if tokens is not None:
        in_eval = {a for a in tokens if nusc.get("sample_annotation", a)["sample_token"] in in_set}
        if not in_eval:
            raise DetectionEvalError(
                f"--restrict {restrict}: none of its {len(tokens)} annotations lies in --eval-set {eval_set}"
            )
        scope["annotations_in_eval_set"] = len(in_eval)
    metrics, ev = _run_devkit(nusc, data, samples, eval_set, tokens, scope, results)
    context = {"dataroot": str(dataroot), "version": version, "eval_set": eval_set, "restrict": restrict}
    report = _metrics_report(
        metrics, ev, data, results, samples, outside, context, scope if tokens is not None else None
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(_finite(report), indent=1, sort_keys=True))
    report["out"] = str(out)
    return report


def _run_devkit(nusc, data: dict, samples: list[str], eval_set: str, tokens, scope, results: Path):
    """The devkit's DetectionEval on ``data`` padded to every sample of ``eval_set`` (``tokens``: only
    those annotations); its metrics and the evaluator (its boxes)."""
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval

    padded = {s: data["results"].get(s, []) for s in samples}
    cfg = config_factory(DEVKIT_CONFIG)
    with tempfile.TemporaryDirectory(prefix="supbench-deteval-") as tmp:
        path = Path(tmp) / "results.json"
        path.write_text(json.dumps({"meta": data["meta"], "results": padded}))
        try:
            # The devkit's loaders draw progress bars even when not verbose: kept off the terminal.
            with contextlib.redirect_stderr(io.StringIO()):
                ev = DetectionEval(
                    nusc,
                    config=cfg,
                    result_path=str(path),
                    eval_set=eval_set,
                    output_dir=str(Path(tmp) / "devkit"),
                    verbose=False,
                )
            if tokens is not None:
                scope.update(_restrict(nusc, ev, tokens))
            metrics, _ = ev.evaluate()
        except AssertionError as exc:
            raise DetectionEvalError(f"{results}: the devkit refused it: {exc}") from None
    return metrics, ev


def _metrics_report(metrics, ev, data: dict, results: Path, samples: list[str], outside: list[str], context, scope):
    """The metrics file's content: the car class's AP, TP errors and NDS, the counts, the scope."""
    from nuscenes.eval.common.config import config_factory

    cfg = config_factory(DEVKIT_CONFIG)
    summary = metrics.serialize()
    gt_cars = sum(1 for b in ev.gt_boxes.all if b.detection_name == "car")
    pred_cars = sum(1 for b in ev.pred_boxes.all if b.detection_name == "car")
    report = {
        "kind": "supbench.detection_eval",
        "results": str(results),
        "results_sha256": sha256_file(results),
        "results_meta": data["meta"],
        **{k: context[k] for k in ("dataroot", "version", "eval_set")},
        "scope": "restricted" if scope is not None else "all",
        "restrict": scope,
        "padded_samples": len([s for s in samples if s not in data["results"]]),
        "samples_outside_eval_set": len(outside),
        "boxes_outside_eval_set": sum(len(data["results"][s]) for s in outside),
        "car": {
            "ap": summary["mean_dist_aps"]["car"],
            "ap_by_distance": {str(k): v for k, v in summary["label_aps"]["car"].items()},
            **{k: summary["label_tp_errors"]["car"][k] for k in TP_ERRORS},
            # The devkit's NDS formula on the car class alone (its nd_score averages ten classes).
            "nds": car_nds(summary["mean_dist_aps"]["car"], summary["label_tp_errors"]["car"], cfg),
            "ground_truth_boxes": gt_cars,
            "predicted_boxes": pred_cars,
        },
        "mean_ap": summary["mean_ap"],
        "nd_score": summary["nd_score"],
        "tp_errors": summary["tp_errors"],
        "devkit": {"config": DEVKIT_CONFIG, "metrics_summary": summary},
        "toolkit_version": __version__,
    }
    return report


def car_nds(ap: float, tp_errors: dict[str, float], cfg) -> float:
    """The devkit's ``DetectionMetrics.nd_score`` for one class: its AP weighted ``cfg.mean_ap_weight``
    (5) and ``1 - min(1, error)`` of each of the five TP errors (NaN errors count 0, as the devkit's
    ``tp_scores`` do), over ``mean_ap_weight + 5``."""
    scores = [1.0 - min(1.0, e) if math.isfinite(e) else 0.0 for e in (tp_errors[k] for k in TP_ERRORS)]
    return float((cfg.mean_ap_weight * ap + sum(scores)) / (cfg.mean_ap_weight + len(TP_ERRORS)))


def _has_sample(nusc, token: str) -> bool:
    try:
        nusc.get("sample", token)
    except KeyError:
        return False
    return True


def _finite(value):
    """``value`` with NaN and infinities as ``None``: JSON has no NaN (the devkit writes NaN for empty classes)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value
