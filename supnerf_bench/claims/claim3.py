"""Claim 3: the box code makes the refiner camera-invariant (intro, method).

SUP-NeRF demo model, feed-forward only, the same objects at several focal scales and at the KITTI-synth
and Waymo-synth focal lengths relative to nuScenes-synth, with the ROI box code and the pixel-corner
ablation (a test-time ablation, no training).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from supnerf_bench.claims.base import Claim, ClaimSection, Plot
from supnerf_bench.claims.plan import FF_ONLY, N_FF, PlanContext, ckpt, planned
from supnerf_bench.claims.runs import FLIP_DEG, ClaimsFolder, at_iteration, quartiles
from supnerf_bench.claims.verdicts import VerdictConfig, verdict_invariance

FOCAL_SCALES = (0.5, 0.71, 1.0, 1.41, 2.0)  # plus the KITTI-synth and Waymo-synth focal ratios, measured


def focal_ratio(ctx: PlanContext, dataset: str) -> float:
    return round(ctx.focal(dataset) / ctx.focal("nuscenes"), 3)


def camera_name(a: float, ctx: PlanContext) -> str:
    for ds in ("kitti", "waymo"):
        if abs(a - focal_ratio(ctx, ds)) < 1e-9:
            return f"{ds} focal"
    return "nuscenes" if a == 1.0 else f"x{a}"


def camera_rows(d: pd.DataFrame) -> pd.DataFrame:
    """Per focal scale and box code: the FF RE and TE spread and the flip share."""
    rows = []
    for (a, code), g in d.groupby(["c_scale", "c_box_code"]):
        f = at_iteration(g, 0)
        re, te = quartiles(f.rot_error_deg), quartiles(f.trans_error_m)
        rows.append(
            {
                "focal scale": float(a),
                "camera": g.c_camera.iloc[0],
                "box code": code,
                "objects": re["n"],
                "RE median (deg)": re["median"],
                "RE q1": re["q1"],
                "RE q3": re["q3"],
                "TE median (m)": te["median"],
                "TE q1": te["q1"],
                "TE q3": te["q3"],
                "flips": float((f.rot_error_deg >= FLIP_DEG).mean()),
            }
        )
    return pd.DataFrame(rows).sort_values(["box code", "focal scale"], ascending=[False, True]).reset_index(drop=True)


def deviations(t: pd.DataFrame) -> dict[str, tuple[float, float]]:
    """Per box code: the largest deviation from the native camera of the median RE (deg) and TE (relative)."""
    dev = {}
    for code, g in t.groupby("box code"):
        base = g[g["focal scale"] == 1.0]
        if base.empty:
            continue
        re0, te0 = float(base["RE median (deg)"].iloc[0]), float(base["TE median (m)"].iloc[0])
        dev[code] = (
            float((g["RE median (deg)"] - re0).abs().max()),
            float(((g["TE median (m)"] - te0) / te0).abs().max()),
        )
    return dev


def cameras_plot(t: pd.DataFrame) -> Plot:
    def draw(fig: Figure) -> None:
        axes = fig.subplots(1, 2)
        for code, g in t.groupby("box code"):
            for ax, m in zip(axes, ("RE median (deg)", "TE median (m)")):
                q1, q3 = m.split(" median")[0] + " q1", m.split(" median")[0] + " q3"
                y = g[m].to_numpy()
                ax.errorbar(
                    g["focal scale"],
                    y,
                    yerr=np.vstack([y - g[q1], g[q3] - y]),
                    marker="o",
                    capsize=2,
                    label="ROI-normalised (as trained)" if code == "roi" else "pixel corners (ablation)",
                )
                ax.set_xscale("log")
                ax.set_xlabel("focal length / nuScenes-synth focal length")
                ax.set_ylabel(m.replace(" median", " (median)"))
        axes[0].legend(fontsize=6)
        fig.suptitle("Claim 3: feed-forward pose under other cameras")

    caption = "Median FF RE and TE against the focal scale; bars: quartiles."
    return Plot("plots/claim3_cameras", caption, (7.0, 2.8), draw)


class CameraInvariance(Claim):
    id = "3"
    experiment = (
        "SUP-NeRF demo model, feed-forward pose (3 refiner iterations from the random start) on the "
        "same nuScenes-synth val objects under other cameras: the focal length times A about the "
        "principal point (`--intrinsics-scale A`; a test-time transformation of the object table: K, "
        "the crop box and the lidar pixels transformed, the crops resampled; exact for a pinhole, and "
        "a change of image resolution at the same field of view is the same transformation), for "
        "A = 0.5..2 and the KITTI-synth and Waymo-synth focal lengths relative to nuScenes-synth. The "
        "refiner as trained (ROI-normalised box code) against a test-time ablation fed un-normalised "
        "corners (`--box-code pixels`: corners and shifts in pixels of the object's native camera; "
        "identical at A = 1). No training."
    )

    def plan(self, ctx: PlanContext) -> list[dict]:
        from supnerf_bench.run.config import TestTimeVariants

        scales = sorted({*FOCAL_SCALES, focal_ratio(ctx, "kitti"), focal_ratio(ctx, "waymo")})
        base = {"method": "supnerf", "data": ctx.tables["nuscenes"], "checkpoint": ckpt("supnerf"), **FF_ONLY}
        return [
            planned(
                self.id,
                f"focal-{a}-{code}",
                {"scale": a, "box_code": code, "camera": camera_name(a, ctx)},
                **base,
                limit=N_FF,
                variants=TestTimeVariants(intrinsics_scale=a, box_code=code),
            )
            for a in scales
            for code in ("roi", "pixels")
        ]

    def analyse(self, runs: ClaimsFolder, config: VerdictConfig) -> ClaimSection:
        s = ClaimSection(self.id, self.experiment)
        d = runs.claim(self.id)
        if d.empty:
            return s.not_run("no run of this claim finished")
        t = camera_rows(d)
        s.tables["claim3_cameras"] = t
        dev = deviations(t)
        s.plots.append(cameras_plot(t))
        if "roi" not in dev or "pixels" not in dev:
            return s.not_run("a box code or the native camera is missing")
        s.verdict = verdict_invariance(*dev["roi"], *dev["pixels"], config)
        roi = t[t["box code"] == "roi"]
        s.notes.append(
            f"ROI code: median TE between {roi['TE median (m)'].min():.2f} and {roi['TE median (m)'].max():.2f} m "
            "over the scales, not ordered by scale (resampling of the crops changes single objects); pixel "
            f"corners: {t[t['box code'] == 'pixels']['TE median (m)'].max():.1f} m at worst."
        )
        return s
