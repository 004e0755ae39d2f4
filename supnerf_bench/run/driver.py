"""``supbench run``: FF and test-time optimisation over an object table, per object and iteration.

One driver, :func:`run`, for both protocols (:mod:`supnerf_bench.protocols.base`): the
protocol prepares the model and the table and evaluates batches; the driver selects the objects,
fingerprints the settings, resumes, writes the parts and renders, the cross-view table, the
summary and ``run.json``. Options come as one :class:`~supnerf_bench.run.config.RunConfig`
(``run_benchmark`` builds it from keywords, ``supbench run`` from the command line and
``--config``).

Results go to ``<out>/results/part-<k>.parquet`` (one part per batch, written
atomically with its checksum record, see :mod:`supnerf_bench.run.folder`), so a
killed run, rerun, skips finished objects and ends with the same table; ``<out>/run.json``
records the settings, the resolved configuration and versions.

The order of a run's writes, each step a named commit point of the kill tests: per batch, the
renders of its objects (``run-renders``), then its part (``run-part-written``,
``run-part-recorded``, ``run-part``); after the last batch ``cross_view.parquet``
(``run-cross-view``), then ``run.json``, the switch that says the folder is complete (a resumed
run with objects left removes it first). A part in place therefore means its renders are too.
"""

from __future__ import annotations

import errno
import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from supnerf_bench import __version__
from supnerf_bench.evaluation.starts import detections_sha256
from supnerf_bench.evaluation.summary import summarise_results
from supnerf_bench.fileio import (
    atomic_write_bytes,
    atomic_write_text,
    check_out_folder,
    commit_point,
    dumps_json,
    output_lock,
    read_checkpoint,
    refuse_out_in_inputs,
    sha256_file,
)
from supnerf_bench.models.data import ObjectTable
from supnerf_bench.protocols.base import Protocol, checkpoint_path
from supnerf_bench.run.config import RunConfig, TestTimeVariants
from supnerf_bench.run.folder import (
    check_run_settings,
    part_batch_sizes,
    read_result_parts,
    result_parts,
    settings_fingerprint,
    write_result_part,
)


def run_benchmark(
    method: str,
    data: str | Path,
    checkpoint: str | Path,
    out: str | Path,
    *,
    progress: bool = True,
    log: Callable[[str], None] = print,
    variants: TestTimeVariants | None = None,
    **options: object,
) -> dict:
    """Evaluate a checkpoint on an object table; returns the summary (also in ``run.json``).

    ``options`` are the fields of :class:`~supnerf_bench.run.config.RunConfig`'s sections by
    name (``iters``, ``record``, ``init``, ``limit``, ``seed``, ``device``, ``batch_size``, ``engine``,
    ``sampling``, ``min_weight``, ``precision``, ``protocol``, ...; an unknown name is a ``TypeError``),
    ``variants`` the controlled test-time variants (default: none). See :func:`run`.
    """
    options = {k: (tuple(v) if k == "record" and v is not None else v) for k, v in options.items()}
    for key in ("detections", "objects"):
        if options.get(key) is not None:
            options[key] = str(options[key])
    cfg = RunConfig.from_flat(method=method, data=str(data), checkpoint=str(checkpoint), variants=variants, **options)
    return run(cfg, out, progress=progress, log=log)


