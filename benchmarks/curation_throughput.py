"""Curation throughput on the embedded nuScenes-synth mini set, for 1 and 2 workers.

Usage: python benchmarks/curation_throughput.py [--world DIR] [--split val] [--repeat 1]

Generates the mini world into DIR (default: the toolkit's cache) if it is not there,
then curates the split into fresh temporary folders and prints views/s, rows/s and
the speed-up of 2 workers over 1, measured in this one process run.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

from supnerf_bench.curation.api import curate, ensure_synthetic_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default=None, help="synthetic world folder (default: the cache)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    world = Path(args.world) if args.world else ensure_synthetic_world()
    root = world / "nuscenes"
    from supnerf_bench.hardware import cpu_description

    print(f"machine: {cpu_description()}, Python {platform.python_version()}")
    results = {}
    for workers in (1, 2):
        best = None
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                m = curate(
                    "nuscenes",
                    dataroot=root,
                    split=args.split,
                    out=Path(tmp) / "t",
                    workers=workers,
                    progress=False,
                    log=lambda _m: None,
                )
                dt = time.perf_counter() - t0
            best = dt if best is None else min(best, dt)
        c = m["counts"]
        results[workers] = best
        print(
            f"workers={workers}: {c['views']} views, {c['rows']} rows in {best:.2f} s -> "
            f"{c['views'] / best:.0f} views/s, {c['rows'] / best:.1f} rows/s"
        )
    print(f"speed-up 2 workers / 1 worker: {results[1] / results[2]:.2f}x")


if __name__ == "__main__":
    main()
