"""The verdict rules of the Claims page: pure functions of the measured numbers, tested on hand-made ones.

Each rule returns a :class:`Verdict` (reproduced / partly / not reproduced / not run) with the number
that decides it and the rule in words; its thresholds are the fields of one :class:`VerdictConfig`
(serialisable: :meth:`VerdictConfig.to_dict` / :meth:`VerdictConfig.from_dict`), whose defaults are
the page's. The main report applies :func:`verdict_headline` to its own rows (claim 8's rule).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

REPRODUCED, PARTLY, NOT_REPRODUCED, NOT_RUN = "reproduced", "partly", "not reproduced", "not run"


@dataclass
class Verdict:
    verdict: str
    decisive: str  # the number(s) that decide it
    rule: str  # the rule, in words, with its thresholds
    reason: str = ""  # why, where not reproduced


@dataclass(frozen=True)
class VerdictConfig:
    """The thresholds of every verdict rule (fractions are of the initial or FF error)."""

    # Claim 1, basin: refinement removes >= this share for small starts, < it for large ones.
    basin_min_removed: float = 0.10
    basin_small_max_deg: float = 25.0  # small starts: (0, this]
    basin_large_min_deg: float = 45.0  # large starts: >= this
    floor_start_min_deg: float = 10.0  # the floor is the lowest final RE over starts >= this
    floor_min_deg: float = 3.5  # the floor holds when no such start ends below this (half the paper's 7)
    # Claim 1, depth: absolute translation removes less than this share of a depth error.
    depth_absolute_max_removed: float = 0.25
    # Claim 2: share of matched conditions where O2C ends lower.
    frames_reproduced_share: float = 0.75
    frames_partly_share: float = 0.5
    # Claim 3: flat = median RE within this many degrees, median TE within this fraction, at every scale.
    flat_re_deg: float = 2.0
    flat_te_fraction: float = 0.10
    flatter_factor: float = 2.0  # partly: the ROI code this many times flatter in TE than pixel corners
    # Claim 4: the shortcut's gain in mean RE at FF and at 50 iterations.
    shortcut_min_gain: float = 0.10
    # Claim 5: refinement adds nothing when it removes less than this share of the FF RE and TE.
    freeze_max_removed: float = 0.10
    # Claim 7: the size above which each departure is measurable.
    departure_bn_deg: float = 0.5  # mean |dRE|, BatchNorm per image
    departure_additive_deg: float = 0.1  # mean |dRE|, additive rotation update
    departure_psnr_db: float = 0.01  # |dPSNR|, the PSNR convention
    departure_de_m: float = 0.005  # |dDE|, the depth-error convention

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> VerdictConfig:
        """From :meth:`to_dict`'s output; a missing key takes its default, an unknown one is refused."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown verdict thresholds: {', '.join(unknown)}")
        return cls(**{k: float(v) for k, v in d.items()})


DEFAULT = VerdictConfig()


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def _graded(n: int, total: int) -> str:
    """All: reproduced; some: partly; none: not reproduced."""
    return REPRODUCED if n == total else PARTLY if n else NOT_REPRODUCED


def verdict_basin(
    reduction_small: float, reduction_large: float, floor_deg: float, config: VerdictConfig = DEFAULT
) -> Verdict:
    """Claim 1. ``reduction_*``: median over conditions of the median per-object fraction of the initial
    rotation error that 50 iterations remove (small starts / large starts); ``floor_deg``: the lowest
    median final RE over starts >= ``config.floor_start_min_deg``."""
    c = config
    small, large, start = f"{c.basin_small_max_deg:g}", f"{c.basin_large_min_deg:g}", f"{c.floor_start_min_deg:g}"
    half = " (half the paper's 7)" if c.floor_min_deg == 3.5 else ""
    rule = (
        f"basin: refinement removes >= {_pct(c.basin_min_removed)} of the initial RE for starts of 5-{small} deg "
        f"and < {_pct(c.basin_min_removed)} for starts >= {large} deg; floor: no start >= {start} deg ends below a "
        f"median of {c.floor_min_deg:g} deg{half}. Both: reproduced; one: partly; neither: not reproduced."
    )
    if any(math.isnan(x) for x in (reduction_small, reduction_large, floor_deg)):
        return Verdict(NOT_RUN, "-", rule, f"the sweep lacks starts of 5-{small} deg, >= {large} deg or >= {start} deg")
    basin = reduction_small >= c.basin_min_removed and reduction_large < c.basin_min_removed
    floor = floor_deg >= c.floor_min_deg
    decisive = (
        f"RE removed: {100 * reduction_small:.0f}% (starts <= {small} deg), {100 * reduction_large:.0f}% "
        f"(>= {large} deg); floor {floor_deg:.1f} deg"
    )
    reasons = []
    if not basin:
        reasons.append(
            f"refinement does not help within {small} deg"
            if reduction_small < c.basin_min_removed
            else f"refinement still helps from {large} deg or more (a wide basin)"
        )
    if not floor:
        reasons.append(f"the optimisation reaches {floor_deg:.1f} deg, below the claimed floor")
    v = REPRODUCED if basin and floor else PARTLY if basin or floor else NOT_REPRODUCED
    return Verdict(v, decisive, rule, "; ".join(reasons))


