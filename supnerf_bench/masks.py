"""The masks contract (SPEC 4.2): the canonical masks table and the authors' ``pred_instance/`` layout.

Canonical table: one row per predicted instance, columns ``image`` (path relative
to the dataroot; Waymo: ``segment/timestamp/camera``), ``label`` (COCO class
name), ``score``, ``height``, ``width``, ``rle`` (COCO compressed RLE counts,
as pycocotools writes it). Stored as JSON Lines (``.jsonl``) or Parquet.

One optional column, ``box``: the detector's own box of the instance, ``[x1, y1, x2, y2]``
in continuous pixel coordinates (what Mask R-CNN outputs beside the mask, and what the
authors' ``pred_instance`` JSON stores as ``boxes``). The authors' preprocess runs its box
tests (IoU with the GT box, fill ratio) on that box, so a table that carries it lets the
curation do the same; a row without it (JSON Lines: no key or ``null``) falls back to the
mask's extent. Tables written before the column existed read unchanged.

The authors' layouts, both written by :func:`write_pred_instance_layout` and read by
:mod:`supnerf_bench.curation.masks_index`:

* nuScenes: ``<dataroot>/pred_instance/<CHANNEL>/<basename>.json`` + ``<basename>_<k>.png``
  for the image ``samples/<CHANNEL>/<basename>.jpg``;
* KITTI: ``<root>/training/pred_instance/<frame>.json`` + ``<frame>_<k>.png`` for the image
  ``training/image_2/<frame>.png``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pycocotools import mask as mask_utils

from supnerf_bench.fileio import atomic_write_bytes, read_json, sha256_file

MASKS_SCHEMA = pa.schema(
    [
        pa.field("image", pa.string(), nullable=False),
        pa.field("label", pa.string(), nullable=False),
        pa.field("score", pa.float32(), nullable=False),
        pa.field("height", pa.int32(), nullable=False),
        pa.field("width", pa.int32(), nullable=False),
        pa.field("rle", pa.string(), nullable=False),
        pa.field("box", pa.list_(pa.float64())),  # optional: the detector's box, or null
    ]
)
# Columns every table must have; ``box`` may be absent (older tables, other tools).
REQUIRED_COLUMNS = ("image", "label", "score", "height", "width", "rle")

# The authors' pred_instance files store Detectron2's contiguous 0-based class ids: car = 2.
DETECTRON2_CLASS_IDS = {"person": 0, "bicycle": 1, "car": 2, "motorcycle": 3, "bus": 5, "truck": 7}


class MasksFormatError(ValueError):
    """A masks file or record that does not follow the contract; the message names both."""


@dataclass(frozen=True)
class MaskRecord:
    """One predicted instance mask of one image; ``box`` the detector's ``(x1, y1, x2, y2)`` or None."""

    image: str
    label: str
    score: float
    height: int
    width: int
    rle: str
    box: tuple[float, float, float, float] | None = None
    # Where the record came from, for messages: "line N" of a JSONL table, "row N" of a Parquet one.
    source_record: str | None = None


def check_box(box: object, where: str) -> tuple[float, float, float, float] | None:
    """A detector box as 4 floats ``x1 <= x2, y1 <= y2`` (None stays None); anything else raises."""
    if box is None:
        return None
    try:
        values = tuple(float(v) for v in box)  # type: ignore[union-attr]
    except (TypeError, ValueError) as exc:
        raise MasksFormatError(f"{where}: box {box!r} is not a list of 4 numbers") from exc
    if len(values) != 4 or not all(np.isfinite(values)) or values[2] < values[0] or values[3] < values[1]:
        raise MasksFormatError(f"{where}: box {list(values)} is not [x1, y1, x2, y2] with x1 <= x2, y1 <= y2")
    return values  # type: ignore[return-value]


def mask_extent(mask: np.ndarray) -> tuple[float, float, float, float]:
    """``(x1, y1, x2, y2)`` of a non-empty ``[H, W]`` mask, exclusive ends (pixel ``i`` spans ``[i, i + 1)``)."""
    cols = np.flatnonzero(mask.any(axis=0))
    rows = np.flatnonzero(mask.any(axis=1))
    return float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1)


def encode_rle(mask: np.ndarray) -> str:
    """COCO compressed RLE counts string of an ``[H, W]`` bool mask."""
    enc = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return enc["counts"].decode("ascii")


