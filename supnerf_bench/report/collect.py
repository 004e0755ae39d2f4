"""Load ``supbench run`` result folders, aggregate them, and group the comparable ones.

A result folder (see :mod:`supnerf_bench.run.driver`) holds ``run.json``, ``results/part-*.parquet``,
``cross_view.parquet`` and ``renders/``. Each folder covers one object table, hence one dataset and
split. Folders of the same dataset and split are *comparable* when they were evaluated on the same
data manifest (shard checksums), the same objects and the same recorded iterations; the report puts
the others in a separate table and says why.

Every file is read from a result folder under the toolkit's reading rule for user-supplied folders
(:func:`supnerf_bench.fileio.checked_inside`): regular files only, never through a symbolic link out
of the folder, each read bounded (:data:`RUN_JSON_MAX_BYTES`, :data:`PART_MAX_BYTES`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from supnerf_bench.evaluation.summary import summarise_results
from supnerf_bench.fileio import InputFileError, read_bytes_inside
from supnerf_bench.models.registry import START_OF

# Display names of the toolkit's methods, as the paper names them.
METHOD_LABELS = {
    "autorf": "AutoRF",
    "autorf-fcos": "AutoRF+FCOS3D",
    "supnerf": "SUP-NeRF",
    "codenerf": "CodeNeRF",
    "pnet": "PNet",
    "autorf-pnet": "AutoRF+PNet",
    "codenerf-pnet": "CodeNeRF+PNet",
}
# The initial pose each method is published with; any other --init is an ablation.
DEFAULT_INIT = {m: START_OF.get(m, "random") for m in METHOD_LABELS}
# The networks of the paper's ablation "Impact of object NeRF framework" (tab:ablation:model:training):
# their rows are the ablation kind "framework", beside the published ones.
FRAMEWORK_ABLATIONS = ("codenerf", "autorf-pnet", "codenerf-pnet")
PAPER_REFINER_ITERATIONS = 3
DATASET_LABELS = {"nuscenes": "nuScenes", "kitti": "KITTI", "waymo": "Waymo"}
DATASET_ORDER = ("nuscenes", "kitti", "waymo")
# Models are trained on nuScenes: any other dataset is a cross-dataset test.
TRAINING_DATASET = "nuscenes"

RESULT_COLUMNS = [
    "method",
    "dataset",
    "split",
    "object_id",
    "instance_id",
    "iteration",
    "psnr",
    "depth_error_sum",
    "depth_points",
    "rot_error_deg",
    "trans_error_m",
    "R_o2c",
    "T_o2c",
    "seconds",
    "init_matched",
]
# What each row reports, in its own metric convention (evaluation.rows.ResultRow).
REPORTED_COLUMNS = ["metric_convention", "reported_iteration", "reported_psnr", "reported_depth_error_sum"]
CROSS_VIEW_COLUMNS = [
    "instance_id",
    "source_object_id",
    "target_object_id",
    "iteration",
    "psnr",
    "depth_error_sum",
    "depth_points",
]
RUN_KEYS = ("method", "data", "data_manifest", "record")
# Caps of the reading rule: run.json holds settings and a summary (kilobytes); a part is one batch's
# rows, cross_view.parquet every pair's (megabytes at the paper's scale).
RUN_JSON_MAX_BYTES = 64 << 20
PART_MAX_BYTES = 1 << 30


class ReportError(Exception):
    """A report input that cannot be used; the message names the file."""


@dataclass(eq=False)  # identity: two loads of one folder are two entries
class ResultFolder:
    """One ``supbench run`` output folder, loaded and checked."""

    path: Path
    run: dict
    results: pd.DataFrame  # RESULT_COLUMNS, one row per object and recorded iteration
    cross_view: pd.DataFrame  # CROSS_VIEW_COLUMNS; may be empty
    dataset: str
    split: str
    label: str  # row label, e.g. "SUP-NeRF (PF)"
    ablations: tuple[str, ...]  # ablation kinds in the label; () for a method as published
    checkpoint_config: dict | None = None  # the checkpoint's config sections, when it could be read
    notes: list[str] = field(default_factory=list)
    run_json_sha256: str = ""  # of the run.json bytes read (the export folders name their run by it)
    # Renders that could not be shown (damaged, or refused by the reading rule): file -> why (report.renders).
    render_problems: dict[str, str] = field(default_factory=dict)

    @property
    def method(self) -> str:
        return self.run["method"]

    @property
    def iterations(self) -> tuple[int, ...]:
        return tuple(sorted(int(k) for k in self.results.iteration.unique()))

    def summary(self) -> dict[int, dict[str, float]]:
        return summarise_results(self.results, self.cross_view)

    @property
    def reports_paper_convention(self) -> bool:
        """Whether its rows report in the paper's convention (``evaluation.rows.PAPER_CONVENTION``)."""
        from supnerf_bench.evaluation.rows import PAPER_CONVENTION

        r = self.results
        return "metric_convention" in r and bool((r.metric_convention == PAPER_CONVENTION).any())

    @property
    def unmatched(self) -> set[str]:
        """Objects whose ``--init detections`` found no detection (they started from their random pose)."""
        r = self.results
        return set(r.object_id[r.init_matched == False].astype(str))  # noqa: E712 (a pandas mask)