def verdict_depth(reduction_absolute: float, reduction_relative: float, config: VerdictConfig = DEFAULT) -> Verdict:
    """Claim 1, depth part: median per-object fraction of the initial TE removed by 50 iterations."""
    rule = (
        f"absolute translation removes < {_pct(config.depth_absolute_max_removed)} of a 0.7/1.3 depth error, "
        "relative translation removes more than absolute. Both: reproduced; one: partly; neither: not reproduced."
    )
    if math.isnan(reduction_absolute) or math.isnan(reduction_relative):
        return Verdict(NOT_RUN, "-", rule, "a translation parametrisation was not run")
    a, b = reduction_absolute < config.depth_absolute_max_removed, reduction_relative > reduction_absolute
    decisive = f"TE removed: absolute {100 * reduction_absolute:.0f}%, relative {100 * reduction_relative:.0f}%"
    reasons = []
    if not a:
        reasons.append("absolute translation does recover the depth")
    if not b:
        reasons.append("relative translation does no better")
    return Verdict(REPRODUCED if a and b else PARTLY if a or b else NOT_REPRODUCED, decisive, rule, "; ".join(reasons))


def verdict_frames(o2c_wins: int, matched: int, config: VerdictConfig = DEFAULT) -> Verdict:
    """Claim 2: in how many of the ``matched`` conditions O2C ends with the lower median error."""
    hi, lo = config.frames_reproduced_share, config.frames_partly_share
    rule = (
        "O2C ends with the lower median error (RE for rotation starts, TE for depth starts) in >= "
        f"{_pct(hi)} of the matched conditions: reproduced; >= {_pct(lo)}: partly; else not reproduced."
    )
    share = o2c_wins / matched if matched else math.nan
    v = NOT_RUN if not matched else REPRODUCED if share >= hi else PARTLY if share >= lo else NOT_REPRODUCED
    return Verdict(
        v,
        f"O2C lower in {o2c_wins} of {matched} conditions",
        rule,
        "" if v in (REPRODUCED, NOT_RUN) else "C2O does as well or better in the other conditions",
    )


def verdict_invariance(
    roi_re: float, roi_te: float, px_re: float, px_te: float, config: VerdictConfig = DEFAULT
) -> Verdict:
    """Claim 3. Over the focal scales: the largest deviation from the native camera of the median RE
    (deg) and of the median TE (relative), for the trained ROI box code and the pixel-corner ablation."""
    c = config
    times = "twice" if c.flatter_factor == 2 else f"{c.flatter_factor:g} times"
    rule = (
        f"flat: every focal scale keeps the median RE within {c.flat_re_deg:g} deg and the median TE within "
        f"{_pct(c.flat_te_fraction)} of the native camera's. ROI code flat and pixel code not: reproduced; both "
        f"flat, or the ROI code at least {times} as flat in TE: partly; else not reproduced."
    )
    flat = roi_re <= c.flat_re_deg and roi_te <= c.flat_te_fraction
    flat_px = px_re <= c.flat_re_deg and px_te <= c.flat_te_fraction
    decisive = (
        f"max deviation, ROI code: RE {roi_re:.1f} deg, TE {100 * roi_te:.0f}%; pixel code: "
        f"RE {px_re:.1f} deg, TE {100 * px_te:.0f}%"
    )
    if flat and not flat_px:
        return Verdict(REPRODUCED, decisive, rule)
    if flat or roi_te * c.flatter_factor <= px_te:
        return Verdict(
            PARTLY,
            decisive,
            rule,
            "the pixel-corner ablation is flat too"
            if flat
            else "the ROI code is not flat, though flatter than pixel corners",
        )
    return Verdict(NOT_REPRODUCED, decisive, rule, "the ROI-normalised code is not flatter than pixel corners")


