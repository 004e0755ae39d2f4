"""Claim 5: the FF pose is already beyond what NeRF refinement adds (``tab:exp:ablation:freeze:pose``).

SUP-NeRF demo model, FF + 50 iterations with and without ``--freeze-pose``, per dataset (KITTI-synth
and Waymo-synth are cross-dataset: the model was trained on nuScenes-synth).
"""

from __future__ import annotations

import pandas as pd
from matplotlib.figure import Figure

from supnerf_bench.claims.base import Claim, ClaimSection, Plot
from supnerf_bench.claims.plan import DATASETS, N_TTO, TTO, PlanContext, ckpt, planned
from supnerf_bench.claims.runs import ClaimsFolder, at_iteration, summary_row
from supnerf_bench.claims.verdicts import VerdictConfig, verdict_freeze
from supnerf_bench.evaluation.conventions import iteration_label

DATASET_NAMES = tuple(ds for ds, _split in DATASETS)


def supnerf_tto(ctx: PlanContext, dataset: str) -> dict:
    """The kwargs of SUP-NeRF FF + 50 iterations on ``dataset`` (claims 5 and 6 share these objects)."""
    return {"method": "supnerf", "checkpoint": ckpt("supnerf"), "data": ctx.tables[dataset], **TTO, "limit": N_TTO}


def freeze_rows(d: pd.DataFrame) -> tuple[list[dict], dict[str, tuple[float, float]]]:
    """The table's rows (per dataset, pose optimised or frozen, iteration) and, per dataset, the share
    of the FF RE and TE that the optimised pose's refinement removed."""
    rows, gains = [], {}
    for ds in DATASET_NAMES:
        for pf in (False, True):
            g = d[(d.c_dataset == ds) & (d.c_freeze_pose == pf)]
            for k in sorted(g.iteration.unique()) if len(g) else ():
                pose = "frozen (PF)" if pf else "optimised"
                rows.append({"dataset": ds, "pose": pose, "iteration": iteration_label(k), **summary_row(g, int(k))})
        g = d[(d.c_dataset == ds) & (d.c_freeze_pose == False)]  # noqa: E712 (a pandas mask)
        if len(g):
            ff, last = at_iteration(g, 0), at_iteration(g, int(g.iteration.max()))
            gains[ds] = (
                float((ff.rot_error_deg.mean() - last.rot_error_deg.mean()) / ff.rot_error_deg.mean()),
                float((ff.trans_error_m.mean() - last.trans_error_m.mean()) / ff.trans_error_m.mean()),
            )
    return rows, gains


def freeze_plot(t: pd.DataFrame) -> Plot:
    def draw(fig: Figure) -> None:
        axes = fig.subplots(1, 3)
        for ds, g in t.groupby("dataset"):
            for pose, h in g.groupby("pose"):
                x = [0 if i == "FF" else int(i[:-2]) for i in h.iteration]
                for ax, m in zip(axes, ("RE mean (deg)", "TE mean (m)", "PSNR")):
                    ax.plot(x, h[m], marker="o", linestyle="-" if pose == "optimised" else "--", label=f"{ds}, {pose}")
                    ax.set_xlabel("test-time iteration (0 = FF)")
                    ax.set_ylabel(m)
        axes[0].legend(fontsize=5)
        fig.suptitle("Claim 5: NeRF refinement after SUP-NeRF's FF pose")

    caption = "Means over the objects against iteration; dashed: pose frozen."
    return Plot("plots/claim5_freeze", caption, (7.0, 2.6), draw)


class FreezePose(Claim):
    id = "5"
    per_dataset = True
    experiment = (
        "SUP-NeRF demo model, FF + 50 iterations, with and without `--freeze-pose` (PF: codes "
        "optimised, pose kept at FF), on the same objects of each dataset (nuScenes-synth val; KITTI-synth "
        "and Waymo-synth: cross-dataset, the model trained on nuScenes-synth)."
    )

    def plan_dataset(self, ctx: PlanContext, ds: str) -> list[dict]:
        base = supnerf_tto(ctx, ds)
        return [
            planned(self.id, f"{ds}-supnerf", {"dataset": ds, "freeze_pose": False}, **base),
            planned(self.id, f"{ds}-supnerf-pf", {"dataset": ds, "freeze_pose": True}, **base, freeze_pose=True),
        ]

    def plan(self, ctx: PlanContext) -> list[dict]:
        return [r for ds in DATASET_NAMES for r in self.plan_dataset(ctx, ds)]

    def analyse(self, runs: ClaimsFolder, config: VerdictConfig) -> ClaimSection:
        s = ClaimSection(self.id, self.experiment)
        d = runs.claim(self.id)
        if d.empty:
            return s.not_run("no run of this claim finished")
        rows, gains = freeze_rows(d)
        t = pd.DataFrame(rows)
        s.tables["claim5_freeze"] = t
        s.plots.append(freeze_plot(t))
        s.verdict = verdict_freeze(gains, config)
        return s