def read_inside(folder: Path, relative: str, max_bytes: int) -> bytes:
    """The bytes of ``folder / relative`` under the reading rule; a refusal is a :class:`ReportError`
    naming the file (a missing file stays ``FileNotFoundError``, for the caller to word)."""
    try:
        return read_bytes_inside(folder, relative, max_bytes=max_bytes)
    except InputFileError as exc:
        raise ReportError(str(exc)) from None


def admit_run_folder_files(path: Path) -> None:
    """Apply the reading rule to every file of the result folder ``path`` that the run folder's reader
    opens by path (:func:`supnerf_bench.run.folder.admit_result_files`). A refused one is a
    :class:`ReportError` naming it, before any is read."""
    from supnerf_bench.run.folder import admit_result_files

    try:
        admit_result_files(path, PART_MAX_BYTES)
    except InputFileError as exc:
        raise ReportError(str(exc)) from None


def _read_parquet(path: Path, columns: list[str], root: Path) -> pd.DataFrame:
    """The ``columns`` of the Parquet file ``path`` of the result folder ``root`` (read under the rule)."""
    try:
        table = pq.read_table(pa.BufferReader(read_inside(root, str(path.relative_to(root)), PART_MAX_BYTES)))
    except (OSError, pa.ArrowException) as exc:
        raise ReportError(f"{path}: not a readable Parquet file ({exc})") from exc
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise ReportError(f"{path}: missing columns {missing}")
    return table.select(columns).to_pandas()


def load_result_folder(path: str | Path, read_checkpoint: bool = True) -> ResultFolder:
    """Read and check one result folder; a missing or corrupt file raises :class:`ReportError` naming it."""
    path = Path(path)
    if not path.is_dir():
        raise ReportError(f"{path}: no such results folder")
    run_json = path / "run.json"
    try:
        run_bytes = read_inside(path, "run.json", RUN_JSON_MAX_BYTES)
    except FileNotFoundError:
        raise ReportError(
            f"{run_json}: missing (is {path} a `supbench run --out` folder, and did the run finish?)"
        ) from None
    try:
        run = json.loads(run_bytes)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ReportError(f"{run_json}: not valid JSON ({exc})") from None
    if not isinstance(run, dict) or any(k not in run for k in RUN_KEYS):
        missing = [k for k in RUN_KEYS if not isinstance(run, dict) or k not in run]
        raise ReportError(f"{run_json}: missing keys {missing}")
    from supnerf_bench.run.folder import read_result_parts, result_parts

    admit_run_folder_files(path)  # the reader below opens them by path
    try:
        parts = result_parts(path)  # a folder of another format is refused by name, with the rerun command
    except ValueError as exc:
        raise ReportError(str(exc)) from None
    if not parts:
        raise ReportError(f"{path / 'results'}: no part-*.parquet result files")
    try:
        results = read_result_parts(parts, RESULT_COLUMNS + REPORTED_COLUMNS).to_pandas()
    except ValueError as exc:  # names the part
        raise ReportError(str(exc)) from None
    if results.empty:
        raise ReportError(f"{path / 'results'}: the result files hold no rows")
    results = reported(results)
    dup = results.duplicated(["object_id", "iteration"])
    if dup.any():
        r = results[dup].iloc[0]
        raise ReportError(f"{path / 'results'}: object {r.object_id!r} iteration {r.iteration} appears twice")
    keys = results[["dataset", "split"]].drop_duplicates()
    if len(keys) != 1:
        found = ", ".join(f"{d} {s}" for d, s in keys.itertuples(index=False))
        raise ReportError(f"{path / 'results'}: one folder must hold one dataset and split, found {found}")
    dataset, split = (str(v) for v in keys.iloc[0])
    cross_file = path / "cross_view.parquet"
    if os.path.lexists(cross_file):
        cross = _read_parquet(cross_file, CROSS_VIEW_COLUMNS, path)
    else:
        cross = pd.DataFrame({c: [] for c in CROSS_VIEW_COLUMNS})
    folder = ResultFolder(
        path=path,
        run=run,
        results=results,
        cross_view=cross,
        dataset=dataset,
        split=split,
        label="",
        ablations=(),
        run_json_sha256=hashlib.sha256(run_bytes).hexdigest(),
    )
    # Rows in the paper's convention come from a protocol that runs the authors' code (their checkpoints
    # hold no toolkit config to read); the label names that protocol.
    paper = folder.reports_paper_convention
    if read_checkpoint and not paper:
        folder.checkpoint_config = _checkpoint_config(run, folder.notes)
    folder.label, folder.ablations = row_label(run, folder.checkpoint_config)
    folder.notes += start_and_failure_notes(folder)
    if paper:
        folder.label += f" [{run.get('protocol')} protocol]"
        folder.notes.append(
            "release protocol: the authors' checkpoint run as their code runs it; PSNR and DE in the paper's "
            "convention (PSNR of the channel-summed squared error, about 4.77 dB below a per-channel mean; DE of "
            "ray distance against lidar z-depth); iterations are the release's loop indices (SUP-NeRF: FF = "
            "index 3, Nit = index N, i.e. N - 4 AdamW steps)"
        )
    return folder


