"""``supbench masks``: a detector over a split's images, into the canonical masks table (SPEC 4.2).

The images are cut into shards of ``shard_size`` (in their sorted order). Each finished shard
is written to ``<out>.parts/shard-NNNNN.jsonl`` under a temporary name and renamed, so a killed
run leaves only whole shards; a rerun with the same inputs (recorded in
``<out>.parts/_inputs.json`` before the first shard: the images, the weights' SHA-256,
architecture, thresholds, classes, batch size, device, versions) skips them, and the table it
ends with is the one an uninterrupted run writes. A rerun with other inputs is refused unless
``overwrite``; an unfinished run that never finished a shard is simply started afresh.

The end is a commit of two files, made so that a kill at any step leaves the old table, the
new one, or a state that the rerun with the same inputs completes (:func:`_commit`):

1. the shards are joined into ``<out>.parts/_table.<ext>``, and ``<out>.parts/_manifest.json``
   (the inputs, the counts, the new table's size and SHA-256) is written beside it;
2. the table is renamed onto ``out`` (switch 1), then the manifest onto ``<out>.manifest.json``
   (switch 2);
3. the parts folder's files are removed.

A table counts as finished only when its manifest's inputs are the rerun's *and* the manifest's
SHA-256 is the table's. Between the two switches the table matches only the staged manifest in
the parts folder: the rerun with those inputs completes the commit; any other rerun is refused
(the new table is never taken for the old inputs' finished one). A table that matches neither
(another tool's file, or one edited since) is never replaced, ``overwrite`` or not. Each step is
a :func:`~supnerf_bench.fileio.commit_point` (``masks-shard``, ``masks-staged``, ``masks-table``,
``masks-manifest``, ``masks-parts``) at which the kill tests end the process. Every write holds
the output's lock (:func:`~supnerf_bench.fileio.output_lock`): one writer per table.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from supnerf_bench.datasets.registry import dataroot_identity
from supnerf_bench.fileio import (
    atomic_write_bytes,
    atomic_write_text,
    commit_point,
    output_lock,
    replace_file,
    sha256_file,
    write_failure,
)
from supnerf_bench.masks import (
    MaskRecord,
    encode_rle,
    manifest_path,
    masks_table_bytes,
    read_masks_table,
    write_masks_table,
)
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
        # NaN fails both comparisons, so "not in [0, 1]" refuses it as well as infinity.
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"--score-threshold {self.score_threshold}: must be a number in [0, 1]")
        # The flags of `supbench masks` (its --decode-threads sets ``workers``).
        for name, flag in (
            ("batch_size", "--batch-size"),
            ("workers", "--decode-threads"),
            ("shard_size", "--shard-size"),
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag} {getattr(self, name)}: must be >= 1")
        if self.limit is not None and self.limit < 1:
            raise ValueError(f"--max-images {self.limit}: must be >= 1")
        if self.classes is not None and not self.classes:
            # An empty list would keep no instance: an empty table, exit 0, and curation finding nothing.
            raise ValueError("--classes: names no class (give comma-separated names, e.g. car,truck, or 'all')")


def prediction_records(
    key: str,
    height: int,
    width: int,
    prediction: Prediction,
    cfg: MasksConfig,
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
        out.append(
            MaskRecord(
                image=key, label=label, score=round(score, 4), height=height, width=width, rle=encode_rle(mask), box=box
            )
        )  # type: ignore[arg-type]
    return out


def selected_keys(images: ImageSet, limit: int | None) -> list[str]:
    """The images kept: all, or ``limit`` evenly spaced over the sorted list (every camera and scene)."""
    keys = list(images.keys)
    if limit is None or limit >= len(keys):
        return keys
    return [keys[(i * len(keys)) // limit] for i in range(limit)]


PARTS_SUFFIX = ".parts"
STAGED_MANIFEST = "_manifest.json"
_SHARD_GLOB = "shard-*.jsonl"


def _parts_dir(out: Path) -> Path:
    return out.with_name(out.name + PARTS_SUFFIX)


def _shard_name(index: int) -> str:
    return f"shard-{index:05d}.jsonl"


def _staged_table(parts: Path, out: Path) -> Path:
    return parts / f"_table{out.suffix}"


def check_out_path(out: str | Path) -> None:
    """Refuse an ``--out`` that cannot be a masks table (checked before anything is loaded or written)."""
    out = Path(out)
    if out.suffix not in (".jsonl", ".parquet"):
        raise MasksRunError(f"{out}: --out must end in .jsonl or .parquet")
    if out.is_dir():
        raise MasksRunError(f"{out}: --out is a folder, not a file")


def _read_json(path: Path) -> object:
    """The JSON in ``path``; None when the file is missing or not JSON (the callers treat both as unknown)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # ValueError: JSONDecodeError and UnicodeDecodeError
        return None


