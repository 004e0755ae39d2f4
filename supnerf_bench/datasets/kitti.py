"""KITTI object on disk: ``ImageSets`` splits, frame-id chunks, the ``training/image_2`` images.

Work units are chunks of :data:`UNIT_SIZE` consecutive frame ids (``000000-000049``, ...);
image keys are ``training/image_2/<frame>.png`` (relative to the dataroot).
"""

from __future__ import annotations

from pathlib import Path

from supnerf_bench.datasets.base import CurationError, DatasetSource, ImageSet

SPLITS = ("train", "val", "all")
# The lists whose union is the split ``all``: the train/val halves of KITTI's training frames and
# ``trainval`` (their union, as mmdet3d ships it). ``test.txt`` names frames of ``testing/``, which
# has no labels to curate, so it is never read.
ALL_LISTS = ("train", "val", "trainval")
UNIT_SIZE = 50  # frame ids per work unit (one shard): small enough to spread over workers
CAMERA = "image_2"


def _read_split_file(path: Path) -> list[str]:
    """Frame ids of one ``ImageSets/*.txt`` file; a missing file or a non-numeric id raises."""
    if not path.exists():
        raise CurationError(
            str(path),
            path.stem,
            "ImageSets split file not found (--split all takes every frame the lists present name, "
            "or every frame of training/image_2 where there is no list)",
        )
    ids = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.strip()
        if not text:
            continue
        if not text.isdigit():
            raise CurationError(str(path), f"line {lineno}", f"frame id {text[:40]!r} is not a number")
        ids.append(text)
    return ids


def split_frame_ids(dataroot: str | Path, split: str) -> list[str]:
    """Sorted unique frame ids of ``split``.

    ``train`` and ``val`` read their ``ImageSets`` list (a missing one raises). ``all`` is every
    frame that the lists of :data:`ALL_LISTS` present name (their union: a root with only one of
    them is curated whole), or, where the root has none of them, every ``training/image_2/<id>.png``:
    a KITTI download unpacked without the split files is still one split.
    """
    if split not in SPLITS:
        raise ValueError(f"unknown KITTI split {split!r}: choose from {SPLITS}")
    sets = Path(dataroot) / "ImageSets"
    if split != "all":
        return sorted(set(_read_split_file(sets / f"{split}.txt")))
    lists = [sets / f"{name}.txt" for name in ALL_LISTS if (sets / f"{name}.txt").is_file()]
    if lists:
        return sorted({fid for path in lists for fid in _read_split_file(path)})
    images = Path(dataroot) / "training" / CAMERA
    ids = sorted(p.stem for p in images.glob("*.png") if p.stem.isdigit())
    if not ids:
        raise CurationError(
            str(Path(dataroot)),
            "split all",
            f"no ImageSets list ({', '.join(f'{n}.txt' for n in ALL_LISTS)}) and no training/{CAMERA}/<frame>.png "
            "image: not a KITTI object root",
        )
    return ids


def unit_name(index: int) -> str:
    """``"000050-000099"`` for chunk 1 (zero padded as KITTI's 6-digit ids)."""
    return f"{index * UNIT_SIZE:06d}-{(index + 1) * UNIT_SIZE - 1:06d}"


def unit_range(unit: str) -> tuple[int, int]:
    """The first and last frame id (inclusive) of a unit name."""
    first, _, last = unit.partition("-")
    return int(first), int(last)


def image_key(frame_id: str) -> str:
    """Masks-table key (and ``image_path``) of a frame's camera 2 image."""
    return f"training/{CAMERA}/{frame_id}.png"


class KittiDataset(DatasetSource):
    """The KITTI object tree: ``training/{image_2,label_2,calib,velodyne}`` and ``ImageSets``."""

    name = "kitti"
    splits = SPLITS
    default_split = "val"
    cameras = (CAMERA,)

    def units(self, dataroot: Path, version: str | None, split: str) -> list[str]:
        """Names of the chunks of :data:`UNIT_SIZE` ids holding at least one split frame, sorted.

        Chunks are fixed id ranges (not "every 50 frames of the split"), so a unit's name says
        which frames it may hold whatever the split.
        """
        chunks = sorted({int(fid) // UNIT_SIZE for fid in split_frame_ids(dataroot, split)})
        return [unit_name(c) for c in chunks]

    def known_images(self, dataroot: Path, version: str | None, split: str) -> set[str]:
        """Every ``training/image_2/<id>.png`` of the tree, relative to the dataroot."""
        folder = Path(dataroot) / "training" / CAMERA
        return {f"training/{CAMERA}/{p.name}" for p in folder.glob("*.png")}

    def split_images(
        self, dataroot: Path, version: str | None, split: str, units: list[str], known: set[str]
    ) -> set[str]:
        """``training/image_2/<id>.png`` of every frame of the split (the images curation reads)."""
        return {image_key(fid) for fid in split_frame_ids(dataroot, split)}

    def identity_files(self, dataroot: Path, version: str | None, split: str) -> list[Path]:
        return [
            *dataroot.glob("ImageSets/*.txt"),
            *dataroot.glob("training/label_2/*.txt"),
            *dataroot.glob("training/calib/*.txt"),
        ]

    def list_images(self, dataroot: Path, split: str, version: str | None, cameras: tuple[str, ...] | None) -> ImageSet:
        if cameras not in (None, (CAMERA,)):
            raise ValueError(f"--cameras {','.join(cameras)}: KITTI has one camera here, image_2")
        keys = tuple(image_key(fid) for fid in split_frame_ids(dataroot, split))
        return ImageSet("kitti", str(dataroot), split, keys, cameras=(CAMERA,))
