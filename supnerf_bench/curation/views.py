"""Dataset-independent steps of curating one object view: target mask, rules, crops."""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from supnerf_bench.curation.recipe import Recipe
from supnerf_bench.curation.rules import ViewMeasurements, first_failed_rule
from supnerf_bench.datasets.base import CurationError  # defined below segmentation, which raises it too
from supnerf_bench.fileio import image_truncation
from supnerf_bench.geometry import box_corners, project_points, projected_box_extent

OCC_BACKGROUND, OCC_FOREGROUND, OCC_UNKNOWN = 0, 1, 2
# The value of every channel of the RGB crop's pixels outside the image (their occupancy is OCC_UNKNOWN).
RGB_OUTSIDE = 0


@dataclass
class UnitResult:
    """What curating one work unit (scene, frame range, segment) produced."""

    rows: list[dict] = field(default_factory=list)
    removed: dict[str, int] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    views: int = 0
    skipped_views: int = 0
    # Lidar points dropped for a NaN or inf coordinate, per sweep (a sweep read for several
    # cameras counts once).
    nonfinite_points: dict[str, int] = field(default_factory=dict)

    def add(self, rows: list[dict], removed: dict[str, int], views: int) -> None:
        self.rows.extend(rows)
        self.views += views
        for rule, n in removed.items():
            self.removed[rule] = self.removed.get(rule, 0) + n

    def skip(self, exc: CurationError, on_error: str) -> None:
        """Record a bad record under ``--on-error skip``; re-raise it otherwise.

        A record is listed once however many cameras or views read it; the views it costs are
        counted in ``skipped_views``.
        """
        if on_error != "skip":
            raise exc
        if str(exc) not in self.skipped:
            self.skipped.append(str(exc))
        self.skipped_views += exc.views

    def count_nonfinite(self, sweep: str, dropped: int) -> None:
        """Record that ``dropped`` points of the lidar sweep ``sweep`` were not finite."""
        if dropped:
            self.nonfinite_points[sweep] = dropped

    def to_dict(self) -> dict:
        return {
            "rows": self.rows,
            "removed": self.removed,
            "skipped": self.skipped,
            "views": self.views,
            "skipped_views": self.skipped_views,
            "nonfinite_lidar_points": sum(self.nonfinite_points.values()),
        }


@dataclass
class ImageMasks:
    """Masks predicted for one image: ``labels [M]``, ``scores [M]``, ``masks``: ``M`` bool ``[H, W]``
    masks (an ``[M, H, W]`` array or a list of ``[H, W]`` arrays in any memory order: a decoded RLE is
    column-major, and is kept so rather than copied).

    ``boxes [M, 4]`` are the detector's own boxes ``x1, y1, x2, y2`` where the masks source
    has them (NaN rows where it does not; None: no boxes at all).
    """

    labels: list[str]
    scores: np.ndarray
    masks: np.ndarray | list[np.ndarray]
    boxes: np.ndarray | None = None

    def detector_box(self, k: int) -> np.ndarray | None:
        """``[4]`` detector box of mask ``k``, or None where the source gave none."""
        if self.boxes is None or not np.all(np.isfinite(self.boxes[k])):
            return None
        return np.asarray(self.boxes[k], dtype=np.float64)


@dataclass
class ObjectView:
    """One annotated object in one camera image, in the toolkit's conventions."""

    object_id: str
    instance_id: str
    ann_token: str | None
    frame_id: str
    camera: str
    image_path: str
    image_hw: tuple[int, int]
    K: np.ndarray  # [3, 3]
    R_o2c: np.ndarray  # [3, 3]
    T_o2c: np.ndarray  # [3]
    wlh: np.ndarray  # [3]
    category_ok: bool
    daytime_ok: bool
    fully_in_image: bool
    box2d_gt: np.ndarray | None = None  # [4]; None: the projected corners' extent
    visibility: int | None = None
    occlusion: int | None = None
    truncation: float | None = None
    world_from_camera: np.ndarray | None = None  # [4, 4]


