"""nuScenes on disk: the devkit's tables (opened once per process), scene splits, camera images.

Work units are scene names; image keys are ``sample_data`` filenames (``samples/<CHANNEL>/<name>.jpg``,
relative to the dataroot).
"""

from __future__ import annotations

import importlib
import json
import sys
import types
from collections.abc import Iterator
from pathlib import Path

from supnerf_bench.datasets.base import CurationError, DatasetSource, ImageRecord, ImageSet, check_cameras
from supnerf_bench.fileio import OutsideDatarootError, path_inside

SPLITS = ("train", "val", "mini_train", "mini_val", "all")
CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")
TABLES = (
    "category",
    "attribute",
    "visibility",
    "instance",
    "sensor",
    "calibrated_sensor",
    "ego_pose",
    "log",
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
    "map",
)

_NUSC_CACHE: dict[tuple[str, str], object] = {}

# Imported by the devkit's package at module level for its explorer and render functions, which no
# command of the toolkit calls: deferred to their first use (sklearn, with scipy.stats, is most of the
# devkit's import time: 3.7 s -> 0.8 s for `import nuscenes` on a loaded 2-core AMD EPYC; matplotlib,
# whose `matplotlib.axes` the devkit's modules import for type annotations, another 0.4-0.6 s).
DEVKIT_DEFERRED = (
    "sklearn",
    "sklearn.metrics",
    "matplotlib",
    "matplotlib.pyplot",
    "matplotlib.axes",
    "matplotlib.patches",
    "matplotlib.backends",
    "matplotlib.backends.backend_agg",
)
_deferring = False  # True while import_devkit imports the devkit: names taken from placeholders stay lazy


class _DeferredModule(types.ModuleType):
    """A module imported on first attribute access (then the real one answers). While the devkit is being
    imported, ``from module import name`` gets a :class:`_DeferredName` instead, so that the devkit's
    module-level ``from matplotlib.axes import Axes`` (annotations only) does not import matplotlib."""

    def __getattr__(self, attr: str) -> object:
        if attr.startswith("__"):
            raise AttributeError(attr)  # import machinery probes (__path__, __spec__): a plain module
        if _deferring:
            sub = sys.modules.get(f"{self.__name__}.{attr}")
            return sub if isinstance(sub, _DeferredModule) else _DeferredName(self.__name__, attr)
        real = importlib.import_module(self.__name__)
        try:
            return getattr(real, attr)
        except AttributeError:
            return importlib.import_module(f"{self.__name__}.{attr}")


class _DeferredName:
    """``module.attr``, resolved when first used: called, indexed, or asked for an attribute (the devkit's
    ``rcParams[...] = ...``, ``FigureCanvasAgg(fig)`` in its render functions); in a signature's annotation
    it is never resolved."""

    def __init__(self, module: str, attr: str) -> None:
        self._where = (module, attr)

    def _real(self) -> object:
        module, attr = self._where
        real = importlib.import_module(module)
        try:
            return getattr(real, attr)
        except AttributeError:
            return importlib.import_module(f"{module}.{attr}")

    def __call__(self, *args: object, **kwargs: object) -> object:
        return self._real()(*args, **kwargs)

    def __getattr__(self, attr: str) -> object:
        if attr == "_where":
            raise AttributeError(attr)
        return getattr(self._real(), attr)

    def __getitem__(self, key: object) -> object:
        return self._real()[key]

    def __setitem__(self, key: object, value: object) -> None:
        self._real()[key] = value

    def __repr__(self) -> str:
        return f"<deferred {'.'.join(self._where)}>"


