"""The claims folder as the analyses read it: the manifest and every finished run's results, and the
selections and summaries the claims share.

``DIR/claims_manifest.json`` (written by ``benchmarks/claims.py``) names, for each run, its claim,
condition and folder ``DIR/runs/c<claim>/<name>``; an interrupted run (no ``run.json``) is left out, so
its claim shows what finished.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from supnerf_bench.evaluation.conventions import FRONT_BACK_FLIP_DEG
from supnerf_bench.evaluation.summary import pose_spread
from supnerf_bench.fileio import InputFileError, checked_inside, read_json

# A front/back flip: RE >= 150 degrees (defined in the conventions module, beside the pages' 90).
FLIP_DEG = FRONT_BACK_FLIP_DEG
PART_MAX_BYTES = 1 << 30
RESULT_COLUMNS = [
    "object_id",
    "dataset",
    "iteration",
    "psnr",
    "depth_error_sum",
    "depth_points",
    "rot_error_deg",
    "trans_error_m",
    "T_o2c",
]


class ClaimsError(ValueError):
    """A claims folder that cannot be read (no manifest, a run folder missing or refused)."""


def load_manifest(folder: Path) -> dict:
    path = Path(folder) / "claims_manifest.json"
    if not path.is_file():
        raise ClaimsError(f"{path}: not found (benchmarks/claims.py writes it)")
    return read_json(path, ClaimsError)


def _read_run(folder: Path, run: Path) -> pd.DataFrame:
    from supnerf_bench.run.folder import admit_result_files, read_result_parts, result_parts

    # The manifest's names and the run folders are read under the reading rule, as --results are.
    try:
        checked_inside(folder, run.relative_to(folder) / "run.json", max_bytes=None)
        admit_result_files(run, PART_MAX_BYTES)
    except InputFileError as exc:
        raise ClaimsError(str(exc)) from None
    return read_result_parts(result_parts(run), RESULT_COLUMNS).to_pandas()


def load_runs(folder: Path, manifest: dict) -> pd.DataFrame:
    """One row per (run, object, iteration): the manifest's claim, name and condition with the results."""
    frames = []
    for key, entry in manifest.get("runs", {}).items():
        run = Path(folder) / "runs" / f"c{entry['claim']}" / entry["name"]
        if not (run / "run.json").is_file():
            continue  # an interrupted run: its claim shows what finished
        t = _read_run(Path(folder), run)
        t["claim"], t["name"], t["key"] = entry["claim"], entry["name"], key
        for k, v in entry.get("condition", {}).items():
            t[f"c_{k}"] = v
        frames.append(t)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


@dataclass
class ClaimsFolder:
    """A claims folder, read once for every claim: its manifest and all its finished runs' rows."""

    folder: Path
    manifest: dict
    df: pd.DataFrame

    @classmethod
    def load(cls, folder: str | Path) -> ClaimsFolder:
        folder = Path(folder)
        manifest = load_manifest(folder)
        return cls(folder, manifest, load_runs(folder, manifest))

    def has(self, claim: str) -> bool:
        return not self.df.empty and bool((self.df.claim == claim).any())

    def claim(self, claim: str) -> pd.DataFrame:
        return self.df[self.df.claim == claim]


# --------------------------------------------------------------------------- selections and summaries


def quartiles(x: pd.Series) -> dict[str, float]:
    x = x.astype(float)
    return {
        "n": int(x.notna().sum()),
        "median": float(x.median()),
        "q1": float(x.quantile(0.25)),
        "q3": float(x.quantile(0.75)),
        "mean": float(x.mean()),
    }


def pose_spread_row(f: pd.DataFrame) -> dict[str, float]:
    """RE and TE over the objects of ``f`` (one row per object): median, quartiles, mean, front/back flip
    share (RE >= 150 deg), in the claims' column names (:func:`~supnerf_bench.evaluation.summary.pose_spread`)."""
    s = pose_spread(f, FLIP_DEG, at_least=True)
    return {
        "objects": s["objects"],
        "RE median (deg)": s["re_median"],
        "RE q1": s["re_q1"],
        "RE q3": s["re_q3"],
        "RE mean": s["re_mean"],
        "flips": s["flipped"],
        "TE median (m)": s["te_median"],
        "TE q1": s["te_q1"],
        "TE q3": s["te_q3"],
        "TE mean": s["te_mean"],
    }


def named_run(df: pd.DataFrame, name: str, claim: str) -> pd.DataFrame:
    return df[(df["name"] == name) & (df["claim"] == claim)]


def at_iteration(df: pd.DataFrame, k: int) -> pd.DataFrame:
    """The rows of iteration ``k``, indexed and sorted by object."""
    return df[df.iteration == k].set_index("object_id").sort_index()


def depth_error(g: pd.DataFrame) -> float:
    """DE (m) over the rows of ``g``: summed depth error over summed depth points."""
    n = g.depth_points.sum()
    return float(g.depth_error_sum.sum() / n) if n else math.nan


def reduction(g: pd.DataFrame, metric: str) -> pd.Series:
    """Per object: the fraction of the iteration-0 error that the last iteration removed."""
    first, last = at_iteration(g, 0)[metric], at_iteration(g, int(g.iteration.max()))[metric]
    return (first - last) / first.where(first > 0)


def summary_row(g: pd.DataFrame, k: int) -> dict:
    """Means (and RE/TE medians) over the objects of ``g`` at iteration ``k``."""
    f = at_iteration(g, k)
    return {
        "objects": len(f),
        "PSNR": float(f.psnr.mean()),
        "DE (m)": depth_error(f),
        "RE mean (deg)": float(f.rot_error_deg.mean()),
        "RE median (deg)": float(f.rot_error_deg.median()),
        "TE mean (m)": float(f.trans_error_m.mean()),
        "TE median (m)": float(f.trans_error_m.median()),
    }
