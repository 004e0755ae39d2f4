"""The Claims page: the paper's claims, each tested by one experiment on the embedded world, with a verdict.

``supbench report --claims DIR --out reports/claims`` reads ``DIR/claims_manifest.json`` (written by
``benchmarks/claims.py``: for each run its claim, condition and folder) and the results of those run
folders, and writes ``README.md`` and ``index.html``, ``tables/claim<k>.{md,csv}`` and
``plots/claim<k>*.{png,svg}``. Every verdict comes from a rule written here (the ``verdict_*``
functions: pure functions of the measured numbers, tested on hand-made ones) and shown on the page
with the number that decides it. Nothing is typed in by hand: a claim whose runs are missing is
listed as "not run".
"""

from __future__ import annotations

import html
import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from supnerf_bench.evaluation.conventions import FRONT_BACK_FLIP_DEG, iteration_label
from supnerf_bench.evaluation.summary import pose_spread
from supnerf_bench.fileio import InputFileError, checked_inside, read_json
from supnerf_bench.report.collect import admit_run_folder_files
from supnerf_bench.report.plots import STYLE, save_figure
from supnerf_bench.report.tables import inline_markdown

REPRODUCED, PARTLY, NOT_REPRODUCED, NOT_RUN = "reproduced", "partly", "not reproduced", "not run"
# A front/back flip: RE >= 150 degrees (defined in the conventions module, beside the pages' 90).
FLIP_DEG = FRONT_BACK_FLIP_DEG

CAVEAT = (
    "The models are the toolkit's small demo models (a few million parameters, trained for minutes on a "
    "CPU) and the data is the embedded synthetic world, not the paper's networks on real nuScenes, KITTI "
    "and Waymo: a verdict says whether the claim's *mechanism* shows here, with few objects, not whether "
    "the paper's numbers are right."
)

# The paper's words for each claim (paper/supnerf-eccv2024.tex), and the release notes' (release/FORMAT.md).
QUOTES: dict[str, list[tuple[str, str]]] = {
    "1": [
        (
            "Introduction (citing sec:GBP:impact)",
            "NeRF also struggles with large rotation errors. Sec. GBP:impact shows that NeRF typically requires "
            "the initial rotation error to be below 25 degrees, and the pose optimization cannot go lower than "
            "7 degrees.",
        ),
        (
            "Appendix sec:GBP:impact, setups (ii)-(v)",
            "(ii) ... using the default O2C pose choice. The rotation exhibits some improvement, but not beyond "
            "< 8 degrees. (iii) We test the rotation error at 0.4 radians, and while the rotation does improve, "
            "it appears to be unsatisfyingly slow ... (iv) Applying a longitudinal distance error with a ratio "
            "of 0.3, where T_o2c is randomly multiplied by a ratio of 0.7 or 1.3, does not effectively optimize "
            "the pose. ... (v) We conduct the same test as in (iv) using relative translation, which yields a "
            "certain amount of improvement in the translation, but it is still not satisfying",
        ),
    ],
    "2": [
        (
            "Appendix sec:GBP:impact, setup (i)",
            "To verify our claim on the coordinate frame choice, we conduct a NeRF pose optimization in C2O using "
            "an initial rotation error of 0.2 radians. As expected, the rotation does not show any improvement.",
        ),
        (
            "Appendix sec:coord:choice (supp:select:frame)",
            "in practice, which is also verified by our ablation study, P_o2c indeed performs better than P_c2o.",
        ),
    ],
    "3": [
        (
            "Introduction",
            "the introduction of a novel projected-box representation in the iterative update refinement also "
            "enhances the generalization to novel data since the representation makes the deep pose refiner "
            "independent from camera intrinsic parameters.",
        ),
        (
            "sec:method, Pose Estimation Module",
            "Since this representation makes the deep pose refiner's task independent from camera intrinsic "
            "parameters, it leads to better generalization to different testing domains",
        ),
    ],
    "4": [
        (
            "sec:method, Cross-task Shortcut; tab:ablation:model:training",
            "This shortcut turns the conflict into a cooperative relationship, enhancing the joint training of "
            "different modules ... tab:ablation:model:training shows that SC consistently improves SUP-NeRF "
            "across all metrics on nuScenes. (RE FF|50it: w/o SC 10.12|9.22, with SC 7.01|7.07 deg.)",
        )
    ],
    "5": [
        (
            "Appendix, Impact of freezing pose updating during NeRF (tab:exp:ablation:freeze:pose)",
            "the integrated optimization of pose and shape within the NeRF framework sometimes causes deviations "
            "in the estimated pose from the actual pose, confirming our feed-forward pose estimation have reached "
            "a high accuracy beyond NeRF's capability to refine. By halting the pose update mechanism within NeRF, "
            "we can avert such decreases in pose accuracy.",
        )
    ],
    "6": [
        (
            "Abstract; tab:exp:main:nusc, tab:exp:main:kitti, tab:exp:main:waymo",
            "SUP-NeRF exhibits exceptional cross-dataset generalization on the KITTI and Waymo datasets, "
            "surpassing prior methods with up to 50% reduction in rotation and translation error. (RE FF, "
            "nuScenes: AutoRF 87.52, SUP-NeRF 7.01 deg; KITTI 89.67 vs 6.79; Waymo 86.56 vs 10.01.)",
        )
    ],
    "7": [
        (
            "release/FORMAT.md sections 4, 5; SPEC 6",
            "the release never calls .eval() ... the encoder's BN normalises with the statistics of the single "
            "input image (batch of 1) ... r = matrix_to_axis_angle(R) + d[0:3] ... (an additive update of the "
            "rotation vector, not a composition) ... its PSNR sums the squared error over the three channels "
            "before averaging over pixels (about 4.77 dB below a per-channel mean for the same render), its DE "
            "compares ray distance with lidar z-depth",
        ),
        (
            "sec:method (the paper's text for the rotation update)",
            "we convert the axis-angle space 3D rotation back to SO(3), compose it with the previous rotation to "
            "compute the new rotation state",
        ),
    ],
    "8": [
        (
            "sec:exp, nuScenes results (tab:exp:main:nusc)",
            "SUP-NeRF outperforms two baselines, AutoRF and its combination with FCOS3D on nuScenes val set. "
            "(FF means: RE AutoRF+FCOS3D 9.77, SUP-NeRF 7.01 deg; TE 0.85 vs 0.68 m.)",
        )
    ],
}
TITLES = {
    "1": "NeRF pose refinement has a narrow basin",
    "2": "O2C beats C2O",
    "3": "The box code makes the refiner camera-invariant",
    "4": "The cross-task shortcut helps",
    "5": "Feed-forward pose is already beyond what NeRF refinement adds",
    "6": "SUP-NeRF's FF pose beats AutoRF from random starts, and generalises across datasets",
    "7": "Where the release departs from the paper",
    "8": "SUP-NeRF's FF pose beats AutoRF started from FCOS3D detections (the headline)",
}