def read_image_bytes(path: Path, record: str) -> bytes:
    """The bytes of an image file, checked to be a whole file.

    Missing files and cut ones (a copy that stopped, a full disk: decoders pad the missing rows
    with grey and return an image) raise :class:`CurationError`.
    """
    if not path.exists():
        raise CurationError(str(path), record, "image file not found")
    if not path.is_file():  # a named pipe would block the read forever
        raise CurationError(str(path), record, "not a regular file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CurationError(str(path), record, f"unreadable image: {exc.strerror or exc}") from None
    why = image_truncation(data)
    if why is not None:
        raise CurationError(str(path), record, f"corrupt image: {why}")
    return data


def load_image_rgb(path: Path, record: str) -> np.ndarray:
    """``[H, W, 3]`` uint8 of an image file; missing, truncated or corrupt files raise :class:`CurationError`."""
    data = read_image_bytes(path, record)
    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            return np.asarray(im.convert("RGB"))
    except (OSError, Image.DecompressionBombError) as exc:
        raise CurationError(str(path), record, f"corrupt image: {exc}") from exc


def finite_points(points: np.ndarray) -> tuple[np.ndarray, int]:
    """``points [N, 3]`` without the rows holding a NaN or inf coordinate, and how many were dropped.

    A non-finite lidar point would turn into NaN pixel coordinates (whose integer cast lands on
    an arbitrary pixel) and raise numpy warnings; dropped here, the rules count as if the sweep
    never had it.
    """
    ok = np.isfinite(points).all(axis=1)
    dropped = int(len(ok) - np.count_nonzero(ok))
    return (points if dropped == 0 else points[ok]), dropped


def points_in_box(
    points_cam: np.ndarray, R: np.ndarray, T: np.ndarray, wlh: np.ndarray, bottom_crop: float = 0.0
) -> np.ndarray:
    """``[N]`` bool: camera-frame points ``[N, 3]`` inside the box, its bottom ``bottom_crop`` share removed."""
    w, l, h = wlh
    # A point inside lies within the half diagonal of the centre along every camera axis (1 mm spare
    # for rounding): the rotation runs on those points only, a few percent of a sweep.
    reach = 0.5 * float(np.sqrt(w * w + l * l + h * h)) + 1e-3
    near = np.flatnonzero((np.abs(points_cam[:, 2] - T[2]) <= reach) & (np.abs(points_cam[:, 0] - T[0]) <= reach))
    p = (points_cam[near] - T) @ R  # object frame: R^T (p - T)
    inside = np.zeros(len(points_cam), dtype=bool)
    inside[near] = (
        (np.abs(p[:, 0]) <= l / 2)
        & (np.abs(p[:, 1]) <= w / 2)
        & (p[:, 2] <= h / 2)
        & (p[:, 2] >= -h / 2 + bottom_crop * h)
    )
    return inside


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two ``x0, y0, x1, y1`` boxes."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def mask_box(mask: np.ndarray) -> np.ndarray:
    """``[4]`` pixel extent ``x0, y0, x1, y1`` (exclusive) of a non-empty ``[H, W]`` mask."""
    ys, xs = np.nonzero(mask)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=np.float64)


def square_crop_box(box: np.ndarray, margin: int) -> np.ndarray:
    """Square integer ``x0, y0, x1, y1`` centred on ``box``, side ``max(w, h) + 2 * margin``."""
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    side = int(np.ceil(max(box[2] - box[0], box[3] - box[1]))) + 2 * margin
    x0 = int(np.floor(cx - side / 2))
    y0 = int(np.floor(cy - side / 2))
    return np.array([x0, y0, x0 + side, y0 + side], dtype=np.int32)


def crop_padded(image: np.ndarray, crop: np.ndarray, fill: int = 0) -> np.ndarray:
    """Cut ``crop`` (may reach outside) from ``image [H, W, ...]``, filling outside pixels."""
    x0, y0, x1, y1 = (int(v) for v in crop)
    out = np.full((y1 - y0, x1 - x0) + image.shape[2:], fill, dtype=image.dtype)
    h, w = image.shape[:2]
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out


