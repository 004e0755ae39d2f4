"""Masks of a dataset, indexed by image: from the canonical table or the authors' ``pred_instance/`` layout."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from supnerf_bench.curation.views import CurationError, ImageMasks
from supnerf_bench.masks import (
    MaskRecord,
    MasksFormatError,
    decode_rle,
    encode_rle,
    read_masks_table,
)

# Detectron2's contiguous COCO ids for the classes the toolkit cares about.
_D2_ID_TO_LABEL = {0: "person", 1: "bicycle", 2: "car", 3: "motorcycle", 5: "bus", 7: "truck"}


def _label_from_pred_instance(label_text: str, class_id: int | None) -> str:
    """Class name of an authors' ``labels`` entry such as ``"car 97%"``.

    The whole word before the score is the class, so "carrot 60%" is a carrot, not a car.
    """
    words = label_text.strip().split()
    if words and words[-1].endswith("%"):
        words = words[:-1]
    name = " ".join(words)
    if name:
        return name
    return _D2_ID_TO_LABEL.get(int(class_id), f"class_{class_id}") if class_id is not None else "unknown"


def read_pred_instance(dataroot: Path) -> list[MaskRecord]:
    """Masks of ``<dataroot>/pred_instance/<CHANNEL>/<base>.json`` + ``<base>_<k>.png`` as canonical records.

    Image paths become ``samples/<CHANNEL>/<base>.jpg`` (the nuScenes layout).
    """
    folder = dataroot / "pred_instance"
    records: list[MaskRecord] = []
    for js in sorted(folder.glob("*/*.json")):
        channel, base = js.parent.name, js.stem
        try:
            data = json.loads(js.read_text())
        except json.JSONDecodeError as exc:
            raise CurationError(str(js), base, f"malformed JSON: {exc.msg}") from exc
        for key in ("scores", "labels"):
            if key not in data:
                raise CurationError(str(js), base, f"missing key {key!r}")
        classes = data.get("classes", [None] * len(data["scores"]))
        for k, (score, label) in enumerate(zip(data["scores"], data["labels"])):
            png = js.parent / f"{base}_{k}.png"
            m = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
            if m is None:
                raise CurationError(str(png), f"{base}#{k}", "instance PNG missing or unreadable")
            records.append(MaskRecord(
                image=f"samples/{channel}/{base}.jpg", label=_label_from_pred_instance(label, classes[k]),
                score=float(score), height=m.shape[0], width=m.shape[1], rle=encode_rle(m > 127)))
    return records


class MasksIndex:
    """Records grouped by image; decoding happens on demand, per image."""

    def __init__(self, records: list[MaskRecord], source: str) -> None:
        self.source = source
        self._by_image: dict[str, list[MaskRecord]] = {}
        for r in records:
            self._by_image.setdefault(r.image, []).append(r)

    @classmethod
    def load(cls, path: str | Path, dataroot: str | Path | None = None) -> MasksIndex:
        """Detect the format: a ``.jsonl``/``.parquet`` table or a folder in the ``pred_instance`` layout."""
        path = Path(path)
        if path.is_dir():
            root = path.parent if path.name == "pred_instance" else path
            if not (root / "pred_instance").is_dir():
                raise CurationError(str(path), "masks", "folder is not in the pred_instance layout "
                                    "(expected pred_instance/<CHANNEL>/<image>.json)")
            return cls(read_pred_instance(root), str(path))
        if path.suffix not in (".jsonl", ".json", ".parquet"):
            raise CurationError(str(path), "masks", "unknown masks format: give a .jsonl or .parquet masks "
                                "table or a pred_instance folder")
        try:
            return cls(read_masks_table(path), str(path))
        except MasksFormatError as exc:
            raise CurationError(str(path), "masks", str(exc)) from exc

    def images(self) -> set[str]:
        return set(self._by_image)

    def check_images(self, known: set[str]) -> list[str]:
        """Images named by mask rows that the dataset does not have."""
        return sorted(self.images() - known)

    def get(self, image: str, hw: tuple[int, int]) -> ImageMasks:
        recs = self._by_image.get(image, [])
        masks = np.zeros((len(recs),) + tuple(hw), dtype=bool)
        for k, r in enumerate(recs):
            where = f"{self.source} [{image} #{k}]"
            if (r.height, r.width) != tuple(hw):
                raise CurationError(self.source, f"{image} #{k}",
                                    f"mask size {r.height}x{r.width} differs from the image's {hw[0]}x{hw[1]}")
            try:
                masks[k] = decode_rle(r.rle, r.height, r.width, where=where)
            except MasksFormatError as exc:
                raise CurationError(self.source, f"{image} #{k}", str(exc)) from exc
        return ImageMasks(labels=[r.label for r in recs], scores=np.array([r.score for r in recs]), masks=masks)