class ClaimsError(ValueError):
    """A claims folder that cannot be read (no manifest, a run folder missing)."""


@dataclass
class Verdict:
    verdict: str
    decisive: str  # the number(s) that decide it
    rule: str  # the rule, in words, with its thresholds
    reason: str = ""  # why, where not reproduced


@dataclass
class ClaimSection:
    claim: str
    experiment: str
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    plots: list[tuple[str, str]] = field(default_factory=list)  # (stem relative to out, caption)
    verdict: Verdict | None = None
    seconds: float = 0.0
    runs: int = 0
    notes: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- the verdict rules


def verdict_basin(reduction_small: float, reduction_large: float, floor_deg: float) -> Verdict:
    """Claim 1. ``reduction_*``: median over conditions of the median per-object fraction of the initial
    rotation error that 50 iterations remove (starts in (0, 25] deg / >= 45 deg); ``floor_deg``: the
    lowest median final RE over starts >= 10 deg."""
    rule = (
        "basin: refinement removes >= 10% of the initial RE for starts of 5-25 deg and < 10% for starts "
        ">= 45 deg; floor: no start >= 10 deg ends below a median of 3.5 deg (half the paper's 7). "
        "Both: reproduced; one: partly; neither: not reproduced."
    )
    if any(math.isnan(x) for x in (reduction_small, reduction_large, floor_deg)):
        return Verdict(NOT_RUN, "-", rule, "the sweep lacks starts of 5-25 deg, >= 45 deg or >= 10 deg")
    basin = reduction_small >= 0.10 and reduction_large < 0.10
    floor = floor_deg >= 3.5
    decisive = (
        f"RE removed: {100 * reduction_small:.0f}% (starts <= 25 deg), {100 * reduction_large:.0f}% "
        f"(>= 45 deg); floor {floor_deg:.1f} deg"
    )
    reasons = []
    if not basin:
        reasons.append(
            "refinement does not help within 25 deg"
            if reduction_small < 0.10
            else "refinement still helps from 45 deg or more (a wide basin)"
        )
    if not floor:
        reasons.append(f"the optimisation reaches {floor_deg:.1f} deg, below the claimed floor")
    v = REPRODUCED if basin and floor else PARTLY if basin or floor else NOT_REPRODUCED
    return Verdict(v, decisive, rule, "; ".join(reasons))


def verdict_depth(reduction_absolute: float, reduction_relative: float) -> Verdict:
    """Claim 1, depth part: median per-object fraction of the initial TE removed by 50 iterations."""
    rule = (
        "absolute translation removes < 25% of a 0.7/1.3 depth error, relative translation removes more "
        "than absolute. Both: reproduced; one: partly; neither: not reproduced."
    )
    if math.isnan(reduction_absolute) or math.isnan(reduction_relative):
        return Verdict(NOT_RUN, "-", rule, "a translation parametrisation was not run")
    a, b = reduction_absolute < 0.25, reduction_relative > reduction_absolute
    decisive = f"TE removed: absolute {100 * reduction_absolute:.0f}%, relative {100 * reduction_relative:.0f}%"
    reasons = []
    if not a:
        reasons.append("absolute translation does recover the depth")
    if not b:
        reasons.append("relative translation does no better")
    return Verdict(REPRODUCED if a and b else PARTLY if a or b else NOT_REPRODUCED, decisive, rule, "; ".join(reasons))


def verdict_frames(o2c_wins: int, matched: int) -> Verdict:
    """Claim 2: in how many of the ``matched`` conditions O2C ends with the lower median error."""
    rule = (
        "O2C ends with the lower median error (RE for rotation starts, TE for depth starts) in >= 75% of "
        "the matched conditions: reproduced; >= 50%: partly; else not reproduced."
    )
    share = o2c_wins / matched if matched else math.nan
    v = NOT_RUN if not matched else REPRODUCED if share >= 0.75 else PARTLY if share >= 0.5 else NOT_REPRODUCED
    return Verdict(
        v,
        f"O2C lower in {o2c_wins} of {matched} conditions",
        rule,
        "" if v in (REPRODUCED, NOT_RUN) else "C2O does as well or better in the other conditions",
    )


def verdict_invariance(roi_re: float, roi_te: float, px_re: float, px_te: float) -> Verdict:
    """Claim 3. Largest deviation over focal scales from the native camera (scale 1): of the median RE
    (deg) and of the median TE (relative), for the trained ROI box code and the pixel-corner ablation."""
    rule = (
        "flat: every focal scale keeps the median RE within 2 deg and the median TE within 10% of the native "
        "camera's. ROI code flat and pixel code not: reproduced; both flat, or the ROI code at least twice "
        "as flat in TE: partly; else not reproduced."
    )
    flat = roi_re <= 2.0 and roi_te <= 0.10
    flat_px = px_re <= 2.0 and px_te <= 0.10
    decisive = (
        f"max deviation, ROI code: RE {roi_re:.1f} deg, TE {100 * roi_te:.0f}%; pixel code: "
        f"RE {px_re:.1f} deg, TE {100 * px_te:.0f}%"
    )
    if flat and not flat_px:
        return Verdict(REPRODUCED, decisive, rule)
    if flat or roi_te * 2 <= px_te:
        return Verdict(
            PARTLY,
            decisive,
            rule,
            "the pixel-corner ablation is flat too"
            if flat
            else "the ROI code is not flat, though flatter than pixel corners",
        )
    return Verdict(NOT_REPRODUCED, decisive, rule, "the ROI-normalised code is not flatter than pixel corners")


