#!/usr/bin/env python3
"""Objects per hour of the release protocol on this CPU: one process (torch's default threads)
against ``--workers N`` processes of one thread each, on the same objects, back to back.

    python benchmarks/release_workers.py [--objects 4] [--iters 10] [--workers 2] [--arch supnerf]

The checkpoint is the release layout with random weights (``../shared/release/make_state_dict.py
--seed 0``, as ``release_parity.py`` uses): speed does not depend on the weights. The objects
come from the embedded synthetic world (nuScenes-synth mini, seed 0). Prints seconds, objects per
hour and the ratio; also checks that both runs wrote the same rows (``seconds`` aside). The
machine is shared: report its load beside the figures.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=4)
    ap.add_argument("--iters", type=int, default=10, help="AdamW steps after FF (the paper: 46 for SUP-NeRF)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--arch", choices=("supnerf", "autorfmix"), default="supnerf")
    args = ap.parse_args()
    make = ROOT.parent / "shared" / "release" / "make_state_dict.py"
    if not make.is_file():
        print(f"{make}: not found (the release's key list is needed for a checkpoint file)", file=sys.stderr)
        return 2
    import pyarrow.parquet as pq
    import torch

    from supnerf_bench.curation.api import curate
    from supnerf_bench.run.driver import run_benchmark
    from supnerf_bench.synth.cache import ensure_synthetic_world

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ckpt = tmp / f"{args.arch}.pth"
        subprocess.run([sys.executable, str(make), "--arch", args.arch, "--seed", "0", "--out", str(ckpt)], check=True)
        world = ensure_synthetic_world(log=lambda _m: None)
        table = tmp / "table"
        curate("nuscenes", dataroot=world / "nuscenes", split="val", out=table, progress=False, log=lambda _m: None)
        method = "supnerf" if args.arch == "supnerf" else "autorf"
        common = dict(iters=args.iters, record=(0, args.iters), limit=args.objects, progress=False, log=lambda _m: None)
        seconds = {}
        for label, workers, batch in (("one process", 1, 1), (f"{args.workers} workers", args.workers, 1)):
            t0 = time.perf_counter()
            run_benchmark(method, table, ckpt, tmp / label, workers=workers, batch_size=batch, **common)
            seconds[label] = time.perf_counter() - t0

        def rows(label: str) -> list[dict]:
            parts = sorted((tmp / label / "results").glob("part-*.parquet"))
            out = [r for p in parts for r in pq.read_table(p).to_pylist()]
            for r in out:
                r.pop("seconds")
            return sorted(out, key=lambda r: (r["object_id"], r["iteration"]))

        labels = list(seconds)
        same = rows(labels[0]) == rows(labels[1])
    print(
        f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; torch {torch.__version__}, "
        f"{torch.get_num_threads()} default threads; {args.arch}, FF + {args.iters} steps, {args.objects} objects"
    )
    for label, s in seconds.items():
        print(f"{label:>12}: {s:8.1f} s  {s / args.objects:7.1f} s/object  {3600 * args.objects / s:7.1f} objects/hour")
    print(f"ratio (objects per hour, {labels[1]} / {labels[0]}): {seconds[labels[0]] / seconds[labels[1]]:.2f}x")
    print(f"same rows: {same} (bit for bit only where both use one thread; see docs/speed-and-scale.md)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