def reported(results: pd.DataFrame) -> pd.DataFrame:
    """The rows as a results table shows them: each row's ``reported_*`` columns, in the convention
    its ``metric_convention`` names (the evaluator filled them; see ``evaluation.rows.ResultRow``).

    The toolkit's own definitions of release-protocol rows stay in ``psnr_toolkit`` and
    ``depth_error_sum_toolkit``; the steps-after-FF count in ``steps``.
    """
    out = results.rename(
        columns={"psnr": "psnr_toolkit", "depth_error_sum": "depth_error_sum_toolkit", "iteration": "steps"}
    )
    return out.rename(
        columns={
            "reported_psnr": "psnr",
            "reported_depth_error_sum": "depth_error_sum",
            "reported_iteration": "iteration",
        }
    )


def start_and_failure_notes(folder: ResultFolder) -> list[str]:
    """What a row's numbers do not say: objects that started without their detection, objects that diverged."""
    notes = []
    if folder.unmatched:
        n, total = len(folder.unmatched), folder.results.object_id.nunique()
        notes.append(
            f"{n} of {total} object(s) had no matched detection (--init detections): they started from their random "
            "pose; marked 'no detection' on the per-object page and in the qualitative grid"
        )
    failed = {k: m for k, m in folder.summary().items() if m.get("failed")}
    if failed:
        where = ", ".join(f"{m['failed']} of {m['objects']} at iteration {k}" for k, m in sorted(failed.items()))
        notes.append(
            f"diverged objects (a non-finite metric or pose): {where}; they are counted as failed and every mean of "
            "this row is over the other objects"
        )
    return notes


def _checkpoint_config(run: dict, notes: list[str]) -> dict | None:
    """The config sections of the run's model: from ``run.json``'s model card (runs since the card), else
    from the run's checkpoint, if the file is there and unchanged."""
    card = run.get("model")
    if isinstance(card, dict) and isinstance(card.get("config_sections"), dict):
        return dict(card["config_sections"])
    ckpt = checkpoint_file(run)
    if ckpt is None:
        notes.append(f"checkpoint {run.get('checkpoint')} not found here: its settings (shortcut) are unknown")
        return None
    from supnerf_bench.fileio import sha256_file

    if run.get("checkpoint_sha256") and sha256_file(ckpt) != run["checkpoint_sha256"]:
        notes.append(f"checkpoint {ckpt} changed since the run (sha256 differs): its settings are not used")
        return None
    from supnerf_bench.fileio import CheckpointError, safe_torch_load

    try:
        data = safe_torch_load(ckpt)
        return dict(data["config_sections"])  # type: ignore[index]
    except (CheckpointError, KeyError, TypeError, ValueError) as exc:
        # An unreadable checkpoint only loses the label detail, not the report.
        notes.append(f"checkpoint {ckpt} could not be read ({exc}): its settings are unknown")
        return None


def checkpoint_file(run: dict) -> Path | None:
    """The checkpoint file a run used (a training folder resolves to its ``checkpoint.pt``), if present."""
    if not run.get("checkpoint"):
        return None
    p = Path(run["checkpoint"])
    if p.is_dir():
        p = p / "checkpoint.pt"
    return p if p.is_file() else None


