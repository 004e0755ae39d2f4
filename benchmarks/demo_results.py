"""Run the demo checkpoints through the benchmark protocol and print the tables of the closing note.

Usage: python benchmarks/demo_results.py --world DIR --out DIR [--limit-nuscenes 40] [--limit-cross 30]
       [--sampling sphere|box] [--precision float32|bfloat16]

DIR holds the mini synthetic world (``supbench synth --out DIR``). Curates nuScenes val, KITTI
val and Waymo validation, then runs FF + 50 iterations of every method on each (autorf-fcos from
each dataset's simulated detections; all models trained on nuScenes-synth only, so KITTI and
Waymo are the cross-dataset test). Prints FF|20it|50it per metric.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from supnerf_bench.curation.api import curate
from supnerf_bench.models.methods import CARD_DIR
from supnerf_bench.run.driver import run_benchmark


def cell(summary: dict, key: str, fmt: str = "{:.2f}") -> str:
    vals = [summary.get(k, {}).get(key) for k in (0, 20, 50)]
    return "|".join("-" if v is None else fmt.format(v) for v in vals)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--world", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--limit-nuscenes", type=int, default=40)
    ap.add_argument("--limit-cross", type=int, default=30)
    ap.add_argument("--batch-size", type=int, default=10)
    ap.add_argument("--sampling", default=None, help="sphere (the paper's protocol, the checkpoints' default), box")
    ap.add_argument("--precision", default=None, help="float32 or bfloat16 (decoder weights at test time)")
    ap.add_argument("--datasets", default="nuscenes,kitti,waymo", help="subset to run (runs resume)")
    ap.add_argument("--methods", default="autorf,autorf-fcos,supnerf", help="subset to run (runs resume)")
    args = ap.parse_args()
    chosen = args.datasets.split(",")
    world, out = Path(args.world), Path(args.out)
    tables = {}
    for ds, split in (("nuscenes", "val"), ("kitti", "val"), ("waymo", "validation")):
        if ds not in chosen:
            continue
        m = curate(
            ds,
            dataroot=world / ds,
            split=split,
            out=out / "tables" / f"{ds}-{split}",
            progress=False,
            log=lambda _m: None,
        )
        tables[ds] = m["_out"]
    runs = [(ds, m) for ds in chosen for m in args.methods.split(",")]
    results = {}
    for ds, method in runs:
        ckpt = CARD_DIR / f"{'autorf' if method.startswith('autorf') else method}-demo.pt"
        limit = args.limit_nuscenes if ds == "nuscenes" else args.limit_cross
        dets = world / ds / "detections" / "fcos3d_simulated.json" if method == "autorf-fcos" else None
        run = run_benchmark(
            method,
            tables[ds],
            ckpt,
            out / "runs" / f"{ds}-{method}",
            iters=50,
            record=(0, 20, 50),
            detections=dets,
            limit=limit,
            seed=0,
            batch_size=args.batch_size,
            progress=False,
            log=print,
            sampling=args.sampling,
            precision=args.precision,
        )
        results[(ds, method)] = run["summary"]
        print(ds, method, json.dumps(run["summary"].get(0, {})))
    for ds in chosen:
        print(f"\n{ds} (FF|20it|50it)\n| method | PSNR | DE (m) | RE (deg) | TE (m) | PSNR-C | DE-C | s/object |")
        print("|---|---|---|---|---|---|---|---|")
        for (d, method), s in results.items():
            if d != ds:
                continue
            print(
                f"| {method} | {cell(s, 'psnr', '{:.1f}')} | {cell(s, 'depth_error')} | "
                f"{cell(s, 'rot_error_deg', '{:.1f}')} | {cell(s, 'trans_error_m')} | {cell(s, 'psnr_c', '{:.1f}')} | "
                f"{cell(s, 'depth_error_c')} | {cell(s, 'seconds', '{:.2f}')} |"
            )


if __name__ == "__main__":
    main()