def verdict_shortcut(re_ff: tuple[float, float], re_50: tuple[float, float]) -> Verdict:
    """Claim 4: mean RE (w/o shortcut, with shortcut) at FF and at 50 iterations."""
    rule = (
        "with the shortcut the mean RE is >= 10% lower at FF and at 50it: reproduced; lower at one of them "
        "(or by < 10% at both): partly; else not reproduced."
    )
    g_ff = (re_ff[0] - re_ff[1]) / re_ff[0]
    g_50 = (re_50[0] - re_50[1]) / re_50[0]
    decisive = (
        f"RE w/o SC -> SC: FF {re_ff[0]:.1f} -> {re_ff[1]:.1f} deg ({100 * g_ff:+.0f}%), 50it "
        f"{re_50[0]:.1f} -> {re_50[1]:.1f} deg ({100 * g_50:+.0f}%)"
    )
    if g_ff >= 0.10 and g_50 >= 0.10:
        return Verdict(REPRODUCED, decisive, rule)
    if g_ff > 0 or g_50 > 0:
        return Verdict(PARTLY, decisive, rule, "the gain is small or at one stage only")
    return Verdict(NOT_REPRODUCED, decisive, rule, "the model without the shortcut is as good or better")


def verdict_freeze(gains: dict[str, tuple[float, float]]) -> Verdict:
    """Claim 5. Per dataset, the fraction of the FF rotation and translation error that 50 iterations of
    NeRF refinement remove (``(RE_FF - RE_50) / RE_FF``, same for TE; negative: refinement made it worse)."""
    rule = (
        "NeRF refinement adds nothing on a dataset when it removes < 10% of the FF RE and < 10% of the FF TE. "
        "All datasets: reproduced; some: partly; none: not reproduced."
    )
    holds = {ds: re < 0.10 and te < 0.10 for ds, (re, te) in gains.items()}
    decisive = "; ".join(f"{ds}: RE {100 * re:+.0f}%, TE {100 * te:+.0f}%" for ds, (re, te) in gains.items())
    n = sum(holds.values())
    v = REPRODUCED if n == len(holds) else PARTLY if n else NOT_REPRODUCED
    return Verdict(
        v,
        "removed by 50it: " + decisive,
        rule,
        ""
        if v == REPRODUCED
        else "refinement improves the pose on " + ", ".join(ds for ds, h in holds.items() if not h),
    )


def verdict_ff_vs_autorf(per_dataset: dict[str, tuple[float, float, float, float]]) -> Verdict:
    """Claim 6. Per dataset: (SUP-NeRF FF median RE, AutoRF 50it median RE, SUP-NeRF FF median TE,
    AutoRF 50it median TE) on the same objects."""
    rule = (
        "SUP-NeRF's FF median RE and TE both below AutoRF's after 50 iterations from random starts, on the "
        "same objects: on all three datasets: reproduced; on some: partly; on none: not reproduced."
    )
    wins = {ds: s_re < a_re and s_te < a_te for ds, (s_re, a_re, s_te, a_te) in per_dataset.items()}
    decisive = "; ".join(
        f"{ds}: RE {s_re:.1f} vs {a_re:.1f} deg, TE {s_te:.2f} vs {a_te:.2f} m"
        for ds, (s_re, a_re, s_te, a_te) in per_dataset.items()
    )
    n = sum(wins.values())
    v = REPRODUCED if n == len(wins) == 3 else PARTLY if n else NOT_REPRODUCED
    return Verdict(
        v,
        decisive,
        rule,
        ""
        if v == REPRODUCED
        else "not better on " + (", ".join(ds for ds, w in wins.items() if not w) or "every dataset (some not run)"),
    )


def verdict_headline(sup: dict[str, float], fcos: dict[str, float]) -> Verdict:
    """Claim 8. ``sup`` and ``fcos``: SUP-NeRF FF and AutoRF+FCOS3D FF on the same objects, keys
    ``re_mean``, ``re_median`` (deg), ``te_mean``, ``te_median`` (m)."""
    rule = (
        "SUP-NeRF's FF RE and TE each below AutoRF+FCOS3D's FF, in the mean (what the paper reports) and in "
        "the median, on the same objects: all four: reproduced; some: partly; none: not reproduced."
    )
    keys = ("re_mean", "re_median", "te_mean", "te_median")
    if not all(math.isfinite(sup.get(k, math.nan)) and math.isfinite(fcos.get(k, math.nan)) for k in keys):
        return Verdict(NOT_RUN, "-", rule, "a statistic is missing or not finite")
    wins = {k: sup[k] < fcos[k] for k in keys}
    decisive = (
        f"RE mean {sup['re_mean']:.1f} vs {fcos['re_mean']:.1f} deg, median {sup['re_median']:.1f} vs "
        f"{fcos['re_median']:.1f}; TE mean {sup['te_mean']:.2f} vs {fcos['te_mean']:.2f} m, median "
        f"{sup['te_median']:.2f} vs {fcos['te_median']:.2f}"
    )
    n = sum(wins.values())
    v = REPRODUCED if n == len(keys) else PARTLY if n else NOT_REPRODUCED
    names = {"re_mean": "RE mean", "re_median": "RE median", "te_mean": "TE mean", "te_median": "TE median"}
    return Verdict(
        v,
        decisive,
        rule,
        "" if v == REPRODUCED else "not below on " + ", ".join(names[k] for k, w in wins.items() if not w),
    )


def verdict_departures(sizes: dict[str, tuple[float, float]]) -> Verdict:
    """Claim 7. Per departure: (measured size, the size below which it counts as negligible)."""
    rule = (
        "a departure is measurable when its effect exceeds its threshold (shown per row). All measurable: "
        "reproduced (the release's conventions change the numbers); some: partly; none: not reproduced."
    )
    big = {k: abs(s) > t for k, (s, t) in sizes.items()}
    n = sum(big.values())
    v = REPRODUCED if n == len(big) else PARTLY if n else NOT_REPRODUCED
    return Verdict(
        v,
        f"{n} of {len(big)} departures measurable",
        rule,
        "" if v == REPRODUCED else "negligible here: " + ", ".join(k for k, b in big.items() if not b),
    )


# --------------------------------------------------------------------------- loading


def load_manifest(folder: Path) -> dict:
    path = Path(folder) / "claims_manifest.json"
    if not path.is_file():
        raise ClaimsError(f"{path}: not found (benchmarks/claims.py writes it)")
    return read_json(path, ClaimsError)