def _remove_parts(parts: Path) -> None:
    """Delete the files this command writes into ``parts`` (and the folder, once empty).

    Only the names of the layout are removed (inputs, shards, the staged table and manifest,
    their temporary files): anything else someone put there stays, and so does the folder.
    """
    if not parts.is_dir():
        return
    names = {INPUTS, STAGED_MANIFEST, "_table.jsonl", "_table.parquet"}
    for path in parts.iterdir():
        name = path.name[1:-4] if path.name.startswith(".") and path.name.endswith(".tmp") else path.name
        if (name in names or path.match(_SHARD_GLOB) or Path(name).match(_SHARD_GLOB)) and path.is_file():
            path.unlink()
    if not any(parts.iterdir()):
        parts.rmdir()


def _prepare(out: Path, inputs: dict, overwrite: bool) -> Path | None:
    """The parts folder ready for ``inputs``; None when ``out`` is already the finished table of them.

    Called under the output's lock. Raises :class:`MasksRunError` when ``out`` or the parts
    folder holds something that this run must not replace (see the module docstring).
    """
    parts = _parts_dir(out)
    done = manifest_path(out)
    parts_inputs = _read_json(parts / INPUTS)
    if out.exists():
        digest = sha256_file(out)
        manifest = _read_json(done)
        recorded = manifest.get("table_sha256") if isinstance(manifest, dict) else None
        if recorded == digest:  # a finished table: the one its manifest describes
            old = manifest.get("inputs")  # type: ignore[union-attr]
            if old == inputs:
                if parts_inputs == inputs:  # killed after the manifest, before the parts were removed
                    _remove_parts(parts)
                return None
            if not overwrite:
                raise MasksRunError(
                    f"{out} is a masks table made from other inputs ({_changed(old, inputs)}): "
                    "pass --overwrite to replace it, or choose another --out"
                )
        else:
            staged = _read_json(parts / STAGED_MANIFEST)
            if isinstance(staged, dict) and staged.get("table_sha256") == digest:
                # Killed between the two switches: the table is the one an unfinished run staged.
                if parts_inputs != inputs:
                    if not overwrite:
                        raise MasksRunError(
                            f"{out} is the table of an interrupted run of other inputs "
                            f"({_changed(parts_inputs, inputs)}; its manifest was never written): rerun that "
                            "command to finish it, or pass --overwrite to replace it"
                        )
                    # Ours, and being replaced: removed before the parts that prove it ours, so that a
                    # kill in between leaves no table that nothing vouches for.
                    out.unlink()
            elif isinstance(manifest, dict) and "table_sha256" not in manifest and "inputs" in manifest:
                if not overwrite:
                    raise MasksRunError(
                        f"{out}: its manifest {done.name} records no SHA-256 of the table (an older "
                        "supbench wrote it), so it cannot be checked: pass --overwrite to rebuild it"
                    )
            elif not done.exists():
                raise MasksRunError(
                    f"{out} exists and was not written by supbench masks (no {done.name} beside it): "
                    "it is never replaced, --overwrite or not; move it away or choose another --out"
                )
            else:
                raise MasksRunError(
                    f"{out}: its SHA-256 differs from the one {done.name} records (the table was "
                    "edited since supbench masks wrote it, or the manifest is unreadable): it is never "
                    "replaced, --overwrite or not; move it away or choose another --out"
                )
    if parts.is_dir() and parts_inputs != inputs:
        if any(parts.glob(_SHARD_GLOB)) and not overwrite:
            raise MasksRunError(
                f"{parts} holds an unfinished run of other inputs ({_changed(parts_inputs, inputs)}): "
                "pass --overwrite to start afresh"
            )
        # No finished shard (a run refused or killed before its first one), or --overwrite: start afresh.
        _remove_parts(parts)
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


