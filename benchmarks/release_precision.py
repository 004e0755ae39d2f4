#!/usr/bin/env python3
"""What the faster precisions cost the release protocol: metric deltas against float32.

    python benchmarks/release_precision.py [--data TABLE] [--objects 4] [--iters 46] [--device cpu]
        [--precisions bfloat16,tf32] [--arch supnerf|autorfmix] [--out JSON]

Runs ``supbench run`` (the release protocol, in-process) on the same objects once per precision:
float32 (the reference, exact) and each of ``--precisions``. The objects are the first
``--objects`` of the embedded synthetic world's nuScenes table (built in a temporary folder when
``--data`` is not given: two scenes, as the tests' world), the checkpoint the release fixture's
``make_state_dict.py --seed 0`` (random weights in the release's exact structure, as
``benchmarks/release_parity.py`` uses). Prints, per recorded iteration, the mean and the largest
absolute difference of PSNR (dB), DE (m, point-weighted per object), RE (degrees) and TE (m) of
each precision against float32, and the seconds per object of each run (this machine's; tf32 needs
``--device cuda``).

Random weights render noise-like images, so the deltas are an upper bound of what a trained
decoder gives only in so far as the loss surface is rougher; the figures say what the rounding of
the precision does to the same optimisation, object by object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from supnerf_bench.run.driver import run_benchmark  # noqa: E402

RELEASE = Path(__file__).resolve().parents[2] / "shared" / "release"
METRICS = (("psnr", "PSNR dB"), ("depth_error", "DE m"), ("rot_error_deg", "RE deg"), ("trans_error_m", "TE m"))
METHOD = {"supnerf": "supnerf", "autorfmix": "autorf"}


def embedded_world(root: Path) -> Path:
    """The tests' tiny nuScenes-synth world (two scenes of three keyframes, seed 0), curated."""
    from supnerf_bench.curation.api import curate
    from supnerf_bench.synth.nuscenes_writer import write_nuscenes
    from supnerf_bench.synth.scales import get_scale

    mini = get_scale("mini")
    scale = dataclasses.replace(
        mini,
        nuscenes_scenes=(mini.nuscenes_scenes[0], mini.nuscenes_scenes[-1]),
        nuscenes_samples_per_scene=3,
        kitti_frames=6,
        waymo_segments=1,
        waymo_frames_per_segment=1,
    )
    write_nuscenes(root / "nuscenes", 0, scale, workers=2, progress=False)
    table = root / "table"
    curate(
        "nuscenes", dataroot=root / "nuscenes", split="all", out=table, workers=1, progress=False, log=lambda _m: None
    )
    return table


def release_checkpoint(arch: str, out: Path) -> Path:
    subprocess.run(
        [sys.executable, str(RELEASE / "make_state_dict.py"), "--arch", arch, "--seed", "0", "--out", str(out)],
        check=True,
        capture_output=True,
    )
    return out


def run_once(arch: str, table: Path, ckpt: Path, out: Path, precision: str, args) -> tuple[list[dict], float]:
    """One run's result rows and its seconds per object."""
    t0 = time.perf_counter()
    run_benchmark(
        METHOD[arch],
        table,
        ckpt,
        out,
        iters=args.iters,
        record=tuple(sorted({0, args.iters // 2, args.iters})),
        limit=args.objects,
        batch_size=args.batch_size,
        device=args.device,
        precision=precision,
        progress=False,
        log=lambda _m: None,
    )
    secs = (time.perf_counter() - t0) / args.objects
    rows = pq.ParquetDataset(str(out / "results")).read().to_pylist()
    return rows, secs


def deltas(ref: list[dict], other: list[dict]) -> dict[int, dict[str, dict[str, float]]]:
    """Per iteration and metric: mean and max |other - float32| over the objects both have."""
    key = lambda r: (r["object_id"], int(r["iteration"]))  # noqa: E731
    base = {key(r): r for r in ref}
    out: dict[int, dict[str, dict[str, float]]] = {}
    for r in other:
        b = base[key(r)]
        for m, _ in METRICS:
            d = float(r[m]) - float(b[m])
            cell = out.setdefault(key(r)[1], {}).setdefault(m, {"diffs": []})
            cell["diffs"].append(d)
    for per in out.values():
        for cell in per.values():
            d = np.asarray(cell.pop("diffs"), dtype=np.float64)
            fin = d[np.isfinite(d)]
            cell["mean"] = float(fin.mean()) if fin.size else float("nan")
            cell["max_abs"] = float(np.abs(fin).max()) if fin.size else float("nan")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arch", default="supnerf", choices=sorted(METHOD))
    ap.add_argument("--data", help="an object table (default: the embedded world, built in a temporary folder)")
    ap.add_argument("--checkpoint", help="a release checkpoint (default: make_state_dict.py --seed 0)")
    ap.add_argument("--objects", type=int, default=4)
    ap.add_argument("--iters", type=int, default=46, help="AdamW steps after FF (46: the paper's 50it for SUP-NeRF)")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--precisions", default="bfloat16", help="comma-separated: bfloat16, tf32 (CUDA)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--out", help="write the deltas as JSON here")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    precisions = [p for p in args.precisions.split(",") if p]
    with tempfile.TemporaryDirectory(prefix="release-precision-") as tmp:
        tmp = Path(tmp)
        table = Path(args.data) if args.data else embedded_world(tmp / "world")
        ckpt = Path(args.checkpoint) if args.checkpoint else release_checkpoint(args.arch, tmp / "models.pth")
        ref, ref_secs = run_once(args.arch, table, ckpt, tmp / "run-float32", "float32", args)
        report = {
            "arch": args.arch,
            "objects": args.objects,
            "iters": args.iters,
            "device": args.device,
            "threads": torch.get_num_threads(),
            "seconds_per_object": {"float32": ref_secs},
            "deltas": {},
        }
        for p in precisions:
            rows, secs = run_once(args.arch, table, ckpt, tmp / f"run-{p}", p, args)
            report["seconds_per_object"][p] = secs
            report["deltas"][p] = deltas(ref, rows)
    where = "the embedded world" if not args.data else str(table)
    print(
        f"# release protocol, {args.arch}, {args.objects} objects of {where}, "
        f"FF + {args.iters} steps, device {args.device}, {report['threads']} torch threads"
    )
    print("# seconds per object: " + ", ".join(f"{k} {v:.1f}" for k, v in report["seconds_per_object"].items()))
    print(
        f"{'precision':<10} {'iteration':>9}  " + "  ".join(f"{label + ' mean / max|d|':>26}" for _, label in METRICS)
    )
    for p, per_iter in report["deltas"].items():
        for it in sorted(per_iter):
            cells = [f"{per_iter[it][m]['mean']:+11.2e} / {per_iter[it][m]['max_abs']:9.2e}   " for m, _ in METRICS]
            print(f"{p:<10} {it:>9}  " + "  ".join(f"{c:>26}" for c in cells))
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
