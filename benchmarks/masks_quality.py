"""Masks quality on the embedded world: mask AP of each masks source, and what each does to curation.

Usage: python benchmarks/masks_quality.py [--world DIR] [--weights models/maskrcnn-demo.pt]
                                          [--split val] [--work DIR] [--json FILE] [--markdown FILE]

1. Runs `supbench masks nuscenes` with the demo detector over the split (all its classes).
2. Scores it and the simulated masks of the world (``masks.jsonl``) with pycocotools'
   ``COCOeval`` (segm) against the exact instance masks (``instance_masks_gt.jsonl``): mask AP,
   AP50 and AP75 for cars.
3. Curates the split from each masks source and compares: rows kept, removals per rule, and
   the overlap of the kept object sets.
Prints the tables, the machine, and the detector's seconds per image; ``--json`` and
``--markdown`` write them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from supnerf_bench.curation.api import curate, ensure_synthetic_world
from supnerf_bench.curation.table import read_object_table
from supnerf_bench.masks import read_masks_table
from supnerf_bench.segmentation.evaluate import mask_ap
from supnerf_bench.segmentation.images import list_images
from supnerf_bench.synth.nuscenes_writer import GT_MASKS_FILE

REPO = Path(__file__).resolve().parents[1]


def _machine() -> str:
    from supnerf_bench.hardware import cpu_model

    return f"{cpu_model()}, {os.cpu_count()} CPUs, torch threads {os.environ.get('OMP_NUM_THREADS', 'default')}"


def _parse_args() -> argparse.Namespace:
    """The command line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default=None, help="synthetic world folder (default: the cache)")
    ap.add_argument("--weights", default=str(REPO / "models" / "maskrcnn-demo.pt"))
    ap.add_argument("--split", default="val")
    ap.add_argument("--work", default="data/masks-quality", help="folder for the masks table and object tables")
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument("--markdown", default=None, help="write the tables here")
    return ap.parse_args()


def run_detector(root: Path, split: str, weights: str, detector_table: Path) -> tuple[float, dict]:
    """``supbench masks nuscenes`` with the detector over the split (all classes): its seconds and manifest."""
    t0 = time.perf_counter()
    cmd = [
        sys.executable,
        "-m",
        "supnerf_bench.cli",
        "masks",
        "nuscenes",
        "--dataroot",
        str(root),
        "--split",
        split,
        "--weights",
        weights,
        "--classes",
        "all",
        "--out",
        str(detector_table),
        "--quiet",
    ]
    subprocess.run(cmd, check=True)
    detector_seconds = time.perf_counter() - t0
    manifest = json.loads(Path(f"{detector_table}.manifest.json").read_text())
    return detector_seconds, manifest


def score_sources(root: Path, keys: set[str], sources: dict[str, Path]) -> dict[str, dict]:
    """Mask AP for cars of each source against the exact instance masks, on the split's images ``keys``."""
    truth = [r for r in read_masks_table(root / GT_MASKS_FILE) if r.image in keys]
    ap_rows = {}
    for name, path in sources.items():
        records = [r for r in read_masks_table(path) if r.image in keys]
        ap_rows[name] = mask_ap(truth, records, keys, label="car")
    return ap_rows


def curate_sources(root: Path, split: str, sources: dict[str, Path], work: Path) -> tuple[dict, dict]:
    """Curate the split from each source: rows, views and removals per rule of each, and the kept sets' overlap."""
    kept: dict[str, set[str]] = {}
    curation = {}
    for name, path in sources.items():
        out = work / f"curated-{'simulated' if name.startswith('simulated') else 'detector'}-{split}"
        m = curate(
            "nuscenes",
            dataroot=root,
            split=split,
            masks=path,
            out=out,
            progress=False,
            log=lambda _m: None,
            overwrite=True,
        )
        curation[name] = {
            "rows": m["counts"]["rows"],
            "views": m["counts"]["views"],
            "removed_by_rule": m["counts"]["removed_by_rule"],
        }
        kept[name] = set(read_object_table(out, columns=["object_id"]).column("object_id").to_pylist())
    a, b = (kept[n] for n in sources)
    overlap = {
        "both": len(a & b),
        "simulated only": len(a - b),
        "detector only": len(b - a),
        "jaccard": round(len(a & b) / max(1, len(a | b)), 3),
    }
    return curation, overlap


def main() -> None:
    args = _parse_args()
    world = Path(args.world) if args.world else ensure_synthetic_world()
    root = world / "nuscenes"
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    detector_table = work / f"demo-detector-{args.split}.parquet"
    detector_seconds, manifest = run_detector(root, args.split, args.weights, detector_table)

    keys = set(list_images("nuscenes", root, args.split).keys)
    sources = {
        "simulated (perturbed true masks)": root / "masks.jsonl",
        "demo detector (maskrcnn_demo)": detector_table,
    }
    ap_rows = score_sources(root, keys, sources)
    curation, overlap = curate_sources(root, args.split, sources, work)

    report = {
        "machine": _machine(),
        "split": args.split,
        "images": len(keys),
        "truth_cars": ap_rows[next(iter(ap_rows))]["truth_instances"],
        "mask_ap_cars": ap_rows,
        "curation": curation,
        "overlap": overlap,
        "detector": {
            "weights": args.weights,
            "seconds": round(detector_seconds, 1),
            "seconds_per_image": manifest["seconds_per_image"],
            "masks": manifest["masks"],
            "masks_per_class": manifest["masks_per_class"],
        },
    }
    md = _markdown(report)
    print(md)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    if args.markdown:
        Path(args.markdown).write_text(md + "\n")


def _markdown(r: dict) -> str:
    lines = [
        f"Mask AP for cars, COCOeval (segm), nuScenes-synth {r['split']} split: {r['images']} images, "
        f"{r['truth_cars']} true car instances (>= 40 visible pixels; COCO's area ranges: small < 32^2, "
        "medium < 96^2 pixels, large above; the curation keeps masks of more than 2500 pixels).",
        "",
        "| masks source | AP | AP50 | AP75 | AP small | AP medium | AP large | car masks |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, m in r["mask_ap_cars"].items():
        lines.append(
            f"| {name} | {m['AP']:.3f} | {m['AP50']:.3f} | {m['AP75']:.3f} | {m['AP_small']:.3f} | "
            f"{m['AP_medium']:.3f} | {m['AP_large']:.3f} | {m['predicted_instances']} |"
        )
    rules = list(next(iter(r["curation"].values()))["removed_by_rule"])
    lines += [
        "",
        "Curation of the split from each source (removals per rule, in the recipe's order):",
        "",
        "| masks source | rows kept | " + " | ".join(rules) + " |",
        "|---|---|" + "---|" * len(rules),
    ]
    for name, c in r["curation"].items():
        lines.append(f"| {name} | {c['rows']} | " + " | ".join(str(c["removed_by_rule"][k]) for k in rules) + " |")
    o = r["overlap"]
    lines += [
        "",
        f"Kept object views in both: {o['both']}; simulated only: {o['simulated only']}; detector only: "
        f"{o['detector only']}; Jaccard {o['jaccard']}.",
        "",
        f"Demo detector: {r['detector']['masks']} masks ({r['detector']['masks_per_class']}), "
        f"{r['detector']['seconds_per_image']} s per image ({r['detector']['seconds']} s with start-up); "
        f"machine: {r['machine']}.",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
