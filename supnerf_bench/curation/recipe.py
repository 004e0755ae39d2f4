"""Curation recipes: the selection rules of one dataset as a data file (``curation/<dataset>.yaml``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import yaml

RECIPE_DIR = Path(__file__).resolve().parents[2] / "curation"


@dataclass(frozen=True)
class Recipe:
    """Selection rules (SPEC 4.1). ``None`` switches a rule off.

    Rules are applied in :data:`RULE_ORDER`; an object is counted against the
    first rule it fails, so the per-rule counts add up to the objects removed.
    ``max_truncation`` is the rule ``truncation``: where it is set and a view has a truncation
    (KITTI's labels), it replaces ``fully_in_image`` for that view, and counts its own removals.

    Where the authors' released preprocess and the paper's text differ, the defaults follow
    the release (its preprocess produced the published object sets) and the paper's reading
    is an option:

    * ``roi_measure``: ``mask_pixels`` (release: the target mask's pixel count) or
      ``box_area`` (paper, "ROI no less than 2500 pixels": the area of the mask's box);
    * ``roi_strict``: True (release: ``ROI > min_roi_pixels``) or False (paper: ``>=``);
    * ``mask_box``: ``detector`` (release: the IoU and fill tests use the detector's box of
      the mask, the mask's extent where the masks source has none) or ``extent`` (paper:
      the "mask outbox");
    * ``min_mask_score``: a score cut on every masks source, None for none.
    """

    dataset: str
    categories: tuple[str, ...]
    mask_labels: tuple[str, ...] = ("car",)
    min_mask_score: float = 0.5
    daytime_max_log_hour: int | None = None
    daytime_exclude_description: str | None = None
    daytime_time_of_day: str | None = None
    max_box_length: float | None = None
    max_box_height: float | None = None
    fully_in_image: bool = True
    max_truncation: float | None = None
    max_occlusion: int | None = None
    min_roi_pixels: float | None = 2500
    roi_measure: str = "mask_pixels"
    roi_strict: bool = True
    mask_box: str = "detector"
    min_mask_iou: float | None = 0.5
    min_mask_fill: float | None = 0.5
    max_mask_fill: float | None = None
    max_distance: float | None = 40.0
    min_depth: float | None = None
    min_lidar_in_mask: int | None = 5
    lidar_bottom_crop: float = 0.1
    crop_margin: int = 5
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.roi_measure not in ROI_MEASURES:
            raise ValueError(
                f"recipe {self.dataset}: roi_measure must be one of {ROI_MEASURES}, got {self.roi_measure!r}"
            )
        if self.mask_box not in MASK_BOXES:
            raise ValueError(f"recipe {self.dataset}: mask_box must be one of {MASK_BOXES}, got {self.mask_box!r}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["categories"] = list(self.categories)
        d["mask_labels"] = list(self.mask_labels)
        d.pop("extra")
        return d


ROI_MEASURES = ("mask_pixels", "box_area")
MASK_BOXES = ("detector", "extent")

RULE_ORDER = (
    "category",
    "daytime",
    "fully_in_image",
    "truncation",
    "occlusion",
    "mask_matched",
    "roi_pixels",
    "mask_iou",
    "mask_fill",
    "distance",
    "lidar_in_mask",
)


def load_recipe(path: str | Path) -> Recipe:
    """Read a recipe YAML; unknown keys raise, naming the file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"recipe {path} not found")
    with open(path) as fh:
        data = yaml.safe_load(fh) or {}
    names = {f.name for f in dataclasses.fields(Recipe)} - {"extra"}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{path}: unknown recipe keys {unknown}; known: {sorted(names)}")
    if "dataset" not in data or "categories" not in data:
        raise ValueError(f"{path}: a recipe needs 'dataset' and 'categories'")
    data["categories"] = tuple(data["categories"])
    data["mask_labels"] = tuple(data.get("mask_labels", ("car",)))
    try:
        return Recipe(**data)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def default_recipe(dataset: str) -> Recipe:
    """The recipe shipped in ``curation/<dataset>.yaml`` (the release's rules; the paper's
    reading is ``curation/<dataset>-paper.yaml``)."""
    return load_recipe(RECIPE_DIR / f"{dataset}.yaml")
