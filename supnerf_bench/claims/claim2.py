"""Claim 2: O2C beats C2O (appendix ``sec:coord:choice``, setups (i)-(ii)).

The sweep of claim 1 with ``--pose-frame c2o`` on a subset of its conditions, the same objects and
iterations; compared condition by condition with claim 1's O2C runs.
"""

from __future__ import annotations

import pandas as pd

from supnerf_bench.claims.base import Claim, ClaimSection
from supnerf_bench.claims.claim1 import claim_sweep, sweep_plot, sweep_runs
from supnerf_bench.claims.plan import PlanContext
from supnerf_bench.claims.runs import ClaimsFolder
from supnerf_bench.claims.verdicts import VerdictConfig, verdict_frames

C2O_ANGLES = (5, 10, 20, 30, 45)  # vertical axis; plus 20 degrees about random axes


def frame_rows(o_rot, o_depth, c_rot, c_depth) -> list[dict]:
    """One row per C2O condition that claim 1 ran in O2C too: both final medians."""
    rows = []
    for _, c in c_rot.iterrows():
        m = o_rot[(o_rot.axis == c.axis) & (o_rot["initial RE (deg)"] == c["initial RE (deg)"])]
        if len(m):
            rows.append(
                {
                    "condition": f"rotation {c['initial RE (deg)']:.0f} deg, {c.axis} axis",
                    "metric": "RE (deg)",
                    "O2C final median": float(m["final RE median"].iloc[0]),
                    "C2O final median": float(c["final RE median"]),
                    "C2O RE removed": c["RE removed (median)"],
                    "O2C RE removed": float(m["RE removed (median)"].iloc[0]),
                }
            )
    for _, c in c_depth.iterrows():
        m = o_depth[(o_depth.translation == "absolute") & (o_depth["depth ratio"] == c["depth ratio"])]
        if len(m):
            rows.append(
                {
                    "condition": f"depth ratio {c['depth ratio']}",
                    "metric": "TE (m)",
                    "O2C final median": float(m["final TE median (m)"].iloc[0]),
                    "C2O final median": float(c["final TE median (m)"]),
                }
            )
    return rows


class FrameChoice(Claim):
    id = "2"
    experiment = (
        "The sweep of claim 1 with the pose parametrised in C2O (`--pose-frame c2o`: the camera's "
        "rotation and position in the object frame are the variables, turned into O2C to render); a "
        "subset of its conditions (compute), the same objects and iterations."
    )

    def plan(self, ctx: PlanContext) -> list[dict]:
        return sweep_runs(ctx, "c2o", self.id, {"vertical": C2O_ANGLES, "random": (20,)}, ("absolute",), (1.3,))

    def priority(self, condition: dict) -> int:
        return 2

    def analyse(self, runs: ClaimsFolder, config: VerdictConfig) -> ClaimSection:
        s = ClaimSection(self.id, self.experiment)
        o_rot, o_depth = claim_sweep(runs.df, "o2c", "1")
        c_rot, c_depth = claim_sweep(runs.df, "c2o", self.id)
        if c_rot.empty or o_rot.empty:
            return s.not_run("no C2O run finished")
        t = pd.DataFrame(frame_rows(o_rot, o_depth, c_rot, c_depth))
        s.tables["claim2_frames"] = t
        caption = (
            "Median RE after 50 iterations against the initial RE, O2C (circles) and C2O (squares); bars: quartiles."
        )
        shown = [o_rot[o_rot["initial RE (deg)"] <= c_rot["initial RE (deg)"].max()], c_rot]
        s.plots.append(sweep_plot("plots/claim2_frames", caption, shown, "Claim 2: O2C vs C2O"))
        wins = int((t["O2C final median"] < t["C2O final median"]).sum()) if len(t) else 0
        s.verdict = verdict_frames(wins, len(t), config)
        return s
