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
Object counts (the ``N_*`` constants) are sized so that all experiments fit in about an hour of one
thread of this 2-core machine; each claim's objects are drawn once with seed 0 (``--limit N --seed 0``)
and shared by all its conditions.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from supnerf_bench.curation.api import curate, synth_cache_dir  # noqa: E402
from supnerf_bench.fileio import atomic_write_json  # noqa: E402
from supnerf_bench.models.methods import CARD_DIR  # noqa: E402
from supnerf_bench.run.config import TestTimeVariants  # noqa: E402
from supnerf_bench.run.driver import run_benchmark  # noqa: E402

FAST = {"sampling": "box", "precision": "float32", "batch_size": 16}
ITERS, RECORD = 50, (0, 10, 20, 50)
N_SWEEP = 8  # claims 1-2: objects of the pose-perturbation sweeps (autorf, FF + 50 iterations each)
N_FF = 40  # claims 3, 6, 7: objects of feed-forward-only runs (cheap)
N_TTO = 8  # claims 4-7: objects of FF + 50-iteration runs per dataset
ANGLES = (0, 5, 10, 15, 20, 25, 30, 45, 60, 90)  # about the vertical axis, O2C (claim 1)
RANDOM_AXIS_ANGLES = (10, 20, 30, 45, 90)  # about random axes, O2C (a subset: compute)
C2O_ANGLES = (5, 10, 20, 30, 45)  # claim 2, vertical axis; plus 20 degrees about random axes
DEPTH_RATIOS = (0.7, 1.3)
FOCAL_SCALES = (0.5, 0.71, 1.0, 1.41, 2.0)  # plus the KITTI-synth and Waymo-synth focal ratios, measured
TRAIN_CARD = ROOT / "benchmarks" / "claims-supnerf-short.yaml"
DATASETS = (("nuscenes", "val"), ("kitti", "val"), ("waymo", "validation"))


def ckpt(method: str) -> Path:
    return CARD_DIR / f"{'autorf' if method.startswith('autorf') else method}-demo.pt"


def median_focal(table: Path) -> float:
    from supnerf_bench.curation.table import read_object_table

    return float(np.median([k[0] for k in read_object_table(table, columns=["K"]).column("K").to_pylist()]))


