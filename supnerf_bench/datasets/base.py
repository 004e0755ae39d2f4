"""What every dataset source gives the stages above it, and the error a bad record raises.

A :class:`DatasetSource` knows one dataset's layout on disk: its splits, the work units of a
split (nuScenes scenes, KITTI frame-id chunks, Waymo segments), the camera images of a split
(masks-table keys and how to read their pixels), the identity of a dataroot (a fingerprint of
its index files) and its version. It knows nothing of recipes, masks or models: segmentation
and curation both build on it.
"""

from __future__ import annotations

import hashlib
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np

from supnerf_bench.fileio import image_truncation, path_inside


class CurationError(RuntimeError):
    """Bad input; the message names the file and the record.

    Defined here, below segmentation and curation, since both read datasets and raise it; it
    keeps its name (and is importable as ``supnerf_bench.curation.views.CurationError``), as
    messages, tests and callers know it by that name.
    """

    def __init__(self, path: str, record: str, message: str, views: int = 0) -> None:
        super().__init__(f"{path} [{record}]: {message}")
        self.path, self.record, self.message = path, record, message
        # Object views lost with this record (e.g. every annotation seen in an unreadable image).
        self.views = views

    def __reduce__(self) -> tuple:
        # Pickle rebuilds an exception as ``cls(*self.args)``, i.e. with the one formatted
        # message, which this __init__ cannot take: a worker's error could then not be
        # unpickled in the parent, and multiprocessing's result thread died (a hang).
        return (type(self), (self.path, self.record, self.message, self.views))


def listing_sha256(root: Path, files: list[Path]) -> str:
    """SHA-256 of the names and sizes of ``files`` (relative to ``root``): cheap, and changes when
    a dataset is regenerated or replaced, without reading gigabytes of images."""
    h = hashlib.sha256()
    for p in sorted(files):
        h.update(f"{p.relative_to(root).as_posix()}\t{p.stat().st_size}\n".encode())
    return h.hexdigest()


@dataclass(frozen=True)
class ImageRecord:
    """The size a dataset's record gives an image, and where that record is (for messages).

    Attributes:
        source: the file of the record (e.g. ``<root>/v1.0-x/sample_data.json``).
        record: the record's id in it (a sample_data token).
        width, height: the image size the record states, pixels.
    """

    source: str
    record: str
    width: int
    height: int


@dataclass(frozen=True)
class ImageSet:
    """The images of one dataset split.

    Attributes:
        dataset: ``nuscenes``, ``kitti`` or ``waymo``.
        dataroot: the dataset root.
        split: the split name of the dataset's ``supbench curate`` command.
        keys: sorted masks-table keys.
        version: nuScenes version folder (None elsewhere).
        cameras: the camera channels kept (nuScenes names, Waymo numbers; KITTI: ``image_2``).
        records: per key, the size its dataset record states (nuScenes; None for a record
            without one; empty for KITTI, which records none, and Waymo, whose sizes are read
            with the pixels, per segment).
    """

    dataset: str
    dataroot: str
    split: str
    keys: tuple[str, ...]
    version: str | None = None
    cameras: tuple[str, ...] = ()
    records: tuple[ImageRecord | None, ...] = ()


def decode_image(data: bytes, path: str, key: str) -> np.ndarray:
    """``[H, W, 3]`` uint8 RGB of an image file's bytes; empty, cut or undecodable bytes raise.

    ``cv2.imdecode`` of the bytes gives the pixels ``cv2.imread`` of the file gives; the bytes
    are read first so that a truncated file is found before the decoder pads it.
    """
    if not data:
        raise CurationError(path, key, "image missing, empty or unreadable")
    cut = image_truncation(data)
    if cut is not None:
        raise CurationError(path, key, f"{cut}: the file is cut short (an interrupted copy?); restore it")
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise CurationError(path, key, "image unreadable or not an image")
    return np.ascontiguousarray(bgr[:, :, ::-1])


