"""Claim 1: NeRF pose refinement has a narrow basin (paper: intro and appendix ``sec:GBP:impact``).

AutoRF demo model (the NeRF alone: no refiner moves its pose), 50 test-time iterations in O2C from the
true pose rotated about the vertical axis and about random axes, and from depth ratios 0.7 and 1.3 with
absolute and relative translation. The sweep's table and plot are shared with claim 2 (C2O).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from supnerf_bench.claims.base import Claim, ClaimSection, Plot
from supnerf_bench.claims.plan import ITERS, N_SWEEP, RECORD, PlanContext, ckpt, planned
from supnerf_bench.claims.runs import ClaimsFolder, at_iteration, quartiles, reduction
from supnerf_bench.claims.verdicts import VerdictConfig, verdict_basin, verdict_depth

ANGLES = (0, 5, 10, 15, 20, 25, 30, 45, 60, 90)  # about the vertical axis, O2C
RANDOM_AXIS_ANGLES = (10, 20, 30, 45, 90)  # about random axes, O2C (a subset: compute)
DEPTH_RATIOS = (0.7, 1.3)


def sweep_runs(
    ctx: PlanContext, frame: str, claim: str, grid: dict[str, tuple], translations: tuple, ratios: tuple
) -> list[dict]:
    """The pose-perturbation sweep of one frame: rotations per axis, then depth ratios per translation."""
    from supnerf_bench.run.config import TestTimeVariants

    sweep = {
        "method": "autorf",
        "data": ctx.tables["nuscenes"],
        "checkpoint": ckpt("autorf"),
        "iters": ITERS,
        "record": RECORD,
        "init": "gt",
        "limit": N_SWEEP,
    }
    runs = []
    for axis, angles in grid.items():
        for a in angles:
            variants = TestTimeVariants(
                init_rotation_deg=float(a), init_axis=None if a == 0 else axis, pose_frame=frame
            )
            cond = {"frame": frame, "perturbation": "rotation", "axis": axis, "deg": a}
            runs.append(planned(claim, f"{frame}-rot-{axis}-{a}", cond, **sweep, variants=variants))
    for tr in translations:
        for r in ratios:
            variants = TestTimeVariants(init_depth_ratio=r, pose_frame=frame, pose_translation=tr)
            cond = {"frame": frame, "perturbation": "depth", "ratio": r, "translation": tr}
            runs.append(planned(claim, f"{frame}-depth-{tr}-{r}", cond, **sweep, variants=variants))
    return runs


def _rotation_row(frame: str, g: pd.DataFrame, c: pd.Series, kmax: int) -> dict:
    fin = quartiles(at_iteration(g, kmax).rot_error_deg)
    red = reduction(g, "rot_error_deg") if c.c_deg > 0 else pd.Series(dtype=float)
    return {
        "frame": frame,
        "axis": c.c_axis,
        "initial RE (deg)": float(c.c_deg),
        "objects": fin["n"],
        "final RE median": fin["median"],
        "final RE q1": fin["q1"],
        "final RE q3": fin["q3"],
        "final RE mean": fin["mean"],
        "RE removed (median)": float(red.median()) if len(red) else math.nan,
        "final TE median (m)": quartiles(at_iteration(g, kmax).trans_error_m)["median"],
        "iterations": kmax,
    }


def _depth_row(frame: str, g: pd.DataFrame, c: pd.Series, kmax: int) -> dict:
    ini, fin = quartiles(at_iteration(g, 0).trans_error_m), quartiles(at_iteration(g, kmax).trans_error_m)
    return {
        "frame": frame,
        "translation": c.c_translation,
        "depth ratio": float(c.c_ratio),
        "objects": fin["n"],
        "initial TE median (m)": ini["median"],
        "final TE median (m)": fin["median"],
        "final TE q1": fin["q1"],
        "final TE q3": fin["q3"],
        "TE removed (median)": float(reduction(g, "trans_error_m").median()),
        "final RE median (deg)": quartiles(at_iteration(g, kmax).rot_error_deg)["median"],
        "iterations": kmax,
    }


def claim_sweep(df: pd.DataFrame, frame: str, claim: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The rotation and depth sweeps of one frame: per condition, initial and final error with the spread."""
    d = df[(df.claim == claim) & (df.get("c_frame") == frame)] if "c_frame" in df else df.iloc[:0]
    rot_rows, depth_rows = [], []
    for _name, g in d.groupby("name"):
        kmax, c = int(g.iteration.max()), g.iloc[0]
        if c.c_perturbation == "rotation":
            rot_rows.append(_rotation_row(frame, g, c, kmax))
        else:
            depth_rows.append(_depth_row(frame, g, c, kmax))
    rot = pd.DataFrame(rot_rows)
    if len(rot):
        rot = rot.sort_values(["axis", "initial RE (deg)"], ascending=[False, True]).reset_index(drop=True)
    return rot, pd.DataFrame(depth_rows)