def decode_rle(rle: str, height: int, width: int, where: str = "<masks>") -> np.ndarray:
    """``[H, W]`` bool mask of an RLE; an RLE that does not cover ``height x width`` raises.

    ``where`` names the file and record for the error message ("" leaves it to the caller).
    """
    prefix = f"{where}: " if where else ""
    try:
        m = mask_utils.decode({"size": [int(height), int(width)], "counts": rle.encode("ascii")})
    except Exception as exc:  # pycocotools raises bare errors on malformed strings
        raise MasksFormatError(f"{prefix}RLE does not decode at size {height}x{width}: {exc}") from exc
    # pycocotools does not check that the run lengths add up to the image size.
    total = _rle_length(rle)
    if total != int(height) * int(width):
        raise MasksFormatError(
            f"{prefix}RLE covers {total} pixels but the image is {height}x{width} = {height * width}"
        )
    # pycocotools gives 0/1 uint8 in column-major order: viewed as bool, not copied.
    return m.view(bool) if m.dtype == np.uint8 else m.astype(bool)


def _rle_length(rle: str) -> int:
    """Sum of the run lengths of a compressed COCO RLE string."""
    return int(sum(rle_run_lengths(rle)))


def rle_run_lengths(rle: str) -> list[int]:
    """The run lengths of a compressed COCO RLE string (its LEB128-like coding), column-major,
    starting with a run of zeros: ``[zeros, ones, zeros, ...]``."""
    counts: list[int] = []
    p = 0
    data = rle.encode("ascii")
    while p < len(data):
        x, k, more = 0, 0, True
        while more:
            c = data[p] - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    return counts


def masks_table_bytes(records: list[MaskRecord], path: str | Path) -> bytes:
    """The bytes of the canonical masks table of ``records``, JSON Lines or Parquet by ``path``'s suffix.

    The same records always give the same bytes (sorted JSON keys; Parquet without timestamps),
    which is what lets a resumed ``supbench masks`` end with an uninterrupted run's file.
    """
    path = Path(path)
    if path.suffix == ".parquet":
        cols = {f.name: [getattr(r, f.name) for r in records] for f in MASKS_SCHEMA}
        cols["box"] = [None if r.box is None else list(r.box) for r in records]
        sink = pa.BufferOutputStream()
        pq.write_table(pa.table(cols, schema=MASKS_SCHEMA), sink)
        return sink.getvalue().to_pybytes()
    if path.suffix in (".jsonl", ".json"):
        return "".join(json.dumps(_record_dict(r), sort_keys=True) + "\n" for r in records).encode()
    raise MasksFormatError(f"{path}: masks table must end in .jsonl or .parquet")


def write_masks_table(records: list[MaskRecord], path: str | Path) -> Path:
    """Write the canonical masks table, JSON Lines or Parquet by the file suffix, atomically.

    A failure (a full disk) raises an ``OSError`` naming ``path`` and leaves ``path`` as it was.
    """
    return atomic_write_bytes(path, masks_table_bytes(records, path))


def manifest_path(table: str | Path) -> Path:
    """Where ``supbench masks`` writes the manifest of the masks table ``table``: ``<table>.manifest.json``."""
    table = Path(table)
    return table.with_name(table.name + ".manifest.json")


def verify_masks_manifest(path: str | Path) -> None:
    """Check a masks table against the manifest ``supbench masks`` wrote beside it, if there is one.

    ``<table>.manifest.json`` records the table's size and SHA-256. A table that differs from
    them is one whose run was killed between replacing the table and its manifest, or one edited
    since: it raises :class:`MasksFormatError` naming both files. No manifest (a table of
    another tool), a manifest of an older toolkit that records no checksum, or a folder (the
    authors' ``pred_instance`` layout) pass.
    """
    path = Path(path)
    manifest = manifest_path(path)
    if not path.is_file() or not manifest.is_file():
        return
    recorded = read_json(manifest, MasksFormatError)
    if not isinstance(recorded, dict):
        raise MasksFormatError(f"{manifest}: not the manifest of a masks table (a JSON object)")
    digest, size = recorded.get("table_sha256"), recorded.get("table_bytes")
    if digest is None:
        return
    actual_size = path.stat().st_size
    if (isinstance(size, int) and size != actual_size) or sha256_file(path) != digest:
        raise MasksFormatError(
            f"{path}: its SHA-256 differs from the one {manifest} records (the table has {actual_size} bytes, the "
            f"manifest {size}): the table was edited, or its `supbench masks` run was interrupted between the "
            "table and its manifest; rerun that command to finish it (or, if you edited the table on purpose, "
            "delete the manifest)"
        )