class FileImageReader:
    """Pixels of images stored one file each under the dataroot (nuScenes, KITTI), ``[H, W, 3]`` uint8 RGB."""

    def __init__(self, images: ImageSet) -> None:
        self.images = images
        self._records = dict(zip(images.keys, images.records))

    def __call__(self, key: str) -> np.ndarray:
        path = path_inside(self.images.dataroot, key)
        if path.exists() and not path.is_file():  # a named pipe would block the read forever
            raise CurationError(str(path), key, "not a regular file")
        try:
            data = path.read_bytes()
        except OSError:
            data = b""
        rgb = decode_image(data, str(path), key)
        record = self._records.get(key)
        if record is not None and rgb.shape[:2] != (record.height, record.width):
            raise CurationError(
                record.source,
                record.record,
                f"image {key} is {rgb.shape[1]}x{rgb.shape[0]} pixels but the record says "
                f"{record.width}x{record.height}",
            )
        return rgb


def check_cameras(cameras: tuple[str, ...] | None, known: tuple[str, ...], dataset: str) -> tuple[str, ...]:
    """The cameras asked for (all of ``known`` for None); a name not in ``known`` raises ValueError."""
    if cameras is None:
        return known
    unknown = [c for c in cameras if c not in known]
    if unknown:
        raise ValueError(f"--cameras: {dataset} has no camera {', '.join(unknown)} (known: {', '.join(known)})")
    return tuple(cameras)


class DatasetSource(ABC):
    """One dataset's layout on disk. Instances hold no state: every method takes the dataroot.

    Attributes:
        name: the dataset's name on the command line (``nuscenes``, ``kitti``, ``waymo``).
        splits: the split names it accepts.
        default_split: the split ``supbench curate`` reads when none is given.
        cameras: the camera channels of its images (masks and curation keep these).
    """

    name: ClassVar[str]
    splits: ClassVar[tuple[str, ...]]
    default_split: ClassVar[str]
    cameras: ClassVar[tuple[str, ...]]

    def detect_version(self, dataroot: Path) -> str | None:
        """The version folder to read when none is given (None: the dataset has no versions)."""
        return None

    @abstractmethod
    def units(self, dataroot: Path, version: str | None, split: str) -> list[str]:
        """Names of the work units of ``split`` (one curated shard each), sorted."""

    @abstractmethod
    def known_images(self, dataroot: Path, version: str | None, split: str) -> set[str]:
        """Every image key the dataroot has (a masks row naming another is for another dataset)."""

    @abstractmethod
    def split_images(
        self, dataroot: Path, version: str | None, split: str, units: list[str], known: set[str]
    ) -> set[str]:
        """The keys of the images curation reads for ``units`` of ``split`` (for the masks coverage);
        ``known`` is what :meth:`known_images` gave, for a dataset whose split images are all of them."""

    @abstractmethod
    def identity_files(self, dataroot: Path, version: str | None, split: str) -> list[Path]:
        """The dataset's index files, whose names and sizes fingerprint the dataroot."""

    def identity(self, dataroot: Path, version: str | None, split: str) -> str:
        """A fingerprint of the dataset's index files, so that a table (or a masks run) is never
        resumed from another dataset at the same path."""
        files = self.identity_files(dataroot, version, split)
        return listing_sha256(dataroot, [p for p in files if p.is_file()])

    @abstractmethod
    def list_images(self, dataroot: Path, split: str, version: str | None, cameras: tuple[str, ...] | None) -> ImageSet:
        """The camera images of a split (sorted keys); an unknown camera name raises ValueError."""

    def image_reader(self, images: ImageSet) -> Callable[[str], np.ndarray]:
        """A function from a key of ``images`` to its ``[H, W, 3]`` uint8 RGB pixels; a missing,
        cut or undecodable image (or one of another size than its record) raises :class:`CurationError`."""
        return FileImageReader(images)
