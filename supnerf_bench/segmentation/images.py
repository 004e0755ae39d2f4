"""The camera images that ``supbench masks`` reads: the dataset layer's image lists and reader.

Kept at this path for the callers of segmentation; the listing and the reading of each dataset
are in :mod:`supnerf_bench.datasets` (:mod:`supnerf_bench.datasets.images`).
"""

from __future__ import annotations

from supnerf_bench.datasets.images import (
    NUSCENES_CAMERAS,
    WAYMO_CAMERAS,
    ImageReader,
    ImageRecord,
    ImageSet,
    list_images,
)

__all__ = ["NUSCENES_CAMERAS", "WAYMO_CAMERAS", "ImageReader", "ImageRecord", "ImageSet", "list_images"]
