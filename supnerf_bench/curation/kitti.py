"""KITTI object builder: frames of an ``ImageSets`` split -> object views of image 2 -> rows.

Work units are chunks of :data:`supnerf_bench.datasets.kitti.UNIT_SIZE` consecutive frame ids
(``000000-000049``, ...), one shard each. Every view lives in **camera 2's pinhole frame**: rect
axes, origin at camera 2's optical centre, ``x_cam2 = x_rect + K^-1 P2[:, 3]`` with ``K = P2[:, :3]``, so that
projecting with ``K`` gives the same pixels as ``P2`` applied to rect points
(:mod:`supnerf_bench.formats.kitti`). Velodyne points follow the same chain:
``x_cam2 = cam2_from_rect @ R0_rect @ Tr_velo_to_cam @ x_velo``.

The KITTI object format has no track ids, so a view's ``instance_id`` is its ``object_id``
(``<frame id>_<label index>``): each labelled object counts as its own instance.
"""

from __future__ import annotations

import functools
import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from supnerf_bench.curation.masks_index import MasksIndex
from supnerf_bench.curation.recipe import Recipe
from supnerf_bench.curation.views import (
    CurationError,
    ObjectView,
    UnitResult,
    build_row,
    early_failed_rule,
    finite_points,
    load_image_rgb,
    read_image_bytes,
    select_view,
)
from supnerf_bench.datasets import kitti as kitti_dataset
from supnerf_bench.datasets.kitti import CAMERA, unit_range
from supnerf_bench.formats.kitti import (
    KittiCalib,
    KittiLabel,
    label_to_pose,
    parse_label_line,
    read_calib,
    read_velodyne,
)
from supnerf_bench.geometry import intrinsics_problem, transform_points

# Lidar points closer than this in camera z are dropped: they project far off the image and
# no kept object (z > 3 m) can contain them; it also keeps the projection's division safe.
MIN_POINT_DEPTH = 0.1


@dataclass
class KittiSource:
    """Where the data comes from and what to select.

    Attributes:
        dataroot: folder holding ``training/`` and ``ImageSets/``.
        split: ``train``, ``val`` or ``all`` (both, sorted unique).
        recipe: the selection rules.
        masks: instance masks of ``training/image_2/<id>.png`` images.
        crop_from: ``mask`` or ``gt``: which 2D box the square ROI crop is centred on.
    """

    dataroot: str
    split: str
    recipe: Recipe
    masks: MasksIndex
    crop_from: str = "mask"


def _training(source: KittiSource, sub: str, frame_id: str, ext: str) -> Path:
    return Path(source.dataroot) / "training" / sub / f"{frame_id}.{ext}"


def split_frame_ids(source: KittiSource) -> list[str]:
    """Sorted unique frame ids of the source's split."""
    return kitti_dataset.split_frame_ids(source.dataroot, source.split)


def unit_function(
    dataroot: str, version: str | None, split: str, recipe: Recipe, masks: MasksIndex, box2d: str, on_error: str
) -> Callable[[str], dict]:
    """``unit name -> unit result dict`` (picklable: the process pools and Ray send it to workers)."""
    source = KittiSource(dataroot, split, recipe, masks, box2d)
    return functools.partial(curate_unit, source, on_error=on_error)


def _read_labels(path: Path, frame_id: str, on_error: str, skipped: list[str]) -> list[tuple[int, KittiLabel]]:
    """``(label index, label)`` of a label file; the index counts every non-empty line.

    Lines are parsed one by one (not with ``read_labels``) so that ``on_error="skip"`` drops
    only a malformed line while the other lines keep their index, i.e. their object id.
    """
    if not path.exists():
        raise CurationError(str(path), frame_id, "label file not found")
    out: list[tuple[int, KittiLabel]] = []
    index = 0
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        record = f"{frame_id} line {lineno}"
        try:
            label = parse_label_line(line, f"{path}:{lineno}")
            values = np.array(
                [*label.bbox, *label.dimensions, *label.location, label.rotation_y, label.truncated], dtype=float
            )
            if not np.all(np.isfinite(values)):
                raise ValueError("a field is not finite (NaN or inf)")
        except ValueError as exc:
            err = CurationError(str(path), record, f"malformed label line: {exc}")
            if on_error != "skip":
                raise err from exc
            skipped.append(str(err))
        else:
            out.append((index, label))
        index += 1
    return out


def _read_calib(path: Path, frame_id: str) -> KittiCalib:
    """The frame's calibration, checked: the matrices the builder uses are finite and ``P2``'s
    focal lengths positive (a zero focal length also makes ``P2`` singular)."""
    if not path.exists():
        raise CurationError(str(path), frame_id, "calib file not found")
    try:
        calib = read_calib(path)
    except ValueError as exc:
        raise CurationError(str(path), frame_id, f"malformed calib file: {exc}") from exc
    for name in ("P2", "R0_rect", "Tr_velo_to_cam"):
        if not np.all(np.isfinite(getattr(calib, name))):
            raise CurationError(str(path), frame_id, f"malformed calib file: {name} is not finite (NaN or inf)")
    problem = intrinsics_problem(calib.K(2))
    if problem is not None:
        raise CurationError(str(path), frame_id, f"malformed calib file: P2 {problem}")
    return calib


