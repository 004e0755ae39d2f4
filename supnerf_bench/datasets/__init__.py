"""The dataset layer: each dataset's layout on disk, below segmentation and curation.

A :class:`~supnerf_bench.datasets.base.DatasetSource` per dataset gives its splits, the work
units of a split, the camera images of a split (keys, and how to read one), the identity of a
dataroot and its version. Nothing here knows recipes, masks or models.

- :mod:`.base`: :class:`DatasetSource`, :class:`CurationError` (a bad record), :class:`ImageSet`,
  :class:`ImageRecord`, the image decoder and the dataroot fingerprint (:func:`listing_sha256`).
- :mod:`.nuscenes`: the devkit's tables (opened once per process), scene splits, keyframe images.
- :mod:`.kitti`: ``ImageSets`` splits, frame-id chunks, ``training/image_2``.
- :mod:`.waymo`: v2 segments, component tables, the images inside ``camera_image``.
- :mod:`.registry`: the sources by name (:func:`get_source`); a new dataset is one subclass and
  one entry there, plus a builder in :mod:`supnerf_bench.curation` (its ``BUILDERS``).
- :mod:`.images`: :func:`list_images` and :class:`ImageReader` over any source (``supbench masks``).
"""
