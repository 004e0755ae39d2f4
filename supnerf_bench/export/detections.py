"""``supbench export --format nuscenes-detection``: a run's poses as nuScenes detection results.

The run (``supbench run --out DIR``) holds, per object view and recorded iteration, the predicted
object-to-camera pose. Its object table gives each view's annotation, sample, camera placement
(``world_from_camera``) and box size. The export writes the devkit's detection-results JSON
(``{"meta": ..., "results": {sample_token: [box, ...]}}``, boxes in the global frame), one box per
annotation, for one recorded iteration. Rules where the devkit's format leaves a choice:

* **Fusion** (:data:`FUSION_RULE`): an annotation seen in several cameras gets the box of the view
  with the largest target mask (``mask_area`` pixels), ties broken by the higher score, then the
  first ``object_id``. A larger mask carries more pixels for both the pose module and the
  photometric optimisation, and picking one view never mixes a pose with its 180-degree flip (an
  average of the two would be neither).
* **Score** (:data:`SCORE_RULE`): ``1 - 10 ** (-PSNR / 10)`` of that view at that iteration, i.e.
  one minus the foreground mean squared colour error of the render (colours in [0, 1]), the
  photometric part of the rendering loss that test-time optimisation minimises. NaN (no
  foreground ray) scores 0. AP uses only the order of the scores.
* **Size** (:data:`SIZE_NOTE`): the box size the run rendered with, the object table's ``wlh``,
  which is the ground truth in the paper's protocol. The devkit's ASE is then 0 by construction.
* **Velocity and attribute** (:data:`VELOCITY_NOTE`): a single-image method estimates no motion:
  velocity ``(0, 0)`` and the matching attribute (``vehicle.parked``). AVE and AAE then measure how
  fast the scene's cars move, not the method; the simulated detector carries the true velocity, so
  its AVE and AAE (and NDS) are not comparable with an export's.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from supnerf_bench import __version__
from supnerf_bench.evaluation import conventions
from supnerf_bench.evaluation.conventions import iteration_label
from supnerf_bench.fileio import atomic_write_text, refuse_out_in_inputs
from supnerf_bench.formats.nuscenes_results import DETECTION_NAMES, detection_record, results_meta
from supnerf_bench.geometry import pose_in_frame

EXPORT_FORMATS = ("nuscenes-detection",)
FUSION_RULE = (
    "one box per annotation: of the views of an annotation, the one with the largest target mask "
    "(mask_area pixels); ties: the higher score, then the first object_id"
)
SCORE_RULE = (
    "detection_score = 1 - 10**(-PSNR/10): one minus the foreground mean squared colour error of the "
    "render at this iteration (colours in [0, 1]); NaN PSNR (no foreground ray) scores 0"
)
SIZE_NOTE = (
    "size = the box size the run used: the object table's wlh, the ground truth in the paper's protocol; "
    "the devkit's ASE is 0 by construction and says nothing of the method"
)
VELOCITY_NOTE = (
    "velocity (0, 0) and attribute vehicle.parked: a single-image method estimates no motion; AVE "
    "and AAE (and the NDS that includes them) measure the scene's motion, not the method"
)
TABLE_COLUMNS = ["object_id", "dataset", "ann_token", "frame_id", "camera", "world_from_camera", "wlh", "mask_area"]


class ExportError(ValueError):
    """An export input that cannot be used; the message names the file and the record."""


def parse_iteration(text: str | int) -> int:
    """The iteration number of ``FF`` (0), ``20``, ``20it``, as the conventions parse it;
    an unknown name is an :class:`ExportError`."""
    try:
        return conventions.parse_iteration(text)
    except ValueError as exc:
        raise ExportError(str(exc)) from None


def score_from_psnr(psnr: float | None) -> float:
    """The detection score of :data:`SCORE_RULE`: ``1 - 10 ** (-psnr / 10)`` in [0, 1], 0 for NaN."""
    if psnr is None or math.isnan(psnr):
        return 0.0
    # The runner floors the MSE at 1e-10 (100 dB); an infinite PSNR would be a perfect render.
    return 1.0 if psnr == math.inf else float(min(1.0, max(0.0, 1.0 - 10.0 ** (-psnr / 10.0))))


@dataclass(frozen=True)
class ViewBox:
    """One object view's predicted box in the global frame.

    Attributes:
        ann_token: the nuScenes sample_annotation the view shows.
        sample_token: its sample (the table's ``frame_id``).
        object_id: the view (annotation and camera).
        R: ``[3, 3]`` rotation from the box frame (x forward, y left, z up) to the global frame.
        T: ``[3]`` box centre in the global frame, metres.
        wlh: ``[3]`` box size, metres.
        mask_area: pixels of the view's target mask.
        score: detection score (:func:`score_from_psnr`).
    """

    ann_token: str
    sample_token: str
    object_id: str
    R: np.ndarray
    T: np.ndarray
    wlh: np.ndarray
    mask_area: int
    score: float


def view_box(row: dict, R_o2c: np.ndarray, T_o2c: np.ndarray, psnr: float | None) -> ViewBox:
    """The global-frame box of one object-table ``row`` at a predicted pose (``R_o2c [3, 3]``, ``T_o2c [3]``)."""
    world_from_camera = np.asarray(row["world_from_camera"], dtype=np.float64).reshape(4, 4)
    R, T = pose_in_frame(world_from_camera, np.asarray(R_o2c, dtype=np.float64).reshape(3, 3), T_o2c)
    return ViewBox(
        row["ann_token"],
        row["frame_id"],
        row["object_id"],
        R,
        T,
        np.asarray(row["wlh"], dtype=np.float64),
        int(row["mask_area"]),
        score_from_psnr(psnr),
    )


def fuse_views(views: list[ViewBox]) -> ViewBox:
    """The one box of an annotation seen in ``views`` (all of one annotation): :data:`FUSION_RULE`."""
    if not views:
        raise ValueError("fuse_views: no views")
    if len({v.ann_token for v in views}) != 1:
        raise ValueError(f"fuse_views: views of several annotations {sorted({v.ann_token for v in views})}")
    return sorted(views, key=lambda v: (-v.mask_area, -v.score, v.object_id))[0]


def read_run(run: str | Path) -> tuple[dict, dict, pa.Table]:
    """``run.json``, ``run_settings.json`` and the results table of a finished ``supbench run`` folder."""
    from supnerf_bench.run.folder import read_result_parts, read_run_settings, result_parts

    run = Path(run)
    if not run.is_dir():
        raise ExportError(f"--run {run}: no such run folder")
    try:
        parts = result_parts(run)
    except ValueError as exc:
        raise ExportError(str(exc)) from None
    if not parts:
        raise ExportError(f"{run / 'results'}: no result parts (part-*.parquet): the run wrote no results")
    run_json = run / "run.json"
    if not run_json.is_file():
        raise ExportError(
            f"{run_json}: missing: the run did not finish (rerun `supbench run` with the same --out to complete it)"
        )
    try:
        info = json.loads(run_json.read_text())
        settings = read_run_settings(run)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ExportError(f"{run_json}: not valid JSON ({exc})") from None
    except ValueError as exc:
        raise ExportError(str(exc)) from None
    if not isinstance(info, dict):
        raise ExportError(f"{run_json}: not a run record (a JSON {type(info).__name__}, not an object)")
    columns = ["method", "dataset", "object_id", "iteration", "psnr", "R_o2c", "T_o2c", "init_matched"]
    results = read_result_parts(parts, columns)
    return info, settings, results


def run_table(
    run: Path, info: dict, settings: dict, data: str | Path | None = None, columns: list[str] = TABLE_COLUMNS
) -> tuple[Path, dict, dict[str, dict]]:
    """The object table a run evaluated: its folder, manifest and ``{object_id: row}`` (``columns``).

    ``data`` overrides the path in ``run.json``; either way the table's shards must be the ones in
    the run's ``run_settings.json`` (a table curated again since would pair poses with other rows).
    """
    from supnerf_bench.curation.table import read_manifest, read_object_table

    table_dir = Path(data if data is not None else info.get("data", ""))
    try:
        manifest = read_manifest(table_dir)
        if manifest["shards"] != settings.get("data_manifest"):
            raise ExportError(
                f"{table_dir}: not the object table {run} evaluated (its manifest's shards differ from "
                f"{run / 'run_settings.json'}'s data_manifest)"
            )
        rows = {r["object_id"]: r for r in read_object_table(table_dir, columns).to_pylist()}
    except (FileNotFoundError, ValueError) as exc:
        if isinstance(exc, ExportError):
            raise
        raise ExportError(f"object table of {run}: {exc} (pass --data TABLE if it moved)") from None
    return table_dir, manifest, rows


def _detection_name(table: Path, manifest: dict) -> str:
    """The one devkit detection class of the table's recipe categories (``vehicle.car`` -> ``car``)."""
    from nuscenes.eval.detection.utils import category_to_detection_name

    categories = list((manifest.get("recipe") or {}).get("categories") or [])
    names = {category_to_detection_name(c) for c in categories}
    if len(names) != 1 or None in names or next(iter(names)) not in DETECTION_NAMES:
        raise ExportError(
            f"{table}/manifest.json: recipe categories {categories} do not map to one nuScenes "
            f"detection class the export writes ({', '.join(sorted(DETECTION_NAMES))}): it labels "
            "every box with one class"
        )
    return names.pop()


def _view_boxes(run: Path, table_dir: Path, rows: dict, at_k: list[dict], k: int) -> dict[str, list[ViewBox]]:
    """The global-frame box of every view at iteration ``k``, by annotation; each view checked."""
    by_annotation: dict[str, list[ViewBox]] = {}
    seen: set[str] = set()
    for res in at_k:
        oid = res["object_id"]
        if oid in seen:
            raise ExportError(f"{run / 'results'}: object {oid!r} iteration {k} appears twice")
        seen.add(oid)
        row = rows.get(oid)
        if row is None:
            raise ExportError(f"{run / 'results'}: object {oid!r} is not in the object table {table_dir}")
        if row["ann_token"] is None or row["world_from_camera"] is None:
            raise ExportError(f"{table_dir} [{oid}]: no ann_token or world_from_camera: not a nuScenes row")
        pose = np.concatenate([np.asarray(res["R_o2c"], dtype=np.float64), np.asarray(res["T_o2c"], dtype=np.float64)])
        if pose.shape != (12,) or not np.all(np.isfinite(pose)):
            raise ExportError(
                f"{run / 'results'} [{oid}, iteration {k}]: the predicted pose is not finite (NaN or inf)"
            )
        box = view_box(row, res["R_o2c"], res["T_o2c"], res["psnr"])
        by_annotation.setdefault(box.ann_token, []).append(box)
    return by_annotation


def _fused_boxes(by_annotation: dict[str, list[ViewBox]], name: str) -> tuple[dict[str, list[dict]], list[dict]]:
    """One detection record per annotation (:data:`FUSION_RULE`), by sample, and where each came from."""
    boxes: dict[str, list[dict]] = {}
    sources: list[dict] = []
    for ann in sorted(by_annotation):
        views = by_annotation[ann]
        chosen = fuse_views(views)
        record = detection_record(chosen.T, chosen.R, chosen.wlh, chosen.score, name, chosen.sample_token)
        boxes.setdefault(chosen.sample_token, []).append(record)
        sources.append(
            {
                "sample_token": chosen.sample_token,
                "ann_token": ann,
                "object_id": chosen.object_id,
                "views": sorted(v.object_id for v in views),
            }
        )
    return boxes, sources


def _nuscenes_rows_at(run: Path, results: pa.Table, k: int, iteration: str | int) -> list[dict]:
    """The result rows of a nuScenes run at iteration ``k`` (another dataset or iteration is refused)."""
    datasets = sorted(set(results.column("dataset").to_pylist()))
    if datasets != ["nuscenes"]:
        raise ExportError(
            f"{run}: a run on {', '.join(datasets)}: the nuscenes-detection format needs a run on "
            "a nuScenes object table (sample and annotation tokens, global frame)"
        )
    recorded = sorted(set(results.column("iteration").to_pylist()))
    if k not in recorded:
        raise ExportError(
            f"--iteration {iteration}: {run} did not record iteration {k}; it recorded "
            f"{', '.join(iteration_label(x) for x in recorded)}"
        )
    return results.filter(pc.equal(results.column("iteration"), k)).to_pylist()


def export_run(
    run: str | Path,
    iteration: str | int,
    out: str | Path,
    fmt: str = "nuscenes-detection",
    data: str | Path | None = None,
) -> dict:
    """Write the boxes of ``run`` at ``iteration`` to ``out`` as nuScenes detection results.

    ``data`` overrides the object table path recorded in ``run.json`` (a table that moved); it must
    be the table the run evaluated (same shards). Returns a summary (boxes, views, samples, out).
    """
    if fmt not in EXPORT_FORMATS:
        raise ExportError(f"--format {fmt!r}: one of {', '.join(EXPORT_FORMATS)}")
    k = parse_iteration(iteration)
    run = Path(run)
    out = Path(out)
    if out.is_dir():
        raise ExportError(f"--out {out}: is a folder; give the results file to write, e.g. {out}/results.json")
    # Never into what is read: --out RUN/run.json would leave the run folder unreadable.
    refuse_out_in_inputs(out, {"--run": run, "--data": data})
    info, settings, results = read_run(run)
    at_k = _nuscenes_rows_at(run, results, k, iteration)
    table_dir, manifest, rows = run_table(run, info, settings, data)
    if data is None:
        refuse_out_in_inputs(out, {"the run's object table (run.json data)": table_dir})
    name = _detection_name(table_dir, manifest)
    by_annotation = _view_boxes(run, table_dir, rows, at_k, k)
    boxes, sources = _fused_boxes(by_annotation, name)
    unmatched = sorted(r["object_id"] for r in at_k if r.get("init_matched") is False)
    meta = results_meta(
        supbench={
            "format": fmt,
            "source": "run",
            "run": str(run),
            "method": info.get("method"),
            "protocol": info.get("protocol"),
            "iteration": k,
            "iteration_name": iteration_label(k),
            "data": str(table_dir),
            "views": len(at_k),
            "annotations": len(sources),
            "fusion": FUSION_RULE,
            "score": SCORE_RULE,
            "size": SIZE_NOTE,
            "velocity": VELOCITY_NOTE,
            "boxes": sources,
            # Views whose --init detections found no detection: they started from their random pose.
            "unmatched_views": unmatched,
            "toolkit_version": __version__,
        },
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        out, json.dumps({"meta": meta, "results": {s: boxes[s] for s in sorted(boxes)}}, indent=1, sort_keys=True)
    )
    return {
        "out": str(out),
        "boxes": len(sources),
        "views": len(at_k),
        "samples": len(boxes),
        "method": info.get("method"),
        "iteration": k,
        "unmatched_views": len(unmatched),
    }
