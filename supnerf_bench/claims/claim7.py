"""Claim 7: where the release departs from the paper (``release/FORMAT.md``).

Each departure alone against the toolkit default on the same objects: BatchNorm per image, additive
rotation update, DE of ray distance (FF and 50 iterations); the PSNR convention is an identity
(channel-summed error = 3 x the per-channel mean: -10 log10 3 = -4.771 dB for every render).
"""

from __future__ import annotations

import math

import pandas as pd

from supnerf_bench.claims.base import Claim, ClaimSection
from supnerf_bench.claims.plan import FF_ONLY, N_FF, N_TTO, TTO, PlanContext, ckpt, planned
from supnerf_bench.claims.runs import ClaimsFolder, at_iteration, depth_error, named_run
from supnerf_bench.claims.verdicts import VerdictConfig, verdict_departures

PSNR_OFFSET_DB = 10 * math.log10(3.0)  # channel-summed vs per-channel mean squared error


def rotation_rows(d: pd.DataFrame, b0: pd.DataFrame, config: VerdictConfig, sizes: dict) -> list[dict]:
    """The BatchNorm and rotation-update departures (FF), each paired with the baseline's objects."""
    rows = []
    for name, label, thr in (
        ("bn-per-image-ff", "BatchNorm per image vs running statistics (FF)", config.departure_bn_deg),
        ("additive-ff", "additive vs composed refiner rotation update (FF)", config.departure_additive_deg),
    ):
        v = paired(d, name, b0)
        if v is None:
            continue
        b = b0.loc[v.index]
        dre = v.rot_error_deg - b.rot_error_deg
        rows.append(
            {
                "departure": label,
                "objects": len(v),
                "mean |dRE| (deg)": float(dre.abs().mean()),
                "mean dRE (deg)": float(dre.mean()),
                "mean dTE (m)": float((v.trans_error_m - b.trans_error_m).mean()),
                "mean dPSNR (dB)": float((v.psnr - b.psnr).mean()),
                "objects with |dRE| > 5 deg": int((dre.abs() > 5).sum()),
                "threshold": f"mean |dRE| > {thr} deg",
            }
        )
        sizes[label] = (float(dre.abs().mean()), thr)
    return rows


def paired(d: pd.DataFrame, name: str, b0: pd.DataFrame) -> pd.DataFrame | None:
    """The FF rows of run ``name`` on the baseline's objects; None when it did not finish."""
    g = named_run(d, name, "7")
    return None if g.empty else at_iteration(g, 0).loc[b0.index.intersection(at_iteration(g, 0).index)]


def psnr_row(b0: pd.DataFrame, config: VerdictConfig, sizes: dict) -> dict:
    offset = PSNR_OFFSET_DB
    sizes["PSNR convention"] = (offset, config.departure_psnr_db)
    return {
        "departure": "PSNR: channel-summed vs per-channel mean squared error",
        "objects": len(b0),
        "mean dPSNR (dB)": -offset,
        "threshold": f"|dPSNR| > {config.departure_psnr_db} dB",
        "note": f"an identity: the summed error is 3x the mean, so every object's PSNR drops by "
        f"10 log10 3 = {offset:.3f} dB (mean PSNR {b0.psnr.mean():.2f} -> {b0.psnr.mean() - offset:.2f} dB)",
    }


def depth_rows(df: pd.DataFrame, d: pd.DataFrame, b0: pd.DataFrame, config: VerdictConfig, sizes: dict) -> list[dict]:
    """The DE convention: FF against the baseline, and after the iterations against claim 5's run."""
    rows, thr = [], config.departure_de_m
    v = paired(d, "ray-depth-ff", b0)
    if v is not None:
        dde = depth_error(v) - depth_error(b0.loc[v.index])
        rows.append(
            {
                "departure": "DE: ray distance vs z-depth against lidar z-depth (FF)",
                "objects": len(v),
                "mean dDE (m)": dde,
                "threshold": f"|dDE| > {thr} m",
                "note": f"DE {depth_error(b0.loc[v.index]):.3f} -> {depth_error(v):.3f} m",
            }
        )
        sizes["DE convention (FF)"] = (dde, thr)
    tto, ref = named_run(d, "ray-depth-tto", "7"), df[(df.claim == "5") & (df.name == "nuscenes-supnerf")]
    if len(tto) and len(ref):
        k = int(tto.iteration.max())
        a, b = at_iteration(tto, k), at_iteration(ref, k)
        common = a.index.intersection(b.index)
        rows.append(
            {
                "departure": f"DE: ray distance vs z-depth ({k}it)",
                "objects": len(common),
                "mean dDE (m)": depth_error(a.loc[common]) - depth_error(b.loc[common]),
                "threshold": f"|dDE| > {thr} m",
                "note": f"DE {depth_error(b.loc[common]):.3f} -> {depth_error(a.loc[common]):.3f} m",
            }
        )
    return rows


class ReleaseDepartures(Claim):
    id = "7"
    experiment = (
        "SUP-NeRF demo model on nuScenes-synth val, each departure of the release alone against the "
        "toolkit's default, on the same objects: `--encoder-bn per-image` (BatchNorm statistics of each "
        "image, the release) vs running statistics; `--refiner-rotation-update additive` (rotation "
        "vectors added, the release) vs composed; `--depth-metric ray` (ray distance against lidar "
        "z-depth, the release) vs z-depth; the PSNR convention from the same renders."
    )

    def plan(self, ctx: PlanContext) -> list[dict]:
        from supnerf_bench.run.config import TestTimeVariants as V

        nus, sup = ctx.tables["nuscenes"], ckpt("supnerf")
        ff = {"method": "supnerf", "data": nus, "checkpoint": sup, **FF_ONLY, "limit": N_FF}
        tto = {"method": "supnerf", "data": nus, "checkpoint": sup, **TTO, "limit": N_TTO}
        return [
            planned("7", "baseline-ff", {"departure": "none"}, **ff),
            planned("7", "bn-per-image-ff", {"departure": "encoder_bn"}, **ff, variants=V(encoder_bn="per-image")),
            planned(
                "7",
                "additive-ff",
                {"departure": "rotation_update"},
                **ff,
                variants=V(refiner_rotation_update="additive"),
            ),
            planned("7", "ray-depth-ff", {"departure": "depth_metric"}, **ff, variants=V(depth_metric="ray")),
            planned(
                "7",
                "ray-depth-tto",
                {"departure": "depth_metric", "stage": "tto"},
                **tto,
                variants=V(depth_metric="ray"),
            ),
        ]

    def analyse(self, runs: ClaimsFolder, config: VerdictConfig) -> ClaimSection:
        s = ClaimSection(self.id, self.experiment)
        d = runs.claim(self.id)
        base = named_run(runs.df, "baseline-ff", self.id)
        if base.empty:
            return s.not_run("the baseline run did not finish")
        b0, sizes = at_iteration(base, 0), {}
        rows = rotation_rows(d, b0, config, sizes)
        rows.append(psnr_row(b0, config, sizes))
        rows += depth_rows(runs.df, d, b0, config, sizes)
        s.tables["claim7_departures"] = pd.DataFrame(rows)
        s.notes.append(
            "The demo checkpoint was trained with BatchNorm running statistics and composed rotation updates: "
            "these rows measure what switching to the release's choice at test time does to that model, not "
            "the difference between two models each trained its own way."
        )
        s.verdict = verdict_departures(sizes)
        return s