def occupancy_crop(masks: ImageMasks, target: int, crop: np.ndarray) -> np.ndarray:
    """``[S, S]`` uint8 occupancy of the square ``crop`` (``x0, y0, x1, y1``, may reach outside the image):
    1 on the target mask, 2 on any other instance and outside the image, 0 elsewhere.

    Only the crop's pixels are read: the same values as cutting the whole image's occupancy, at the cost
    of the crop rather than of every mask over the whole image.
    """
    x0, y0, x1, y1 = (int(v) for v in crop)
    out = np.full((y1 - y0, x1 - x0), OCC_UNKNOWN, dtype=np.uint8)
    h, w = masks.masks[target].shape
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if sx1 <= sx0 or sy1 <= sy0:
        return out
    occ = np.zeros((sy1 - sy0, sx1 - sx0), dtype=np.uint8)
    for k in range(len(masks.masks)):
        if k != target:
            occ[masks.masks[k][sy0:sy1, sx0:sx1]] = OCC_UNKNOWN
    occ[masks.masks[target][sy0:sy1, sx0:sx1]] = OCC_FOREGROUND
    out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = occ
    return out


def encode_png(array: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", array)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def rule_box(masks: ImageMasks, k: int, recipe: Recipe) -> np.ndarray:
    """``[4]`` box of mask ``k`` that the box tests (IoU, fill) and the ROI crop use.

    ``recipe.mask_box == "detector"`` (the release): the detector's box of that mask where
    the masks source has one (``pred_instance`` JSON ``boxes``, the masks table's optional
    ``box`` column), else the mask's extent. ``"extent"`` (the paper's "mask outbox"): always
    the mask's extent.
    """
    if recipe.mask_box == "detector":
        det = masks.detector_box(k)
        if det is not None:
            return det
    return mask_box(masks.masks[k])


def measure_view(
    view: ObjectView,
    masks: ImageMasks | None,
    lidar_cam: np.ndarray,
    recipe: Recipe,
) -> tuple[ViewMeasurements, dict]:
    """Measure one view for the rules and prepare what its row needs.

    Args:
        lidar_cam: ``[N, 3]`` lidar points in this camera's frame (already at z > 0).

    Returns the measurements and a dict with ``target`` (mask index or None),
    ``box2d_gt``, ``box2d_mask`` (the box of :func:`rule_box`), ``mask_area`` (pixels of the
    target mask), ``lidar_uvz [P, 3]``.
    """
    corners_uv, _ = project_points(box_corners(view.wlh, view.R_o2c, view.T_o2c), view.K)
    box_gt = view.box2d_gt if view.box2d_gt is not None else projected_box_extent(corners_uv)
    h, w = view.image_hw
    inside = points_in_box(lidar_cam, view.R_o2c, view.T_o2c, view.wlh, recipe.lidar_bottom_crop)
    pts = lidar_cam[inside]
    uv, z = project_points(pts, view.K)
    in_img = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h) & (z > 0)
    uv, z = uv[in_img], z[in_img]
    target, best = None, 0
    candidates = []
    if masks is not None:
        ui, vi = uv[:, 0].astype(int), uv[:, 1].astype(int)
        for k, (label, score) in enumerate(zip(masks.labels, masks.scores)):
            # Labels are whole class names (pred_instance text parsed, "carrot" is no car).
            if label not in recipe.mask_labels:
                continue
            if recipe.min_mask_score is not None and score < recipe.min_mask_score:
                continue
            candidates.append(k)
            count = int(masks.masks[k][vi, ui].sum()) if len(ui) else 0
            if count > best:
                target, best = k, count
    extra: dict = {
        "target": target,
        "box2d_gt": box_gt,
        "box2d_mask": np.zeros(4),
        "mask_area": 0,
        "lidar_uvz": np.zeros((0, 3), dtype=np.float32),
        "mask_score": 0.0,
    }
    roi = iou = fill = 0.0
    if target is not None:
        m = masks.masks[target]
        mb = rule_box(masks, target, recipe)
        area = int(m.sum())
        box_area = float((mb[2] - mb[0]) * (mb[3] - mb[1]))
        # The release's ROI is the mask's pixel count; the paper's text reads as the box's area.
        roi = float(area) if recipe.roi_measure == "mask_pixels" else box_area
        iou = box_iou(mb, box_gt)
        fill = area / box_area if box_area > 0 else 0.0
        sel = m[uv[:, 1].astype(int), uv[:, 0].astype(int)]
        extra.update(
            box2d_mask=mb,
            mask_area=area,
            mask_score=float(masks.scores[target]),
            lidar_uvz=np.concatenate([uv[sel], z[sel, None]], axis=1).astype(np.float32),
        )
    meas = ViewMeasurements(
        category_ok=view.category_ok,
        daytime_ok=view.daytime_ok,
        fully_in_image=view.fully_in_image,
        truncation=view.truncation,
        occlusion=view.occlusion,
        mask_matched=target is not None,
        roi_pixels=roi,
        mask_iou=iou,
        mask_fill=fill,
        distance=float(np.linalg.norm(view.T_o2c)),
        depth=float(view.T_o2c[2]),
        lidar_in_mask=best,
    )
    return meas, extra


