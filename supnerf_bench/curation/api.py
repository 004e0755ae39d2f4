"""``supbench curate``: one entry point over the per-dataset builders."""

from __future__ import annotations

import functools
import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path

from supnerf_bench.curation.masks_index import MasksIndex
from supnerf_bench.curation.recipe import Recipe, default_recipe, load_recipe
from supnerf_bench.curation.runner import check_out, run_units
from supnerf_bench.curation.views import CurationError
from supnerf_bench.fileio import refuse_out_in_inputs, sha256_file

DEFAULT_SPLITS = {"nuscenes": "val", "kitti": "val", "waymo": "validation"}


def synth_cache_dir(seed: int = 0, scale: str = "mini") -> Path:
    """Where the embedded synthetic world is generated on first use (``SUPBENCH_CACHE`` overrides)."""
    base = Path(os.environ.get("SUPBENCH_CACHE", Path.home() / ".cache" / "supnerf_bench"))
    return base / f"synth-{scale}-seed{seed}"


def _is_whole_world(root: Path) -> bool:
    """Whether ``root`` holds a finished world with every dataset and every nuScenes scene."""
    from supnerf_bench.synth.generate import DATASETS

    try:
        datasets = json.loads((root / "synth_manifest.json").read_text())["datasets"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    # A world written with --nuscenes-split holds one split only: not the embedded default.
    return all(name in datasets for name in DATASETS) and "split" not in datasets.get("nuscenes", {})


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
    synthetic = dataroot is None
    if synthetic:
        world = ensure_synthetic_world(log=log)
        dataroot = world / dataset
        log(f"no dataroot given: using the embedded synthetic {dataset} dataset at {dataroot}")
    dataroot = Path(dataroot)
    if not dataroot.is_dir():
        raise CurationError(str(dataroot), "dataroot", f"{dataset} dataroot not found")
    split = split or DEFAULT_SPLITS[dataset]
    if recipe is None:
        recipe_obj = default_recipe(dataset)
    elif isinstance(recipe, Recipe):
        recipe_obj = recipe
    else:
        recipe_obj = load_recipe(recipe)
    if masks is None:
        table = dataroot / "masks.jsonl"
        masks = table if table.exists() else dataroot / "pred_instance"
    out = Path(out) if out is not None else Path("data") / "curated" / f"{dataset}-{split}"
    # Writing the table into the dataset or the masks folder would mix it with what is read.
    refuse_out_in_inputs(out, {"--dataroot": dataroot, "--masks": masks})
    check_out(out, overwrite)  # a file, or a folder of someone else's: refused before the dataset is read
    masks_index = MasksIndex.load(masks)
    workers = workers or max(1, min(os.cpu_count() or 1, 8))

    if dataset == "nuscenes":
        from supnerf_bench.curation import nuscenes as builder

        version = version or _detect_nuscenes_version(dataroot)
        source = builder.NuScenesSource(str(dataroot), version, split, recipe_obj, masks_index, box2d)
        units = builder.scene_units(source)
        nusc = builder.open_nuscenes(str(dataroot), version)
        known = {sd["filename"] for sd in nusc.sample_data if sd["fileformat"] == "jpg"}
        split_images = builder.split_images(source, units)
        process = functools.partial(builder.curate_scene, source, on_error=on_error)
    elif dataset == "kitti":
        from supnerf_bench.curation import kitti as builder  # type: ignore[no-redef]

        source = builder.KittiSource(str(dataroot), split, recipe_obj, masks_index, box2d)
        units = builder.frame_units(source)
        known = builder.known_images(source)
        split_images = builder.split_images(source)
        process = functools.partial(builder.curate_unit, source, on_error=on_error)
    elif dataset == "waymo":
        from supnerf_bench.curation import waymo as builder  # type: ignore[no-redef]

        source = builder.WaymoSource(str(dataroot), split, recipe_obj, masks_index, box2d)
        units = builder.segment_units(source)
        known = builder.known_images(source)
        split_images = known  # the split's segments' camera images
        process = functools.partial(builder.curate_unit, source, on_error=on_error)
    else:
        raise ValueError(f"unknown dataset {dataset!r}: choose nuscenes, kitti or waymo")
    unknown = masks_index.check_images(known)
    if unknown and on_error != "skip":
        raise CurationError(masks_index.source, unknown[0],
                            f"mask rows name {len(unknown)} image(s) the dataset does not have, e.g. this one")
    if unknown:
        log(f"warning: {masks_index.source}: mask rows name {len(unknown)} image(s) the dataset does not have "
            f"(skipped, --on-error skip): {', '.join(unknown[:3])}{', ...' if len(unknown) > 3 else ''}")
    if not units:
        raise CurationError(str(dataroot), f"split {split}", f"the {dataset} split {split!r} has no scenes, frames "
                            "or segments in this dataroot")
    coverage = masks_coverage(masks_index, split_images)
    if coverage["fraction"] < MIN_MASKS_COVERAGE:
        what = (f"{masks_index.source} [--masks]: masks for {coverage['images_with_masks']} of the "
                f"{coverage['images']} images of the {dataset} split {split} ({100 * coverage['fraction']:.1f}%, "
                f"below {100 * MIN_MASKS_COVERAGE:.0f}%): a masks table of another split or an unfinished masks run? "
                "Images without masks lose all their views")
        if strict:
            raise CurationError(masks_index.source, "--masks", what.split("]: ", 1)[1] + " (--strict)")
        log(f"warning: {what} (curate --strict makes this an error)")
    log(f"curating {dataset} split {split}: {len(units)} unit(s) from {dataroot} with {workers} worker(s)")
    source = {"dataroot": str(dataroot), "version": version, "split": split, "masks": str(masks),
              "synthetic": synthetic, "box2d": box2d, "unknown_mask_images": len(unknown),
              "unknown_mask_image_examples": unknown[:20]}
    inputs = {"dataset": dataset, "dataroot": str(dataroot.resolve()),
              "dataroot_listing_sha256": dataroot_identity(dataset, dataroot, version, split), "version": version,
              "split": split, "masks": str(Path(masks).resolve()), "masks_sha256": masks_identity(Path(masks)),
              "box2d": box2d, "recipe": recipe_obj.to_dict(), "units": units}
    # The authors' index format goes beside the table (objects_index.json, written by run_units
    # just before the manifest), so their scripts can run on this selection.
    manifest = run_units(
        dataset, units, process, out, recipe_obj, source=source, inputs=inputs,
        workers=workers, engine=engine, limit=limit, seed=seed, progress=progress, overwrite=overwrite,
        extra={"masks_coverage": coverage}, log=log,
    )
    manifest["_out"] = str(out)
    return manifest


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


def _listing_sha256(root: Path, files: list[Path]) -> str:
    """SHA-256 of the names and sizes of ``files`` (relative to ``root``): cheap, and changes when
    a dataset is regenerated or replaced, without reading gigabytes of images."""
    h = hashlib.sha256()
    for p in sorted(files):
        h.update(f"{p.relative_to(root).as_posix()}\t{p.stat().st_size}\n".encode())
    return h.hexdigest()


def dataroot_identity(dataset: str, dataroot: Path, version: str | None, split: str) -> str:
    """A fingerprint of the dataset's index files (nuScenes tables, KITTI labels and splits, Waymo
    segments), so that a table is never resumed from another dataset at the same path."""
    if dataset == "nuscenes":
        files = list((dataroot / str(version)).glob("*.json"))
    elif dataset == "kitti":
        files = [*dataroot.glob("ImageSets/*.txt"), *dataroot.glob("training/label_2/*.txt"),
                 *dataroot.glob("training/calib/*.txt")]
    else:
        files = list(dataroot.glob(f"{split}/*/*.parquet"))
    return _listing_sha256(dataroot, [p for p in files if p.is_file()])


def masks_identity(masks: Path) -> str:
    """SHA-256 of a masks table file, or of the listing of a ``pred_instance`` folder."""
    if masks.is_file():
        return sha256_file(masks)
    if masks.is_dir():
        return _listing_sha256(masks, [p for p in masks.rglob("*") if p.is_file()])
    return "absent"


def _detect_nuscenes_version(dataroot: Path) -> str:
    versions = sorted(p.name for p in dataroot.glob("v1.0-*") if p.is_dir())
    if not versions:
        raise CurationError(str(dataroot), "version", "no v1.0-* version folder in the dataroot")
    for preferred in ("v1.0-trainval", "v1.0-synth-mini"):
        if preferred in versions:
            return preferred
    return versions[0]
