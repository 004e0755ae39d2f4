"""The masks contract (SPEC 4.2): the canonical masks table and the authors' ``pred_instance/`` layout.

Canonical table: one row per predicted instance, columns ``image`` (path relative
to the dataroot; Waymo: ``segment/timestamp/camera``), ``label`` (COCO class
name), ``score``, ``height``, ``width``, ``rle`` (COCO compressed RLE counts,
as pycocotools writes it). Stored as JSON Lines (``.jsonl``) or Parquet.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pycocotools import mask as mask_utils

MASKS_SCHEMA = pa.schema(
    [
        pa.field("image", pa.string(), nullable=False),
        pa.field("label", pa.string(), nullable=False),
        pa.field("score", pa.float32(), nullable=False),
        pa.field("height", pa.int32(), nullable=False),
        pa.field("width", pa.int32(), nullable=False),
        pa.field("rle", pa.string(), nullable=False),
    ]
)

# The authors' pred_instance files store Detectron2's contiguous 0-based class ids: car = 2.
DETECTRON2_CLASS_IDS = {"person": 0, "bicycle": 1, "car": 2, "motorcycle": 3, "bus": 5, "truck": 7}


class MasksFormatError(ValueError):
    """A masks file or record that does not follow the contract; the message names both."""


@dataclass(frozen=True)
class MaskRecord:
    """One predicted instance mask of one image."""

    image: str
    label: str
    score: float
    height: int
    width: int
    rle: str


def encode_rle(mask: np.ndarray) -> str:
    """COCO compressed RLE counts string of an ``[H, W]`` bool mask."""
    enc = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return enc["counts"].decode("ascii")


def decode_rle(rle: str, height: int, width: int, where: str = "<masks>") -> np.ndarray:
    """``[H, W]`` bool mask of an RLE; an RLE that does not cover ``height x width`` raises.

    ``where`` names the file and record for the error message.
    """
    try:
        m = mask_utils.decode({"size": [int(height), int(width)], "counts": rle.encode("ascii")})
    except Exception as exc:  # pycocotools raises bare errors on malformed strings
        raise MasksFormatError(f"{where}: RLE does not decode at size {height}x{width}: {exc}") from exc
    # pycocotools does not check that the run lengths add up to the image size.
    total = _rle_length(rle)
    if total != int(height) * int(width):
        raise MasksFormatError(
            f"{where}: RLE covers {total} pixels but the image is {height}x{width} = {height * width}"
        )
    return m.astype(bool)


def _rle_length(rle: str) -> int:
    """Sum of the run lengths of a compressed COCO RLE string (its LEB128-like coding)."""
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
    return int(sum(counts))


def write_masks_table(records: list[MaskRecord], path: str | Path) -> Path:
    """Write the canonical masks table, JSON Lines or Parquet by the file suffix, atomically."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    if path.suffix == ".parquet":
        cols = {f.name: [getattr(r, f.name) for r in records] for f in MASKS_SCHEMA}
        pq.write_table(pa.table(cols, schema=MASKS_SCHEMA), tmp)
    elif path.suffix in (".jsonl", ".json"):
        with open(tmp, "w") as fh:
            fh.writelines(json.dumps(asdict(r), sort_keys=True) + "\n" for r in records)
    else:
        raise MasksFormatError(f"{path}: masks table must end in .jsonl or .parquet")
    os.replace(tmp, path)
    return path


def read_masks_table(path: str | Path) -> list[MaskRecord]:
    """Read a canonical masks table (``.jsonl`` or ``.parquet``), checking every record."""
    path = Path(path)
    if not path.exists():
        raise MasksFormatError(f"{path}: masks file not found")
    rows: list[dict] = []
    if path.suffix == ".parquet":
        try:
            table = pq.read_table(path)
        except Exception as exc:
            raise MasksFormatError(f"{path}: not a readable Parquet file: {exc}") from exc
        missing = [n for n in MASKS_SCHEMA.names if n not in table.column_names]
        if missing:
            raise MasksFormatError(f"{path}: masks table lacks columns {missing}")
        rows = table.select(MASKS_SCHEMA.names).to_pylist()
    else:
        with open(path) as fh:
            for lineno, line in enumerate(fh, start=1):
                if not line.strip():
                    continue
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError as exc:
                    raise MasksFormatError(f"{path}:{lineno}: malformed JSON: {exc.msg}") from exc
    out = []
    for i, row in enumerate(rows, start=1):
        missing = [n for n in MASKS_SCHEMA.names if n not in row]
        if missing:
            raise MasksFormatError(f"{path}: record {i} lacks {missing}")
        out.append(
            MaskRecord(
                image=str(row["image"]),
                label=str(row["label"]),
                score=float(row["score"]),
                height=int(row["height"]),
                width=int(row["width"]),
                rle=str(row["rle"]),
            )
        )
    return out


def write_pred_instance_layout(records: list[MaskRecord], dataroot: str | Path) -> int:
    """Write masks in the authors' ``pred_instance/<CHANNEL>/<basename>.json`` + PNG layout.

    Only images under ``samples/<CHANNEL>/`` (the nuScenes layout) are written.
    Returns the number of images written.
    """
    dataroot = Path(dataroot)
    by_image: dict[str, list[MaskRecord]] = {}
    for r in records:
        by_image.setdefault(r.image, []).append(r)
    for image, recs in sorted(by_image.items()):
        parts = Path(image).parts
        channel = parts[-2]
        base = Path(image).name.rsplit(".", 1)[0]
        folder = dataroot / "pred_instance" / channel
        folder.mkdir(parents=True, exist_ok=True)
        boxes, scores, classes, labels = [], [], [], []
        for k, r in enumerate(recs):
            m = decode_rle(r.rle, r.height, r.width, where=image)
            ys, xs = np.nonzero(m)
            boxes.append([float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)])
            scores.append(round(float(r.score), 6))
            classes.append(DETECTRON2_CLASS_IDS.get(r.label, -1))
            labels.append(f"{r.label} {int(round(100 * r.score))}%")
            cv2.imwrite(str(folder / f"{base}_{k}.png"), m.astype(np.uint8) * 255)
        with open(folder / f"{base}.json", "w") as fh:
            json.dump({"boxes": boxes, "scores": scores, "classes": classes, "labels": labels}, fh)
    return len(by_image)
