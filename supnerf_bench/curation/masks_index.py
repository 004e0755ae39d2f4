"""Masks of a dataset, indexed by image: from the canonical table or the authors' ``pred_instance/`` layout."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from supnerf_bench.curation.mask_png import PngError, decode_mask_png
from supnerf_bench.curation.views import CurationError, ImageMasks
from supnerf_bench.masks import (
    MaskRecord,
    MasksFormatError,
    check_box,
    decode_rle,
    encode_rle,
    read_masks_table,
    verify_masks_manifest,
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


def _pred_instance_files(folder: Path) -> tuple[list[Path], str]:
    """The per-image JSON files of a ``pred_instance`` folder and its layout's name.

    nuScenes keeps one sub-folder per camera channel (``<CHANNEL>/<base>.json``); KITTI
    keeps the frames' files flat in ``training/pred_instance/``.
    """
    nested = sorted(folder.glob("*/*.json"))
    flat = sorted(folder.glob("*.json"))
    if nested and flat:
        raise CurationError(
            str(folder),
            "masks",
            "pred_instance folder mixes the nuScenes layout "
            "(<CHANNEL>/<image>.json) and the KITTI layout (<frame>.json)",
        )
    if flat:
        return flat, "kitti"
    return nested, "nuscenes"


def _image_of(js: Path, layout: str) -> str:
    """Dataroot-relative image path that a ``pred_instance`` JSON file describes."""
    if layout == "kitti":
        return f"training/image_2/{js.stem}.png"
    return f"samples/{js.parent.name}/{js.stem}.jpg"


@dataclass(frozen=True)
class PngMask:
    """A ``pred_instance`` mask not read yet: its image, label, score and detector box from the JSON,
    and the PNG that :meth:`MasksIndex.get` reads when (and only when) its image is curated."""

    image: str
    label: str
    score: float
    box: tuple[float, float, float, float] | None
    png: Path
    source_record: str


def pred_instance_masks(folder: Path) -> list[PngMask]:
    """The masks of an authors' ``pred_instance`` folder (see :func:`read_pred_instance`) with their PNGs
    left unread: the JSON files are read and checked here, each PNG when its image is curated. A
    folder holds every image's masks, of which a split curates a share; reading them all up front
    (and encoding each as RLE to decode it again) was most of a small split's time."""
    files, layout = _pred_instance_files(folder)
    out: list[PngMask] = []
    for js in files:
        base = js.stem
        scores, labels, classes, boxes = _pred_instance_json(js)
        for k, (score, label) in enumerate(zip(scores, labels)):
            try:
                box = check_box(boxes[k], f"{js} #{k}")
            except MasksFormatError as exc:
                raise CurationError(str(js), f"{base}#{k}", str(exc)) from exc
            out.append(
                PngMask(
                    image=_image_of(js, layout),
                    label=_label_from_pred_instance(label, classes[k]),
                    score=float(score),
                    box=box,
                    png=js.parent / f"{base}_{k}.png",
                    source_record=f"{base}#{k}",
                )
            )
    return out


def _pred_instance_json(js: Path) -> tuple[list, list, list, list]:
    """``scores, labels, classes, boxes`` of one ``pred_instance`` JSON file, checked."""
    base = js.stem
    try:
        data = json.loads(js.read_text())
    except json.JSONDecodeError as exc:
        raise CurationError(str(js), base, f"malformed JSON: {exc.msg}") from exc
    if not isinstance(data, dict):
        raise CurationError(str(js), base, "expected a JSON object with scores, labels and boxes")
    for key in ("scores", "labels"):
        if key not in data:
            raise CurationError(str(js), base, f"missing key {key!r}")
    n = len(data["scores"])
    classes = data.get("classes", [None] * n)
    boxes = data.get("boxes", [None] * n)
    if len(data["labels"]) != n or len(classes) != n or len(boxes) != n:
        raise CurationError(str(js), base, "scores, labels, classes and boxes differ in length")
    return data["scores"], data["labels"], classes, boxes


def read_png_mask(mask: PngMask) -> np.ndarray:
    """``[H, W]`` bool: the PNG of ``mask`` thresholded at 127 (the authors write 0/255)."""
    try:
        return decode_mask_png(mask.png.read_bytes())
    except (OSError, PngError):
        raise CurationError(str(mask.png), mask.source_record, "instance PNG missing or unreadable") from None


def read_pred_instance(folder: Path) -> list[MaskRecord]:
    """Masks of an authors' ``pred_instance`` folder (nuScenes or KITTI layout) as canonical records.

    nuScenes: ``<CHANNEL>/<base>.json`` + ``<CHANNEL>/<base>_<k>.png`` -> image
    ``samples/<CHANNEL>/<base>.jpg``. KITTI (``<root>/training/pred_instance``):
    ``<frame>.json`` + ``<frame>_<k>.png`` -> image ``training/image_2/<frame>.png``.
    The JSON's ``boxes`` become the records' detector boxes; labels are parsed as whole
    words (see :func:`_label_from_pred_instance`).
    """
    records: list[MaskRecord] = []
    for mask in pred_instance_masks(folder):
        m = read_png_mask(mask)
        records.append(
            MaskRecord(
                image=mask.image,
                label=mask.label,
                score=mask.score,
                height=m.shape[0],
                width=m.shape[1],
                rle=encode_rle(m),
                box=mask.box,
            )
        )
    return records


