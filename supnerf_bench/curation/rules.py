"""Selection rules applied to the measurements of one object view."""

from __future__ import annotations

from dataclasses import dataclass

from supnerf_bench.curation.recipe import RULE_ORDER, Recipe


@dataclass(frozen=True)
class ViewMeasurements:
    """What the rules look at, measured once per object view.

    ``roi_pixels`` is the ROI measure of the recipe's ``roi_measure``: the target mask's
    pixel count (``mask_pixels``, the release) or the area of its box (``box_area``, the
    paper's reading); ``mask_iou`` the IoU of that mask's box (the recipe's ``mask_box``:
    the detector's box or the mask's extent) with the GT 2D box; ``mask_fill`` the mask's
    pixels over that box's area; ``distance`` metres from the camera to the box centre;
    ``depth`` its camera z. Fields are ``None`` when they could not be measured
    (no matching mask).
    """

    category_ok: bool
    daytime_ok: bool
    fully_in_image: bool
    truncation: float | None
    occlusion: int | None
    mask_matched: bool
    roi_pixels: float
    mask_iou: float
    mask_fill: float
    distance: float
    depth: float
    lidar_in_mask: int


def _truncation_applies(m: ViewMeasurements, r: Recipe) -> bool:
    """Whether the recipe's ``max_truncation`` judges this view (set, and the view has a truncation)."""
    return r.max_truncation is not None and m.truncation is not None


def _fails(rule: str, m: ViewMeasurements, r: Recipe) -> bool:
    if rule == "category":
        return not m.category_ok
    if rule == "daytime":
        return not m.daytime_ok
    if rule == "fully_in_image":
        # Where the recipe's truncation limit applies (a KITTI label's truncation), it replaces
        # this rule; the views it removes are counted under "truncation", not here.
        return r.fully_in_image and not m.fully_in_image and not _truncation_applies(m, r)
    if rule == "truncation":
        return _truncation_applies(m, r) and m.truncation > r.max_truncation  # type: ignore[operator]
    if rule == "occlusion":
        return r.max_occlusion is not None and m.occlusion is not None and m.occlusion > r.max_occlusion
    if rule == "mask_matched":
        return not m.mask_matched
    if rule == "roi_pixels":
        if r.min_roi_pixels is None:
            return False
        # The release keeps ROI > threshold; the paper's "no less than" keeps >=.
        return m.roi_pixels <= r.min_roi_pixels if r.roi_strict else m.roi_pixels < r.min_roi_pixels
    if rule == "mask_iou":
        return r.min_mask_iou is not None and m.mask_iou < r.min_mask_iou
    if rule == "mask_fill":
        low = r.min_mask_fill is not None and m.mask_fill < r.min_mask_fill
        high = r.max_mask_fill is not None and m.mask_fill >= r.max_mask_fill
        return low or high
    if rule == "distance":
        far = r.max_distance is not None and m.distance > r.max_distance
        near = r.min_depth is not None and m.depth <= r.min_depth
        return far or near
    if rule == "lidar_in_mask":
        return r.min_lidar_in_mask is not None and m.lidar_in_mask < r.min_lidar_in_mask
    raise KeyError(rule)


def first_failed_rule(m: ViewMeasurements, recipe: Recipe) -> str | None:
    """Name of the first rule (in :data:`RULE_ORDER`) the view fails, or ``None`` if kept."""
    for rule in RULE_ORDER:
        if _fails(rule, m, recipe):
            return rule
    return None
