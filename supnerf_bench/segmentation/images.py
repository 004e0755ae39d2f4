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

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from supnerf_bench.curation.views import CurationError
from supnerf_bench.fileio import image_truncation, path_inside

NUSCENES_CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")
WAYMO_CAMERAS = ("1", "2", "3", "4", "5")  # FRONT, FRONT_LEFT, FRONT_RIGHT, SIDE_LEFT, SIDE_RIGHT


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


def list_images(dataset: str, dataroot: str | Path, split: str, version: str | None = None,
                cameras: tuple[str, ...] | None = None) -> ImageSet:
    """The camera images of a split; an unknown camera name or a missing dataroot raises."""
    root = Path(dataroot)
    if not root.is_dir():
        raise CurationError(str(root), "dataroot", f"{dataset} dataroot not found")
    if dataset == "nuscenes":
        return _nuscenes_images(root, split, version, cameras)
    if dataset == "kitti":
        if cameras not in (None, ("image_2",)):
            raise ValueError(f"--cameras {','.join(cameras)}: KITTI has one camera here, image_2")
        from supnerf_bench.curation.kitti import CAMERA, KittiSource, split_frame_ids

        source = KittiSource(str(root), split, None, None)  # type: ignore[arg-type]
        keys = tuple(f"training/{CAMERA}/{fid}.png" for fid in split_frame_ids(source))
        return ImageSet("kitti", str(root), split, keys, cameras=(CAMERA,))
    if dataset == "waymo":
        return _waymo_images(root, split, cameras)
    raise ValueError(f"unknown dataset {dataset!r}: choose nuscenes, kitti or waymo")


def _check_cameras(cameras: tuple[str, ...] | None, known: tuple[str, ...], dataset: str) -> tuple[str, ...]:
    if cameras is None:
        return known
    unknown = [c for c in cameras if c not in known]
    if unknown:
        raise ValueError(f"--cameras: {dataset} has no camera {', '.join(unknown)} (known: {', '.join(known)})")
    return tuple(cameras)


def _nuscenes_images(root: Path, split: str, version: str | None, cameras: tuple[str, ...] | None) -> ImageSet:
    from supnerf_bench.curation.nuscenes import data_path, open_nuscenes, split_scene_names

    if version is None:
        versions = sorted(p.name for p in root.glob("v1.0-*") if p.is_dir())
        if not versions:
            raise CurationError(str(root), "version", "no v1.0-* version folder in the nuScenes dataroot")
        version = versions[0]
    channels = _check_cameras(cameras, NUSCENES_CAMERAS, "nuScenes")
    nusc = open_nuscenes(str(root), version)
    scenes = set(split_scene_names(str(root), version, split))
    table = str(root / version / "sample_data.json")
    keys: list[str] = []
    records: dict[str, ImageRecord | None] = {}
    for scene in nusc.scene:
        if scene["name"] not in scenes:
            continue
        token = scene["first_sample_token"]
        while token:
            sample = nusc.get("sample", token)
            for channel in channels:
                if channel in sample["data"]:
                    sd = nusc.get("sample_data", sample["data"][channel])
                    data_path(root, version, sd)  # a filename outside the dataroot is a bad record
                    keys.append(sd["filename"])
                    records[sd["filename"]] = _size_record(table, sd)
            token = sample["next"]
    keys.sort()
    return ImageSet("nuscenes", str(root), split, tuple(keys), version=version, cameras=channels,
                    records=tuple(records[k] for k in keys))


def _size_record(table: str, sd: dict) -> ImageRecord | None:
    """The image size a nuScenes sample_data record states (None: it states none).

    A size that is given but is not two positive integers is a bad record.
    """
    width, height = sd.get("width"), sd.get("height")
    if width is None and height is None:
        return None
    if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (width, height)):
        raise CurationError(table, sd["token"], f"image size width {width!r}, height {height!r} is not two "
                            "positive integers")
    return ImageRecord(table, sd["token"], width, height)  # type: ignore[arg-type]