def build_row(
    view: ObjectView,
    image_rgb: np.ndarray,
    masks: ImageMasks,
    meas: ViewMeasurements,
    extra: dict,
    recipe: Recipe,
    dataset: str,
    split: str,
    crop_from: str = "mask",
) -> dict:
    """The object-table row of a kept view (crops encoded as PNG)."""
    box = extra["box2d_mask"] if crop_from == "mask" else extra["box2d_gt"]
    crop = square_crop_box(box, recipe.crop_margin)
    # The square crop may reach past the image border. Nothing was observed there, so its pixels are
    # black in the RGB crop (RGB_OUTSIDE) and unknown in the occupancy crop, which the losses skip;
    # labelled background, they would teach the model that the object ends at the border.
    rgb = crop_padded(image_rgb, crop, fill=RGB_OUTSIDE)
    occ = occupancy_crop(masks, extra["target"], crop)
    return {
        "dataset": dataset,
        "split": split,
        "object_id": view.object_id,
        "instance_id": view.instance_id,
        "ann_token": view.ann_token,
        "frame_id": view.frame_id,
        "camera": view.camera,
        "image_path": view.image_path,
        "image_hw": [int(view.image_hw[0]), int(view.image_hw[1])],
        "K": view.K.ravel().tolist(),
        "world_from_camera": None if view.world_from_camera is None else view.world_from_camera.ravel().tolist(),
        "R_o2c": view.R_o2c.ravel().tolist(),
        "T_o2c": view.T_o2c.tolist(),
        "wlh": view.wlh.tolist(),
        "box2d_gt": extra["box2d_gt"].tolist(),
        "box2d_mask": extra["box2d_mask"].tolist(),
        "mask_iou": meas.mask_iou,
        "mask_area": int(extra["mask_area"]),
        "mask_fill": meas.mask_fill,
        "mask_score": extra["mask_score"],
        "distance": meas.distance,
        "num_lidar_in_mask": int(meas.lidar_in_mask),
        "visibility": view.visibility,
        "occlusion": view.occlusion,
        "truncation": view.truncation,
        "crop_box": crop.tolist(),
        "rgb_png": encode_png(rgb[:, :, ::-1]),
        "occ_png": encode_png(occ),
        "lidar_uvz": extra["lidar_uvz"].ravel().tolist(),
    }


_EARLY_RULES = ("category", "daytime", "fully_in_image", "truncation", "occlusion")


def select_view(
    view: ObjectView, masks: ImageMasks | None, lidar_cam: np.ndarray, recipe: Recipe
) -> tuple[str | None, ViewMeasurements | None, dict | None]:
    """Judge one view: ``(first failed rule or None, measurements, extra)``.

    The rules that need no mask or lidar run first, so most views of other
    categories or outside the image cost nothing more.
    """
    failed = early_failed_rule(view, recipe)
    if failed is not None:
        return failed, None, None
    meas, extra = measure_view(view, masks, lidar_cam, recipe)
    return first_failed_rule(meas, recipe), meas, extra


def early_failed_rule(view: ObjectView, recipe: Recipe) -> str | None:
    """The first failed rule among those that need neither masks nor lidar (category, daytime, fully in
    image, truncation, occlusion), or None. A frame's masks and lidar are loaded only once one of its
    views passes these: most frames hold no car wholly in the image."""
    early = ViewMeasurements(
        category_ok=view.category_ok,
        daytime_ok=view.daytime_ok,
        fully_in_image=view.fully_in_image,
        truncation=view.truncation,
        occlusion=view.occlusion,
        mask_matched=True,
        roi_pixels=np.inf,
        mask_iou=1.0,
        mask_fill=1.0,
        distance=0.0,
        depth=np.inf,
        lidar_in_mask=10**9,
    )
    failed = first_failed_rule(early, recipe)
    return failed if failed in _EARLY_RULES else None