def _card(run: dict) -> dict:
    model = run.get("model")
    card = model.get("card") if isinstance(model, dict) else None
    return card if isinstance(card, dict) else {}


def method_label(run: dict) -> str:
    """The published name of a run's method: the built-in ones', else its model card's (a plugin's, as
    ``run.json`` keeps it), else the method's name."""
    method = run["method"]
    return METHOD_LABELS.get(method) or str(_card(run).get("name") or method)


def default_init(run: dict) -> str:
    """The initial pose a run's method is published with: the built-in ones', else its card's default,
    else ``random`` (a method's own start)."""
    method = run["method"]
    defaults = _card(run).get("defaults")
    card_init = defaults.get("init") if isinstance(defaults, dict) else None
    return DEFAULT_INIT.get(method) or str(card_init or "random")


def row_label(run: dict, checkpoint_config: dict | None = None) -> tuple[str, tuple[str, ...]]:
    """The table row label of a run and the ablation kinds it names.

    The base is the method's published name (``SUP-NeRF``); ablations, read from ``run.json`` and the
    checkpoint's config, are added in the paper's own words: ``w/o SC`` (no cross-task shortcut),
    then in parentheses ``MLP pose`` / ``Corners+PnP`` (pose module), ``GT init`` etc. (an initial
    pose other than the method's), ``PF`` (pose frozen during test-time optimisation) and ``K=n``
    (refiner iterations other than the paper's 3). E.g. ``SUP-NeRF w/o SC (PF, K=1)``.
    """
    label = method_label(run)
    kinds: list[str] = ["framework"] if run["method"] in FRAMEWORK_ABLATIONS else []
    tags: list[str] = []
    encoder = (checkpoint_config or {}).get("encoder") or {}
    # Without a pose branch (AutoRF) the shortcut has nothing to subtract: its absence is no ablation.
    if encoder.get("shortcut") is False and encoder.get("pose_branch", True):
        label += " w/o SC"
        kinds.append("shortcut")
    pose_module = run.get("pose_module")
    if pose_module in ("direct", "pnp"):
        tags.append({"direct": "MLP pose", "pnp": "Corners+PnP"}[pose_module])
        kinds.append("pose_module")
    init = run.get("init")
    if init and init != default_init(run):
        tags.append(
            {"gt": "GT init", "detections": "FCOS3D init", "pose-network": "PNet init"}.get(init, f"{init} init")
        )
        kinds.append("init")
    if run.get("freeze_pose"):
        tags.append("PF")
        kinds.append("freeze_pose")
    k = run.get("refiner_iterations")
    if k is not None and int(k) != PAPER_REFINER_ITERATIONS:
        tags.append(f"K={int(k)}")
        kinds.append("refiner_iterations")
    if tags:
        label += f" ({', '.join(tags)})"
    return label, tuple(kinds)


def manifest_key(run: dict) -> tuple:
    """What identifies the data a run was evaluated on: its table's shards and their checksums."""
    entries = run.get("data_manifest") or []
    return tuple(
        sorted(
            (str(e.get("file")), str(e.get("sha256"))) if isinstance(e, dict) else (json.dumps(e), "") for e in entries
        )
    )


def objects_key(results: pd.DataFrame) -> str:
    ids = sorted(results.object_id.unique())
    return hashlib.sha256("\n".join(ids).encode()).hexdigest()


@dataclass
class DatasetGroup:
    """The result folders of one dataset and split: the comparable ones and the others, with reasons."""

    dataset: str
    split: str
    comparable: list[ResultFolder]
    incomparable: list[tuple[ResultFolder, list[str]]]

    @property
    def name(self) -> str:
        """The stem of this group's file names (``nuscenes_val``)."""
        return file_name_part(f"{self.dataset}_{self.split}")

    @property
    def synthetic(self) -> bool:
        """Every result folder here evaluated a table curated from the synthetic world."""
        folders = self.comparable + [f for f, _ in self.incomparable]
        return bool(folders) and all((data_source(f.run) or {}).get("synthetic") is True for f in folders)

    @property
    def title(self) -> str:
        label = DATASET_LABELS.get(self.dataset, self.dataset)
        return f"{label}-synth {self.split}" if self.synthetic else f"{label} {self.split}"

    @property
    def cross_dataset(self) -> bool:
        return self.dataset != TRAINING_DATASET