def run(cfg: RunConfig, out: str | Path, progress: bool = True, log: Callable[[str], None] = print) -> dict:
    """Run ``cfg`` into the result folder ``out``: the one driver loop of every protocol.

    ``engine="ray"`` shards the batches over Ray tasks (``workers`` CPUs for a local Ray
    instance; one GPU per task with ``device="cuda"``); the driver writes the same parts, so
    the results table is the one the local engine writes. Everything is loaded and checked
    before the first file is written.
    """
    from supnerf_bench.run.engines import evaluate_batches

    cfg.check()
    out = Path(out)
    check_out_folder(out)
    cfg, spec, protocol, predictor, sha256 = load_run(cfg, out, log)
    c = cfg.common
    table = predictor.table
    indices, index_info = select_objects(table, c.objects, c.limit, c.seed, log)
    render_ids = frozenset(table.rows[int(i)]["object_id"] for i in indices[: predictor.rendered_objects])
    inputs = {
        "checkpoint_sha256": sha256,
        "data_manifest": json.loads((Path(c.data) / "manifest.json").read_text())["shards"],
        "detections_sha256": detections_sha256(c.detections) if c.detections else None,
        "pose_network_sha256": sha256_file(c.pose_network) if c.pose_network else None,
        "objects_index": index_info,
    }
    # What decides the results: checked on resume, and the start of run.json.
    settings = cfg.settings(protocol.name, inputs, predictor.resolved())
    prepare_out_folder(out)
    with output_lock(out, "run"):  # one writer per folder: a second run into it is refused by name
        fingerprint, todo = start_or_resume(out, settings, table, indices)
        if todo:
            (out / "run.json").unlink(missing_ok=True)  # the switch of a complete folder, written again last
        log(predictor.describe(len(indices), len(indices) - len(todo), cfg))
        if predictor.warning:
            log(predictor.warning)
        t_start = time.perf_counter()
        size = batch_size_for(protocol, cfg, len(todo))
        batches = [todo[start : start + size] for start in range(0, len(todo), size)]
        bar = ObjectProgress(len(todo), f"run {c.method}{protocol.label}", progress)
        results = evaluate_batches(
            predictor, protocol.name, cfg, sha256, batches, render_ids, bar.within_batch(batches)
        )
        for batch, (out_rows, renders) in zip(batches, results):
            # Renders before the part: a resumed run skips the objects of finished parts, renders included.
            for r, k, rgb, depth in renders:
                save_render(out / "renders", r, k, rgb, depth, predictor.render_grid())
            commit_point("run-renders")
            write_result_part(out / "results" / f"part-{batch[0]:06d}.parquet", out_rows, fingerprint, size)
            bar.batch_done(len(batch))
        bar.close()
        seconds = time.perf_counter() - t_start
        write_cross_view(predictor, out, c.method)
        commit_point("run-cross-view")
        result = run_record(out, settings, cfg, predictor, seconds, len(todo), spec.card)
        # Strict JSON: a NaN metric (no lidar point) is written as null.
        atomic_write_text(out / "run.json", dumps_json(result, indent=2))
    return result


def load_run(
    cfg: RunConfig, out: Path, log: Callable[[str], None] = print
) -> tuple[RunConfig, object, Protocol, object, str]:
    """The method of ``cfg``, its checkpoint read once, the protocol that runs it and its loaded predictor
    (everything checked before any write): ``(cfg with defaults filled, method, protocol, predictor,
    the checkpoint's SHA-256)``."""
    from supnerf_bench.protocols.registry import get_method

    spec = get_method(cfg.common.method)
    if cfg.common.checkpoint is None:
        if spec.default_checkpoint is None:
            raise ValueError(f"--checkpoint: required for --method {spec.name} (it has no default checkpoint)")
        cfg = replace(cfg, common=replace(cfg.common, checkpoint=str(spec.default_checkpoint)))
    c = cfg.common
    # Never among what is read (results and renders inside the object table, say).
    inputs = {"--data": c.data, "--checkpoint": checkpoint_path(c.checkpoint), "--detections": c.detections}
    refuse_out_in_inputs(out, {**inputs, "--objects": c.objects})
    checkpoint = read_checkpoint(checkpoint_path(c.checkpoint), trust=c.trust_checkpoint)  # once per run
    protocol = spec.protocol_for(checkpoint)
    if c.protocol is not None and c.protocol != protocol.name:
        raise ValueError(
            f"--protocol {c.protocol}: {checkpoint_path(c.checkpoint)} is a checkpoint of the {protocol.name} "
            f"protocol, which runs with --protocol {protocol.name}"
        )
    protocol.check(cfg)
    cfg.refuse_options_not_of(protocol.name, protocol.foreign_hint)
    cores = available_cores()
    if c.workers is None:
        cfg = replace(cfg, common=replace(c, workers=protocol.default_workers(cfg, cores)))
    elif c.engine == "local" and c.workers > cores:
        # More processes than cores only contend (each worker holds a model: about 1 GB).
        log(f"--workers {c.workers}: this process may run on {cores} core(s): {cores} worker processes")
        cfg = replace(cfg, common=replace(c, workers=cores))
    # The model holds the weights once loaded; the run keeps the file's hash (workers check theirs against it).
    return cfg, spec, protocol, protocol.load(cfg, checkpoint), checkpoint.sha256


