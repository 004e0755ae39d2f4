"""``supbench masks``: a detector over a split's images, into the canonical masks table (SPEC 4.2).

The images are cut into shards of ``shard_size`` (in their sorted order). Each finished shard
is written to ``<out>.parts/shard-NNNNN.jsonl`` under a temporary name and renamed, so a killed
run leaves only whole shards; a rerun with the same inputs (recorded in
``<out>.parts/_inputs.json``: the images, the weights' SHA-256, architecture, thresholds,
classes, batch size, device, versions) skips them, and the table it ends with is the one an
uninterrupted run writes. A rerun with other inputs is refused unless ``overwrite``. At the
end the shards are joined into ``out`` (atomically), ``<out>.manifest.json`` records the
inputs and the counts, and the parts folder is removed.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from supnerf_bench.fileio import atomic_write_text
from supnerf_bench.masks import MaskRecord, encode_rle, read_masks_table, write_masks_table
from supnerf_bench.segmentation.architectures import COCO_VEHICLE_CLASSES
from supnerf_bench.segmentation.images import ImageReader, ImageSet
from supnerf_bench.segmentation.weights import Prediction

# The paper keeps Mask R-CNN's instances of score >= 0.5 (Detectron2's default test threshold).
DEFAULT_SCORE_THRESHOLD = 0.5
INPUTS = "_inputs.json"

Detector = Callable[[list[np.ndarray]], list[Prediction]]


class MasksRunError(ValueError):
    """An output that cannot be written or resumed; the message names the file."""


@dataclass
class MasksConfig:
    """What ``supbench masks`` keeps and how it batches.

    Attributes:
        score_threshold: instances with a lower score are dropped.
        classes: class names kept (None: every class the detector knows).
        batch_size: images per forward pass.
        workers: threads that read and decode images ahead of the detector.
        limit: keep this many images, evenly spaced over the sorted list (None: all).
        shard_size: images per shard (the unit of resumption).
    """

    score_threshold: float = DEFAULT_SCORE_THRESHOLD
    classes: tuple[str, ...] | None = field(default_factory=lambda: COCO_VEHICLE_CLASSES)
    batch_size: int = 2
    workers: int = 2
    limit: int | None = None
    shard_size: int = 32

    def __post_init__(self) -> None:
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"--score-threshold {self.score_threshold}: must be in [0, 1]")
        for name in ("batch_size", "workers", "shard_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} {getattr(self, name)}: must be >= 1")
        if self.limit is not None and self.limit < 1:
            raise ValueError(f"--limit {self.limit}: must be >= 1")


def prediction_records(key: str, height: int, width: int, prediction: Prediction, cfg: MasksConfig,
                       ) -> list[MaskRecord]:
    """The masks-table rows of one image's detections: kept by score and class, empty masks dropped.

    Rows are in descending score order; ``score`` is rounded to 4 decimals and ``box`` (the
    detector's ``x1, y1, x2, y2``) to 2, so that tables compare equal across runs.
    """
    out = []
    order = np.argsort(-prediction.scores, kind="stable")
    for i in order.tolist():
        label, score = prediction.labels[i], float(prediction.scores[i])
        if score < cfg.score_threshold or (cfg.classes is not None and label not in cfg.classes):
            continue
        mask = np.asarray(prediction.masks[i], dtype=bool)
        if mask.shape != (height, width):
            raise ValueError(f"{key}: detector returned a {mask.shape} mask for a {height}x{width} image")
        if not mask.any():
            continue
        box = tuple(round(float(v), 2) for v in prediction.boxes[i])
        out.append(MaskRecord(image=key, label=label, score=round(score, 4), height=height, width=width,
                              rle=encode_rle(mask), box=box))  # type: ignore[arg-type]
    return out


def selected_keys(images: ImageSet, limit: int | None) -> list[str]:
    """The images kept: all, or ``limit`` evenly spaced over the sorted list (every camera and scene)."""
    keys = list(images.keys)
    if limit is None or limit >= len(keys):
        return keys
    return [keys[(i * len(keys)) // limit] for i in range(limit)]


def _parts_dir(out: Path) -> Path:
    return out.with_name(out.name + ".parts")


def manifest_path(out: str | Path) -> Path:
    """Where the manifest of a masks table ``out`` is written."""
    out = Path(out)
    return out.with_name(out.name + ".manifest.json")


def _prepare(out: Path, inputs: dict, overwrite: bool) -> Path | None:
    """The parts folder ready for ``inputs``; None when ``out`` is already the finished table of them."""
    if out.suffix not in (".jsonl", ".parquet"):
        raise MasksRunError(f"{out}: --out must end in .jsonl or .parquet")
    if out.is_dir():
        raise MasksRunError(f"{out}: --out is a folder, not a file")
    parts = _parts_dir(out)
    done = manifest_path(out)
    if out.exists() and done.exists():
        try:
            old = json.loads(done.read_text()).get("inputs")
        except (OSError, json.JSONDecodeError):
            old = None
        if old == inputs:
            return None
        if not overwrite:
            raise MasksRunError(f"{out} is a masks table made from other inputs ({_changed(old, inputs)}): "
                                "pass --overwrite to replace it, or choose another --out")
    elif out.exists() and not overwrite:
        raise MasksRunError(f"{out} exists and has no manifest of this toolkit: pass --overwrite to replace it")
    if parts.exists() and any(parts.iterdir()):
        try:
            old = json.loads((parts / INPUTS).read_text())
        except (OSError, json.JSONDecodeError):
            old = None
        if old != inputs:
            if not overwrite:
                raise MasksRunError(f"{parts} holds an unfinished run of other inputs ({_changed(old, inputs)}): "
                                    "pass --overwrite to start afresh")
            shutil.rmtree(parts)
    parts.mkdir(parents=True, exist_ok=True)
    atomic_write_text(parts / INPUTS, json.dumps(inputs, indent=1, sort_keys=True))
    return parts


def _changed(old: object, new: dict) -> str:
    if not isinstance(old, dict):
        return "its inputs are unreadable"
    return ", ".join(sorted(k for k in new if old.get(k) != new[k])) + " differ"


def _prefetched(reader: ImageReader, keys: list[str], workers: int) -> Iterator[tuple[str, np.ndarray]]:
    """``(key, rgb)`` in order, decoded ``workers`` images ahead of the consumer."""
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(reader.read, k) for k in keys[:workers]]
        for i, key in enumerate(keys):
            rgb = futures[i].result()
            if i + workers < len(keys):
                futures.append(pool.submit(reader.read, keys[i + workers]))
            yield key, rgb


def predict_masks(
    images: ImageSet,
    detector: Detector,
    out: str | Path,
    inputs: dict,
    cfg: MasksConfig | None = None,
    overwrite: bool = False,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict:
    """Run ``detector`` over ``images`` into the masks table ``out``; returns its manifest.

    ``inputs`` is what decides the result besides the images and ``cfg`` (the weights' SHA-256,
    architecture, device, versions): a rerun resumes only when all of it is the same.
    """
    cfg = cfg or MasksConfig()
    out = Path(out)
    keys = selected_keys(images, cfg.limit)
    if not keys:
        raise MasksRunError(f"no images in the {images.split} split of {images.dataroot}")
    from supnerf_bench.curation.api import dataroot_identity

    full_inputs = {**inputs, "dataset": images.dataset, "dataroot": str(Path(images.dataroot).resolve()),
                   "dataroot_sha256": dataroot_identity(images.dataset, Path(images.dataroot), images.version,
                                                        images.split),
                   "version": images.version, "split": images.split, "cameras": list(images.cameras),
                   "images": len(keys), "limit": cfg.limit, "score_threshold": cfg.score_threshold,
                   "classes": None if cfg.classes is None else list(cfg.classes), "batch_size": cfg.batch_size,
                   "shard_size": cfg.shard_size}
    parts = _prepare(out, full_inputs, overwrite)
    if parts is None:
        log(f"{out} is already the finished table of these inputs")
        return json.loads(manifest_path(out).read_text())
    shards = [keys[i:i + cfg.shard_size] for i in range(0, len(keys), cfg.shard_size)]
    todo = [(i, s) for i, s in enumerate(shards) if not (parts / f"shard-{i:05d}.jsonl").exists()]
    if len(todo) < len(shards):
        log(f"resuming: {len(shards) - len(todo)} of {len(shards)} shard(s) already done in {parts}")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(keys), initial=len(keys) - sum(len(s) for _, s in todo), desc="masks", unit="image")
    reader = ImageReader(images)
    t0 = time.perf_counter()
    done_images = 0
    for index, shard_keys in todo:
        records: list[MaskRecord] = []
        batch: list[tuple[str, np.ndarray]] = []
        stream = _prefetched(reader, shard_keys, cfg.workers)
        for n, item in enumerate(stream, start=1):
            batch.append(item)
            if len(batch) == cfg.batch_size or n == len(shard_keys):
                preds = detector([rgb for _, rgb in batch])
                for (key, rgb), pred in zip(batch, preds):
                    records += prediction_records(key, rgb.shape[0], rgb.shape[1], pred, cfg)
                if bar is not None:
                    bar.update(len(batch))
                done_images += len(batch)
                batch = []
        write_masks_table(records, parts / f"shard-{index:05d}.jsonl")
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - t0

    records = []
    for i in range(len(shards)):
        records += read_masks_table(parts / f"shard-{i:05d}.jsonl")
    records = [MaskRecord(r.image, r.label, r.score, r.height, r.width, r.rle, r.box) for r in records]
    write_masks_table(records, out)
    per_class: dict[str, int] = {}
    for r in records:
        per_class[r.label] = per_class.get(r.label, 0) + 1
    manifest = {"inputs": full_inputs, "table": out.name, "images": len(keys), "masks": len(records),
                "masks_per_class": dict(sorted(per_class.items())), "shards": len(shards),
                "shards_resumed": len(shards) - len(todo), "seconds": round(seconds, 1),
                "seconds_per_image": round(seconds / done_images, 3) if done_images else None}
    atomic_write_text(manifest_path(out), json.dumps(manifest, indent=1, sort_keys=True))
    shutil.rmtree(parts)
    return manifest


def versions() -> dict:
    """Versions that decide a detector's output: the toolkit's, torch's and torchvision's."""
    import torch
    import torchvision

    from supnerf_bench import __version__

    return {"toolkit": __version__, "torch": str(torch.__version__), "torchvision": str(torchvision.__version__)}