def import_devkit() -> None:
    """Import the nuScenes devkit (``nuscenes`` and its ``NuScenes`` class) with :data:`DEVKIT_DEFERRED`
    deferred; call it before any ``from nuscenes... import``: once the package is loaded, those are cheap.
    The deferral only covers the devkit's own import: the placeholders leave ``sys.modules`` afterwards,
    so any later ``import sklearn`` or ``import matplotlib`` is the real one. A devkit whose module-level
    code needs a deferred module's contents (another release) is imported again without the deferral."""
    global _deferring
    if "nuscenes.nuscenes" in sys.modules:
        return
    placed = [n for n in DEVKIT_DEFERRED if n not in sys.modules]
    for name in placed:
        sys.modules[name] = _DeferredModule(name)
    _deferring = True
    try:
        importlib.import_module("nuscenes.nuscenes")
    except (ImportError, TypeError, AttributeError):
        # e.g. a submodule of a placeholder that is not in the list, or a class built from a deferred name
        for name in [m for m in sys.modules if m == "nuscenes" or m.startswith("nuscenes.")]:
            del sys.modules[name]
        _remove_placeholders(placed)
        _deferring = False
        importlib.import_module("nuscenes.nuscenes")
    finally:
        _deferring = False
        _remove_placeholders(placed)


def _remove_placeholders(names: list[str]) -> None:
    for name in names:
        if isinstance(sys.modules.get(name), _DeferredModule):
            del sys.modules[name]


def open_nuscenes(dataroot: str, version: str):
    """The devkit's ``NuScenes`` (cached per process: workers forked after loading share it)."""
    import_devkit()
    from nuscenes.nuscenes import NuScenes

    key = (dataroot, version)
    if key not in _NUSC_CACHE:
        table_root = Path(dataroot) / version
        if not Path(dataroot).is_dir():
            raise CurationError(dataroot, "dataroot", "nuScenes dataroot not found")
        if not table_root.is_dir():
            raise CurationError(str(table_root), "version", f"no version folder {version!r} in the dataroot")
        for name in TABLES:
            table = table_root / f"{name}.json"
            if not table.exists():
                raise CurationError(str(table), name, "nuScenes table missing")
        try:
            _NUSC_CACHE[key] = NuScenes(version=version, dataroot=dataroot, verbose=False)
        except ValueError as exc:  # json.JSONDecodeError is a ValueError
            raise _malformed_table(table_root) or CurationError(
                str(table_root), "tables", f"malformed JSON table: {exc}"
            ) from None
    return _NUSC_CACHE[key]


def _malformed_table(table_root: Path) -> CurationError | None:
    """Which table of a version folder is not valid JSON, and where (parsed only after a failure)."""
    for table in sorted(table_root.glob("*.json")):
        try:
            json.loads(table.read_text())
        except json.JSONDecodeError as exc:
            return CurationError(
                str(table), f"line {exc.lineno} column {exc.colno}", f"malformed JSON table: {exc.msg}"
            )
    return None


def split_scene_names(dataroot: str, version: str, split: str) -> list[str]:
    """Scene names of ``split`` (the devkit's scene lists; ``all``: every scene) in the dataroot, sorted."""
    import_devkit()
    from nuscenes.utils.splits import create_splits_scenes

    if split != "all" and split not in SPLITS:
        raise ValueError(f"unknown nuScenes split {split!r}: choose from {SPLITS}")
    nusc = open_nuscenes(dataroot, version)
    names = sorted(s["name"] for s in nusc.scene)
    if split == "all":
        return names
    wanted = set(create_splits_scenes(verbose=False)[split])
    return [n for n in names if n in wanted]


def data_path(root: Path, version: str, sd: dict) -> Path:
    """The file of a sample_data record; a filename that leaves the dataroot is a bad record."""
    try:
        return path_inside(root, sd["filename"])
    except OutsideDatarootError as exc:
        raise CurationError(str(root / version / "sample_data.json"), sd["token"], str(exc)) from None


def versions(dataroot: Path) -> list[str]:
    """The ``v1.0-*`` version folders of a dataroot, sorted."""
    return sorted(p.name for p in dataroot.glob("v1.0-*") if p.is_dir())