def _find_pred_instance(path: Path) -> Path | None:
    """The ``pred_instance`` folder meant by ``path``: itself, ``path/pred_instance`` or
    ``path/training/pred_instance`` (a KITTI root), whichever exists first."""
    if path.name == "pred_instance" and path.is_dir():
        return path
    for candidate in (path / "pred_instance", path / "training" / "pred_instance"):
        if candidate.is_dir():
            return candidate
    if path.name == "pred_instance" and (path.parent / "training" / "pred_instance").is_dir():
        return path.parent / "training" / "pred_instance"  # the default <root>/pred_instance of a KITTI root
    return None


class MasksIndex:
    """Records grouped by image; decoding happens on demand, per image."""

    def __init__(self, records: list[MaskRecord] | list[PngMask], source: str) -> None:
        self.source = source
        self._by_image: dict[str, list[MaskRecord | PngMask]] = {}
        for r in records:
            self._by_image.setdefault(r.image, []).append(r)

    @classmethod
    def load(cls, path: str | Path, dataroot: str | Path | None = None) -> MasksIndex:
        """Detect the format: a ``.jsonl``/``.parquet`` table or a folder in a ``pred_instance`` layout.

        A source without a single mask raises: a wrong folder must not curate to 0 rows.
        """
        path = Path(path)
        folder = _find_pred_instance(path) if (path.is_dir() or path.suffix == "") else None
        if folder is not None:
            index = cls(pred_instance_masks(folder), str(folder))
        elif path.is_dir() or path.suffix == "":
            raise CurationError(
                str(path),
                "masks",
                "no masks here: expected a masks table (.jsonl/.parquet) "
                "or a pred_instance folder (nuScenes: pred_instance/<CHANNEL>/<image>.json; "
                "KITTI: training/pred_instance/<frame>.json)",
            )
        elif path.suffix not in (".jsonl", ".json", ".parquet"):
            raise CurationError(
                str(path),
                "masks",
                "unknown masks format: give a .jsonl or .parquet masks table or a pred_instance folder",
            )
        else:
            try:
                # A table whose `supbench masks` commit was cut between the table and its manifest
                # (or one edited since) is not the table its manifest describes: refused.
                verify_masks_manifest(path)
                index = cls(read_masks_table(path), str(path))
            except MasksFormatError as exc:
                raise CurationError(str(path), "masks", str(exc)) from exc
        if not index._by_image:
            raise CurationError(
                index.source,
                "masks",
                "the masks source holds no mask at all (a pred_instance folder in another layout, or an empty table?)",
            )
        return index

    def images(self) -> set[str]:
        return set(self._by_image)

    def check_images(self, known: set[str]) -> list[str]:
        """Images named by mask rows that the dataset does not have.

        A source whose images are all unknown to the dataset raises whatever the error mode:
        it is the wrong source (or the wrong layout), and curating it would silently keep nothing.
        """
        mine = self.images()
        if mine and known and not (mine & known):
            example = sorted(mine)[0]
            raise CurationError(
                self.source,
                example,
                f"none of the {len(mine)} masked image(s) is an image "
                f"of the dataset (e.g. this one): wrong masks source or layout?",
            )
        return sorted(mine - known)

    def get(self, image: str, hw: tuple[int, int]) -> ImageMasks:
        recs = self._by_image.get(image, [])
        masks: list[np.ndarray] = [np.empty(0, bool)] * len(recs)
        for k, r in enumerate(recs):
            if isinstance(r, PngMask):
                masks[k] = read_png_mask(r)
                if masks[k].shape != tuple(hw):
                    raise CurationError(
                        str(r.png),
                        r.source_record,
                        f"mask size {masks[k].shape[0]}x{masks[k].shape[1]} differs from the image's {hw[0]}x{hw[1]}",
                    )
                continue
            record = f"{r.source_record}: {image}" if r.source_record else f"{image} #{k}"
            if (r.height, r.width) != tuple(hw):
                raise CurationError(
                    self.source, record, f"mask size {r.height}x{r.width} differs from the image's {hw[0]}x{hw[1]}"
                )
            try:
                masks[k] = decode_rle(r.rle, r.height, r.width, where="")
            except MasksFormatError as exc:
                raise CurationError(self.source, record, str(exc)) from None
        boxes = np.array([r.box if r.box is not None else (np.nan,) * 4 for r in recs], dtype=np.float64).reshape(
            len(recs), 4
        )
        return ImageMasks(
            labels=[r.label for r in recs], scores=np.array([r.score for r in recs]), masks=masks, boxes=boxes
        )