def plan(tables: dict[str, Path], train_dir: Path, world: Path) -> list[dict]:
    """Every run of every claim: ``{claim, name, condition, kwargs}`` (kwargs of ``run_benchmark``)."""
    nus = tables["nuscenes"]
    runs: list[dict] = []

    def add(claim: str, name: str, condition: dict, **kw) -> None:
        runs.append({"claim": claim, "name": name, "condition": condition, "kwargs": kw})

    sweep = {
        "method": "autorf",
        "data": nus,
        "checkpoint": ckpt("autorf"),
        "iters": ITERS,
        "record": RECORD,
        "init": "gt",
        "limit": N_SWEEP,
    }
    for frame, claim in (("o2c", "1"), ("c2o", "2")):
        grid = (
            {"vertical": ANGLES, "random": RANDOM_AXIS_ANGLES}
            if frame == "o2c"
            else {"vertical": C2O_ANGLES, "random": (20,)}
        )
        for axis, angles in grid.items():
            for a in angles:
                add(
                    claim,
                    f"{frame}-rot-{axis}-{a}",
                    {"frame": frame, "perturbation": "rotation", "axis": axis, "deg": a},
                    **sweep,
                    variants=TestTimeVariants(
                        init_rotation_deg=float(a), init_axis=None if a == 0 else axis, pose_frame=frame
                    ),
                )
        translations = ("absolute", "relative") if frame == "o2c" else ("absolute",)
        for tr in translations:
            for r in DEPTH_RATIOS if frame == "o2c" else (1.3,):
                add(
                    claim,
                    f"{frame}-depth-{tr}-{r}",
                    {"frame": frame, "perturbation": "depth", "ratio": r, "translation": tr},
                    **sweep,
                    variants=TestTimeVariants(init_depth_ratio=r, pose_frame=frame, pose_translation=tr),
                )
    # Claim 3: the same objects under other focal lengths, refiner as trained and fed pixel corners.
    f_nus = median_focal(nus)
    scales = sorted(
        {
            *FOCAL_SCALES,
            round(median_focal(tables["kitti"]) / f_nus, 3),
            round(median_focal(tables["waymo"]) / f_nus, 3),
        }
    )
    for a in scales:
        for code in ("roi", "pixels"):
            add(
                "3",
                f"focal-{a}-{code}",
                {"scale": a, "box_code": code, "camera": camera_name(a, tables, f_nus)},
                method="supnerf",
                data=nus,
                checkpoint=ckpt("supnerf"),
                iters=0,
                record=(0,),
                limit=N_FF,
                variants=TestTimeVariants(intrinsics_scale=a, box_code=code),
            )
    # Claim 4: the short trainings with and without the shortcut.
    for variant in ("sc", "nosc"):
        c = train_dir / f"supnerf-{variant}"
        add(
            "4",
            f"{variant}-ff",
            {"model": variant, "stage": "ff"},
            method="supnerf",
            data=nus,
            checkpoint=c,
            iters=0,
            record=(0,),
            limit=N_FF,
        )
        add(
            "4",
            f"{variant}-tto",
            {"model": variant, "stage": "tto"},
            method="supnerf",
            data=nus,
            checkpoint=c,
            iters=ITERS,
            record=RECORD,
            limit=N_TTO,
        )
    # Claims 5 and 6: SUP-NeRF with and without --freeze-pose, AutoRF from random starts, per dataset.
    for ds, _split in DATASETS:
        base = {"data": tables[ds], "iters": ITERS, "record": RECORD, "limit": N_TTO}
        add(
            "5",
            f"{ds}-supnerf",
            {"dataset": ds, "freeze_pose": False},
            method="supnerf",
            checkpoint=ckpt("supnerf"),
            **base,
        )
        add(
            "5",
            f"{ds}-supnerf-pf",
            {"dataset": ds, "freeze_pose": True},
            method="supnerf",
            checkpoint=ckpt("supnerf"),
            freeze_pose=True,
            **base,
        )
        add(
            "6", f"{ds}-autorf", {"dataset": ds, "method": "autorf"}, method="autorf", checkpoint=ckpt("autorf"), **base
        )
        add(
            "6",
            f"{ds}-supnerf-ff",
            {"dataset": ds, "method": "supnerf", "stage": "ff"},
            method="supnerf",
            checkpoint=ckpt("supnerf"),
            data=tables[ds],
            iters=0,
            record=(0,),
            limit=N_FF,
        )
    # Claim 8, the headline: SUP-NeRF FF against AutoRF started from the FCOS3D detections, same objects.
    headline = {"data": nus, "iters": 0, "record": (0,), "limit": N_FF}
    add(
        "8",
        "nuscenes-supnerf-ff",
        {"method": "supnerf", "stage": "ff"},
        method="supnerf",
        checkpoint=ckpt("supnerf"),
        **headline,
    )
    add(
        "8",
        "nuscenes-autorf-fcos-ff",
        {"method": "autorf-fcos", "stage": "ff"},
        method="autorf-fcos",
        checkpoint=ckpt("autorf"),
        detections=world / "nuscenes" / "detections" / "fcos3d_simulated.json",
        **headline,
    )
    # Claim 7: the release's departures, one at a time, against the toolkit's defaults.
    ff = {"method": "supnerf", "data": nus, "checkpoint": ckpt("supnerf"), "iters": 0, "record": (0,), "limit": N_FF}
    add("7", "baseline-ff", {"departure": "none"}, **ff)
    add("7", "bn-per-image-ff", {"departure": "encoder_bn"}, **ff, variants=TestTimeVariants(encoder_bn="per-image"))
    add(
        "7",
        "additive-ff",
        {"departure": "rotation_update"},
        **ff,
        variants=TestTimeVariants(refiner_rotation_update="additive"),
    )
    add("7", "ray-depth-ff", {"departure": "depth_metric"}, **ff, variants=TestTimeVariants(depth_metric="ray"))
    add(
        "7",
        "ray-depth-tto",
        {"departure": "depth_metric", "stage": "tto"},
        method="supnerf",
        data=nus,
        checkpoint=ckpt("supnerf"),
        iters=ITERS,
        record=RECORD,
        limit=N_TTO,
        variants=TestTimeVariants(depth_metric="ray"),
    )
    return runs


