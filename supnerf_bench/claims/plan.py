"""What the claims' run plans share: the fast path, the object counts, the checkpoints, the curated
tables (:class:`PlanContext`) and the claims manifest under its lock.

Each claim's module plans its own runs (``Claim.plan``); ``benchmarks/claims.py`` runs them. Object
counts (the ``N_*`` constants) are sized so that all experiments fit in about an hour of one thread of
a 2-core machine; each claim's objects are drawn once with seed 0 (``--limit N --seed 0``) and shared by
all its conditions.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from supnerf_bench.fileio import atomic_write_json

FAST = {"sampling": "box", "precision": "float32", "batch_size": 16}
ITERS, RECORD = 50, (0, 10, 20, 50)
N_SWEEP = 8  # claims 1-2: objects of the pose-perturbation sweeps (autorf, FF + 50 iterations each)
N_FF = 40  # claims 3, 6, 7: objects of feed-forward-only runs (cheap)
N_TTO = 8  # claims 4-7: objects of FF + 50-iteration runs per dataset
DATASETS = (("nuscenes", "val"), ("kitti", "val"), ("waymo", "validation"))
FF_ONLY = {"iters": 0, "record": (0,)}
TTO = {"iters": ITERS, "record": RECORD}


def ckpt(method: str) -> Path:
    """The demo checkpoint of ``method`` (AutoRF's for every AutoRF variant)."""
    from supnerf_bench.models.methods import CARD_DIR  # loads torch: only when a plan is made

    return CARD_DIR / f"{'autorf' if method.startswith('autorf') else method}-demo.pt"


def median_focal(table: Path) -> float:
    from supnerf_bench.curation.table import read_object_table

    return float(np.median([k[0] for k in read_object_table(table, columns=["K"]).column("K").to_pylist()]))


@dataclass
class PlanContext:
    """Where the runs read and write: the curated tables (``nuscenes``, ``kitti``, ``waymo`` and
    ``nuscenes-train``), the trainings' folder of claim 4, the synthetic world."""

    tables: dict[str, Path]
    train_dir: Path
    world: Path
    _focal: dict[str, float] = field(default_factory=dict, repr=False)

    def focal(self, dataset: str) -> float:
        """The median focal length (pixels) of ``dataset``'s table."""
        if dataset not in self._focal:
            self._focal[dataset] = median_focal(self.tables[dataset])
        return self._focal[dataset]


def planned(claim: str, name: str, condition: dict, **kwargs) -> dict:
    """One run of a plan: ``{claim, name, condition, kwargs}`` (kwargs of ``run_benchmark``)."""
    return {"claim": claim, "name": name, "condition": condition, "kwargs": kwargs}


def training_seconds(folder: Path) -> float | None:
    """Wall-clock seconds of a finished training, from the last line of its ``metrics.jsonl``."""
    path = folder / "metrics.jsonl"
    if not path.is_file():
        return None
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    return float(json.loads(lines[-1]).get("seconds", "nan")) if lines else None


@contextlib.contextmanager
def shared_manifest(path: Path):
    """The claims manifest, read and rewritten under an exclusive lock: two ``claims.py`` processes with
    disjoint ``--claims`` may share one OUT (one per core), and neither loses the other's entries."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(".claims_manifest.lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        manifest = json.loads(path.read_text()) if path.exists() else {"runs": {}, "trainings": {}}
        yield manifest
        atomic_write_json(path, manifest, indent=2)
