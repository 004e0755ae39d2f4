"""A results table's metrics per recorded iteration: the one aggregation of SPEC 6.

The runner's ``run.json`` and the report both summarise with :func:`summarise_results`; it
needs pandas only, so the report reads result folders without loading torch.
"""

from __future__ import annotations

import math

import pandas as pd

from supnerf_bench.evaluation.conventions import FLIP_DEG
from supnerf_bench.evaluation.rows import PAPER_CONVENTION


def finite_rows(rows: pd.DataFrame) -> pd.Series:
    """Per row, whether the object was evaluated: its PSNR, RE and TE finite, and its DE sum finite where it
    has lidar points. A diverged object (NaN renders or pose) fails: it is counted in ``failed`` and left out
    of every mean, and its lidar points out of the point-weighted DE (never counted as zero error)."""
    ok = rows.psnr.map(math.isfinite) & rows.rot_error_deg.map(math.isfinite) & rows.trans_error_m.map(math.isfinite)
    de_ok = (rows.depth_points == 0) | rows.depth_error_sum.map(lambda v: v is not None and math.isfinite(v))
    return ok & de_ok


def summarise_results(results: pd.DataFrame, cross_view: pd.DataFrame | None = None) -> dict[int, dict[str, float]]:
    """Per recorded iteration of a results table (and its cross-view table): the table's metrics.

    ``objects`` counts every object, ``failed`` those that diverged (:func:`finite_rows`); PSNR, RE and TE
    are means over the ``objects - failed`` evaluated ones, seconds over all; DE is point-weighted
    (sum of per-object error
    sums over the sum of lidar points); PSNR-C is the mean over off-diagonal view pairs and DE-C is
    point-weighted over them. A DE with no lidar point at all is NaN, not 0: there is nothing to
    measure. The runner's ``run.json`` and the report both aggregate with this function.
    """
    summary: dict[int, dict[str, float]] = {}
    for k, all_rows in results.groupby("iteration"):
        ok = finite_rows(all_rows)
        g = all_rows[ok]
        points = int(g.depth_points.sum())
        summary[int(k)] = {
            "objects": int(len(all_rows)),
            # Diverged objects (a non-finite metric or pose) are counted, never averaged in as if absent.
            "failed": int((~ok).sum()),
            "psnr": float(g.psnr.mean()),
            "depth_error": float(g.depth_error_sum.sum() / points) if points else math.nan,
            "rot_error_deg": float(g.rot_error_deg.mean()),
            "trans_error_m": float(g.trans_error_m.mean()),
            "seconds": float(all_rows.seconds.mean()),
        }
        if "reported_psnr" in all_rows and (all_rows.metric_convention == PAPER_CONVENTION).any():
            # The paper's conventions, as the release's collect_eval_results aggregates them (every object,
            # a non-finite value counted 0 by the rows' own rule): the rows' reported columns.
            p = all_rows
            pts = int(p.depth_points.sum())
            summary[int(k)].update(
                {
                    "psnr_release": float(p.reported_psnr.mean()),
                    "depth_error_release": float(p.reported_depth_error_sum.sum() / pts) if pts else math.nan,
                    "release_iteration": int(p.release_iteration.iloc[0]),
                }
            )
    if cross_view is not None and len(cross_view):
        for k, g in cross_view.groupby("iteration"):
            points = int(g.depth_points.sum())
            summary.setdefault(int(k), {}).update(
                {
                    "psnr_c": float(g.psnr.mean()),
                    "depth_error_c": float(g.depth_error_sum.sum() / points) if points else math.nan,
                    "pairs": int(len(g)),
                }
            )
    return summary


def pose_spread(rows: pd.DataFrame, flip_deg: float = FLIP_DEG, at_least: bool = False) -> dict[str, float]:
    """How RE and TE spread over the objects of ``rows`` (one row per object): the one spread function of the
    report and the claims page.

    Keys: ``objects`` (evaluated: finite RE and TE), ``failed`` (the others, left out of every figure);
    ``re_mean``, ``re_median``, ``re_q1``, ``re_q3`` (deg; quartiles by linear interpolation, pandas'
    default); ``flipped`` (share of the objects with RE above ``flip_deg``, or at least it with
    ``at_least``, in ``[0, 1]``); the same ``te_*`` in metres.
    """
    ok = rows.rot_error_deg.map(math.isfinite) & rows.trans_error_m.map(math.isfinite)
    g = rows[ok]
    re, te = g.rot_error_deg.astype(float), g.trans_error_m.astype(float)
    return {
        "objects": int(len(g)),
        "failed": int((~ok).sum()),
        "re_mean": float(re.mean()),
        "re_median": float(re.median()),
        "re_q1": float(re.quantile(0.25)),
        "re_q3": float(re.quantile(0.75)),
        "flipped": float(((re >= flip_deg) if at_least else (re > flip_deg)).mean()),
        "te_mean": float(te.mean()),
        "te_median": float(te.median()),
        "te_q1": float(te.quantile(0.25)),
        "te_q3": float(te.quantile(0.75)),
    }


def error_distribution(results: pd.DataFrame) -> dict[int, dict[str, float]]:
    """Per recorded iteration: :func:`pose_spread` of its objects, beside the means of
    :func:`summarise_results` (RE is bimodal where fronts and backs are confused: a mean alone hides it)."""
    return {int(k): pose_spread(g) for k, g in results.groupby("iteration")}
