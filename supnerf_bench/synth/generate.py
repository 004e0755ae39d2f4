"""``supbench synth``: write the embedded synthetic world in the three on-disk formats."""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

from supnerf_bench import __version__
from supnerf_bench.fileio import atomic_write_text
from supnerf_bench.parallel import keep_freed_memory, single_threaded
from supnerf_bench.synth.scales import SynthScale, get_scale

DATASETS = ("nuscenes", "kitti", "waymo")

# What a world of the same seed and scale looks like, recorded in its manifest; raised whenever the same
# arguments would write other images or labels, so that a world cached by an earlier version is written
# again rather than used. 2: the cars' lamps and grille show (in version 1 the body hid them).
WORLD_VERSION = 2


class SynthError(RuntimeError):
    """The world could not be written (bad arguments or an unusable output folder)."""


def _writers() -> dict[str, Callable[..., dict]]:
    from supnerf_bench.synth.kitti_writer import write_kitti
    from supnerf_bench.synth.nuscenes_writer import write_nuscenes
    from supnerf_bench.synth.waymo_writer import write_waymo

    return {"nuscenes": write_nuscenes, "kitti": write_kitti, "waymo": write_waymo}


def folder_size(path: Path) -> int:
    """Bytes of all files under ``path``."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def _check_writable(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".supbench-write-probe"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise SynthError(f"cannot write to output folder {out}: {exc.strerror or exc}") from exc


def generate_world(
    out: str | Path,
    seed: int = 0,
    scale: str | SynthScale = "mini",
    workers: int | None = None,
    datasets: tuple[str, ...] = DATASETS,
    progress: bool = True,
    log: Callable[[str], None] = lambda _msg: None,
    pred_instance: bool = False,
    nuscenes_split: str | None = None,
) -> dict:
    """Write the synthetic nuScenes, KITTI and Waymo trees into ``out/<dataset>``.

    ``pred_instance``: also write the nuScenes and KITTI masks in the authors' layouts
    (:func:`supnerf_bench.masks.write_pred_instance_layout`).

    ``nuscenes_split``: write only the nuScenes scenes of this split (the demo's ``val``); they
    are the same scenes, byte for byte, as in the whole world. The manifest records the split.

    Each dataset is written into a hidden temporary folder and renamed into place
    when complete, so an interrupted run never leaves a tree that looks whole.

    Returns the manifest also written to ``out/synth_manifest.json``.
    """
    out = Path(out)
    scale_obj = get_scale(scale) if isinstance(scale, str) else scale
    scene_filter = _check_arguments(datasets, seed, scale_obj, nuscenes_split)
    _check_writable(out)
    workers = workers or max(1, min(os.cpu_count() or 1, 8))
    keep_freed_memory()
    with single_threaded():  # the world's numpy work, on this core, without leaving it so
        writers = _writers()
        summary: dict = {
            "toolkit_version": __version__,
            "world_version": WORLD_VERSION,
            "seed": seed,
            "scale": scale_obj.name,
            "datasets": {},
        }
        for name in datasets:
            final = out / name
            info, seconds = _write_dataset(
                writers[name],
                name,
                out,
                seed,
                scale_obj,
                workers,
                progress,
                pred_instance,
                scene_filter,
                nuscenes_split,
            )
            summary["datasets"][name] = info
            log(f"{name}: {_describe(info, seconds)} -> {final}")
    atomic_write_text(out / "synth_manifest.json", json.dumps(summary, indent=2, sort_keys=True))
    return summary


def _check_arguments(
    datasets: tuple[str, ...], seed: int, scale: SynthScale, nuscenes_split: str | None
) -> dict[str, tuple[str, ...]]:
    """Refuse unknown datasets, a negative seed or a split without its dataset; returns the scene
    names to write per dataset that writes only some (nuScenes with ``nuscenes_split``)."""
    unknown = [d for d in datasets if d not in DATASETS]
    if unknown:
        raise SynthError(f"unknown dataset(s) {unknown}: choose from {list(DATASETS)}")
    if seed < 0:
        raise SynthError(f"--seed must be >= 0, got {seed}")
    scene_filter: dict[str, tuple[str, ...]] = {}
    if nuscenes_split is not None:
        if "nuscenes" not in datasets:
            raise SynthError(f"a nuScenes split ({nuscenes_split!r}) was given, but not the nuscenes dataset")
        scene_filter["nuscenes"] = nuscenes_split_scenes(scale, nuscenes_split)
    return scene_filter


def _write_dataset(
    writer: Callable[..., dict],
    name: str,
    out: Path,
    seed: int,
    scale: SynthScale,
    workers: int,
    progress: bool,
    pred_instance: bool,
    scene_filter: dict[str, tuple[str, ...]],
    nuscenes_split: str | None,
) -> tuple[dict, float]:
    """Write dataset ``name`` into a hidden folder, add the authors' layouts, and rename it to
    ``out/<name>``; returns its manifest entry and the seconds it took."""
    final = out / name
    tmp = out / f".{name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    t0 = time.perf_counter()
    subset = {"scenes": scene_filter[name]} if name in scene_filter else {}
    info = writer(tmp, seed, scale, workers=workers, progress=progress, **subset)
    # Paths relative to the world folder and no timings: two same-seed worlds write the same manifest.
    info = {k: (str(v).replace(str(tmp), name) if isinstance(v, str) else v) for k, v in info.items() if k != "seconds"}
    if name in scene_filter:
        info["split"] = nuscenes_split
    if pred_instance and name in ("nuscenes", "kitti"):
        from supnerf_bench.masks import read_masks_table, write_pred_instance_layout

        # The authors' scripts read masks in their own layouts: nuScenes
        # pred_instance/<CHANNEL>/<image>.json, KITTI training/pred_instance/<frame>.json
        # (+ one PNG per instance). Waymo has no such layout in their release.
        info["pred_instance_images"] = write_pred_instance_layout(read_masks_table(tmp / "masks.jsonl"), tmp)
    from supnerf_bench.synth.pred_det3d import write_world_pred_det3d

    # The same simulated detections in the authors' per-image FCOS3D layout
    # (<dataset>/pred_det3d/<CHANNEL>/<image>.json), for --detections <folder>.
    info["pred_det3d_images"] = write_world_pred_det3d(name, tmp, info.get("version"))
    if name == "kitti":  # and the authors' KITTI layout, training/pred/<frame>.txt
        from supnerf_bench.synth.pred_det3d import write_world_kitti_pred

        info["kitti_pred_frames"] = write_world_kitti_pred(tmp)
    seconds = time.perf_counter() - t0  # logged, not stored: same-seed worlds write identical manifests
    info["bytes"] = folder_size(tmp)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return info, seconds


def nuscenes_split_scenes(scale: SynthScale, split: str) -> tuple[str, ...]:
    """Names of ``scale``'s nuScenes scenes in the devkit's ``split`` (``val``, ``mini_train``, ...)."""
    from supnerf_bench.datasets.nuscenes import import_devkit

    import_devkit()  # without its explorer's sklearn and pyplot (seconds)
    from nuscenes.utils.splits import create_splits_scenes

    splits = create_splits_scenes(verbose=False)
    if split not in splits:
        raise SynthError(f"unknown nuScenes split {split!r}: choose from {sorted(splits)}")
    wanted = set(splits[split])
    names = tuple(spec.name for spec in scale.nuscenes_scenes if spec.name in wanted)
    if not names:
        raise SynthError(f"the {scale.name} scale has no nuScenes scene in split {split!r}")
    return names


def _describe(info: dict, seconds: float) -> str:
    keys = [k for k in ("scenes", "segments", "samples", "frames", "images", "annotations", "masks") if k in info]
    parts = [f"{info[k]} {k}" for k in keys]
    parts.append(f"{info['bytes'] / 1e6:.1f} MB in {seconds:.1f} s")
    return ", ".join(parts)