def sweep_plot(stem: str, caption: str, rots: list[pd.DataFrame], title: str) -> Plot:
    """Final against initial RE, one line per frame and axis, with the paper's basin and floor."""

    def draw(fig: Figure) -> None:
        ax = fig.subplots()
        lim = 0.0
        for rot in rots:
            for (frame, axis), g in rot.groupby(["frame", "axis"]):
                x = g["initial RE (deg)"].to_numpy()
                y = g["final RE median"].to_numpy()
                err = np.vstack([y - g["final RE q1"].to_numpy(), g["final RE q3"].to_numpy() - y])
                ax.errorbar(
                    x,
                    y,
                    yerr=err,
                    marker="o" if frame == "o2c" else "s",
                    capsize=2,
                    linestyle="-" if axis == "vertical" else "--",
                    label=f"{frame.upper()}, {axis} axis",
                )
                lim = max(lim, float(x.max()), float(g["final RE q3"].max()))
        ax.plot([0, lim], [0, lim], color="0.6", linewidth=0.8, label="no change")
        ax.axhline(7.0, color="tab:red", linewidth=0.6, linestyle=":", label="paper's 7 deg floor")
        ax.axvline(25.0, color="tab:red", linewidth=0.6, linestyle="-.", label="paper's 25 deg basin")
        ax.set_xlabel("initial rotation error (deg)")
        ax.set_ylabel("RE after test-time optimisation (deg)")
        ax.set_title(title)
        ax.legend(fontsize=6)

    return Plot(stem, caption, (5.2, 3.6), draw)


class NarrowBasin(Claim):
    id = "1"
    experiment = (
        "AutoRF demo model (NeRF only: its pose moves by gradients alone), FF codes, test-time "
        "optimisation (50 iterations, O2C, lr 0.01 on the pose) started from the true pose perturbed by "
        "a controlled rotation (about the object's vertical axis; about a random axis per object) or "
        "a controlled depth ratio 0.7/1.3 (absolute translation in metres, and the relative "
        "parametrisation: image position + log depth). Same nuScenes-synth val objects in every "
        "condition (`--init gt --init-rotation-deg X --init-axis vertical|random`, "
        "`--init-depth-ratio R [--pose-translation relative]`)."
    )

    def plan(self, ctx: PlanContext) -> list[dict]:
        grid = {"vertical": ANGLES, "random": RANDOM_AXIS_ANGLES}
        return sweep_runs(ctx, "o2c", self.id, grid, ("absolute", "relative"), DEPTH_RATIOS)

    def priority(self, condition: dict) -> int:
        return 3 if condition.get("axis") == "random" else 0  # the random axes extend the sweep

    def analyse(self, runs: ClaimsFolder, config: VerdictConfig) -> ClaimSection:
        s = ClaimSection(self.id, self.experiment)
        rot, depth = claim_sweep(runs.df, "o2c", self.id)
        if rot.empty:
            return s.not_run("no run of this claim finished")
        s.tables["claim1_rotation"] = rot
        if len(depth):
            s.tables["claim1_depth"] = depth
        caption = "Median RE after 50 iterations against the initial RE; bars: quartiles over objects."
        s.plots.append(
            sweep_plot("plots/claim1_basin", caption, [rot], "Claim 1: final vs initial rotation error (O2C)")
        )
        c = config
        r = rot[rot["initial RE (deg)"] > 0]
        small = r[r["initial RE (deg)"] <= c.basin_small_max_deg]["RE removed (median)"].median()
        large = r[r["initial RE (deg)"] >= c.basin_large_min_deg]["RE removed (median)"].median()
        floor = r[r["initial RE (deg)"] >= c.floor_start_min_deg]["final RE median"].min()
        s.verdict = verdict_basin(float(small), float(large), float(floor), config)
        if len(depth):
            a = depth[depth.translation == "absolute"]["TE removed (median)"].median()
            b = depth[depth.translation == "relative"]["TE removed (median)"].median()
            vd = verdict_depth(float(a), float(b), config)
            s.notes.append(
                f"Depth part (setups iv-v): **{vd.verdict}**: {vd.decisive}. Rule: {vd.rule}"
                + (f" Reason: {vd.reason}." if vd.reason else "")
            )
        return s
