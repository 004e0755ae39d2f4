"""Run a builder over its work units into a sharded, resumable Parquet dataset with a manifest.

Each unit (a scene, sequence or segment) becomes one shard. A shard is written
to a temporary name and renamed when complete, its statistics beside it, so a
rerun after a kill skips finished shards and the result equals an
uninterrupted run.

Only work made from the same inputs is resumed. ``_inputs.json`` records what
decides the table (dataset, dataroot identity, version, split, masks checksum,
recipe, box choice, limit and seed, toolkit version) before the first shard is
written, and every shard's statistics carry its fingerprint and checksum. A rerun
with other inputs into the same folder is refused, naming what changed, unless
``overwrite`` asks to rebuild it from scratch; the two are never mixed.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from supnerf_bench import __version__
from supnerf_bench.curation.recipe import RULE_ORDER, Recipe
from supnerf_bench.curation.schema import rows_to_table
from supnerf_bench.curation.views import CurationError
from supnerf_bench.fileio import atomic_write_text, sha256_file
from supnerf_bench.parallel import map_in_order

SHARD_DIR = "data"
STATS_DIR = "_stats"
INPUTS = "_inputs.json"
MANIFEST = "manifest.json"


@dataclass
class CurationJob:
    """Everything a worker needs to curate one unit (picklable)."""

    dataset: str
    unit: str
    shard: str
    process: Callable[[str], dict]


def shard_name(index: int, unit: str) -> str:
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", unit)
    return f"part-{index:05d}-{safe}.parquet"


def _run_job(args: tuple[Callable[[str], dict], str, str, str, str]) -> dict:
    process, unit, out_dir, shard, fingerprint = args
    out = Path(out_dir)
    result = process(unit)
    rows = sorted(result["rows"], key=lambda r: r["object_id"])
    table = rows_to_table(rows)
    tmp = out / SHARD_DIR / f".{shard}.tmp"
    pq.write_table(table, tmp, compression="zstd")
    stats = {"unit": unit, "rows": len(rows), "views": result["views"], "removed": result["removed"],
             "skipped": result["skipped"], "skipped_views": result.get("skipped_views", 0), "object_ids": [r["object_id"] for r in rows],
             "inputs_sha256": fingerprint, "sha256": sha256_file(tmp), "bytes": tmp.stat().st_size}
    atomic_write_text(out / STATS_DIR / f"{shard}.json", json.dumps(stats, sort_keys=True))
    # The shard's final name appears last: its presence means the shard is complete.
    os.replace(tmp, out / SHARD_DIR / shard)
    return stats


def inputs_fingerprint(inputs: dict) -> str:
    """SHA-256 of the canonical JSON of ``inputs``."""
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()


def _describe_change(old: dict, new: dict) -> str:
    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))

    def short(v: object) -> str:
        text = json.dumps(v, sort_keys=True)
        return text if len(text) <= 60 else text[:57] + "..."

    return "; ".join(f"{k} was {short(old.get(k))}, now {short(new.get(k))}" for k in keys)


def prepare_output(out: Path, inputs: dict, overwrite: bool = False) -> None:
    """Make ``out`` ready for a table of ``inputs``: new, resumable (same inputs) or rebuilt.

    Raises :class:`CurationError` when ``out`` is a file, cannot be written, or holds a table
    of other inputs (unless ``overwrite``, which removes the toolkit's files there first).
    """
    if out.exists() and not out.is_dir():
        raise CurationError(str(out), "--out", "is a file, not a folder")
    ours = [out / MANIFEST, out / INPUTS, out / SHARD_DIR, out / STATS_DIR]
    if any(p.exists() for p in ours):
        old = None
        try:
            old = json.loads((out / INPUTS).read_text())
        except (OSError, json.JSONDecodeError):
            pass
        if old != inputs:
            if not overwrite:
                why = (_describe_change(old, inputs) if isinstance(old, dict)
                       else f"it has no readable {INPUTS}, so its inputs are unknown")
                raise CurationError(str(out), "--out", f"holds a table made from other inputs ({why}): "
                                    "pass --overwrite to rebuild it, or choose another --out")
            for p in ours:
                if p.is_dir():
                    shutil.rmtree(p)
                elif p.exists():
                    p.unlink()
    try:
        (out / SHARD_DIR).mkdir(parents=True, exist_ok=True)
        (out / STATS_DIR).mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / INPUTS, json.dumps(inputs, indent=2, sort_keys=True))
    except OSError as exc:
        raise CurationError(str(out), "--out", f"cannot write there ({exc.strerror or exc})") from None


def _finished(out: Path, shard: str, fingerprint: str) -> bool:
    """Whether ``shard`` was completed from the same inputs and is unchanged since."""
    stats_path, path = out / STATS_DIR / f"{shard}.json", out / SHARD_DIR / shard
    if not (path.is_file() and stats_path.is_file()):
        return False
    try:
        stats = json.loads(stats_path.read_text())
    except json.JSONDecodeError:
        return False
    return (stats.get("inputs_sha256") == fingerprint and stats.get("bytes") == path.stat().st_size
            and stats.get("sha256") == sha256_file(path))


def run_units(
    dataset: str,
    units: list[str],
    process: Callable[[str], dict],
    out_dir: str | Path,
    recipe: Recipe,
    source: dict,
    inputs: dict | None = None,
    workers: int = 1,
    engine: str = "local",
    limit: int | None = None,
    seed: int = 0,
    progress: bool = True,
    overwrite: bool = False,
) -> dict:
    """Curate ``units`` with ``process`` (a picklable callable unit -> result) into ``out_dir``.

    ``inputs`` is everything that decides the table (see :func:`prepare_output`); by default
    the dataset, source, recipe, limit, seed and toolkit version. Returns the manifest (also
    written to ``out_dir/manifest.json``).
    """
    out = Path(out_dir)
    t0 = time.perf_counter()
    if inputs is None:
        inputs = {"dataset": dataset, "source": source, "recipe": recipe.to_dict()}
    inputs = {**inputs, "limit": limit, "seed": seed, "toolkit_version": __version__}
    fingerprint = inputs_fingerprint(inputs)
    prepare_output(out, inputs, overwrite)
    shards = [shard_name(i, u) for i, u in enumerate(units)]
    # Leftovers of a killed run, and shards no unit of these inputs names, are removed so
    # that nothing but this table's shards sits under data/.
    listed = set(shards)
    for p in (out / SHARD_DIR).iterdir():
        if p.name not in listed:
            p.unlink() if p.is_file() else shutil.rmtree(p)
    todo = [(process, u, str(out), s, fingerprint) for u, s in zip(units, shards)
            if not _finished(out, s, fingerprint)]
    resumed = len(units) - len(todo)
    if engine == "ray":
        from supnerf_bench.curation.ray_engine import run_on_ray

        list(run_on_ray(_run_job, todo, num_cpus=workers))
    else:
        for _ in map_in_order(_run_job, todo, workers=workers, desc=f"curate {dataset}", progress=progress):
            pass
    stats = [json.loads((out / STATS_DIR / f"{s}.json").read_text()) for s in shards]
    if limit is not None:
        _apply_limit(out, shards, stats, limit, seed)
    removed = {rule: sum(s["removed"].get(rule, 0) for s in stats) for rule in RULE_ORDER}
    shard_info = [{"file": f"{SHARD_DIR}/{s}", "unit": st["unit"], "rows": st["rows"],
                   "sha256": st["sha256"], "bytes": st["bytes"]} for s, st in zip(shards, stats)]
    skipped = [x for s in stats for x in s["skipped"]]
    manifest = {
        "dataset": dataset,
        "toolkit_version": __version__,
        "source": source,
        "recipe": recipe.to_dict(),
        "limit": limit,
        "seed": seed,
        "inputs_sha256": fingerprint,
        "counts": {
            "views": sum(s["views"] for s in stats),
            "rows": sum(s["rows"] for s in stats),
            "removed_by_rule": removed,
            "skipped_records": len(skipped),
            "skipped_views": sum(s.get("skipped_views", 0) for s in stats),
            "removed_by_limit": sum(s.get("removed_by_limit", 0) for s in stats),
        },
        "skipped": skipped,
        "shards": shard_info,
    }
    atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True))
    manifest["_seconds"] = time.perf_counter() - t0
    manifest["_resumed_shards"] = resumed
    return manifest


def _apply_limit(out: Path, shards: list[str], stats: list[dict], limit: int, seed: int) -> None:
    """Keep ``limit`` objects drawn with ``seed`` from all kept rows (the paper's 5000-object sample)."""
    all_ids = sorted(i for s in stats for i in s["object_ids"])
    if limit >= len(all_ids):
        return
    keep = set(np.random.default_rng(seed).choice(all_ids, size=limit, replace=False).tolist())
    for shard, st in zip(shards, stats):
        path = out / SHARD_DIR / shard
        table = pq.read_table(path)
        mask = [i in keep for i in table.column("object_id").to_pylist()]
        kept = table.filter(pa.array(mask, type=pa.bool_()))
        if kept.num_rows != table.num_rows:
            tmp = out / SHARD_DIR / f".{shard}.tmp"
            pq.write_table(kept, tmp, compression="zstd")
            os.replace(tmp, path)
        st["sha256"], st["bytes"] = sha256_file(path), path.stat().st_size
        st["removed_by_limit"] = st.get("removed_by_limit", 0) + table.num_rows - kept.num_rows
        st["rows"] = kept.num_rows
        st["object_ids"] = [i for i in st["object_ids"] if i in keep]
        atomic_write_text(out / STATS_DIR / f"{shard}.json", json.dumps(st, sort_keys=True))
