"""The camera images of a dataset split, named by their masks-table keys (SPEC 4.2), and their pixels.

Keys are what the canonical masks table calls ``image``: nuScenes ``samples/<CHANNEL>/<name>.jpg``
and KITTI ``training/image_2/<frame>.png`` (paths relative to the dataroot), Waymo
``<segment>/<timestamp>/<camera>``. Lists are sorted, so shards of ``supbench masks`` are the
same on every run. Files are opened only inside the dataroot (:func:`supnerf_bench.fileio.path_inside`).

An image is read as bytes and decoded with ``cv2.imdecode`` (the pixels ``cv2.imread`` gives).
A file cut short (:func:`supnerf_bench.fileio.image_truncation`: decoders pad a truncated JPEG
with grey and return it) is unreadable, and an image whose size differs from its record's
(nuScenes ``sample_data`` width and height, Waymo's camera calibration; KITTI records no size)
is a bad record: both raise :class:`CurationError`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from supnerf_bench.datasets.base import CurationError, ImageRecord, ImageSet
from supnerf_bench.datasets.nuscenes import CAMERAS as NUSCENES_CAMERAS
from supnerf_bench.datasets.registry import get_source
from supnerf_bench.datasets.waymo import CAMERAS as WAYMO_CAMERAS

__all__ = ["NUSCENES_CAMERAS", "WAYMO_CAMERAS", "ImageReader", "ImageRecord", "ImageSet", "list_images"]


def list_images(
    dataset: str, dataroot: str | Path, split: str, version: str | None = None, cameras: tuple[str, ...] | None = None
) -> ImageSet:
    """The camera images of a split; an unknown camera name or a missing dataroot raises."""
    root = Path(dataroot)
    if not root.is_dir():
        raise CurationError(str(root), "dataroot", f"{dataset} dataroot not found")
    return get_source(dataset).list_images(root, split, version, cameras)


class ImageReader:
    """Pixels of an :class:`ImageSet`'s images, ``[H, W, 3]`` uint8 RGB (its dataset's reader)."""

    def __init__(self, images: ImageSet) -> None:
        self.images = images
        self._read = get_source(images.dataset).image_reader(images)

    def read(self, key: str) -> np.ndarray:
        """The RGB pixels of one image.

        A missing, cut or undecodable file raises :class:`CurationError` naming it and the key;
        an image of another size than its record raises one naming the record and both sizes.
        """
        return self._read(key)
