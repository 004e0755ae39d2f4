"""Feed-forward pose of checkpoints on every view of object tables, against the random initial pose.

Usage:
    python benchmarks/ff_pose.py --checkpoint models/supnerf-demo.pt --data data/demo/curated/nuscenes-val
    python benchmarks/ff_pose.py --checkpoint A.pt B.pt --data nuscenes=TABLE kitti=TABLE waymo=TABLE [--json OUT]
    python benchmarks/ff_pose.py --checkpoint A.pt --data TABLE --by crop_side distance focal occlusion

FF = the encoder and the pose module (SUP-NeRF: refiner iterations from the seeded random initial pose of
SPEC 5, the one ``supbench run`` uses); no test-time optimisation. Prints mean and median RE and TE of the
initial and the FF pose, and the views whose RE is above 90 degrees (front/back flips): the quick check of
a pose module during or after training. A pose network alone (PNet) works as any model with a pose module.
``--by`` breaks FF RE down by view properties (crop side, distance, focal length, occlusion): where it fails.

With several tables (``NAME=TABLE``) and checkpoints it is the model selection of the demo models
(``docs/models-and-training.md``): one row per checkpoint and table, then each checkpoint's mean over the
tables of FF RE mean, FF RE median and flip share; the checkpoint with the lowest of these means of FF RE
means across the datasets is marked: models are chosen on held-out views of every dataset, never on one.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from supnerf_bench.evaluation.metrics import rotation_error_deg, translation_error_m
from supnerf_bench.models.data import ObjectTable
from supnerf_bench.models.train import load_checkpoint
from supnerf_bench.protocols.test_time import feed_forward, random_initial_poses

FLIP_DEG = 90.0


def ff_errors(model: torch.nn.Module, table: ObjectTable, seed: int, batch_size: int) -> dict[str, torch.Tensor]:
    """``{"init RE", "init TE", "FF RE", "FF TE"}``: ``[n_views]`` errors (degrees, metres) over the table."""
    errors: dict[str, list[torch.Tensor]] = {"init RE": [], "init TE": [], "FF RE": [], "FF TE": []}
    for start in range(0, len(table), batch_size):
        idx = np.arange(start, min(start + batch_size, len(table)))
        batch = table.batch(idx)
        R0, T0 = random_initial_poses(batch, [table.rows[i]["object_id"] for i in idx], seed)
        ff = feed_forward(model, batch, R0, T0)
        errors["init RE"].append(rotation_error_deg(R0, batch.R_o2c))
        errors["init TE"].append(translation_error_m(T0, batch.T_o2c))
        errors["FF RE"].append(rotation_error_deg(ff.R, batch.R_o2c))
        errors["FF TE"].append(translation_error_m(ff.T, batch.T_o2c))
    return {k: torch.cat(v) for k, v in errors.items()}


# Per-view properties a breakdown can group by (``--by``), each from the table's row, and its bin edges.
BREAKDOWNS: dict[str, tuple[str, tuple[float, ...]]] = {
    "crop_side": ("crop side (pixels)", (0, 60, 90, 130, 200, 1e9)),
    "distance": ("distance (m)", (0, 10, 20, 30, 1e9)),
    "focal": ("focal length (pixels)", (0, 660, 900, 1e9)),
    "occlusion": ("occlusion level", (0, 1, 2, 3, 1e9)),
}


def view_property(rows: list[dict], name: str) -> np.ndarray:
    """``[n_views]`` float: the property ``name`` of :data:`BREAKDOWNS` of each row (NaN where unknown)."""
    if name == "crop_side":
        return np.array([r["crop_box"][2] - r["crop_box"][0] for r in rows], float)
    if name == "focal":
        return np.array([r["K"][0] for r in rows], float)
    return np.array([np.nan if r.get(name) is None else float(r[name]) for r in rows], float)


def breakdown(errors: dict[str, torch.Tensor], rows: list[dict], name: str) -> list[str]:
    """Lines of FF RE median and flip share per bin of the view property ``name``: where a model fails."""
    label, edges = BREAKDOWNS[name]
    value, re = view_property(rows, name), errors["FF RE"].numpy()
    lines = [f"  FF RE by {label}:"]
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (value >= lo) & (value < hi)
        if m.any():
            span = f">= {lo:g}" if hi >= 1e9 else f"{lo:g}-{hi:g}"
            flips = (re[m] > FLIP_DEG).mean()
            lines.append(f"    {span}: {m.sum()} views, median {np.median(re[m]):.1f}, flips {100 * flips:.0f} %")
    if np.isnan(value).all():
        lines.append("    (not recorded by this table)")
    return lines


def summary(errors: dict[str, torch.Tensor]) -> dict[str, float]:
    """Mean and median of each error; for RE also the flips (count and share above 90 degrees)."""
    out: dict[str, float] = {"views": int(errors["FF RE"].numel())}
    for name, e in errors.items():
        key = name.replace(" ", "_").lower()
        out[f"{key}_mean"], out[f"{key}_median"] = float(e.mean()), float(e.median())
        if "RE" in name:
            out[f"{key}_flips"] = int((e > FLIP_DEG).sum())
            out[f"{key}_flip_share"] = float((e > FLIP_DEG).float().mean())
    return out


def _tables(specs: list[str]) -> dict[str, str]:
    """``NAME=TABLE`` (or a bare TABLE, named by its folder) -> {name: table}."""
    out = {}
    for spec in specs:
        name, _, path = spec.rpartition("=") if "=" in spec else (Path(spec).name, "", spec)
        out[name] = path
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", nargs="+", required=True, help="checkpoint files or training folders")
    ap.add_argument("--data", nargs="+", required=True, help="object table folders, each TABLE or NAME=TABLE")
    ap.add_argument("--seed", type=int, default=0, help="initial-pose seed (supbench run's --seed)")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    ap.add_argument(
        "--by", nargs="+", default=[], choices=sorted(BREAKDOWNS), help="also FF RE per bin of these view properties"
    )
    args = ap.parse_args()
    tables = _tables(args.data)
    results: dict[str, dict[str, dict[str, float]]] = {}
    for checkpoint in args.checkpoint:
        model, ckpt = load_checkpoint(checkpoint)
        model.eval()
        results[checkpoint] = {}
        for name, path in tables.items():
            table = ObjectTable(path, input_size=model.cfg.encoder.input_size)
            errors = ff_errors(model, table, args.seed, args.batch_size)
            s = results[checkpoint][name] = summary(errors)
            print(f"{checkpoint} (step {ckpt.get('step')}) on {s['views']} views of {name} ({path})")
            for err in ("init RE", "init TE", "FF RE", "FF TE"):
                key = err.replace(" ", "_").lower()
                flips = (
                    f", above 90 deg {s[key + '_flips']} ({100 * s[key + '_flip_share']:.1f} %)" if "RE" in err else ""
                )
                print(f"  {err}: mean {s[key + '_mean']:.2f}, median {s[key + '_median']:.2f}{flips}")
            for prop in args.by:
                print("\n".join(breakdown(errors, table.rows, prop)))
    if len(tables) > 1 or len(args.checkpoint) > 1:
        print(selection_table(results))
    if args.json:
        Path(args.json).write_text(json.dumps({"seed": args.seed, "tables": tables, "results": results}, indent=2))


def selection_table(results: dict[str, dict[str, dict[str, float]]]) -> str:
    """One Markdown row per checkpoint: per table FF RE mean / median / flip share and FF TE mean, then the
    means over the tables; the checkpoint with the lowest mean FF RE mean across the tables is marked."""
    names = list(next(iter(results.values())))
    head = "| checkpoint | " + " | ".join(f"{n}: FF RE mean / median / flips, TE mean" for n in names)
    lines = [head + " | mean over tables: RE mean / median / flip share |", "|---" * (len(names) + 2) + "|"]
    means = {
        c: tuple(float(np.mean([r[n][k] for n in names])) for k in ("ff_re_mean", "ff_re_median", "ff_re_flip_share"))
        for c, r in results.items()
    }
    best = min(means, key=lambda c: means[c][0])
    for c, r in results.items():
        cells = [
            f"{r[n]['ff_re_mean']:.1f} / {r[n]['ff_re_median']:.1f} / {r[n]['ff_re_flips']} of {r[n]['views']}, "
            f"{r[n]['ff_te_mean']:.2f} m"
            for n in names
        ]
        m = means[c]
        mark = " (chosen)" if c == best and len(results) > 1 else ""
        lines.append(f"| {c}{mark} | " + " | ".join(cells) + f" | {m[0]:.1f} / {m[1]:.1f} / {100 * m[2]:.1f} % |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