def load_runs(folder: Path, manifest: dict) -> pd.DataFrame:
    """One row per (run, object, iteration): the manifest's claim, name and condition with the results."""
    from supnerf_bench.run.folder import read_result_parts, result_parts

    frames = []
    for key, entry in manifest.get("runs", {}).items():
        run = Path(folder) / "runs" / f"c{entry['claim']}" / entry["name"]
        if not (run / "run.json").is_file():
            continue  # an interrupted run: its claim shows what finished
        # The manifest's names and the run folders are read under the reading rule, as --results are.
        try:
            checked_inside(folder, run.relative_to(folder) / "run.json", max_bytes=None)
        except InputFileError as exc:
            raise ClaimsError(str(exc)) from None
        admit_run_folder_files(run)
        parts = result_parts(run)
        cols = [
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
        t = read_result_parts(parts, cols).to_pandas()
        t["claim"], t["name"], t["key"] = entry["claim"], entry["name"], key
        for k, v in entry.get("condition", {}).items():
            t[f"c_{k}"] = v
        frames.append(t)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _q(x: pd.Series) -> dict[str, float]:
    x = x.astype(float)
    return {
        "n": int(x.notna().sum()),
        "median": float(x.median()),
        "q1": float(x.quantile(0.25)),
        "q3": float(x.quantile(0.75)),
        "mean": float(x.mean()),
    }


def _pose_spread(f: pd.DataFrame) -> dict[str, float]:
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


def _run(df: pd.DataFrame, name: str, claim: str) -> pd.DataFrame:
    return df[(df["name"] == name) & (df["claim"] == claim)]


def _at(df: pd.DataFrame, k: int) -> pd.DataFrame:
    return df[df.iteration == k].set_index("object_id").sort_index()


def _de(g: pd.DataFrame) -> float:
    n = g.depth_points.sum()
    return float(g.depth_error_sum.sum() / n) if n else math.nan


# --------------------------------------------------------------------------- the claims


def _reduction(g: pd.DataFrame, metric: str) -> pd.Series:
    """Per object: the fraction of the iteration-0 error that the last iteration removed."""
    first, last = _at(g, 0)[metric], _at(g, int(g.iteration.max()))[metric]
    return (first - last) / first.where(first > 0)


def claim_sweep(df: pd.DataFrame, frame: str, claim: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The rotation and depth sweeps of one frame: per condition, initial and final error with the spread."""
    d = df[(df.claim == claim) & (df.get("c_frame") == frame)] if "c_frame" in df else df.iloc[:0]
    rot_rows, depth_rows = [], []
    for name, g in d.groupby("name"):
        kmax = int(g.iteration.max())
        c = g.iloc[0]
        if c.c_perturbation == "rotation":
            fin = _q(_at(g, kmax).rot_error_deg)
            red = _reduction(g, "rot_error_deg") if c.c_deg > 0 else pd.Series(dtype=float)
            rot_rows.append(
                {
                    "frame": frame,
                    "axis": c.c_axis,
                    "initial RE (deg)": float(c.c_deg),
                    "objects": fin["n"],
                    "final RE median": fin["median"],
                    "final RE q1": fin["q1"],
                    "final RE q3": fin["q3"],
                    "final RE mean": fin["mean"],
                    "RE removed (median)": float(red.median()) if len(red) else math.nan,
                    "final TE median (m)": _q(_at(g, kmax).trans_error_m)["median"],
                    "iterations": kmax,
                }
            )
        else:
            ini, fin = _q(_at(g, 0).trans_error_m), _q(_at(g, kmax).trans_error_m)
            depth_rows.append(
                {
                    "frame": frame,
                    "translation": c.c_translation,
                    "depth ratio": float(c.c_ratio),
                    "objects": fin["n"],
                    "initial TE median (m)": ini["median"],
                    "final TE median (m)": fin["median"],
                    "final TE q1": fin["q1"],
                    "final TE q3": fin["q3"],
                    "TE removed (median)": float(_reduction(g, "trans_error_m").median()),
                    "final RE median (deg)": _q(_at(g, kmax).rot_error_deg)["median"],
                    "iterations": kmax,
                }
            )
    rot = pd.DataFrame(rot_rows)
    if len(rot):
        rot = rot.sort_values(["axis", "initial RE (deg)"], ascending=[False, True]).reset_index(drop=True)
    return rot, pd.DataFrame(depth_rows)


def _plot_sweep(out: Path, stem: str, rots: list[pd.DataFrame], title: str) -> None:
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(5.2, 3.6))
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
        fig.tight_layout()
        save_figure(fig, out / stem)


def section_claim1(df: pd.DataFrame, out: Path) -> ClaimSection:
    s = ClaimSection(
        "1",
        "AutoRF demo model (NeRF only: its pose moves by gradients alone), FF codes, test-time "
        "optimisation (50 iterations, O2C, lr 0.01 on the pose) started from the true pose perturbed by "
        "a controlled rotation (about the object's vertical axis; about a random axis per object) or "
        "a controlled depth ratio 0.7/1.3 (absolute translation in metres, and the relative "
        "parametrisation: image position + log depth). Same nuScenes-synth val objects in every "
        "condition (`--init gt --init-rotation-deg X --init-axis vertical|random`, "
        "`--init-depth-ratio R [--pose-translation relative]`).",
    )
    rot, depth = claim_sweep(df, "o2c", "1")
    if rot.empty:
        s.verdict = Verdict(NOT_RUN, "-", "-", "no run of this claim finished")
        return s
    s.tables["claim1_rotation"] = rot
    if len(depth):
        s.tables["claim1_depth"] = depth
    _plot_sweep(out, "plots/claim1_basin", [rot], "Claim 1: final vs initial rotation error (O2C)")
    s.plots.append(
        ("plots/claim1_basin", "Median RE after 50 iterations against the initial RE; bars: quartiles over objects.")
    )
    r = rot[rot["initial RE (deg)"] > 0]
    small = r[r["initial RE (deg)"] <= 25]["RE removed (median)"].median()
    large = r[r["initial RE (deg)"] >= 45]["RE removed (median)"].median()
    floor = r[r["initial RE (deg)"] >= 10]["final RE median"].min()
    s.verdict = verdict_basin(float(small), float(large), float(floor))
    if len(depth):
        a = depth[depth.translation == "absolute"]["TE removed (median)"].median()
        b = depth[depth.translation == "relative"]["TE removed (median)"].median()
        vd = verdict_depth(float(a), float(b))
        s.notes.append(
            f"Depth part (setups iv-v): **{vd.verdict}**: {vd.decisive}. Rule: {vd.rule}"
            + (f" Reason: {vd.reason}." if vd.reason else "")
        )
    return s


def section_claim2(df: pd.DataFrame, out: Path) -> ClaimSection:
    s = ClaimSection(
        "2",
        "The sweep of claim 1 with the pose parametrised in C2O (`--pose-frame c2o`: the camera's "
        "rotation and position in the object frame are the variables, turned into O2C to render); a "
        "subset of its conditions (compute), the same objects and iterations.",
    )
    o_rot, o_depth = claim_sweep(df, "o2c", "1")
    c_rot, c_depth = claim_sweep(df, "c2o", "2")
    if c_rot.empty or o_rot.empty:
        s.verdict = Verdict(NOT_RUN, "-", "-", "no C2O run finished")
        return s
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
    t = pd.DataFrame(rows)
    s.tables["claim2_frames"] = t
    _plot_sweep(
        out,
        "plots/claim2_frames",
        [o_rot[o_rot["initial RE (deg)"] <= c_rot["initial RE (deg)"].max()], c_rot],
        "Claim 2: O2C vs C2O",
    )
    s.plots.append(
        (
            "plots/claim2_frames",
            "Median RE after 50 iterations against the initial RE, O2C (circles) and C2O (squares); bars: quartiles.",
        )
    )
    wins = int((t["O2C final median"] < t["C2O final median"]).sum()) if len(t) else 0
    s.verdict = verdict_frames(wins, len(t))
    return s


def section_claim3(df: pd.DataFrame, out: Path) -> ClaimSection:
    s = ClaimSection(
        "3",
        "SUP-NeRF demo model, feed-forward pose (3 refiner iterations from the random start) on the "
        "same nuScenes-synth val objects under other cameras: the focal length times A about the "
        "principal point (`--intrinsics-scale A`; a test-time transformation of the object table: K, "
        "the crop box and the lidar pixels transformed, the crops resampled; exact for a pinhole, and "
        "a change of image resolution at the same field of view is the same transformation), for "
        "A = 0.5..2 and the KITTI-synth and Waymo-synth focal lengths relative to nuScenes-synth. The "
        "refiner as trained (ROI-normalised box code) against a test-time ablation fed un-normalised "
        "corners (`--box-code pixels`: corners and shifts in pixels of the object's native camera; "
        "identical at A = 1). No training.",
    )
    d = df[df.claim == "3"]
    if d.empty:
        s.verdict = Verdict(NOT_RUN, "-", "-", "no run of this claim finished")
        return s
    rows = []
    for (a, code), g in d.groupby(["c_scale", "c_box_code"]):
        f = _at(g, 0)
        re, te = _q(f.rot_error_deg), _q(f.trans_error_m)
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
    t = pd.DataFrame(rows).sort_values(["box code", "focal scale"], ascending=[False, True]).reset_index(drop=True)
    s.tables["claim3_cameras"] = t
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
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(7.0, 2.8))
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
        fig.tight_layout()
        save_figure(fig, out / "plots/claim3_cameras")
    s.plots.append(("plots/claim3_cameras", "Median FF RE and TE against the focal scale; bars: quartiles."))
    if "roi" in dev and "pixels" in dev:
        s.verdict = verdict_invariance(*dev["roi"], *dev["pixels"])
        roi = t[t["box code"] == "roi"]
        s.notes.append(
            f"ROI code: median TE between {roi['TE median (m)'].min():.2f} and {roi['TE median (m)'].max():.2f} m "
            "over the scales, not ordered by scale (resampling of the crops changes single objects); pixel "
            f"corners: {t[t['box code'] == 'pixels']['TE median (m)'].max():.1f} m at worst."
        )
    else:
        s.verdict = Verdict(NOT_RUN, "-", "-", "a box code or the native camera is missing")
    return s


def _summary_row(g: pd.DataFrame, k: int) -> dict:
    f = _at(g, k)
    return {
        "objects": len(f),
        "PSNR": float(f.psnr.mean()),
        "DE (m)": _de(f),
        "RE mean (deg)": float(f.rot_error_deg.mean()),
        "RE median (deg)": float(f.rot_error_deg.median()),
        "TE mean (m)": float(f.trans_error_m.mean()),
        "TE median (m)": float(f.trans_error_m.median()),
    }


def section_claim4(df: pd.DataFrame, out: Path, manifest: dict) -> ClaimSection:
    tr = manifest.get("trainings", {})
    steps = {k: v.get("steps") for k, v in tr.items()}
    s = ClaimSection(
        "4",
        "The demo configuration trained twice from scratch (a short training: "
        f"{steps.get('sc', '?')} steps, `benchmarks/claims-supnerf-short.yaml`), on the same data "
        "(nuScenes-synth train split of the mini world) with the same seed, with and without the "
        "cross-task shortcut (`supbench train --no-shortcut`); then FF on the val objects and FF + 50 "
        "iterations on a subset.",
    )
    d = df[df.claim == "4"]
    rows = []
    for (model, stage), g in d.groupby(["c_model", "c_stage"]):
        for k in sorted(g.iteration.unique()):
            if stage == "ff" or k > 0:
                rows.append(
                    {
                        "model": "with shortcut" if model == "sc" else "w/o shortcut",
                        "stage": stage,
                        "iteration": iteration_label(k),
                        **_summary_row(g, int(k)),
                    }
                )
    if not rows:
        s.verdict = Verdict(NOT_RUN, "-", "-", "the trainings or their runs did not finish")
        return s
    t = pd.DataFrame(rows)
    s.tables["claim4_shortcut"] = t
    for v in ("sc", "nosc"):
        if v in tr:
            s.notes.append(
                f"Training {'with' if v == 'sc' else 'without'} the shortcut: {tr[v].get('steps')} steps in "
                f"{tr[v].get('seconds') or float('nan'):.0f} s on one thread."
            )
    try:
        ff = {
            m: t[(t.model == m) & (t.stage == "ff")]["RE mean (deg)"].iloc[0] for m in ("w/o shortcut", "with shortcut")
        }
        last = t[t.stage == "tto"].iteration.map(lambda x: int(x[:-2])).max()
        r50 = {
            m: t[(t.model == m) & (t.stage == "tto") & (t.iteration == f"{last}it")]["RE mean (deg)"].iloc[0]
            for m in ("w/o shortcut", "with shortcut")
        }
    except (IndexError, ValueError):
        s.verdict = Verdict(NOT_RUN, "-", "-", "one of the four runs is missing")
        return s
    s.verdict = verdict_shortcut((ff["w/o shortcut"], ff["with shortcut"]), (r50["w/o shortcut"], r50["with shortcut"]))
    med = {
        m: t[(t.model == m) & (t.stage == "ff")]["RE median (deg)"].iloc[0] for m in ("w/o shortcut", "with shortcut")
    }
    s.notes.append(
        f"Both short trainings are far from converged (FF RE median {med['w/o shortcut']:.1f} deg without, "
        f"{med['with shortcut']:.1f} deg with the shortcut; the 3000-step demo checkpoint: the FF runs of "
        "claim 3 at scale 1): one seed of undertrained models, so a difference of this size says little."
    )
    return s


def section_claim5(df: pd.DataFrame, out: Path) -> ClaimSection:
    s = ClaimSection(
        "5",
        "SUP-NeRF demo model, FF + 50 iterations, with and without `--freeze-pose` (PF: codes "
        "optimised, pose kept at FF), on the same objects of each dataset (nuScenes-synth val; KITTI-synth "
        "and Waymo-synth: cross-dataset, the model trained on nuScenes-synth).",
    )
    d = df[df.claim == "5"]
    if d.empty:
        s.verdict = Verdict(NOT_RUN, "-", "-", "no run of this claim finished")
        return s
    rows, gains = [], {}
    for ds in ("nuscenes", "kitti", "waymo"):
        for pf in (False, True):
            g = d[(d.c_dataset == ds) & (d.c_freeze_pose == pf)]
            if g.empty:
                continue
            for k in sorted(g.iteration.unique()):
                rows.append(
                    {
                        "dataset": ds,
                        "pose": "frozen (PF)" if pf else "optimised",
                        "iteration": iteration_label(k),
                        **_summary_row(g, int(k)),
                    }
                )
        g = d[(d.c_dataset == ds) & (d.c_freeze_pose == False)]  # noqa: E712 (a pandas mask)
        if len(g):
            k = int(g.iteration.max())
            ff, last = _at(g, 0), _at(g, k)
            gains[ds] = (
                float((ff.rot_error_deg.mean() - last.rot_error_deg.mean()) / ff.rot_error_deg.mean()),
                float((ff.trans_error_m.mean() - last.trans_error_m.mean()) / ff.trans_error_m.mean()),
            )
    t = pd.DataFrame(rows)
    s.tables["claim5_freeze"] = t
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(7.0, 2.6))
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
        fig.tight_layout()
        save_figure(fig, out / "plots/claim5_freeze")
    s.plots.append(("plots/claim5_freeze", "Means over the objects against iteration; dashed: pose frozen."))
    s.verdict = verdict_freeze(gains)
    return s


def section_claim6(df: pd.DataFrame, out: Path) -> ClaimSection:
    s = ClaimSection(
        "6",
        "From the runs of claim 5 (SUP-NeRF FF) and AutoRF from its random starts (FF + 50 "
        "iterations) on the same objects of each dataset, plus SUP-NeRF FF on a larger draw of objects "
        f"for its spread. Flip: RE >= {FLIP_DEG:.0f} deg (the car's front taken for its back).",
    )
    d5, d6 = df[(df.claim == "5")], df[df.claim == "6"]
    if d6.empty:
        s.verdict = Verdict(NOT_RUN, "-", "-", "no run of this claim finished")
        return s
    rows, paired = [], {}
    for ds in ("nuscenes", "kitti", "waymo"):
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
            rows.append({"dataset": ds, "method": label, **_pose_spread(_at(g, k))})
        if len(sup) and len(arf):
            a, b = _at(sup, 0), _at(arf, int(arf.iteration.max()))
            common = a.index.intersection(b.index)
            paired[ds] = (
                float(a.loc[common].rot_error_deg.median()),
                float(b.loc[common].rot_error_deg.median()),
                float(a.loc[common].trans_error_m.median()),
                float(b.loc[common].trans_error_m.median()),
            )
    t = pd.DataFrame(rows)
    s.tables["claim6_spread"] = t
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(7.0, 2.8))
        ax = fig.subplots()
        data, labels = [], []
        for ds in ("nuscenes", "kitti", "waymo"):
            for label, g, k in (
                ("SUP FF", d6[(d6.c_dataset == ds) & (d6.c_method == "supnerf")], 0),
                ("AutoRF 50it", d6[(d6.c_dataset == ds) & (d6.c_method == "autorf")], None),
            ):
                if len(g):
                    data.append(_at(g, int(g.iteration.max()) if k is None else k).rot_error_deg.to_numpy())
                    labels.append(f"{ds}\n{label}")
        if data:
            ax.boxplot(data, showfliers=True)
            ax.set_xticks(range(1, len(labels) + 1), labels)
        ax.set_ylabel("RE (deg)")
        ax.set_title("Claim 6: rotation error spread, SUP-NeRF FF vs AutoRF from random starts")
        fig.tight_layout()
        save_figure(fig, out / "plots/claim6_spread")
    s.plots.append(("plots/claim6_spread", "RE over objects per dataset (box: quartiles, whiskers 1.5 IQR)."))
    s.verdict = verdict_ff_vs_autorf(paired) if paired else Verdict(NOT_RUN, "-", "-", "no paired runs")
    return s


def section_claim7(df: pd.DataFrame, out: Path) -> ClaimSection:
    s = ClaimSection(
        "7",
        "SUP-NeRF demo model on nuScenes-synth val, each departure of the release alone against the "
        "toolkit's default, on the same objects: `--encoder-bn per-image` (BatchNorm statistics of each "
        "image, the release) vs running statistics; `--refiner-rotation-update additive` (rotation "
        "vectors added, the release) vs composed; `--depth-metric ray` (ray distance against lidar "
        "z-depth, the release) vs z-depth; the PSNR convention from the same renders.",
    )
    d = df[df.claim == "7"]
    base = _run(df, "baseline-ff", "7")
    if base.empty:
        s.verdict = Verdict(NOT_RUN, "-", "-", "the baseline run did not finish")
        return s
    b0 = _at(base, 0)
    rows, sizes = [], {}

    def paired(name: str) -> pd.DataFrame | None:
        g = _run(d, name, "7")
        return None if g.empty else _at(g, 0).loc[b0.index.intersection(_at(g, 0).index)]

    for name, label, thr in (
        ("bn-per-image-ff", "BatchNorm per image vs running statistics (FF)", 0.5),
        ("additive-ff", "additive vs composed refiner rotation update (FF)", 0.1),
    ):
        v = paired(name)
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
    offset = 10 * math.log10(3.0)
    rows.append(
        {
            "departure": "PSNR: channel-summed vs per-channel mean squared error",
            "objects": len(b0),
            "mean dPSNR (dB)": -offset,
            "threshold": "|dPSNR| > 0.01 dB",
            "note": f"an identity: the summed error is 3x the mean, so every object's PSNR drops by "
            f"10 log10 3 = {offset:.3f} dB (mean PSNR {b0.psnr.mean():.2f} -> {b0.psnr.mean() - offset:.2f} dB)",
        }
    )
    sizes["PSNR convention"] = (offset, 0.01)
    v = paired("ray-depth-ff")
    if v is not None:
        dde = _de(v) - _de(b0.loc[v.index])
        rows.append(
            {
                "departure": "DE: ray distance vs z-depth against lidar z-depth (FF)",
                "objects": len(v),
                "mean dDE (m)": dde,
                "threshold": "|dDE| > 0.005 m",
                "note": f"DE {_de(b0.loc[v.index]):.3f} -> {_de(v):.3f} m",
            }
        )
        sizes["DE convention (FF)"] = (dde, 0.005)
    tto, ref = _run(d, "ray-depth-tto", "7"), df[(df.claim == "5") & (df.name == "nuscenes-supnerf")]
    if len(tto) and len(ref):
        k = int(tto.iteration.max())
        a, b = _at(tto, k), _at(ref, k)
        common = a.index.intersection(b.index)
        dde = _de(a.loc[common]) - _de(b.loc[common])
        rows.append(
            {
                "departure": f"DE: ray distance vs z-depth ({k}it)",
                "objects": len(common),
                "mean dDE (m)": dde,
                "threshold": "|dDE| > 0.005 m",
                "note": f"DE {_de(b.loc[common]):.3f} -> {_de(a.loc[common]):.3f} m",
            }
        )
    s.tables["claim7_departures"] = pd.DataFrame(rows)
    s.notes.append(
        "The demo checkpoint was trained with BatchNorm running statistics and composed rotation updates: "
        "these rows measure what switching to the release's choice at test time does to that model, not "
        "the difference between two models each trained its own way."
    )
    s.verdict = verdict_departures(sizes)
    return s


def section_claim8(df: pd.DataFrame, out: Path) -> ClaimSection:
    s = ClaimSection(
        "8",
        "SUP-NeRF demo model and AutoRF demo model started from the world's simulated FCOS3D detections "
        "(true boxes with noise), both feed-forward only, on the same objects of nuScenes-synth val, masks "
        f"as the claims' table has them. Flip: RE >= {FLIP_DEG:.0f} deg.",
    )
    d = df[df.claim == "8"]
    sup, fcos = _run(d, "nuscenes-supnerf-ff", "8"), _run(d, "nuscenes-autorf-fcos-ff", "8")
    if sup.empty or fcos.empty:
        s.verdict = Verdict(NOT_RUN, "-", "-", "one of the two runs did not finish")
        return s
    a, b = _at(sup, 0), _at(fcos, 0)
    common = a.index.intersection(b.index)
    stats, rows = {}, []
    for label, f in (("SUP-NeRF FF", a.loc[common]), ("AutoRF+FCOS3D FF", b.loc[common])):
        row = _pose_spread(f)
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


# --------------------------------------------------------------------------- pages


def _fmt(v: object) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)


def _md_table(t: pd.DataFrame) -> str:
    cols = [str(c).replace("|", "\\|") for c in t.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join(":--" if i == 0 else ":-:" for i in range(len(cols))) + "|"]
    lines += ["| " + " | ".join(_fmt(v).replace("|", "\\|") for v in r) + " |" for r in t.itertuples(index=False)]
    return "\n".join(lines)


def _html_table(t: pd.DataFrame) -> str:
    e = html.escape
    head = "".join(f"<th>{e(str(c))}</th>" for c in t.columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{inline_markdown(_fmt(v))}</td>" for v in r) + "</tr>" for r in t.itertuples(index=False)
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def build_sections(folder: Path, out: Path) -> tuple[list[ClaimSection], dict]:
    manifest = load_manifest(folder)
    df = load_runs(folder, manifest)
    builders: dict[str, Callable] = {
        "1": section_claim1,
        "2": section_claim2,
        "3": section_claim3,
        "4": lambda d, o: section_claim4(d, o, manifest),
        "5": section_claim5,
        "6": section_claim6,
        "7": section_claim7,
        "8": section_claim8,
    }
    sections = []
    for claim, build in builders.items():
        if df.empty or not (df.claim == claim).any():
            continue  # listed as "not run" below
        sections.append(build(df, out))
    done = {c: s for c, s in ((s.claim, s) for s in sections)}
    for c in QUOTES:
        if c not in done:
            sections.append(ClaimSection(c, "-", verdict=Verdict(NOT_RUN, "-", "-", "no run of this claim finished")))
    sections.sort(key=lambda s: int(s.claim))
    for s in sections:
        entries = [e for e in manifest.get("runs", {}).values() if e["claim"] == s.claim]
        s.runs = len(entries)
        s.seconds = sum(float(e.get("seconds") or 0) for e in entries)
        if s.claim == "4":
            s.seconds += sum(float(t.get("seconds") or 0) for t in manifest.get("trainings", {}).values())
        if s.claim == "6":
            s.notes.append("Shares the SUP-NeRF runs of claim 5 (their time is counted there).")
    return sections, manifest


def _summary_rows(sections: list[ClaimSection]) -> list[list[str]]:
    return [
        [
            s.claim,
            TITLES[s.claim],
            s.verdict.decisive if s.verdict else "-",
            s.verdict.verdict if s.verdict else NOT_RUN,
            f"{s.runs}",
            f"{s.seconds / 60:.1f}",
        ]
        for s in sections
    ]


SUMMARY_HEAD = ["claim", "statement", "decisive number", "verdict", "runs", "minutes (1 thread)"]


def readme(sections: list[ClaimSection], manifest: dict) -> str:
    lines = [
        "# The paper's claims, tested on the embedded synthetic world",
        "",
        "Written by `supbench report --claims` from the run folders of `benchmarks/claims.py` "
        "(docs/claims.md says how to rerun it). Each claim: the paper's words, the experiment, its table and "
        "plot, and a verdict from a rule written in `supnerf_bench/report/claims.py`.",
        "",
        f"**Caveat.** {CAVEAT}",
        "",
        "## Verdicts",
        "",
        _md_table(pd.DataFrame(_summary_rows(sections), columns=SUMMARY_HEAD)),
        "",
        _setup_text(manifest),
        "",
    ]
    for s in sections:
        lines += [f"## Claim {s.claim}: {TITLES[s.claim]}", ""]
        for where, quote in QUOTES[s.claim]:
            lines += [f"> {quote}", ">", f"> -- {where}", ""]
        lines += [f"**Experiment.** {s.experiment}", ""]
        for name, t in s.tables.items():
            lines += [f"Table `{name}` ([csv](tables/{name}.csv)):", "", _md_table(t), ""]
        for stem, cap in s.plots:
            lines += [f"![{cap}]({stem}.png)", "", f"*{cap}* ([SVG]({stem}.svg))", ""]
        for n in s.notes:
            lines += [n, ""]
        v = s.verdict
        lines += [f"**Verdict: {v.verdict}.** Decisive: {v.decisive}.", "", f"Rule: {v.rule}", ""]
        if v.reason:
            lines += [f"Reason: {v.reason}.", ""]
        lines += [f"Runs: {s.runs}, {s.seconds / 60:.1f} min of one thread.", ""]
    return "\n".join(lines)


def _setup_text(manifest: dict) -> str:
    o = manifest.get("objects", {})
    runs = sum(float(e.get("seconds") or 0) for e in manifest.get("runs", {}).values())
    trains = sum(float(t.get("seconds") or 0) for t in manifest.get("trainings", {}).values())
    return (
        f"Compute: {len(manifest.get('runs', {}))} runs in {runs / 60:.1f} min and "
        f"{len(manifest.get('trainings', {}))} trainings in {trains / 60:.1f} min, one thread each, on "
        f"{manifest.get('machine', '?')} shared with other "
        "sessions (wall-clock seconds of each run, so a busy machine inflates them). "
        f"Setup: the mini synthetic world (seed 0); objects drawn once per claim with seed 0: {o.get('sweep')} "
        f"per condition in the sweeps of claims 1-2, {o.get('tto')} per run of FF + 50 iterations (claims 4-7), "
        f"{o.get('ff')} per FF-only run (claims 3, 4, 6, 7). Fast path for every run: "
        f"`--sampling box --precision float32 --batch-size 16` (exact for these checkpoints, trained with the "
        f"box support), one thread. Spread: medians with quartiles (q1, q3) over objects; means where the "
        f"paper reports means."
    )


def index_html(sections: list[ClaimSection], manifest: dict) -> str:
    e = html.escape
    md = inline_markdown  # the prose is Markdown: rendered, never printed raw
    css = (
        "body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222}table{border-collapse:"
        "collapse;margin:.5em 0 1em;font-size:85%}th,td{padding:2px 6px;border-bottom:1px solid #ddd}"
        "blockquote{color:#444;border-left:3px solid #ccc;margin-left:0;padding-left:1em}img{max-width:100%}"
        ".v{font-weight:bold}"
    )
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>Claims</title><style>{css}</style></head><body>",
        "<h1>The paper's claims, tested on the embedded synthetic world</h1>",
        f"<p><b>Caveat.</b> {md(CAVEAT)}</p><h2>Verdicts</h2>",
        _html_table(pd.DataFrame(_summary_rows(sections), columns=SUMMARY_HEAD)),
        f"<p>{md(_setup_text(manifest))}</p>",
    ]
    for s in sections:
        parts.append(f"<h2>Claim {e(s.claim)}: {md(TITLES[s.claim])}</h2>")
        for where, quote in QUOTES[s.claim]:
            parts.append(f"<blockquote>{md(quote)}<br>&mdash; {md(where)}</blockquote>")
        parts.append(f"<p><b>Experiment.</b> {md(s.experiment)}</p>")
        for name, t in s.tables.items():
            parts.append(
                f"<p>Table <code>{e(name)}</code> (<a href='tables/{e(name)}.csv'>csv</a>)</p>{_html_table(t)}"
            )
        for stem, cap in s.plots:
            parts.append(f"<figure><img src='{e(stem)}.svg' alt='{e(cap)}'><figcaption>{md(cap)}</figcaption></figure>")
        for n in s.notes:
            parts.append(f"<p>{md(n)}</p>")
        v = s.verdict
        parts.append(f"<p class='v'>Verdict: {md(v.verdict)}. Decisive: {md(v.decisive)}.</p><p>Rule: {md(v.rule)}</p>")
        if v.reason:
            parts.append(f"<p>Reason: {md(v.reason)}.</p>")
        parts.append(f"<p>Runs: {s.runs}, {s.seconds / 60:.1f} min of one thread.</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_claims_report(
    folder: str | Path,
    out: str | Path,
    formats: tuple[str, ...] = ("md", "csv", "html"),
    log: Callable[[str], None] = print,
) -> dict:
    """Write the Claims page of the claims folder ``folder`` into ``out``; returns the verdicts."""
    folder, out = Path(folder), Path(out)
    tmp = out.parent / f".{out.name}.claims-tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        sections, manifest = build_sections(folder, tmp)
        (tmp / "tables").mkdir(exist_ok=True)
        for s in sections:
            for name, t in s.tables.items():
                t.to_csv(tmp / "tables" / f"{name}.csv", index=False, float_format="%.4f")
                (tmp / "tables" / f"{name}.md").write_text(_md_table(t) + "\n")
        (tmp / "README.md").write_text(readme(sections, manifest))
        if "html" in formats:
            (tmp / "index.html").write_text(index_html(sections, manifest))
        # Files are moved in one by one (the entry pages last): --out may hold other things, never removed.
        files = sorted(p.relative_to(tmp) for p in tmp.rglob("*") if p.is_file())
        for rel in sorted(files, key=lambda r: r.name in ("README.md", "index.html")):
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(tmp / rel), str(out / rel))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    verdicts = {s.claim: s.verdict.verdict for s in sections}
    log(f"claims page: {', '.join(f'{c}: {v}' for c, v in verdicts.items())} -> {out}/README.md")
    return {"out": str(out), "verdicts": verdicts}