def _image_hw(path: Path, frame_id: str) -> tuple[int, int]:
    """``(H, W)`` from the PNG header (KITTI image sizes vary by a few pixels per drive).

    The whole file is read to check that it is not cut short: its pixels are decoded only
    for frames with a kept view, and a truncated PNG must be a bad record either way.
    """
    data = read_image_bytes(path, frame_id)
    try:
        with Image.open(io.BytesIO(data)) as im:
            w, h = im.size
    except OSError as exc:
        raise CurationError(str(path), frame_id, f"corrupt image: {exc}") from exc
    return int(h), int(w)


def _lidar_cam2(path: Path, frame_id: str, calib: KittiCalib, nonfinite: dict[str, int] | None = None) -> np.ndarray:
    """``[N, 3]`` velodyne points in camera 2's frame, those at camera z <= :data:`MIN_POINT_DEPTH` dropped.

    Points with a NaN or inf coordinate are dropped first; their number goes to ``nonfinite``
    (keyed by the scan's path).
    """
    try:
        velo = read_velodyne(path)
    except ValueError as exc:
        raise CurationError(str(path), frame_id, f"malformed velodyne scan: {exc}") from exc
    points, dropped = finite_points(velo[:, :3].astype(np.float64))
    if nonfinite is not None and dropped:
        nonfinite[str(path)] = dropped
    cam2_from_velo = calib.cam_from_rect(2) @ calib.rect_from_velo()
    pts = transform_points(cam2_from_velo, points)
    return pts[pts[:, 2] > MIN_POINT_DEPTH]


def curate_unit(source: KittiSource, unit: str, on_error: str = "error") -> dict:
    """Rows of the split's frames in one unit plus per-rule removal counts and skipped records.

    With ``on_error="skip"`` a frame with a missing or malformed file is skipped whole and a
    malformed label line alone; each adds its message to ``skipped``.
    """
    first, last = unit_range(unit)
    frames = [fid for fid in split_frame_ids(source) if first <= int(fid) <= last]
    result = UnitResult()
    for frame_id in frames:
        try:
            rows_f, removed_f, n_views = _curate_frame(
                source, frame_id, on_error, result.skipped, result.nonfinite_points
            )
        except CurationError as exc:
            result.skip(exc, on_error)
            continue
        result.add(rows_f, removed_f, n_views)
    return result.to_dict()


def _curate_frame(
    source: KittiSource, frame_id: str, on_error: str, skipped: list[str], nonfinite: dict[str, int] | None = None
) -> tuple[list[dict], dict[str, int], int]:
    """Rows, removal counts and the number of labelled views of one frame."""
    recipe = source.recipe
    image_rel = f"training/{CAMERA}/{frame_id}.png"
    image_path = Path(source.dataroot) / image_rel
    velo_path = _training(source, "velodyne", frame_id, "bin")
    # Every file is checked up front, so a frame's errors do not depend on which rules its
    # objects happen to reach.
    labels = _read_labels(_training(source, "label_2", frame_id, "txt"), frame_id, on_error, skipped)
    calib = _read_calib(_training(source, "calib", frame_id, "txt"), frame_id)
    if not velo_path.exists():
        raise CurationError(str(velo_path), frame_id, "velodyne file not found")
    hw = _image_hw(image_path, frame_id)
    K = calib.K(2)
    t2 = calib.cam_from_rect(2)[:3, 3]  # K^-1 P2[:, 3]: rect -> camera 2 offset
    removed: dict[str, int] = {}
    out_rows: list[dict] = []
    image = masks = lidar_cam = None
    for index, label in labels:
        R, T_rect, wlh = label_to_pose(label)
        object_id = f"{frame_id}_{index}"
        view = ObjectView(
            object_id=object_id,
            instance_id=object_id,  # no track ids in the KITTI object format
            ann_token=None,
            frame_id=frame_id,
            camera=CAMERA,
            image_path=image_rel,
            image_hw=hw,
            K=K,
            R_o2c=R,  # rect and camera 2 share their axes: only the origin moves
            T_o2c=T_rect + t2,
            wlh=wlh,
            category_ok=label.type in recipe.categories,
            daytime_ok=True,  # KITTI was recorded in daylight only
            # KITTI's "fully in image" is truncation == 0 (SPEC 4.1); the recipe's
            # max_truncation (the rule "truncation") replaces it in the rules when set.
            fully_in_image=label.truncated <= 0.0,
            box2d_gt=np.asarray(label.bbox, dtype=np.float64),  # KITTI's GT 2D box is the label bbox
            occlusion=label.occluded,
            truncation=label.truncated,
        )
        if masks is None and early_failed_rule(view, recipe) is None:
            masks = source.masks.get(image_rel, hw)
            lidar_cam = _lidar_cam2(velo_path, frame_id, calib, nonfinite)
        failed, meas, extra = select_view(view, masks, lidar_cam, recipe)
        if failed is not None:
            removed[failed] = removed.get(failed, 0) + 1
            continue
        if image is None:
            image = load_image_rgb(image_path, frame_id)
        out_rows.append(build_row(view, image, masks, meas, extra, recipe, "kitti", source.split, source.crop_from))
    return out_rows, removed, len(labels)
