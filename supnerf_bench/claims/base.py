"""The shape every claim shares: the :class:`Claim` interface, the section it produces, its plots.

A claim is one module (``claim1.py`` ... ``claim8.py``) holding both its run plan (:meth:`Claim.plan`,
run by ``benchmarks/claims.py``) and its analysis (:meth:`Claim.analyse`, read by ``supbench report
--claims``). The paper's words and each claim's title are data (``quotes.yaml``).
"""

from __future__ import annotations

import functools
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from typing import TYPE_CHECKING

import yaml

from supnerf_bench.claims.verdicts import NOT_RUN, Verdict, VerdictConfig

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

    from supnerf_bench.claims.plan import PlanContext
    from supnerf_bench.claims.runs import ClaimsFolder


@functools.cache
def claim_texts() -> dict[str, dict]:
    """``{claim: {"title": str, "quotes": [{"where": str, "text": str}, ...]}}`` from ``quotes.yaml``."""
    text = resources.files("supnerf_bench.claims").joinpath("quotes.yaml").read_text(encoding="utf-8")
    return yaml.safe_load(text)["claims"]


@dataclass
class Plot:
    """A figure of a section: drawn on a fresh ``Figure(figsize)`` under the pages' style, then saved
    as ``<out>/<stem>.{png,svg}`` by the page (an analysis writes no file)."""

    stem: str  # relative to the page's folder, without suffix
    caption: str
    figsize: tuple[float, float]
    draw: Callable[[Figure], None]


@dataclass
class ClaimSection:
    claim: str
    experiment: str
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    plots: list[Plot] = field(default_factory=list)
    verdict: Verdict | None = None
    seconds: float = 0.0
    runs: int = 0
    notes: list[str] = field(default_factory=list)

    def not_run(self, reason: str) -> ClaimSection:
        """This section with a "not run" verdict (its runs, or some it needs, did not finish)."""
        self.verdict = Verdict(NOT_RUN, "-", "-", reason)
        return self


class Claim(ABC):
    """One claim of the paper: its words, its runs and its analysis."""

    id: str

    @property
    def title(self) -> str:
        return claim_texts()[self.id]["title"]

    @property
    def quotes(self) -> list[tuple[str, str]]:
        """The paper's words: ``(where, text)`` per passage."""
        return [(q["where"], q["text"]) for q in claim_texts()[self.id]["quotes"]]

    # ---- the runs

    per_dataset = False  # its runs go dataset by dataset, interleaved with the next such claim's

    @abstractmethod
    def plan(self, ctx: PlanContext) -> list[dict]:
        """Every run of this claim: ``{claim, name, condition, kwargs}`` (see :func:`.plan.planned`)."""

    def plan_dataset(self, ctx: PlanContext, dataset: str) -> list[dict]:
        """The runs of one dataset (claims with ``per_dataset``: :meth:`plan` is these, dataset by dataset)."""
        raise NotImplementedError(f"claim {self.id} does not plan per dataset")

    def priority(self, condition: dict) -> int:
        """Run order (lower first): one experiment of every claim first, the extensions of the sweeps
        last (a stopped run leaves every claim with data; finished runs are skipped on the next start)."""
        return 1

    def prepare(self, ctx: PlanContext, manifest_path) -> None:
        """What must exist before the runs (claim 4: its two trainings); nothing by default."""

    # ---- the analysis

    @abstractmethod
    def analyse(self, runs: ClaimsFolder, config: VerdictConfig) -> ClaimSection:
        """The section of the page: tables, plots (not yet drawn), notes and the verdict."""

    def account(self, section: ClaimSection, manifest: dict) -> None:
        """The runs and seconds of the manifest that this section shows."""
        entries = [e for e in manifest.get("runs", {}).values() if e["claim"] == self.id]
        section.runs = len(entries)
        section.seconds = sum(float(e.get("seconds") or 0) for e in entries)
