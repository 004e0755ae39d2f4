"""The paper's claims, tested on the embedded synthetic world: one experiment per claim (docs/claims.md).

Usage:
    python benchmarks/claims.py [--world DIR] [--out data/claims] [--claims 1,2,...] [--quick]
    supbench report --claims data/claims --out reports/claims

Curates the world's nuScenes val (and train, for claim 4), KITTI val and Waymo validation splits, runs
every experiment as ordinary ``supbench run`` folders (``OUT/runs/c<k>/<name>``, through
:func:`supnerf_bench.run.driver.run_benchmark`, so they resume) and the two trainings of claim 4
(``supbench train``), and writes ``OUT/claims_manifest.json``: for each run its claim, condition and
folder, and the seconds it took. ``supbench report --claims OUT`` turns that into the Claims page.

Every run uses the fast path (``--sampling box --precision float32 --batch-size 16``), exact for the
demo checkpoints (trained with the box support; docs/speed-and-scale.md), and one thread.
Object counts (the ``N_*`` constants of :mod:`supnerf_bench.claims.plan`) are sized so that all
experiments fit in about an hour of one thread of this 2-core machine; each claim's objects are drawn
once with seed 0 (``--limit N --seed 0``) and shared by all its conditions. Each claim plans its own
runs (``supnerf_bench/claims/claim<k>.py``); this script curates, trains and runs them.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from supnerf_bench.claims.plan import (  # noqa: E402
    DATASETS,
    FAST,
    N_FF,
    N_SWEEP,
    N_TTO,
    PlanContext,
    shared_manifest,
)
from supnerf_bench.claims.registry import BY_ID, plan_runs, priority  # noqa: E402
from supnerf_bench.curation.api import curate, synth_cache_dir  # noqa: E402
from supnerf_bench.run.driver import run_benchmark  # noqa: E402


def curate_tables(world: Path, out: Path, manifest_path: Path) -> dict[str, Path]:
    """The world's splits curated into ``OUT/tables`` (once: a second process waits for the first)."""
    tables = {}
    with shared_manifest(manifest_path):
        for ds, split in (*DATASETS, ("nuscenes", "train")):
            dest = out / "tables" / f"{ds}-{split}"
            if not (dest / "manifest.json").exists():
                curate(ds, dataroot=world / ds, split=split, out=dest, workers=1, progress=False, log=lambda _m: None)
            tables[ds if split != "train" else "nuscenes-train"] = dest
    return tables


def run_one(r: dict, out: Path, manifest_path: Path) -> None:
    """One planned run into ``OUT/runs/c<claim>/<name>``, recorded in the manifest with its seconds."""
    folder = out / "runs" / f"c{r['claim']}" / r["name"]
    t0 = time.perf_counter()
    kw = dict(r["kwargs"])
    run = run_benchmark(
        kw.pop("method"),
        kw.pop("data"),
        kw.pop("checkpoint"),
        folder,
        seed=0,
        progress=False,
        log=lambda _m: None,
        **FAST,
        **kw,
    )
    seconds = time.perf_counter() - t0
    with shared_manifest(manifest_path) as manifest:
        manifest["runs"][f"c{r['claim']}/{r['name']}"] = {
            "claim": r["claim"],
            "name": r["name"],
            "condition": r["condition"],
            "folder": str(folder),
            "seconds": seconds,
            "objects": run["summary"].get(0, {}).get("objects"),
        }
    print(f"c{r['claim']} {r['name']}: {seconds:.0f} s", flush=True)


def record_setup(manifest_path: Path, world: Path, tables: dict[str, Path]) -> set[str]:
    """The setup of every run in the manifest; returns the runs already finished."""
    with shared_manifest(manifest_path) as manifest:
        manifest.update(
            {
                "world": str(world),
                "objects": {"sweep": N_SWEEP, "ff": N_FF, "tto": N_TTO},
                "fast_path": FAST,
                "threads": 1,
                "tables": {k: str(v) for k, v in tables.items()},
                "machine": f"{os.cpu_count()} CPUs",
            }
        )
        return {k for k, v in manifest["runs"].items() if (Path(v["folder"]) / "run.json").exists()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default=str(synth_cache_dir(0, "mini")), help="the mini synthetic world")
    ap.add_argument("--out", default="data/claims")
    ap.add_argument("--claims", default="1,2,3,4,5,6,7,8", help="subset to run (runs resume)")
    ap.add_argument("--dry-run", action="store_true", help="print the plan only")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    world, out = Path(args.world), Path(args.out)
    manifest_path = out / "claims_manifest.json"
    ctx = PlanContext(curate_tables(world, out, manifest_path), out / "train", world)
    chosen = set(args.claims.split(","))
    runs = sorted((r for r in plan_runs(ctx) if r["claim"] in chosen), key=priority)
    if args.dry_run:
        for r in runs:
            print(r["claim"], r["name"], r["condition"])
        print(len(runs), "runs")
        return
    for claim_id in sorted(chosen & set(BY_ID), key=int):
        BY_ID[claim_id].prepare(ctx, manifest_path)  # claim 4: its two trainings
    finished = record_setup(manifest_path, world, ctx.tables)
    for r in runs:
        if f"c{r['claim']}/{r['name']}" not in finished:
            run_one(r, out, manifest_path)
    print(f"done: {len(runs)} runs -> {manifest_path}")


if __name__ == "__main__":
    main()
