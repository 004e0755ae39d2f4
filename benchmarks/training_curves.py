"""The training curves of the demo models: loss against step over a model's stages, as a table and a plot.

Usage:
    python benchmarks/training_curves.py --run supnerf=RUN1,RUN2,RUN3 --run autorf=RUN1,RUN2 \
        [--keys total,rgb,corners_it3] [--window 200] [--png OUT.png] [--log]

A run is the output folder of ``supbench train`` (its ``metrics.jsonl``, a row every few steps). A model's
stages are chained in the order given: the second stage's steps follow the first's. The table gives, per
model and stage, each key's mean over the first and the last ``window`` steps of the stage; the plot the
same keys, smoothed over ``window`` steps, against the model's cumulative step (a dotted line where a
stage starts).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def read_metrics(run: Path) -> list[dict]:
    """The rows of ``run/metrics.jsonl`` (a clear error if the run has none)."""
    path = Path(run) / "metrics.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path}: not found (is {run} a supbench train output folder?)")
    rows = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        try:
            rows.append(json.loads(line))
        except ValueError as e:
            raise SystemExit(f"{path}, line {i}: not JSON ({e})") from e
    return rows


def chain_stages(runs: list[Path]) -> list[tuple[int, list[dict]]]:
    """Each stage's rows with the step at which it starts (the previous stages' last steps summed)."""
    out, offset = [], 0
    for run in runs:
        rows = read_metrics(run)
        out.append((offset, rows))
        offset += max((int(r["step"]) for r in rows), default=0)
    return out


def window_mean(rows: list[dict], key: str, first: bool, window: int) -> float:
    """Mean of ``key`` over the stage's first (or last) ``window`` steps; nan where no row has it."""
    steps = np.array([int(r["step"]) for r in rows])
    vals = np.array([float(r.get(key, np.nan)) for r in rows])
    if not len(rows):
        return float("nan")
    keep = steps <= steps.min() + window - 1 if first else steps >= steps.max() - window + 1
    return float(np.nanmean(vals[keep])) if np.isfinite(vals[keep]).any() else float("nan")


def table(models: dict[str, list[Path]], keys: list[str], window: int) -> str:
    """A markdown table: model, stage, steps, and each key at the stage's start and end."""
    head = "| model | stage | steps | " + " | ".join(f"{k} first / last {window}" for k in keys) + " |"
    lines = [head, "|" + "---|" * (3 + len(keys))]
    for name, runs in models.items():
        for i, (offset, rows) in enumerate(chain_stages(runs), 1):
            last = max((int(r["step"]) for r in rows), default=0)
            cells = [
                f"{window_mean(rows, k, True, window):.3f} / {window_mean(rows, k, False, window):.3f}" for k in keys
            ]
            lines.append(
                f"| {name} | {i} ({Path(runs[i - 1]).name}) | {offset + 1}-{offset + last} | "
                + " | ".join(cells)
                + " |"
            )
    return "\n".join(lines)


def plot(models: dict[str, list[Path]], keys: list[str], window: int, out: Path, log: bool = False) -> None:
    """One panel per key, one line per model, smoothed over ``window`` steps (``log``: logarithmic y axis)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.2), squeeze=False)
    for ax, key in zip(axes[0], keys):
        for name, runs in models.items():
            xs, ys = [], []
            for offset, rows in chain_stages(runs):
                if offset:
                    ax.axvline(offset, color="0.8", linestyle=":", linewidth=0.8)
                xs += [offset + int(r["step"]) for r in rows if key in r]
                ys += [float(r[key]) for r in rows if key in r]
            if not ys:
                continue
            step = max(1, int(np.median(np.diff(xs))) if len(xs) > 1 else 1)
            k = max(1, window // step)
            smooth = np.convolve(ys, np.ones(k) / k, mode="valid")
            ax.plot(xs[k - 1 :], smooth, label=name, linewidth=1.2)
        ax.set_title(key)
        ax.set_xlabel("step")
        if log:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].legend()
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", action="append", required=True, help="NAME=RUN[,RUN...] (a model's stages, in order)")
    ap.add_argument("--keys", default="total,rgb,corners_it3")
    ap.add_argument("--window", type=int, default=200, help="steps averaged (table) and smoothed over (plot)")
    ap.add_argument("--png", type=Path, default=None)
    ap.add_argument("--log", action="store_true", help="logarithmic y axis (a diverging run beside a stable one)")
    args = ap.parse_args()
    models = {}
    for spec in args.run:
        name, sep, runs = spec.partition("=")
        if not sep or not runs:
            raise SystemExit(f"--run {spec!r}: expected NAME=RUN[,RUN...]")
        models[name] = [Path(r) for r in runs.split(",")]
    keys = [k for k in args.keys.split(",") if k]
    print(table(models, keys, args.window))
    if args.png is not None:
        plot(models, keys, args.window, args.png, log=args.log)
        print(f"wrote {args.png}")


if __name__ == "__main__":
    main()