def group_comparable(folders: list[ResultFolder]) -> list[DatasetGroup]:
    """Group folders by dataset and split, and within each split off those not comparable.

    The reference is the (data manifest, objects, recorded iterations) combination most folders
    share (the first given wins a tie); a folder differing in any of the three is listed as not
    comparable, with each difference named.
    """
    by_key: dict[tuple[str, str], list[ResultFolder]] = {}
    for f in folders:
        by_key.setdefault((f.dataset, f.split), []).append(f)
    groups = []
    order = {d: i for i, d in enumerate(DATASET_ORDER)}
    for (dataset, split), fs in sorted(by_key.items(), key=lambda kv: (order.get(kv[0][0], 99), kv[0])):
        keys = [(manifest_key(f.run), objects_key(f.results), f.iterations) for f in fs]
        counts = Counter(keys)
        ref_key = max(keys, key=lambda k: (counts[k], -keys.index(k)))
        ref = fs[keys.index(ref_key)]
        comparable, incomparable = [], []
        for f, key in zip(fs, keys):
            if key == ref_key:
                comparable.append(f)
                continue
            reasons = []
            if key[0] != ref_key[0]:
                reasons.append(f"its data manifest differs from that of {ref.path} (another object table or version)")
            if key[1] != ref_key[1]:
                n, m = f.results.object_id.nunique(), ref.results.object_id.nunique()
                reasons.append(f"it evaluated other objects ({n} objects, {ref.path}: {m}; --limit/--seed differ?)")
            if key[2] != ref_key[2]:
                reasons.append(f"it recorded iterations {_iters(key[2])}, {ref.path} recorded {_iters(ref_key[2])}")
            incomparable.append((f, reasons))
        groups.append(DatasetGroup(dataset, split, comparable, incomparable))
    return groups


def file_name_part(text: str) -> str:
    """``text`` made safe as part of a file name: each character other than a letter, digit, ``_``, ``-``
    or ``.`` becomes ``-`` (a ``/`` in a method name from a run.json must not name another folder) and
    leading dots go (no hidden or parent names). The toolkit's own method, dataset and split names are
    unchanged by it."""
    return re.sub(r"[^A-Za-z0-9_.-]", "-", text).lstrip(".") or "unnamed"


def _iters(its: tuple[int, ...]) -> str:
    return ",".join(str(k) for k in its)


def unique_labels(folders: list[ResultFolder]) -> dict[int, str]:
    """Row labels, made unique within one table by appending the folder where two runs share one."""
    counts = Counter(f.label for f in folders)
    return {id(f): (f.label if counts[f.label] == 1 else f"{f.label} [{f.path}]") for f in folders}


def is_finite(v: float | None) -> bool:
    return v is not None and isinstance(v, (int, float, np.floating)) and math.isfinite(float(v))


def data_source(run: dict) -> dict | None:
    """The ``source`` block of the evaluated table's manifest (dataroot, version, masks, ``synthetic``):
    from ``run.json`` (runs since it is recorded there), else from the table's manifest if it is there."""
    source = run.get("data_source")
    if isinstance(source, dict):
        return source
    try:
        manifest = json.loads((Path(str(run.get("data"))) / "manifest.json").read_text())
    except (OSError, ValueError, TypeError):
        return None
    source = manifest.get("source") if isinstance(manifest, dict) else None
    return source if isinstance(source, dict) else None


# Where the synthetic world writes its simulated detections, relative to a dataset's root
# (synth/detections_sim.py), and its copies of them in the authors' layouts (synth/pred_det3d.py).
WORLD_DETECTIONS = ("detections/fcos3d_simulated.json", "pred_det3d", "training/pred")


def world_detections(run: dict) -> bool:
    """Whether a run's ``detections`` are the synthetic world's simulated FCOS3D file (or its copies in the
    authors' layouts) of the world its table was curated from: the table's source is synthetic and the
    path is that world's own. Decided from ``run.json`` alone (the file need not be here); a copy
    elsewhere, or any detector's file, is not (the report then names the file, no more)."""
    detections, source = run.get("detections"), data_source(run) or {}
    if not detections or source.get("synthetic") is not True or not source.get("dataroot"):
        return False
    for rel in WORLD_DETECTIONS:
        base = os.path.join(str(source["dataroot"]), rel)
        for norm in (os.path.normpath, os.path.abspath, os.path.realpath):
            path, root = norm(str(detections)), norm(base)
            if path == root or path.startswith(root + os.sep):
                return True
    return False


def manifest_digest(run: dict) -> str:
    """A short fingerprint of the data a run used: SHA-256 over its shards' checksums."""
    shas = sorted(str(e.get("sha256")) for e in run.get("data_manifest") or [] if isinstance(e, dict))
    return hashlib.sha256("\n".join(shas).encode()).hexdigest()[:12]
