"""Claim 8, the headline: SUP-NeRF FF vs AutoRF+FCOS3D FF (``tab:exp:main:nusc``: RE 7.01 vs 9.77 deg,
TE 0.68 vs 0.85 m).

SUP-NeRF's feed-forward pose against AutoRF's started from the world's simulated FCOS3D detections, both
FF only, on the same nuScenes-synth val objects. The main report applies the same rule
(:func:`~supnerf_bench.claims.verdicts.verdict_headline`) to its own rows.
"""

from __future__ import annotations

import pandas as pd

from supnerf_bench.claims.base import Claim, ClaimSection
from supnerf_bench.claims.plan import FF_ONLY, N_FF, PlanContext, ckpt, planned
from supnerf_bench.claims.runs import FLIP_DEG, ClaimsFolder, at_iteration, named_run, pose_spread_row
from supnerf_bench.claims.verdicts import VerdictConfig, verdict_headline


class Headline(Claim):
    id = "8"
    experiment = (
        "SUP-NeRF demo model and AutoRF demo model started from the world's simulated FCOS3D detections "
        "(true boxes with noise), both feed-forward only, on the same objects of nuScenes-synth val, masks "
        f"as the claims' table has them. Flip: RE >= {FLIP_DEG:.0f} deg."
    )

    def plan(self, ctx: PlanContext) -> list[dict]:
        headline = {"data": ctx.tables["nuscenes"], **FF_ONLY, "limit": N_FF}
        detections = ctx.world / "nuscenes" / "detections" / "fcos3d_simulated.json"
        return [
            planned(
                self.id,
                "nuscenes-supnerf-ff",
                {"method": "supnerf", "stage": "ff"},
                method="supnerf",
                checkpoint=ckpt("supnerf"),
                **headline,
            ),
            planned(
                self.id,
                "nuscenes-autorf-fcos-ff",
                {"method": "autorf-fcos", "stage": "ff"},
                method="autorf-fcos",
                checkpoint=ckpt("autorf"),
                detections=detections,
                **headline,
            ),
        ]

    def priority(self, condition: dict) -> int:
        return 0  # cheap: a stopped rerun always has it

    def analyse(self, runs: ClaimsFolder, config: VerdictConfig) -> ClaimSection:
        s = ClaimSection(self.id, self.experiment)
        d = runs.claim(self.id)
        sup, fcos = named_run(d, "nuscenes-supnerf-ff", self.id), named_run(d, "nuscenes-autorf-fcos-ff", self.id)
        if sup.empty or fcos.empty:
            return s.not_run("one of the two runs did not finish")
        a, b = at_iteration(sup, 0), at_iteration(fcos, 0)
        common = a.index.intersection(b.index)
        stats, rows = {}, []
        for label, f in (("SUP-NeRF FF", a.loc[common]), ("AutoRF+FCOS3D FF", b.loc[common])):
            row = pose_spread_row(f)
            stats[label] = {
                "re_mean": row["RE mean"],
                "re_median": row["RE median (deg)"],
                "te_mean": row["TE mean"],
                "te_median": row["TE median (m)"],
            }
            rows.append({"method": label, **row})
        s.tables["claim8_headline"] = pd.DataFrame(rows)
        s.notes.append(
            "The paper's FCOS3D is a real detector trained on nuScenes; the world's simulated detections are its "
            "stand-in (noise chosen by the world generator), so AutoRF+FCOS3D here is only as good as that noise."
        )
        s.verdict = verdict_headline(stats["SUP-NeRF FF"], stats["AutoRF+FCOS3D FF"])
        return s
