"""``supbench curate``: one entry point over the per-dataset builders.

The dataset's layout (splits, units, images, identity, version) comes from its
:class:`~supnerf_bench.datasets.base.DatasetSource`; what is curated from each unit, from its
builder here (:data:`BUILDERS`).
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

from supnerf_bench.curation.masks_index import MasksIndex
from supnerf_bench.curation.recipe import Recipe, default_recipe, load_recipe
from supnerf_bench.curation.runner import check_out, run_units
from supnerf_bench.curation.views import CurationError
from supnerf_bench.datasets.base import listing_sha256
from supnerf_bench.datasets.registry import DEFAULT_SPLITS, dataroot_identity, get_source
from supnerf_bench.fileio import refuse_out_in_inputs, sha256_file
from supnerf_bench.synth.cache import (  # also named here for callers
    ensure_synthetic_world,
    is_synthetic_dataroot,
    synth_cache_dir,
)

__all__ = [
    "BUILDERS",
    "DEFAULT_SPLITS",
    "MIN_MASKS_COVERAGE",
    "curate",
    "dataroot_identity",
    "ensure_synthetic_world",
    "masks_coverage",
    "masks_identity",
    "synth_cache_dir",
]

# The builder module of each dataset: its ``unit_function(dataroot, version, split, recipe, masks,
# box2d, on_error)`` gives the picklable ``unit -> result`` the runner maps over the units. Imported
# on use, so that curating one dataset loads no other's reader.
BUILDERS = {
    "nuscenes": "supnerf_bench.curation.nuscenes",
    "kitti": "supnerf_bench.curation.kitti",
    "waymo": "supnerf_bench.curation.waymo",
}


def curate(
    dataset: str,
    dataroot: str | Path | None = None,
    version: str | None = None,
    split: str | None = None,
    masks: str | Path | None = None,
    out: str | Path | None = None,
    recipe: str | Path | Recipe | None = None,
    workers: int | None = None,
    engine: str = "local",
    on_error: str = "error",
    limit: int | None = None,
    seed: int = 0,
    box2d: str = "mask",
    progress: bool = True,
    log: Callable[[str], None] = print,
    overwrite: bool = False,
    strict: bool = False,
) -> dict:
    """Curate one dataset split into an object table folder; returns its manifest.

    A rerun into the same ``out`` resumes only when every input is the same (see
    :func:`supnerf_bench.curation.runner.prepare_output`); ``overwrite`` rebuilds it instead.
    ``strict`` makes a masks source that covers less than :data:`MIN_MASKS_COVERAGE` of the
    split's images an error instead of a warning.
    """
    _check_options(limit, workers, seed, on_error, box2d, engine)
    dataset_source = get_source(dataset)  # an unknown name is refused before anything is read or generated
    dataroot, synthetic = _resolve_dataroot(dataset, dataroot, log)
    split = split or DEFAULT_SPLITS[dataset]
    recipe_obj = _resolve_recipe(dataset, recipe)
    if masks is None:
        masks = default_masks(dataset, dataroot)
    out = Path(out) if out is not None else Path("data") / "curated" / f"{dataset}-{split}"
    # Writing the table into the dataset or the masks folder would mix it with what is read.
    refuse_out_in_inputs(out, {"--dataroot": dataroot, "--masks": masks})
    check_out(out, overwrite)  # a file, or a folder of someone else's: refused before the dataset is read
    if version is None:
        version = dataset_source.detect_version(dataroot)  # None for a dataset without versions
    units = dataset_source.units(dataroot, version, split)
    # A split with no units is refused before the masks (possibly a large table) are read.
    if not units:
        _refuse_empty_split(dataset, dataroot, version, split)
    masks_index = MasksIndex.load(masks)
    workers = workers or max(1, min(os.cpu_count() or 1, 8))
    builder = importlib.import_module(BUILDERS[dataset])
    process = builder.unit_function(str(dataroot), version, split, recipe_obj, masks_index, box2d, on_error)
    known = dataset_source.known_images(dataroot, version, split)
    split_images = dataset_source.split_images(dataroot, version, split, units, known)
    unknown = _check_mask_images(masks_index, known, on_error, log)
    coverage = _check_coverage(masks_index, split_images, dataset, split, strict, log)
    log(f"curating {dataset} split {split}: {len(units)} unit(s) from {dataroot} with {workers} worker(s)")
    source, inputs = _source_and_inputs(
        dataset, dataroot, version, split, masks, synthetic, box2d, unknown, recipe_obj, units
    )
    # The authors' index format goes beside the table (objects_index.json, written by run_units
    # just before the manifest), so their scripts can run on this selection.
    manifest = run_units(
        dataset,
        units,
        process,
        out,
        recipe_obj,
        source=source,
        inputs=inputs,
        workers=workers,
        engine=engine,
        limit=limit,
        seed=seed,
        progress=progress,
        overwrite=overwrite,
        extra={"masks_coverage": coverage},
        log=log,
    )
    manifest["_out"] = str(out)
    _warn_if_empty(out, manifest, log)
    return manifest


def _source_and_inputs(
    dataset: str,
    dataroot: Path,
    version: str | None,
    split: str,
    masks: str | Path,
    synthetic: bool,
    box2d: str,
    unknown: list[str],
    recipe: Recipe,
    units: list[str],
) -> tuple[dict, dict]:
    """The manifest's ``source`` (what was read, as given) and the ``inputs`` that decide the table
    (resolved paths and the content hashes of the dataroot's listing and of the masks)."""
    source = {
        "dataroot": str(dataroot),
        "version": version,
        "split": split,
        "masks": str(masks),
        "synthetic": synthetic,
        "box2d": box2d,
        "unknown_mask_images": len(unknown),
        "unknown_mask_image_examples": unknown[:20],
    }
    inputs = {
        "dataset": dataset,
        "dataroot": str(dataroot.resolve()),
        "dataroot_listing_sha256": dataroot_identity(dataset, dataroot, version, split),
        "version": version,
        "split": split,
        "masks": str(Path(masks).resolve()),
        "masks_sha256": masks_identity(Path(masks)),
        "box2d": box2d,
        "recipe": recipe.to_dict(),
        "units": units,
    }
    return source, inputs


def _warn_if_empty(out: Path, manifest: dict, log: Callable[[str], None]) -> None:
    """Warn when the curated table has no rows, naming what removed them."""
    if manifest["counts"]["rows"] == 0:
        from supnerf_bench.curation.inspect import why_empty  # (cv2, pyarrow.dataset): only for this message

        # The table is written (its manifest says what removed every view, and `inspect` shows it),
        # but it is a dead end: `run` refuses a table with no rows. Said here, where the
        # recipe and the masks that emptied it can still be changed.
        log(
            f"warning: {out}: the curated table has no rows: {why_empty(manifest)}; check --recipe and --masks "
            "(supbench run refuses a table with no rows)"
        )


def _check_options(limit: int | None, workers: int | None, seed: int, on_error: str, box2d: str, engine: str) -> None:
    """Refuse option values :func:`curate` cannot use (``ValueError`` naming the option)."""
    if limit is not None and limit < 1:
        raise ValueError(f"--limit {limit}: must be at least 1")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers {workers}: must be at least 1")
    if seed < 0:
        raise ValueError(f"--seed {seed}: must be 0 or more")
    if on_error not in ("error", "skip"):
        raise ValueError(f"--on-error must be 'error' or 'skip', got {on_error!r}")
    if box2d not in ("gt", "mask"):
        raise ValueError(f"--box2d must be 'gt' or 'mask', got {box2d!r}")
    if engine not in ("local", "ray"):
        raise ValueError(f"--engine must be 'local' or 'ray', got {engine!r}")


def _resolve_dataroot(dataset: str, dataroot: str | Path | None, log: Callable[[str], None]) -> tuple[Path, bool]:
    """The dataroot to read (the embedded synthetic world's without one) and whether it is synthetic."""
    synthetic = dataroot is None
    if synthetic:
        world = ensure_synthetic_world(log=log)
        dataroot = world / dataset
        log(f"no dataroot given: using the embedded synthetic {dataset} dataset at {dataroot}")
    dataroot = Path(dataroot)
    if not dataroot.is_dir():
        raise CurationError(str(dataroot), "dataroot", f"{dataset} dataroot not found")
    # A world written by `supbench synth --out DIR` and given as --dataroot DIR/<dataset> is as
    # synthetic as the embedded default; the report's header and titles depend on it.
    synthetic = synthetic or is_synthetic_dataroot(dataroot, dataset)
    return dataroot, synthetic


def _resolve_recipe(dataset: str, recipe: str | Path | Recipe | None) -> Recipe:
    """The recipe given (an object or a YAML path), or the dataset's shipped one."""
    if recipe is None:
        return default_recipe(dataset)
    if isinstance(recipe, Recipe):
        return recipe
    return load_recipe(recipe)


def _refuse_empty_split(dataset: str, dataroot: Path, version: str | None, split: str) -> NoReturn:
    """Raise the :class:`CurationError` of a split with no units here, naming the splits that have some."""
    present = splits_with_units(dataset, dataroot, version)
    raise CurationError(
        str(dataroot),
        f"split {split}",
        f"the {dataset} split {split!r} has no scenes, frames or segments in this dataroot; "
        + (f"splits that have some here: {', '.join(present)}" if present else "no split has any here"),
    )


def _check_mask_images(
    masks_index: MasksIndex, known: set[str], on_error: str, log: Callable[[str], None]
) -> list[str]:
    """The mask rows' images the dataset does not have: an error, or a warning under ``--on-error skip``."""
    unknown = masks_index.check_images(known)
    if unknown and on_error != "skip":
        raise CurationError(
            masks_index.source,
            unknown[0],
            f"mask rows name {len(unknown)} image(s) the dataset does not have, e.g. this one",
        )
    if unknown:
        log(
            f"warning: {masks_index.source}: mask rows name {len(unknown)} image(s) the dataset does not have "
            f"(skipped, --on-error skip): {', '.join(unknown[:3])}{', ...' if len(unknown) > 3 else ''}"
        )
    return unknown


def _check_coverage(
    masks_index: MasksIndex,
    split_images: set[str],
    dataset: str,
    split: str,
    strict: bool,
    log: Callable[[str], None],
) -> dict:
    """:func:`masks_coverage` of the split; under :data:`MIN_MASKS_COVERAGE` a warning, or an error if ``strict``."""
    coverage = masks_coverage(masks_index, split_images)
    if coverage["fraction"] < MIN_MASKS_COVERAGE:
        what = (
            f"{masks_index.source} [--masks]: masks for {coverage['images_with_masks']} of the "
            f"{coverage['images']} images of the {dataset} split {split} ({100 * coverage['fraction']:.1f}%, "
            f"below {100 * MIN_MASKS_COVERAGE:.0f}%): a masks table of another split or an unfinished masks run? "
            "Images without masks lose all their views"
        )
        if strict:
            raise CurationError(masks_index.source, "--masks", what.split("]: ", 1)[1] + " (--strict)")
        log(f"warning: {what} (curate --strict makes this an error)")
    return coverage


def splits_with_units(dataset: str, dataroot: Path, version: str | None) -> list[str]:
    """The splits of ``dataset`` (``all`` aside) with at least one scene, frame chunk or segment in
    ``dataroot``, in the dataset's order: what to suggest when the split asked for has none (a
    v1.0-mini root has ``mini_train`` and ``mini_val`` scenes, not ``val`` ones)."""
    source = get_source(dataset)
    found = []
    for name in source.splits:
        if name == "all":
            continue
        try:
            if source.units(dataroot, version, name):
                found.append(name)
        except (CurationError, ValueError):
            continue  # a split whose list file is missing (KITTI) has nothing here either
    return found


def default_masks(dataset: str, dataroot: Path) -> Path:
    """The masks source ``curate`` reads without ``--masks``: the first of :func:`default_masks_candidates`
    that exists; none raises :class:`CurationError` naming every place looked at."""
    candidates = default_masks_candidates(dataset, dataroot)
    for path in candidates:
        if path.exists():
            return path
    looked = ", ".join(str(p) for p in candidates[:-1]) + f" or {candidates[-1]}"
    raise CurationError(
        str(dataroot),
        "--masks",
        f"no masks found: no {looked}; pass --masks with a masks table (`supbench masks {dataset}` writes one) "
        "or the authors' pred_instance folder",
    )


def default_masks_candidates(dataset: str, dataroot: Path) -> list[Path]:
    """Where ``curate`` looks for masks without ``--masks``, in order: the dataroot's ``masks.jsonl`` (the
    synthetic world's), then the authors' ``pred_instance`` folder where their layout keeps it (KITTI:
    ``training/pred_instance``, beside ``image_2``), then ``<dataroot>/pred_instance``."""
    candidates = [dataroot / "masks.jsonl"]
    if dataset == "kitti":
        candidates.append(dataroot / "training" / "pred_instance")
    candidates.append(dataroot / "pred_instance")
    return candidates


# Below this share of the split's images with at least one mask row, curate warns (an error
# under --strict). A camera image may rightly have no mask (no object of the masked classes in
# view, or none the detector finds): measured on the demo world's val split (192 images), the
# demo detector's masks (`supbench masks nuscenes --split val --classes all`) cover 189 (98.4%)
# and the world's simulated masks all 192. What the warning is for covers far less: a masks
# table of another split covers ~0%, a masks run of a few scenes of the split a fraction. Half
# the images is well below any working detector on street scenes and well above those.
MIN_MASKS_COVERAGE = 0.5


def masks_coverage(masks: MasksIndex, split_images: set[str]) -> dict:
    """``{"images", "images_with_masks", "fraction"}``: the split's images with at least one mask row."""
    covered = len(split_images & masks.images())
    total = len(split_images)
    return {"images": total, "images_with_masks": covered, "fraction": covered / total if total else 1.0}


def masks_identity(masks: Path) -> str:
    """SHA-256 of a masks table file, or of the listing of a ``pred_instance`` folder."""
    if masks.is_file():
        return sha256_file(masks)
    if masks.is_dir():
        return listing_sha256(masks, [p for p in masks.rglob("*") if p.is_file()])
    return "absent"
