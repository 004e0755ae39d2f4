"""The embedded synthetic world in the user's cache: where it lives, and generating it on first use.

The commands that take a dataroot fall back on it when none is given (``supbench curate``,
``supbench masks``, ``supbench detections``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path


def synth_cache_dir(seed: int = 0, scale: str = "mini") -> Path:
    """Where the embedded synthetic world is generated on first use (``SUPBENCH_CACHE`` overrides)."""
    base = Path(os.environ.get("SUPBENCH_CACHE", Path.home() / ".cache" / "supnerf_bench"))
    return base / f"synth-{scale}-seed{seed}"


def _world_manifest(root: Path) -> dict | None:
    """``root/synth_manifest.json`` (what a finished world wrote), or None."""
    try:
        manifest = json.loads((root / "synth_manifest.json").read_text())
    except (OSError, ValueError):
        return None
    return manifest if isinstance(manifest, dict) else None


def _world_datasets(root: Path, manifest: dict | None = None) -> dict | None:
    """The ``datasets`` block of ``root/synth_manifest.json`` (or of ``manifest``, already read), or None."""
    datasets = (manifest if manifest is not None else _world_manifest(root) or {}).get("datasets")
    return datasets if isinstance(datasets, dict) else None


def _is_whole_world(root: Path) -> bool:
    """Whether ``root`` holds a finished world of this version's generator (``WORLD_VERSION``) with every
    dataset and every nuScenes scene; a world an earlier version cached is not one (it is written again)."""
    from supnerf_bench.synth.generate import DATASETS, WORLD_VERSION

    manifest = _world_manifest(root) or {}
    if manifest.get("world_version") != WORLD_VERSION:
        return False
    datasets = _world_datasets(root, manifest)
    if datasets is None:
        return False
    # A world written with --nuscenes-split holds one split only: not the embedded default.
    return all(name in datasets for name in DATASETS) and "split" not in datasets.get("nuscenes", {})


def is_synthetic_dataroot(dataroot: Path | str, dataset: str) -> bool:
    """Whether ``dataroot`` is a dataset of a world ``supbench synth`` wrote: its parent's
    ``synth_manifest.json`` lists ``dataset``, and the dataroot holds the generator's
    ``synth_truth.jsonl``. A real dataset has neither, so reports never call it synthetic."""
    root = Path(dataroot)
    if not (root / "synth_truth.jsonl").is_file():
        return False
    return dataset in (_world_datasets(root.parent) or {})


def ensure_synthetic_world(seed: int = 0, scale: str = "mini", log: Callable[[str], None] = print) -> Path:
    """The embedded synthetic world, generated into the cache folder if it is not there yet.

    Processes that need it at the same time take turns on a lock file beside it: the first
    generates, the others wait and then use its world (two writers would delete each other's
    partial folders).
    """
    from supnerf_bench.synth.generate import generate_world

    root = synth_cache_dir(seed, scale)
    if _is_whole_world(root):
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    with open(root.parent / f".{root.name}.lock", "w") as lock:
        try:
            import fcntl

            fcntl.flock(lock, fcntl.LOCK_EX)
        except ImportError:  # no POSIX locks (Windows): one process at a time is then the user's care
            pass
        if not _is_whole_world(root):
            log(f"generating the embedded synthetic world into {root} (first use)")
            generate_world(root, seed=seed, scale=scale, log=log, progress=False)
    return root
