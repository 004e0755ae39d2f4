"""The claims of the page, in order, and their runs in the order ``benchmarks/claims.py`` starts them."""

from __future__ import annotations

from supnerf_bench.claims.base import Claim
from supnerf_bench.claims.claim1 import NarrowBasin
from supnerf_bench.claims.claim2 import FrameChoice
from supnerf_bench.claims.claim3 import CameraInvariance
from supnerf_bench.claims.claim4 import Shortcut
from supnerf_bench.claims.claim5 import FreezePose
from supnerf_bench.claims.claim6 import FeedForwardVsAutoRF
from supnerf_bench.claims.claim7 import ReleaseDepartures
from supnerf_bench.claims.claim8 import Headline
from supnerf_bench.claims.plan import DATASETS, PlanContext

CLAIMS: tuple[Claim, ...] = (
    NarrowBasin(),
    FrameChoice(),
    CameraInvariance(),
    Shortcut(),
    FreezePose(),
    FeedForwardVsAutoRF(),
    ReleaseDepartures(),
    Headline(),
)
BY_ID = {c.id: c for c in CLAIMS}


def plan_runs(ctx: PlanContext) -> list[dict]:
    """Every run of every claim, claim by claim; consecutive claims that plan per dataset (5 and 6: the
    same objects, 6 reads 5's runs) go dataset by dataset, so a stopped run leaves whole datasets."""
    runs: list[dict] = []
    i = 0
    while i < len(CLAIMS):
        block = [CLAIMS[i]]
        while block[-1].per_dataset and i + len(block) < len(CLAIMS) and CLAIMS[i + len(block)].per_dataset:
            block.append(CLAIMS[i + len(block)])
        if block[0].per_dataset:
            runs += [r for ds, _split in DATASETS for c in block for r in c.plan_dataset(ctx, ds)]
        else:
            runs += block[0].plan(ctx)
        i += len(block)
    return runs


def priority(run: dict) -> int:
    """Run order (lower first; :meth:`Claim.priority` of the run's claim)."""
    return BY_ID[run["claim"]].priority(run["condition"])