def run_record(out: Path, settings: dict, cfg: RunConfig, predictor, seconds: float, todo: int, card: dict) -> dict:
    """``run.json``: the settings, then what this invocation did, versions, the summary and the model card."""
    c = cfg.common
    return {
        **settings,
        "checkpoint": c.checkpoint,
        "data": c.data,
        # What the table was curated from (dataroot, version, masks, synthetic), for the report's header.
        "data_source": table_source(c.data),
        "detections": c.detections,
        "unmatched_objects": unmatched_count(out) if predictor.init == "detections" else 0,
        "device": c.device,
        "batch_size": part_batch_sizes(out),
        "engine": c.engine,
        "toolkit_version": __version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "summary": summarise(out),
        "seconds": seconds,
        # This invocation's objects only: a resumed run's earlier objects were timed by their own run.
        "objects_this_run": todo,
        "seconds_per_object": seconds / todo if todo else None,
        **predictor.run_fields(),
        "config": cfg.to_dict(),
        "conventions": dict(predictor.conventions),
        "model": {**predictor.model_card(), **({"card": card} if card else {})},
    }


def write_cross_view(predictor, out: Path, method: str) -> int:
    """``out/cross_view.parquet`` (all or nothing): the predictor's cross-view renders, scored by the
    evaluator; empty where the predictor renders none (the report then says so). Returns its pairs."""
    from supnerf_bench.evaluation.evaluator import score_cross_view
    from supnerf_bench.evaluation.rows import CROSS_VIEW_SCHEMA

    results = read_result_parts(result_parts(out)).to_pandas()
    rows: list[dict] = []
    for view, targets in predictor.cross_view(results):
        rows += score_cross_view(view, targets, method)
    write_parquet_atomic(pa.Table.from_pylist(rows, schema=CROSS_VIEW_SCHEMA), out / "cross_view.parquet")
    return len(rows)


def write_parquet_atomic(table: pa.Table, path: Path) -> Path:
    """``table`` as Parquet at ``path``, all or nothing; a failure (a full disk) names the file."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return atomic_write_bytes(path, sink.getvalue().to_pybytes())


def table_source(data: str | None) -> dict | None:
    """The ``source`` block of an object table's ``manifest.json`` (None where it has none)."""
    try:
        source = json.loads((Path(str(data)) / "manifest.json").read_text()).get("source")
    except (OSError, ValueError, AttributeError):
        return None
    return source if isinstance(source, dict) else None