def training_seconds(folder: Path) -> float | None:
    """Wall-clock seconds of a finished training, from the last line of its ``metrics.jsonl``."""
    path = folder / "metrics.jsonl"
    if not path.is_file():
        return None
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    return float(json.loads(lines[-1]).get("seconds", "nan")) if lines else None


@contextlib.contextmanager
def shared_manifest(path: Path):
    """The claims manifest, read and rewritten under an exclusive lock: two ``claims.py`` processes with
    disjoint ``--claims`` may share one OUT (one per core), and neither loses the other's entries."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(".claims_manifest.lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        manifest = json.loads(path.read_text()) if path.exists() else {"runs": {}, "trainings": {}}
        yield manifest
        atomic_write_json(path, manifest, indent=2)


def priority(run: dict) -> int:
    """Run order: one experiment of every claim first, the extensions of the sweeps last (a stopped run
    leaves every claim with data; finished runs are skipped on the next start)."""
    cond = run["condition"]
    if run["claim"] == "1":
        return 3 if cond.get("axis") == "random" else 0
    return {"2": 2, "4": 4, "8": 0}.get(run["claim"], 1)


def camera_name(a: float, tables: dict[str, Path], f_nus: float) -> str:
    for ds in ("kitti", "waymo"):
        if abs(a - round(median_focal(tables[ds]) / f_nus, 3)) < 1e-9:
            return f"{ds} focal"
    return "nuscenes" if a == 1.0 else f"x{a}"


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
    tables = {}
    with shared_manifest(manifest_path):  # a second process waits for the first one's curation
        for ds, split in (*DATASETS, ("nuscenes", "train")):
            dest = out / "tables" / f"{ds}-{split}"
            if not (dest / "manifest.json").exists():
                curate(ds, dataroot=world / ds, split=split, out=dest, workers=1, progress=False, log=lambda _m: None)
            tables[ds if split != "train" else "nuscenes-train"] = dest
    train_dir = out / "train"
    chosen = set(args.claims.split(","))
    runs = sorted((r for r in plan(tables, train_dir, world) if r["claim"] in chosen), key=priority)
    if args.dry_run:
        for r in runs:
            print(r["claim"], r["name"], r["condition"])
        print(len(runs), "runs")
        return
    if "4" in chosen:
        from supnerf_bench.models.methods import get_method
        from supnerf_bench.models.train import train

        for variant in ("sc", "nosc"):
            cfg = get_method("supnerf", preset="demo", config_path=TRAIN_CARD)
            cfg.encoder.shortcut = variant == "sc"
            t0 = time.perf_counter()
            summary = train(
                cfg, tables["nuscenes-train"], train_dir / f"supnerf-{variant}", progress=False, log=lambda _m: None
            )
            with shared_manifest(manifest_path) as manifest:
                prior = manifest["trainings"].get(variant, {})
                manifest["trainings"][variant] = {
                    "folder": str(train_dir / f"supnerf-{variant}"),
                    "steps": summary["steps"],
                    "shortcut": variant == "sc",
                    "data": str(tables["nuscenes-train"]),
                    "card": str(TRAIN_CARD.relative_to(ROOT)),
                    # A resumed (already finished) training reports ~0 s: keep the first measurement.
                    "seconds": (prior.get("seconds") or training_seconds(train_dir / f"supnerf-{variant}"))
                    if summary["resumed_from"] == summary["steps"]
                    else summary["seconds"],
                    "parameters": summary["parameters"],
                }
            print(f"train {variant}: {manifest['trainings'][variant]['seconds']} s", flush=True)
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
        finished = {k for k, v in manifest["runs"].items() if (Path(v["folder"]) / "run.json").exists()}
    for r in runs:
        folder = out / "runs" / f"c{r['claim']}" / r["name"]
        if f"c{r['claim']}/{r['name']}" in finished:
            continue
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
    print(f"done: {len(runs)} runs -> {manifest_path}")


if __name__ == "__main__":
    main()