def verdict_shortcut(
    re_ff: tuple[float, float], re_50: tuple[float, float], config: VerdictConfig = DEFAULT
) -> Verdict:
    """Claim 4: mean RE (w/o shortcut, with shortcut) at FF and at 50 iterations."""
    gain = config.shortcut_min_gain
    rule = (
        f"with the shortcut the mean RE is >= {_pct(gain)} lower at FF and at 50it: reproduced; lower at one of "
        f"them (or by < {_pct(gain)} at both): partly; else not reproduced."
    )
    g_ff = (re_ff[0] - re_ff[1]) / re_ff[0]
    g_50 = (re_50[0] - re_50[1]) / re_50[0]
    decisive = (
        f"RE w/o SC -> SC: FF {re_ff[0]:.1f} -> {re_ff[1]:.1f} deg ({100 * g_ff:+.0f}%), 50it "
        f"{re_50[0]:.1f} -> {re_50[1]:.1f} deg ({100 * g_50:+.0f}%)"
    )
    if g_ff >= gain and g_50 >= gain:
        return Verdict(REPRODUCED, decisive, rule)
    if g_ff > 0 or g_50 > 0:
        return Verdict(PARTLY, decisive, rule, "the gain is small or at one stage only")
    return Verdict(NOT_REPRODUCED, decisive, rule, "the model without the shortcut is as good or better")


def verdict_freeze(gains: dict[str, tuple[float, float]], config: VerdictConfig = DEFAULT) -> Verdict:
    """Claim 5. Per dataset, the fraction of the FF rotation and translation error that 50 iterations of
    NeRF refinement remove (``(RE_FF - RE_50) / RE_FF``, same for TE; negative: refinement made it worse)."""
    most = config.freeze_max_removed
    rule = (
        f"NeRF refinement adds nothing on a dataset when it removes < {_pct(most)} of the FF RE and < "
        f"{_pct(most)} of the FF TE. All datasets: reproduced; some: partly; none: not reproduced."
    )
    holds = {ds: re < most and te < most for ds, (re, te) in gains.items()}
    decisive = "; ".join(f"{ds}: RE {100 * re:+.0f}%, TE {100 * te:+.0f}%" for ds, (re, te) in gains.items())
    v = _graded(sum(holds.values()), len(holds))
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


HEADLINE_KEYS = {"re_mean": "RE mean", "re_median": "RE median", "te_mean": "TE mean", "te_median": "TE median"}


def verdict_headline(sup: dict[str, float], fcos: dict[str, float]) -> Verdict:
    """Claim 8. ``sup`` and ``fcos``: SUP-NeRF FF and AutoRF+FCOS3D FF on the same objects, keys
    ``re_mean``, ``re_median`` (deg), ``te_mean``, ``te_median`` (m)."""
    rule = (
        "SUP-NeRF's FF RE and TE each below AutoRF+FCOS3D's FF, in the mean (what the paper reports) and in "
        "the median, on the same objects: all four: reproduced; some: partly; none: not reproduced."
    )
    if not all(math.isfinite(sup.get(k, math.nan)) and math.isfinite(fcos.get(k, math.nan)) for k in HEADLINE_KEYS):
        return Verdict(NOT_RUN, "-", rule, "a statistic is missing or not finite")
    wins = {k: sup[k] < fcos[k] for k in HEADLINE_KEYS}
    decisive = (
        f"RE mean {sup['re_mean']:.1f} vs {fcos['re_mean']:.1f} deg, median {sup['re_median']:.1f} vs "
        f"{fcos['re_median']:.1f}; TE mean {sup['te_mean']:.2f} vs {fcos['te_mean']:.2f} m, median "
        f"{sup['te_median']:.2f} vs {fcos['te_median']:.2f}"
    )
    v = _graded(sum(wins.values()), len(wins))
    return Verdict(
        v,
        decisive,
        rule,
        "" if v == REPRODUCED else "not below on " + ", ".join(HEADLINE_KEYS[k] for k, w in wins.items() if not w),
    )


def verdict_departures(sizes: dict[str, tuple[float, float]]) -> Verdict:
    """Claim 7. Per departure: (measured size, the size below which it counts as negligible; the
    thresholds are :class:`VerdictConfig`'s ``departure_*``, shown per row of the table)."""
    rule = (
        "a departure is measurable when its effect exceeds its threshold (shown per row). All measurable: "
        "reproduced (the release's conventions change the numbers); some: partly; none: not reproduced."
    )
    big = {k: abs(s) > t for k, (s, t) in sizes.items()}
    n = sum(big.values())
    v = _graded(n, len(big))
    return Verdict(
        v,
        f"{n} of {len(big)} departures measurable",
        rule,
        "" if v == REPRODUCED else "negligible here: " + ", ".join(k for k, b in big.items() if not b),
    )