def available_cores() -> int:
    """CPU cores this process may run on (its affinity, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # no affinity call (macOS)
        return max(1, os.cpu_count() or 1)


def batch_size_for(protocol: Protocol, cfg: RunConfig, todo: int) -> int:
    """Objects per batch: ``--batch-size``, but with local worker processes every worker gets a batch
    (and the protocol may ask for smaller ones, :meth:`~supnerf_bench.protocols.base.Protocol.batch_size`).
    Results never depend on it (tested for both built-in protocols)."""
    c = cfg.common
    size = c.batch_size
    if c.engine == "local" and (c.workers or 1) > 1:
        size = max(1, min(size, -(-todo // c.workers)))
    return protocol.batch_size(cfg, size)


class ObjectProgress:
    """The run's progress bar, in objects, with an ETA: it moves within a batch as the batch's work
    advances (the engine in this process reports it), else when a batch's results arrive."""

    def __init__(self, total: int, desc: str, enabled: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(
            total=total,
            desc=desc,
            unit="obj",
            disable=not enabled,
            bar_format="{l_bar}{bar}| {n:.1f}/{total} objects [{elapsed}<{remaining}, {rate_inv_fmt}]",
        )
        self.finished = 0.0  # objects of finished batches
        self.inside = 0.0  # objects' worth of the running batch

    def within_batch(self, batches: list[list[int]]) -> Callable[[int, float], None]:
        def advance(i: int, share: float) -> None:
            now = share * len(batches[i])
            if now > self.inside:
                self.bar.update(now - self.inside)
                self.inside = now

        return advance

    def batch_done(self, objects: int) -> None:
        self.bar.update(objects - self.inside)
        self.finished += objects
        self.inside = 0.0

    @property
    def done(self) -> float:
        """Objects' worth of work done so far."""
        return self.finished + self.inside

    def close(self) -> None:
        self.bar.close()


def prepare_out_folder(out: Path) -> None:
    """Create ``out/results``; one clear error when ``out`` is a file or cannot be written."""
    check_out_folder(out)
    try:
        (out / "results").mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None


def start_or_resume(out: Path, settings: dict, table: ObjectTable, indices: np.ndarray) -> tuple[str, list[int]]:
    """Create ``out`` (or check a resumed one against ``settings``); the settings' fingerprint and
    the table rows of ``indices`` that no finished part of this run holds yet."""
    prepare_out_folder(out)
    check_run_settings(out, settings)
    fingerprint = settings_fingerprint(settings)
    done: set[str] = set()
    for part in result_parts(out, fingerprint):
        done |= set(pq.read_table(part, columns=["object_id"]).column("object_id").to_pylist())
    return fingerprint, [int(i) for i in indices if table.rows[int(i)]["object_id"] not in done]


def select_objects(
    table: ObjectTable, objects: str | Path | None, limit: int | None, seed: int, log: Callable[[str], None]
) -> tuple[np.ndarray, dict | None]:
    """The table rows a run evaluates: those of an ``--objects`` index (if given), then ``limit``
    of them drawn with ``seed``. Also what the index matched, for ``run.json``."""
    indices = np.arange(len(table))
    info = None
    if objects is not None:
        from supnerf_bench.curation.object_index import read_object_index, select_rows

        pairs = read_object_index(objects)
        keep, missing = select_rows(table.rows, pairs)
        info = {
            "file": str(objects),
            "sha256": sha256_file(Path(objects)),
            "entries": len(pairs),
            "found": len(keep),
            "missing": len(missing),
            "missing_examples": [list(p) for p in missing[:20]],
        }
        if missing:
            log(
                f"--objects {objects}: {len(missing)} of {len(pairs)} entries are not in the table, e.g. "
                f"{', '.join('/'.join(p) for p in missing[:3])}"
            )
        if not keep:
            raise ValueError(f"--objects {objects}: none of its {len(pairs)} entries is in the table {table.folder}")
        indices = np.asarray(keep)
    if limit is not None and limit < len(indices):
        indices = np.sort(np.random.default_rng(seed).choice(indices, size=limit, replace=False))
    return indices, info


def save_render(folder: Path, row: dict, iteration: int, rgb: np.ndarray, depth: np.ndarray, grid: int) -> Path:
    """The rendered ROI (RGB and depth, side by side, upsampled) of one object at one iteration, as PNG.

    Encoded in memory and written all or nothing: a failure (a full disk) raises an ``OSError``
    naming the file (``cv2.imwrite`` only returns False, which a run would not notice).
    """
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    img = (np.clip(rgb.reshape(grid, grid, 3), 0, 1) * 255).astype(np.uint8)[:, :, ::-1]
    d = depth.reshape(grid, grid)
    z0, z1 = np.percentile(d, 2), np.percentile(d, 98)
    dv = (np.clip((d - z0) / max(z1 - z0, 1e-6), 0, 1) * 255).astype(np.uint8)
    dv = cv2.applyColorMap(dv, cv2.COLORMAP_VIRIDIS)
    both = cv2.resize(np.concatenate([img, dv], axis=1), (256, 128), interpolation=cv2.INTER_NEAREST)
    safe = row["object_id"].replace("/", "_")
    path = folder / f"{safe}_it{iteration:03d}.png"
    ok, png = cv2.imencode(".png", both)
    if not ok:
        raise OSError(errno.EIO, "the PNG encoder failed", str(path))
    return atomic_write_bytes(path, png.tobytes())


def unmatched_count(out: str | Path) -> int:
    """Objects whose detection init found no match (they started from the random pose)."""
    parts = result_parts(out)
    t = read_result_parts(parts, ["object_id", "init_matched"]).to_pandas()
    return int((~t.groupby("object_id").init_matched.first()).sum())


def summarise(out: str | Path) -> dict[int, dict[str, float]]:
    """The metrics of a run folder at each recorded iteration (see :func:`summarise_results`)."""
    parts = result_parts(out)
    if not parts:
        return {}
    results = read_result_parts(parts).to_pandas()
    cross = Path(out) / "cross_view.parquet"
    return summarise_results(results, pq.read_table(cross).to_pandas() if cross.exists() else None)