def _waymo_images(root: Path, split: str, cameras: tuple[str, ...] | None) -> ImageSet:
    from supnerf_bench.curation.waymo import WaymoSource, known_images

    channels = _check_cameras(cameras, WAYMO_CAMERAS, "Waymo")
    source = WaymoSource(str(root), split, None, None)  # type: ignore[arg-type]
    keys = sorted(k for k in known_images(source) if k.rsplit("/", 1)[1] in channels)
    return ImageSet("waymo", str(root), split, tuple(keys), cameras=channels)


class ImageReader:
    """Pixels of an :class:`ImageSet`'s images, ``[H, W, 3]`` uint8 RGB.

    Waymo images live inside Parquet files, one per segment: the last segment read is kept,
    since keys come sorted by segment.
    """

    def __init__(self, images: ImageSet) -> None:
        self.images = images
        self._records = dict(zip(images.keys, images.records))
        self._segment: tuple[str, dict[str, bytes], dict[str, tuple[int, int]]] | None = None

    def read(self, key: str) -> np.ndarray:
        """The RGB pixels of one image.

        A missing, cut or undecodable file raises :class:`CurationError` naming it and the key;
        an image of another size than its record raises one naming the record and both sizes.
        """
        if self.images.dataset == "waymo":
            return self._read_waymo(key)
        path = path_inside(self.images.dataroot, key)
        try:
            data = path.read_bytes()
        except OSError:
            data = b""
        rgb = _decode(data, str(path), key)
        record = self._records.get(key)
        if record is not None and rgb.shape[:2] != (record.height, record.width):
            raise CurationError(record.source, record.record,
                                f"image {key} is {rgb.shape[1]}x{rgb.shape[0]} pixels but the record says "
                                f"{record.width}x{record.height}")
        return rgb

    def _read_waymo(self, key: str) -> np.ndarray:
        from supnerf_bench.curation.waymo import _CAM, _IMG, _SEG, _TS, image_key
        from supnerf_bench.formats.waymo_v2 import component_path

        segment = key.split("/")[0]
        path = component_path(self.images.dataroot, self.images.split, "camera_image", segment)
        if self._segment is None or self._segment[0] != segment:
            import pyarrow.parquet as pq

            try:
                t = pq.read_table(path, columns=[_SEG, _TS, _CAM, _IMG + "image"])
            except Exception as exc:
                raise CurationError(str(path), segment, f"unreadable camera_image component: {exc}") from exc
            jpegs = {image_key(s, ts, c): img for s, ts, c, img in zip(
                t.column(_SEG).to_pylist(), t.column(_TS).to_pylist(), t.column(_CAM).to_pylist(),
                t.column(_IMG + "image").to_pylist())}
            self._segment = (segment, jpegs, self._waymo_sizes(segment))
        _, jpegs, sizes = self._segment
        if key not in jpegs:
            raise CurationError(str(path), key, "no such camera image in the segment")
        rgb = _decode(jpegs[key] or b"", str(path), key)
        camera = key.rsplit("/", 1)[1]
        if camera in sizes and rgb.shape[:2] != sizes[camera]:
            calib = component_path(self.images.dataroot, self.images.split, "camera_calibration", segment)
            h, w = sizes[camera]
            raise CurationError(str(calib), f"{segment}/camera {camera}",
                                f"image {key} is {rgb.shape[1]}x{rgb.shape[0]} pixels but the calibration says {w}x{h}")
        return rgb

    def _waymo_sizes(self, segment: str) -> dict[str, tuple[int, int]]:
        """``{camera: (height, width)}`` of a segment's ``camera_calibration`` component (empty if it has none)."""
        from supnerf_bench.curation.waymo import _CAM
        from supnerf_bench.formats.waymo_v2 import component_path

        path = component_path(self.images.dataroot, self.images.split, "camera_calibration", segment)
        if not path.is_file():
            return {}
        import pyarrow.parquet as pq

        prefix = "[CameraCalibrationComponent]."
        try:
            t = pq.read_table(path, columns=[_CAM, prefix + "width", prefix + "height"])
        except Exception as exc:
            raise CurationError(str(path), segment, f"unreadable camera_calibration component: {exc}") from exc
        return {str(c): (int(h), int(w)) for c, w, h in zip(
            t.column(_CAM).to_pylist(), t.column(prefix + "width").to_pylist(), t.column(prefix + "height").to_pylist())}


def _decode(data: bytes, path: str, key: str) -> np.ndarray:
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
