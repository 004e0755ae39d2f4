"""Claim 6: SUP-NeRF's FF pose beats AutoRF from random starts, across datasets (main and
cross-dataset tables).

SUP-NeRF's FF pose (the runs of claim 5, and an FF-only run on more objects for the spread) against
AutoRF after 50 iterations from its random start, on the same objects; medians, quartiles and the
share of front/back flips.
"""

from __future__ import annotations

import pandas as pd
from matplotlib.figure import Figure

from supnerf_bench.claims.base import Claim, ClaimSection, Plot
from supnerf_bench.claims.claim5 import DATASET_NAMES, supnerf_tto
from supnerf_bench.claims.plan import FF_ONLY, N_FF, PlanContext, ckpt, planned
from supnerf_bench.claims.runs import FLIP_DEG, ClaimsFolder, at_iteration, pose_spread_row
from supnerf_bench.claims.verdicts import VerdictConfig, verdict_ff_vs_autorf


def spread_rows(d5: pd.DataFrame, d6: pd.DataFrame) -> tuple[list[dict], dict[str, tuple]]:
    """The spread table's rows per dataset and method, and per dataset the paired medians of
    :func:`~supnerf_bench.claims.verdicts.verdict_ff_vs_autorf`."""
    rows, paired = [], {}
    for ds in DATASET_NAMES:
        sup = d5[(d5.c_dataset == ds) & (d5.c_freeze_pose == False)]  # noqa: E712
        arf = d6[(d6.c_dataset == ds) & (d6.c_method == "autorf")]
        big = d6[(d6.c_dataset == ds) & (d6.c_method == "supnerf")]
        for label, g, k in (
            ("SUP-NeRF FF (larger draw)", big, 0),
            ("SUP-NeRF FF", sup, 0),
            ("AutoRF random start", arf, 0),
            ("AutoRF 50it", arf, None),
        ):
            if g.empty:
                continue
            k = int(g.iteration.max()) if k is None else k
            rows.append({"dataset": ds, "method": label, **pose_spread_row(at_iteration(g, k))})
        if len(sup) and len(arf):
            a, b = at_iteration(sup, 0), at_iteration(arf, int(arf.iteration.max()))
            common = a.index.intersection(b.index)
            paired[ds] = (
                float(a.loc[common].rot_error_deg.median()),
                float(b.loc[common].rot_error_deg.median()),
                float(a.loc[common].trans_error_m.median()),
                float(b.loc[common].trans_error_m.median()),
            )
    return rows, paired


def spread_plot(d6: pd.DataFrame) -> Plot:
    def draw(fig: Figure) -> None:
        ax = fig.subplots()
        data, labels = [], []
        for ds in DATASET_NAMES:
            for label, g, k in (
                ("SUP FF", d6[(d6.c_dataset == ds) & (d6.c_method == "supnerf")], 0),
                ("AutoRF 50it", d6[(d6.c_dataset == ds) & (d6.c_method == "autorf")], None),
            ):
                if len(g):
                    data.append(at_iteration(g, int(g.iteration.max()) if k is None else k).rot_error_deg.to_numpy())
                    labels.append(f"{ds}\n{label}")
        if data:
            ax.boxplot(data, showfliers=True)
            ax.set_xticks(range(1, len(labels) + 1), labels)
        ax.set_ylabel("RE (deg)")
        ax.set_title("Claim 6: rotation error spread, SUP-NeRF FF vs AutoRF from random starts")

    caption = "RE over objects per dataset (box: quartiles, whiskers 1.5 IQR)."
    return Plot("plots/claim6_spread", caption, (7.0, 2.8), draw)


class FeedForwardVsAutoRF(Claim):
    id = "6"
    per_dataset = True
    experiment = (
        "From the runs of claim 5 (SUP-NeRF FF) and AutoRF from its random starts (FF + 50 "
        "iterations) on the same objects of each dataset, plus SUP-NeRF FF on a larger draw of objects "
        f"for its spread. Flip: RE >= {FLIP_DEG:.0f} deg (the car's front taken for its back)."
    )

    def plan_dataset(self, ctx: PlanContext, ds: str) -> list[dict]:
        autorf = {**supnerf_tto(ctx, ds), "method": "autorf", "checkpoint": ckpt("autorf")}
        ff = {"method": "supnerf", "checkpoint": ckpt("supnerf"), "data": ctx.tables[ds], **FF_ONLY, "limit": N_FF}
        return [
            planned(self.id, f"{ds}-autorf", {"dataset": ds, "method": "autorf"}, **autorf),
            planned(self.id, f"{ds}-supnerf-ff", {"dataset": ds, "method": "supnerf", "stage": "ff"}, **ff),
        ]

    def plan(self, ctx: PlanContext) -> list[dict]:
        return [r for ds in DATASET_NAMES for r in self.plan_dataset(ctx, ds)]

    def analyse(self, runs: ClaimsFolder, config: VerdictConfig) -> ClaimSection:
        s = ClaimSection(self.id, self.experiment)
        d5, d6 = runs.claim("5"), runs.claim(self.id)
        if d6.empty:
            return s.not_run("no run of this claim finished")
        rows, paired = spread_rows(d5, d6)
        s.tables["claim6_spread"] = pd.DataFrame(rows)
        s.plots.append(spread_plot(d6))
        if not paired:
            return s.not_run("no paired runs")
        s.verdict = verdict_ff_vs_autorf(paired)
        return s

    def account(self, section: ClaimSection, manifest: dict) -> None:
        super().account(section, manifest)
        section.notes.append("Shares the SUP-NeRF runs of claim 5 (their time is counted there).")
