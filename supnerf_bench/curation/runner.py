"""Run a builder over its work units into a sharded, resumable Parquet dataset with a manifest.

Each unit (a scene, sequence or segment) becomes one shard. A shard is written
to a temporary name and renamed when complete, its statistics beside it, so a
rerun after a kill skips finished shards and the result equals an
uninterrupted run.
"""

from __future__ import annotations

import json
import os
import re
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
from supnerf_bench.fileio import atomic_write_text, sha256_file
from supnerf_bench.parallel import map_in_order

SHARD_DIR = "data"
STATS_DIR = "_stats"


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


def _run_job(args: tuple[Callable[[str], dict], str, str, str]) -> dict:
    process, unit, out_dir, shard = args
    out = Path(out_dir)
    result = process(unit)
    rows = sorted(result["rows"], key=lambda r: r["object_id"])
    table = rows_to_table(rows)
    tmp = out / SHARD_DIR / f".{shard}.tmp"
    pq.write_table(table, tmp, compression="zstd")
    stats = {"unit": unit, "rows": len(rows), "views": result["views"], "removed": result["removed"],
             "skipped": result["skipped"], "object_ids": [r["object_id"] for r in rows]}
    atomic_write_text(out / STATS_DIR / f"{shard}.json", json.dumps(stats, sort_keys=True))
    # The shard's final name appears last: its presence means the shard is complete.
    os.replace(tmp, out / SHARD_DIR / shard)
    return stats


def run_units(
    dataset: str,
    units: list[str],
    process: Callable[[str], dict],
    out_dir: str | Path,
    recipe: Recipe,
    source: dict,
    workers: int = 1,
    engine: str = "local",
    limit: int | None = None,
    seed: int = 0,
    progress: bool = True,
) -> dict:
    """Curate ``units`` with ``process`` (a picklable callable unit -> result) into ``out_dir``.

    Returns the manifest (also written to ``out_dir/manifest.json``).
    """
    out = Path(out_dir)
    (out / SHARD_DIR).mkdir(parents=True, exist_ok=True)
    (out / STATS_DIR).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    shards = [shard_name(i, u) for i, u in enumerate(units)]
    todo = [(process, u, str(out), s) for u, s in zip(units, shards)
            if not ((out / SHARD_DIR / s).exists() and (out / STATS_DIR / f"{s}.json").exists())]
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
                   "sha256": sha256_file(out / SHARD_DIR / s)} for s, st in zip(shards, stats)]
    manifest = {
        "dataset": dataset,
        "toolkit_version": __version__,
        "source": source,
        "recipe": recipe.to_dict(),
        "limit": limit,
        "seed": seed,
        "counts": {
            "views": sum(s["views"] for s in stats),
            "rows": sum(s["rows"] for s in stats),
            "removed_by_rule": removed,
            "skipped_records": sum(len(s["skipped"]) for s in stats),
            "removed_by_limit": sum(s.get("removed_by_limit", 0) for s in stats),
        },
        "skipped": [x for s in stats for x in s["skipped"]],
        "shards": shard_info,
    }
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=2, sort_keys=True))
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
        st["removed_by_limit"] = st.get("removed_by_limit", 0) + table.num_rows - kept.num_rows
        st["rows"] = kept.num_rows
        st["object_ids"] = [i for i in st["object_ids"] if i in keep]
        atomic_write_text(out / STATS_DIR / f"{shard}.json", json.dumps(st, sort_keys=True))