def _record_dict(r: MaskRecord) -> dict:
    """A record as a JSON object; ``box`` only when the record has one (the column is optional)."""
    d = asdict(r)
    if r.box is None:
        d.pop("box")
    else:
        d["box"] = list(r.box)
    return d


def read_masks_table(path: str | Path) -> list[MaskRecord]:
    """Read a canonical masks table (``.jsonl`` or ``.parquet``), checking every record."""
    path = Path(path)
    if not path.exists():
        raise MasksFormatError(f"{path}: masks file not found")
    rows: list[dict] = []
    if path.suffix == ".parquet":
        try:
            # One file: ParquetFile, not read_table, whose dataset layer imports pandas (about a second).
            table = pq.ParquetFile(path).read()
        except Exception as exc:
            raise MasksFormatError(f"{path}: not a readable Parquet file: {exc}") from exc
        missing = [n for n in REQUIRED_COLUMNS if n not in table.column_names]
        if missing:
            raise MasksFormatError(f"{path}: masks table lacks columns {missing}")
        names = [n for n in MASKS_SCHEMA.names if n in table.column_names]
        rows = table.select(names).to_pylist()
        records = [f"row {i}" for i in range(1, len(rows) + 1)]
    else:
        records = []
        with open(path) as fh:
            for lineno, line in enumerate(fh, start=1):
                if not line.strip():
                    continue
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError as exc:
                    raise MasksFormatError(f"{path}:{lineno}: malformed JSON: {exc.msg}") from exc
                records.append(f"line {lineno}")
    out = []
    for i, (row, record) in enumerate(zip(rows, records), start=1):
        missing = [n for n in REQUIRED_COLUMNS if n not in row]
        if missing:
            raise MasksFormatError(f"{path}: {record} lacks {missing}")
        out.append(
            MaskRecord(
                image=str(row["image"]),
                label=str(row["label"]),
                score=float(row["score"]),
                height=int(row["height"]),
                width=int(row["width"]),
                rle=str(row["rle"]),
                box=check_box(row.get("box"), f"{path}: {record}"),
                source_record=record,
            )
        )
    return out


def pred_instance_location(image: str) -> tuple[Path, str]:
    """``(folder relative to the dataroot, basename)`` of an image's files in the authors' layout.

    ``samples/<CHANNEL>/<base>.jpg`` (nuScenes) -> ``pred_instance/<CHANNEL>``;
    ``training/image_2/<frame>.png`` (KITTI) -> ``training/pred_instance``. Other image keys
    (Waymo's ``segment/timestamp/camera``) have no such layout and raise.
    """
    parts = Path(image).parts
    base = Path(image).name.rsplit(".", 1)[0]
    if len(parts) >= 3 and parts[-3] == "samples":
        return Path(*parts[:-3], "pred_instance", parts[-2]), base
    if len(parts) >= 3 and parts[-3] == "training" and parts[-2] == "image_2":
        return Path(*parts[:-2], "pred_instance"), base
    raise MasksFormatError(
        f"{image}: no pred_instance layout for this image path "
        "(expected samples/<CHANNEL>/<name>.jpg or training/image_2/<frame>.png)"
    )


def write_pred_instance_layout(records: list[MaskRecord], dataroot: str | Path) -> int:
    """Write masks in the authors' ``pred_instance`` layouts (nuScenes or KITTI, by the image path).

    ``boxes`` are the records' detector boxes (the mask's extent where a record has none),
    ``classes`` Detectron2's contiguous COCO ids, ``labels`` Detectron2's ``"car 97%"`` text.
    Returns the number of images written.
    """
    dataroot = Path(dataroot)
    by_image: dict[str, list[MaskRecord]] = {}
    for r in records:
        by_image.setdefault(r.image, []).append(r)
    for image, recs in sorted(by_image.items()):
        rel, base = pred_instance_location(image)
        folder = dataroot / rel
        folder.mkdir(parents=True, exist_ok=True)
        boxes, scores, classes, labels = [], [], [], []
        for k, r in enumerate(recs):
            m = decode_rle(r.rle, r.height, r.width, where=image)
            boxes.append([float(v) for v in (r.box if r.box is not None else mask_extent(m))])
            scores.append(round(float(r.score), 6))
            classes.append(DETECTRON2_CLASS_IDS.get(r.label, -1))
            labels.append(f"{r.label} {int(round(100 * r.score))}%")
            cv2.imwrite(str(folder / f"{base}_{k}.png"), m.astype(np.uint8) * 255)
        with open(folder / f"{base}.json", "w") as fh:
            json.dump({"boxes": boxes, "scores": scores, "classes": classes, "labels": labels}, fh)
    return len(by_image)
