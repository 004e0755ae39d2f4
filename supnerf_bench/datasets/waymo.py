"""Waymo Open Dataset v2 on disk: segments of a split, their component tables, the camera images.

A unit is one segment (``<root>/<split>/<component>/<segment>.parquet``); image keys are
``"<segment>/<timestamp>/<camera int>"``, and the JPEGs live inside the ``camera_image`` tables.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from supnerf_bench.datasets.base import CurationError, DatasetSource, ImageSet, check_cameras, decode_image
from supnerf_bench.formats.waymo_v2 import component_path, list_segments

SPLITS = ("validation", "training")
CAMERAS = ("1", "2", "3", "4", "5")  # FRONT, FRONT_LEFT, FRONT_RIGHT, SIDE_LEFT, SIDE_RIGHT
IMG = "[CameraImageComponent]."
SEG, TS, CAM = "key.segment_context_name", "key.frame_timestamp_micros", "key.camera_name"


def image_key(segment: str, timestamp: int, camera: int) -> str:
    """Masks-table image key (and ``image_path``) of a camera image."""
    return f"{segment}/{int(timestamp)}/{int(camera)}"


def read_component(
    dataroot: str, split: str, component: str, segment: str, columns: list[str] | None = None
) -> pa.Table:
    """One component table of one segment; a missing or unreadable file raises :class:`CurationError`."""
    path = component_path(dataroot, split, component, segment)
    if not path.is_file():
        raise CurationError(str(path), segment, f"Waymo v2 component {component!r} missing")
    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowException, OSError, KeyError) as exc:
        raise CurationError(str(path), segment, f"unreadable component {component!r}: {exc}") from exc


def split_segments(dataroot: str, split: str) -> list[str]:
    """Segment names of the split (those with a ``camera_image`` file), sorted."""
    folder = Path(dataroot) / split
    if not folder.is_dir():
        raise CurationError(str(folder), split, f"no split folder {split!r} in the dataroot")
    if not (folder / "camera_image").is_dir():
        raise CurationError(str(folder / "camera_image"), split, "Waymo v2 camera_image folder missing")
    return list_segments(dataroot, split, "camera_image")


def split_image_keys(dataroot: str, split: str) -> set[str]:
    """Image keys of every camera image of the split (read from the key columns only, not the JPEGs)."""
    keys: set[str] = set()
    for segment in split_segments(dataroot, split):
        t = read_component(dataroot, split, "camera_image", segment, columns=[SEG, TS, CAM])
        columns = (t.column(SEG).to_pylist(), t.column(TS).to_pylist(), t.column(CAM).to_pylist())
        keys.update(image_key(seg, ts, cam) for seg, ts, cam in zip(*columns))
    return keys


class WaymoImageReader:
    """Pixels of Waymo images, ``[H, W, 3]`` uint8 RGB, checked against the camera calibration's size.

    The images live inside Parquet files, one per segment: the last segment read is kept, since
    keys come sorted by segment.
    """

    def __init__(self, images: ImageSet) -> None:
        self.images = images
        self._segment: tuple[str, dict[str, bytes], dict[str, tuple[int, int]]] | None = None

    def __call__(self, key: str) -> np.ndarray:
        segment = key.split("/")[0]
        path = component_path(self.images.dataroot, self.images.split, "camera_image", segment)
        if self._segment is None or self._segment[0] != segment:
            try:
                t = pq.read_table(path, columns=[SEG, TS, CAM, IMG + "image"])
            except Exception as exc:
                raise CurationError(str(path), segment, f"unreadable camera_image component: {exc}") from exc
            jpegs = {
                image_key(s, ts, c): img
                for s, ts, c, img in zip(
                    t.column(SEG).to_pylist(),
                    t.column(TS).to_pylist(),
                    t.column(CAM).to_pylist(),
                    t.column(IMG + "image").to_pylist(),
                )
            }
            self._segment = (segment, jpegs, self._sizes(segment))
        _, jpegs, sizes = self._segment
        if key not in jpegs:
            raise CurationError(str(path), key, "no such camera image in the segment")
        rgb = decode_image(jpegs[key] or b"", str(path), key)
        camera = key.rsplit("/", 1)[1]
        if camera in sizes and rgb.shape[:2] != sizes[camera]:
            calib = component_path(self.images.dataroot, self.images.split, "camera_calibration", segment)
            h, w = sizes[camera]
            raise CurationError(
                str(calib),
                f"{segment}/camera {camera}",
                f"image {key} is {rgb.shape[1]}x{rgb.shape[0]} pixels but the calibration says {w}x{h}",
            )
        return rgb

    def _sizes(self, segment: str) -> dict[str, tuple[int, int]]:
        """``{camera: (height, width)}`` of a segment's ``camera_calibration`` component (empty: none)."""
        path = component_path(self.images.dataroot, self.images.split, "camera_calibration", segment)
        if not path.is_file():
            return {}
        prefix = "[CameraCalibrationComponent]."
        try:
            t = pq.read_table(path, columns=[CAM, prefix + "width", prefix + "height"])
        except Exception as exc:
            raise CurationError(str(path), segment, f"unreadable camera_calibration component: {exc}") from exc
        columns = (
            t.column(CAM).to_pylist(),
            t.column(prefix + "width").to_pylist(),
            t.column(prefix + "height").to_pylist(),
        )
        return {str(c): (int(h), int(w)) for c, w, h in zip(*columns)}


class WaymoDataset(DatasetSource):
    """The Waymo v2 tree: ``<split>/<component>/<segment>.parquet``."""

    name = "waymo"
    splits = SPLITS
    default_split = "validation"
    cameras = CAMERAS

    def units(self, dataroot: Path, version: str | None, split: str) -> list[str]:
        return split_segments(str(dataroot), split)

    def known_images(self, dataroot: Path, version: str | None, split: str) -> set[str]:
        return split_image_keys(str(dataroot), split)

    def split_images(
        self, dataroot: Path, version: str | None, split: str, units: list[str], known: set[str]
    ) -> set[str]:
        """The split's segments' camera images: every camera image the split has, ``known`` itself."""
        return known

    def identity_files(self, dataroot: Path, version: str | None, split: str) -> list[Path]:
        return list(dataroot.glob(f"{split}/*/*.parquet"))

    def list_images(self, dataroot: Path, split: str, version: str | None, cameras: tuple[str, ...] | None) -> ImageSet:
        channels = check_cameras(cameras, CAMERAS, "Waymo")
        keys = sorted(k for k in split_image_keys(str(dataroot), split) if k.rsplit("/", 1)[1] in channels)
        return ImageSet("waymo", str(dataroot), split, tuple(keys), cameras=channels)

    def image_reader(self, images: ImageSet) -> WaymoImageReader:
        return WaymoImageReader(images)