def _write_shard(parts: Path, index: int, records: list[MaskRecord], inputs: dict) -> None:
    """Shard ``index`` renamed into ``parts``; the first one of a run writes the inputs file before it.

    The inputs are written only here, so a run refused before its first shard (a bad image, a
    bad record) leaves no parts folder that could make its corrected rerun look like other inputs.
    """
    if not (parts / INPUTS).is_file():
        try:
            parts.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise write_failure(parts, exc) from None
        try:
            atomic_write_text(parts / INPUTS, json.dumps(inputs, indent=1, sort_keys=True))
        except OSError:
            _remove_parts(parts)  # a full disk: leave no empty folder behind
            raise
    write_masks_table(records, parts / _shard_name(index))
    commit_point("masks-shard")


def _commit(out: Path, parts: Path, n_shards: int, manifest: dict) -> dict:
    """Join the shards into ``out`` and write its manifest, in the order of the module docstring.

    Returns the manifest, with the table's ``table_sha256`` and ``table_bytes`` added.
    """
    records: list[MaskRecord] = []
    for i in range(n_shards):
        records += read_masks_table(parts / _shard_name(i))
    records = [MaskRecord(r.image, r.label, r.score, r.height, r.width, r.rle, r.box) for r in records]
    data = masks_table_bytes(records, out)
    per_class: dict[str, int] = {}
    for r in records:
        per_class[r.label] = per_class.get(r.label, 0) + 1
    manifest = {
        **manifest,
        "masks": len(records),
        "masks_per_class": dict(sorted(per_class.items())),
        "table_sha256": hashlib.sha256(data).hexdigest(),
        "table_bytes": len(data),
    }
    staged = _staged_table(parts, out)
    atomic_write_bytes(staged, data)
    atomic_write_text(parts / STAGED_MANIFEST, json.dumps(manifest, indent=1, sort_keys=True))
    commit_point("masks-staged")
    replace_file(staged, out)  # switch 1: the new table; it matches only the staged manifest
    commit_point("masks-table")
    replace_file(parts / STAGED_MANIFEST, manifest_path(out))  # switch 2: the table is finished
    commit_point("masks-manifest")
    _remove_parts(parts)
    commit_point("masks-parts")
    return manifest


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
    architecture, device, versions): a rerun resumes only when all of it is the same. A second
    process writing the same ``out`` gets :class:`~supnerf_bench.fileio.OutputError` naming this one.
    """
    cfg = cfg or MasksConfig()
    out = Path(out)
    check_out_path(out)
    keys = selected_keys(images, cfg.limit)
    if not keys:
        raise MasksRunError(f"no images in the {images.split} split of {images.dataroot}")
    full_inputs = {
        **inputs,
        "dataset": images.dataset,
        "dataroot": str(Path(images.dataroot).resolve()),
        "dataroot_sha256": dataroot_identity(images.dataset, Path(images.dataroot), images.version, images.split),
        "version": images.version,
        "split": images.split,
        "cameras": list(images.cameras),
        "images": len(keys),
        "limit": cfg.limit,
        "score_threshold": cfg.score_threshold,
        "classes": None if cfg.classes is None else list(cfg.classes),
        "batch_size": cfg.batch_size,
        "shard_size": cfg.shard_size,
    }
    with output_lock(out, "masks"):
        parts = _prepare(out, full_inputs, overwrite)
        if parts is None:
            log(f"{out} is already the finished table of these inputs")
            return json.loads(manifest_path(out).read_text())
        return _run_shards(images, detector, out, parts, keys, full_inputs, cfg, progress, log)


def _run_shards(
    images: ImageSet,
    detector: Detector,
    out: Path,
    parts: Path,
    keys: list[str],
    inputs: dict,
    cfg: MasksConfig,
    progress: bool,
    log: Callable[[str], None],
) -> dict:
    """The shards still missing from ``parts``, then the commit (under the output's lock)."""
    shards = [keys[i : i + cfg.shard_size] for i in range(0, len(keys), cfg.shard_size)]
    todo = [(i, s) for i, s in enumerate(shards) if not (parts / _shard_name(i)).is_file()]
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
        _write_shard(parts, index, records, inputs)
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - t0
    manifest = {
        "inputs": inputs,
        "table": out.name,
        "images": len(keys),
        "shards": len(shards),
        "shards_resumed": len(shards) - len(todo),
        "seconds": round(seconds, 1),
        "seconds_per_image": round(seconds / done_images, 3) if done_images else None,
    }
    return _commit(out, parts, len(shards), manifest)


def versions() -> dict:
    """Versions that decide a detector's output: the toolkit's, torch's and torchvision's."""
    import torch
    import torchvision

    from supnerf_bench import __version__

    return {"toolkit": __version__, "torch": str(torch.__version__), "torchvision": str(torchvision.__version__)}
