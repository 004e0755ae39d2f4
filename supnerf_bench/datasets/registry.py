"""The dataset sources by name: where a new dataset plugs in (a :class:`DatasetSource` subclass, an entry)."""

from __future__ import annotations

from pathlib import Path

from supnerf_bench.datasets.base import DatasetSource
from supnerf_bench.datasets.kitti import KittiDataset
from supnerf_bench.datasets.nuscenes import NuScenesDataset
from supnerf_bench.datasets.waymo import WaymoDataset

SOURCES: dict[str, DatasetSource] = {s.name: s for s in (NuScenesDataset(), KittiDataset(), WaymoDataset())}
DATASETS = tuple(SOURCES)  # ("nuscenes", "kitti", "waymo")
DEFAULT_SPLITS = {name: s.default_split for name, s in SOURCES.items()}


def get_source(dataset: str) -> DatasetSource:
    """The source of a dataset name; an unknown name raises ValueError naming the known ones."""
    try:
        return SOURCES[dataset]
    except KeyError:
        names = f"{', '.join(DATASETS[:-1])} or {DATASETS[-1]}"
        raise ValueError(f"unknown dataset {dataset!r}: choose {names}") from None


def dataroot_identity(dataset: str, dataroot: str | Path, version: str | None, split: str) -> str:
    """A fingerprint of a dataroot's index files (see :meth:`DatasetSource.identity`)."""
    return get_source(dataset).identity(Path(dataroot), version, split)