def _size_record(table: str, sd: dict) -> ImageRecord | None:
    """The image size a nuScenes sample_data record states (None: it states none).

    A size that is given but is not two positive integers is a bad record.
    """
    width, height = sd.get("width"), sd.get("height")
    if width is None and height is None:
        return None
    if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (width, height)):
        raise CurationError(
            table, sd["token"], f"image size width {width!r}, height {height!r} is not two positive integers"
        )
    return ImageRecord(table, sd["token"], width, height)  # type: ignore[arg-type]


def keyframes(nusc, scene_names: set[str]) -> Iterator[dict]:
    """The ``sample`` records (keyframes) of the scenes named ``scene_names``, in scene and time order."""
    for scene in nusc.scene:
        if scene["name"] not in scene_names:
            continue
        token = scene["first_sample_token"]
        while token:
            sample = nusc.get("sample", token)
            yield sample
            token = sample["next"]


class NuScenesDataset(DatasetSource):
    """nuScenes (and the synthetic world's nuScenes tree): a version folder of devkit tables."""

    name = "nuscenes"
    splits = SPLITS
    default_split = "val"
    cameras = CAMERAS

    def detect_version(self, dataroot: Path) -> str:
        """``v1.0-trainval`` or ``v1.0-synth-mini`` where present, else the first ``v1.0-*`` folder."""
        found = versions(dataroot)
        if not found:
            raise CurationError(str(dataroot), "version", "no v1.0-* version folder in the dataroot")
        for preferred in ("v1.0-trainval", "v1.0-synth-mini"):
            if preferred in found:
                return preferred
        return found[0]

    def units(self, dataroot: Path, version: str | None, split: str) -> list[str]:
        return split_scene_names(str(dataroot), str(version), split)

    def known_images(self, dataroot: Path, version: str | None, split: str) -> set[str]:
        nusc = open_nuscenes(str(dataroot), str(version))
        return {sd["filename"] for sd in nusc.sample_data if sd["fileformat"] == "jpg"}

    def split_images(
        self, dataroot: Path, version: str | None, split: str, units: list[str], known: set[str]
    ) -> set[str]:
        """Filenames of the camera images of the keyframes of the scenes ``units``."""
        nusc = open_nuscenes(str(dataroot), str(version))
        return {
            nusc.get("sample_data", sd_token)["filename"]
            for sample in keyframes(nusc, set(units))
            for channel, sd_token in sample["data"].items()
            if channel.startswith("CAM")
        }

    def identity_files(self, dataroot: Path, version: str | None, split: str) -> list[Path]:
        return list((dataroot / str(version)).glob("*.json"))

    def list_images(self, dataroot: Path, split: str, version: str | None, cameras: tuple[str, ...] | None) -> ImageSet:
        """The keyframe camera images of the split's scenes, with the size each record states.

        Without a version, the first ``v1.0-*`` folder (``supbench masks``' choice, which differs
        from :meth:`detect_version`'s preference where a dataroot holds several).
        """
        if version is None:
            found = versions(dataroot)
            if not found:
                raise CurationError(str(dataroot), "version", "no v1.0-* version folder in the nuScenes dataroot")
            version = found[0]
        channels = check_cameras(cameras, CAMERAS, "nuScenes")
        nusc = open_nuscenes(str(dataroot), version)
        scenes = set(split_scene_names(str(dataroot), version, split))
        table = str(dataroot / version / "sample_data.json")
        keys: list[str] = []
        records: dict[str, ImageRecord | None] = {}
        for sample in keyframes(nusc, scenes):
            for channel in channels:
                if channel in sample["data"]:
                    sd = nusc.get("sample_data", sample["data"][channel])
                    data_path(dataroot, version, sd)  # a filename outside the dataroot is a bad record
                    keys.append(sd["filename"])
                    records[sd["filename"]] = _size_record(table, sd)
        keys.sort()
        return ImageSet(
            "nuscenes",
            str(dataroot),
            split,
            tuple(keys),
            version=version,
            cameras=channels,
            records=tuple(records[k] for k in keys),
        )
