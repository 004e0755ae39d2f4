"""The Python API: the ``supbench`` commands as functions, for notebooks and scripts.

Each function takes the options of its command as keyword arguments, named as the option's
``dest`` (``--on-error`` is ``on_error``) and with the same defaults, because both come from one
definition:

* ``run``: the typed tree :class:`~supnerf_bench.run.config.RunConfig` (the command line is
  generated from it by ``add_run_options``);
* ``synth``, ``curate``, ``masks``, ``export``, ``report``: the ``add_*_options`` functions below,
  which ``supbench``'s :func:`~supnerf_bench.cli.build_parser` calls to build those commands.
  :func:`options` reads a command's options back from the same functions.

An unknown keyword is a ``TypeError`` naming the valid ones; a bad value raises the error class the
command line turns into ``supbench <cmd>: error: ...`` (exit 2): the CLI is a thin layer over these
functions (it parses, calls, prints). Each returns a :class:`Result`: the path written, the
command's own record (manifest, run summary, export index) and, for ``run`` and ``curate``, the
rows as a ``pandas.DataFrame`` (:func:`load_results`, :func:`load_table`).

This module needs no torch at import time (the parser is built from it): each function imports its
stage when it is called.
"""

from __future__ import annotations

import argparse
import numbers
import os
import typing
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

if typing.TYPE_CHECKING:
    import pandas as pd

    from supnerf_bench.run.config import RunConfig
    from supnerf_bench.segmentation.predict import MasksConfig

COMMANDS = ("synth", "curate", "masks", "run", "report", "export")
DATASETS = ("nuscenes", "kitti", "waymo")
# Splits of each dataset (``curate``: no default split, each dataset module picks its own).
CURATE_SPLITS = {
    "nuscenes": ("train", "val", "mini_train", "mini_val", "all"),
    "kitti": ("val", "train", "all"),
    "waymo": ("validation", "training"),
}
MASKS_SPLITS = {
    "nuscenes": (("train", "val", "mini_train", "mini_val", "all"), "val"),
    "kitti": (("val", "train", "all"), "val"),
    "waymo": (("validation", "training"), "validation"),
}


# --- the option definitions (the CLI's parser is built from these) ---------------------------------------------


def add_synth_options(p: argparse.ArgumentParser) -> None:
    """The options of ``supbench synth``."""
    p.add_argument("--out", required=True, help="output folder (gets nuscenes/, kitti/, waymo/)")
    p.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    p.add_argument("--scale", choices=("mini", "train"), default="mini", help="mini (default) or train")
    p.add_argument("--workers", type=int, default=None, help="processes (default: CPU count)")
    p.add_argument("--datasets", default="nuscenes,kitti,waymo", help="comma-separated subset to write")
    p.add_argument(
        "--pred-instance",
        action="store_true",
        help="also write the nuScenes and KITTI masks in the authors' pred_instance layouts",
    )
    p.add_argument(
        "--nuscenes-split",
        default=None,
        metavar="SPLIT",
        help="write only the nuScenes scenes of this devkit split (e.g. val; the same scenes as in the whole world)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def add_curate_options(q: argparse.ArgumentParser, dataset: str) -> None:
    """The options of ``supbench curate <dataset>``."""
    q.add_argument("--dataroot", "--root", dest="dataroot", default=None, help="dataset root folder")
    if dataset == "nuscenes":
        q.add_argument("--version", default=None, help="version folder, e.g. v1.0-trainval")
    q.add_argument("--split", choices=CURATE_SPLITS[dataset], default=None)
    q.add_argument("--masks", default=None, help="masks table (.jsonl/.parquet) or pred_instance folder")
    q.add_argument("--out", default=None, help="output folder (default data/curated/<dataset>-<split>)")
    q.add_argument("--recipe", default=None, help=f"recipe YAML (default curation/{dataset}.yaml)")
    q.add_argument("--workers", type=int, default=None)
    q.add_argument("--engine", choices=("local", "ray"), default="local")
    q.add_argument("--on-error", choices=("error", "skip"), default="error")
    q.add_argument("--limit", type=int, default=None, help="keep N random objects (with --seed)")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--box2d", choices=("gt", "mask"), default="mask", help="box the ROI crop is cut around")
    q.add_argument(
        "--overwrite",
        action="store_true",
        help="rebuild --out from scratch when it holds a table made from other inputs",
    )
    q.add_argument(
        "--strict",
        action="store_true",
        help="make a masks source that covers under half of the split's images an error",
    )
    q.add_argument("--quiet", action="store_true")


def add_masks_options(q: argparse.ArgumentParser, dataset: str) -> None:
    """The options of ``supbench masks <dataset>``."""
    splits, default = MASKS_SPLITS[dataset]
    q.add_argument("--dataroot", "--root", dest="dataroot", default=None, help="dataset root folder")
    if dataset == "nuscenes":
        q.add_argument("--version", default=None, help="version folder, e.g. v1.0-trainval")
    q.add_argument("--split", choices=splits, default=default, help=f"default {default}")
    q.add_argument(
        "--cameras",
        default=None,
        help="comma-separated cameras (default: all; nuScenes CAM_* names, Waymo numbers 1-5)",
    )
    q.add_argument("--out", required=True, help="masks table to write (.parquet or .jsonl); reruns resume")
    q.add_argument(
        "--weights",
        default=None,
        help="weights file: torchvision's COCO Mask R-CNN file, or the "
        "demo detector (default models/maskrcnn-demo.pt); never downloaded",
    )
    q.add_argument(
        "--arch",
        default=None,
        choices=("maskrcnn_resnet50_fpn", "maskrcnn_resnet50_fpn_v2", "maskrcnn_demo"),
        help="network (default: the one the weights file states or fits)",
    )
    q.add_argument(
        "--score-threshold",
        type=float,
        default=0.5,
        help="keep instances of at least this score (default 0.5, the paper's Mask R-CNN setting)",
    )
    q.add_argument(
        "--classes",
        default=None,
        help="comma-separated class names to keep, or 'all' "
        "(default: COCO's vehicle classes that the detector knows: bicycle, car, motorcycle, "
        "airplane, bus, train, truck, boat)",
    )
    q.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    q.add_argument("--batch-size", type=int, default=2, help="images per forward pass (default 2)")
    q.add_argument("--workers", type=int, default=2, help="threads decoding images ahead (default 2)")
    q.add_argument("--limit", type=int, default=None, help="keep N images, evenly spaced over the split")
    q.add_argument(
        "--shard-size", type=int, default=32, help="images per shard, the unit a rerun resumes from (default 32)"
    )
    q.add_argument("--overwrite", action="store_true", help="replace a table (or unfinished run) of other inputs")
    q.add_argument(
        "--trust-weights",
        action="store_true",
        help="DANGEROUS: load a weights file that holds arbitrary Python objects (a pickle can run "
        "any code); only for files you made or trust",
    )
    q.add_argument("--quiet", action="store_true")


def add_export_options(p: argparse.ArgumentParser) -> None:
    """The options of ``supbench export``."""
    p.add_argument(
        "--run", "--results", dest="run", required=True, metavar="DIR", help="result folder of `supbench run --out`"
    )
    p.add_argument("--format", choices=("nuscenes-detection", "mesh"), default="nuscenes-detection")
    p.add_argument(
        "--iteration",
        default=None,
        help="recorded iteration: FF, 20, 50 (or 20it, 50it); default FF (nuscenes-detection), last recorded (mesh)",
    )
    p.add_argument("--out", required=True, help="results JSON to write (nuscenes-detection), or a folder (mesh)")
    p.add_argument(
        "--data", default=None, metavar="TABLE", help="the run's object table, when it moved from the path in run.json"
    )
    m = p.add_argument_group("--format mesh")
    m.add_argument("--objects", default=None, metavar="ID,...", help="object ids to export (default: the first ones)")
    m.add_argument("--limit", type=int, default=None, help="at most N objects (default 3 without --objects)")
    m.add_argument(
        "--frame",
        choices=("object", "camera", "world"),
        default="object",
        help="object frame (default), camera frame by the refined pose, or the dataset's global frame",
    )
    m.add_argument("--resolution", type=int, default=64, help="grid cells along the longest axis (default 64)")
    m.add_argument("--level", type=float, default=3.0, help="iso-density of the surface, per metre (default 3)")
    m.add_argument("--turntable", type=int, default=0, metavar="N", help="also render N views around each object")
    m.add_argument("--checkpoint", default=None, help="the run's checkpoint, when it moved from the path in run.json")
    m.add_argument("--overwrite", action="store_true", help="replace an export of other inputs in --out")
    m.add_argument(
        "--trust-checkpoint",
        action="store_true",
        help="DANGEROUS: load a checkpoint that holds arbitrary Python objects (a pickle can run any code)",
    )


def add_report_options(p: argparse.ArgumentParser) -> None:
    """The options of ``supbench report``."""
    p.add_argument(
        "--results",
        nargs="+",
        action="extend",
        default=[],
        metavar="DIR",
        help="result folders of `supbench run --out` (any number, methods x datasets)",
    )
    p.add_argument("--out", required=True, help="report folder (index.html, README.md, tables/, plots/)")
    p.add_argument("--format", default="md,tex,csv,html", help="comma-separated subset of md,tex,csv,html")
    p.add_argument(
        "--paper-reference",
        choices=("on", "off"),
        default="on",
        help="rows with the paper's published numbers (default on)",
    )
    p.add_argument(
        "--runtime",
        default=None,
        metavar="FILE",
        help="run-time CSV of benchmarks/runtime.py (default: timings from the results)",
    )
    p.add_argument(
        "--detection-eval",
        nargs="+",
        action="extend",
        default=[],
        metavar="FILE",
        help='metrics files of `supbench evaluate-detections`: the "as detections" tables',
    )
    p.add_argument(
        "--claims",
        default=None,
        metavar="DIR",
        help="write the Claims page from the folder of benchmarks/claims.py (docs/claims.md)",
    )
    p.add_argument(
        "--exports",
        nargs="+",
        action="extend",
        default=[],
        metavar="DIR",
        help="folders of `supbench export --format mesh` of these runs: the per-object rows link their meshes",
    )


def add_run_command_options(p: argparse.ArgumentParser) -> None:
    """The options of ``supbench run``: ``--out`` and ``--quiet``, then the :class:`RunConfig` tree's."""
    from supnerf_bench.run.config import add_run_options

    p.add_argument("--out", required=True, help="result folder (results/, renders/, run.json); reruns resume")
    p.add_argument("--quiet", action="store_true")
    add_run_options(p)


_ADDERS: dict[str, Callable[..., None]] = {
    "synth": add_synth_options,
    "curate": add_curate_options,
    "masks": add_masks_options,
    "run": add_run_command_options,
    "report": add_report_options,
    "export": add_export_options,
}


@dataclass(frozen=True)
class Option:
    """One option of a command, as its parser defines it."""

    name: str  # the keyword argument (argparse's dest)
    flag: str  # the command-line flag, e.g. --on-error
    default: object
    required: bool
    choices: tuple | None
    help: str
    many: bool = False  # takes a list (nargs "+"); a single path is taken as a list of one
    type: Callable[[str], object] | None = None  # what the CLI converts the typed text with (int, float)
    comma: bool = False  # one comma-separated value on the command line (--format md,tex): a list is joined


def options(command: str, dataset: str | None = None) -> dict[str, Option]:
    """The options of ``command`` (one of :data:`COMMANDS`) by keyword name, read from the definition the CLI's
    parser is built from. ``curate`` and ``masks`` take a ``dataset`` (their options differ: ``version`` is
    nuScenes' only). For ``run`` the defaults are those of :class:`RunConfig` (the parser leaves them to it)."""
    if command not in _ADDERS:
        raise ValueError(f"unknown command {command!r}: one of {', '.join(COMMANDS)}")
    parser = argparse.ArgumentParser(prog=f"supbench {command}", add_help=False)
    if command in ("curate", "masks"):
        if dataset not in DATASETS:
            raise ValueError(f"{command}: dataset {dataset!r}: one of {', '.join(DATASETS)}")
        _ADDERS[command](parser, dataset)
    else:
        _ADDERS[command](parser)
    defaults: dict[str, object] = {}
    if command == "run":
        from dataclasses import fields

        from supnerf_bench.run.config import SECTIONS

        defaults = {f.name: f.default for section in SECTIONS.values() for f in fields(section)}
    found = {}
    for action in parser._actions:
        flags = [o for o in action.option_strings if o.startswith("--")]
        default = defaults.get(action.dest, action.default)
        found[action.dest] = Option(
            name=action.dest,
            flag=flags[0],
            default=None if default is argparse.SUPPRESS else default,
            required=bool(action.required),
            choices=tuple(action.choices) if action.choices else None,
            help=action.help or "",
            many=action.nargs == "+",
            type=action.type if callable(action.type) else None,
            # The definitions say "comma-separated" in the help or show it in the metavar (ID,...).
            comma="comma-separated" in (action.help or "") or "," in str(action.metavar or ""),
        )
    return found


def _as_typed(where: str, name: str, opt: Option, value: object) -> object:
    """A keyword value as the command line gives it to the command: a list or tuple for a comma-separated
    option joined with commas, a numeric string converted as the CLI converts it (``resolution="16"``),
    a number for a text option as its text. A value of another kind is a ``TypeError`` naming the
    argument, never an ``AttributeError`` from inside the command."""
    what = {int: "an integer", float: "a number"}.get(opt.type)  # type: ignore[call-overload]
    if opt.many or isinstance(opt.default, bool):  # lists of paths (handled by the caller), flags
        return value
    if isinstance(value, bool) and opt.choices == ("on", "off"):
        return "on" if value else "off"  # paper_reference=True
    if isinstance(value, (list, tuple)):
        if not opt.comma:
            raise TypeError(f"{where}: {name}={value!r}: takes one value, not a {type(value).__name__}")
        if not all(isinstance(v, (str, int)) and not isinstance(v, bool) and "," not in str(v) for v in value):
            raise TypeError(f"{where}: {name}={value!r}: the items must be names or numbers without a comma")
        return ",".join(str(v) for v in value)
    if what is not None:
        if isinstance(value, str):
            try:
                return opt.type(value.strip())  # type: ignore[misc]
            except ValueError:
                raise ValueError(f"{opt.flag} {value!r}: must be {what}") from None
        kind = numbers.Integral if opt.type is int else numbers.Real
        if isinstance(value, bool) or not isinstance(value, kind):
            raise TypeError(f"{where}: {name}={value!r}: must be {what} (or a string of one, as on the command line)")
        return value
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return str(value)  # a text option (--iteration 20): what the command line would give
    if not isinstance(value, (str, os.PathLike)):
        raise TypeError(f"{where}: {name}={value!r}: must be text or a path, not a {type(value).__name__}")
    return value


def _resolve(command: str, given: dict[str, object], dataset: str | None = None) -> argparse.Namespace:
    """``given`` keyword options checked against the command's definition and completed with its defaults."""
    spec = options(command, dataset)
    where = f"{command}({dataset!r})" if dataset else f"{command}()"
    unknown = sorted(set(given) - set(spec))
    if unknown:
        raise TypeError(f"{where}: unknown option {unknown[0]!r}; the valid ones: {', '.join(sorted(spec))}")
    values = {}
    for name, opt in spec.items():
        value = given.get(name, opt.default)
        if opt.required and value is None:
            raise TypeError(f"{where}: missing the required option {name!r} ({opt.flag})")
        if opt.many and isinstance(value, (str, Path)):
            value = [value]
        if name in given and value is not None and command != "run":  # run's values: RunConfig converts them
            value = _as_typed(where, name, opt, value)
        if opt.choices and name in given and value is not None and value not in opt.choices:
            raise ValueError(f"{opt.flag} {value!r}: one of {', '.join(map(str, opt.choices))}")
        if isinstance(value, list):
            value = list(value)  # never the definition's own default list
        values[name] = value
    return argparse.Namespace(**values)


def given_options(args: argparse.Namespace, command: str, dataset: str | None = None) -> dict[str, object]:
    """The options of ``command`` in a parsed namespace (the CLI passes them on to the function here)."""
    return {name: getattr(args, name) for name in options(command, dataset) if hasattr(args, name)}


# --- results ------------------------------------------------------------------------------------------------------


@dataclass
class Result:
    """What a command wrote: ``path`` (the folder or file), ``record`` (its manifest, run.json, export index)."""

    command: str
    path: Path
    record: dict = field(repr=False)

    @property
    def summary(self) -> dict | None:
        """A run's metrics per recorded iteration (``run.json``'s ``summary``); None for other commands."""
        return self.record.get("summary") if self.command == "run" else None

    @cached_property
    def table(self) -> pd.DataFrame | None:
        """The rows written: a run's results (:func:`load_results`), a curated object table (:func:`load_table`);
        None for the other commands. Read on first use."""
        if self.command == "run":
            return load_results(self.path)
        if self.command == "curate":
            return load_table(self.path)
        return None


def load_table(path: str | Path, columns: list[str] | None = None) -> pd.DataFrame:
    """An object table folder of ``curate`` as a DataFrame (curation's schema, one row per object view).

    Only the shards its ``manifest.json`` lists are read, each checked against its SHA-256
    (:func:`supnerf_bench.curation.table.read_object_table`). ``columns``: only these.
    """
    from supnerf_bench.curation.table import read_object_table

    return read_object_table(path, columns).to_pandas()


def load_results(run_folder: str | Path, columns: list[str] | None = None) -> pd.DataFrame:
    """The results of a ``run`` folder as a DataFrame: one row per object and recorded iteration.

    The parts are those made with the folder's ``run_settings.json`` and unchanged since
    (:func:`~supnerf_bench.run.folder.result_parts`), read by the one reader of parts
    (:func:`~supnerf_bench.run.folder.read_result_parts`, results schema).
    """
    from supnerf_bench.run.folder import read_result_parts, result_parts

    return read_result_parts(result_parts(run_folder), columns).to_pandas()


# --- the commands -----------------------------------------------------------------------------------------------


def synth(*, log: Callable[[str], None] = print, **opts: object) -> Result:
    """Write the embedded synthetic world (``supbench synth``); ``path``: the world's root folder.

    Raises :class:`~supnerf_bench.synth.generate.SynthError` for bad options.
    """
    from supnerf_bench.synth.generate import generate_world

    a = _resolve("synth", opts)
    manifest = generate_world(
        a.out,
        seed=a.seed,
        scale=a.scale,
        workers=a.workers,
        datasets=tuple(a.datasets.split(",")),
        progress=not a.quiet,
        log=log,
        pred_instance=a.pred_instance,
        nuscenes_split=a.nuscenes_split,
    )
    return Result("synth", Path(a.out), manifest)


def curate(dataset: str, *, log: Callable[[str], None] = print, **opts: object) -> Result:
    """Curate a split of ``dataset`` into an object table (``supbench curate <dataset>``); ``path``: the table
    folder, ``record``: its manifest, ``table``: its rows (:func:`load_table`).

    Raises ``CurationError``, ``ValueError``, ``FileNotFoundError`` or ``WorkerError`` for bad input.
    """
    from supnerf_bench.curation.api import curate as curate_split

    a = _resolve("curate", opts, dataset)
    m = curate_split(
        dataset,
        dataroot=a.dataroot,
        version=getattr(a, "version", None),
        split=a.split,
        masks=a.masks,
        out=a.out,
        recipe=a.recipe,
        workers=a.workers,
        engine=a.engine,
        on_error=a.on_error,
        limit=a.limit,
        seed=a.seed,
        box2d=a.box2d,
        progress=not a.quiet,
        log=log,
        overwrite=a.overwrite,
        strict=a.strict,
    )
    return Result("curate", Path(m["_out"]), m)


def _masks_class_names(a: argparse.Namespace) -> tuple[MasksConfig, tuple[str, ...] | None]:
    """The options of ``masks`` as a ``MasksConfig`` of every class and ``--classes`` as names (None: the
    default or all), all checked before the detector is loaded: ``MasksConfig``'s ranges, a class list
    that names none, a CUDA device that is absent."""
    from supnerf_bench.segmentation.predict import MasksConfig

    cfg = MasksConfig(
        score_threshold=a.score_threshold,
        classes=None,
        batch_size=a.batch_size,
        workers=a.workers,
        limit=a.limit,
        shard_size=a.shard_size,
    )
    names = None if a.classes in (None, "all") else tuple(c.strip() for c in a.classes.split(",") if c.strip())
    if names == ():
        raise ValueError(
            f"--classes {a.classes!r}: names no class (give comma-separated names, e.g. car,truck, or 'all')"
        )
    if a.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ValueError(f"--device {a.device}: no CUDA device is available here")
    return cfg, names


def masks(dataset: str, *, log: Callable[[str], None] = print, **opts: object) -> Result:
    """Instance masks of a split of ``dataset`` (``supbench masks <dataset>``); ``path``: the masks table.

    Every option is checked before anything is loaded or written. Raises ``CurationError``,
    ``WeightsError``, ``MasksRunError``, ``ValueError`` or ``FileNotFoundError`` for bad input.
    """
    from supnerf_bench.fileio import refuse_out_in_inputs
    from supnerf_bench.segmentation.architectures import ARCHITECTURES, COCO_VEHICLE_CLASSES
    from supnerf_bench.segmentation.images import list_images
    from supnerf_bench.segmentation.predict import check_out_path, predict_masks, versions
    from supnerf_bench.segmentation.weights import TorchvisionDetector, load_detector

    a = _resolve("masks", opts, dataset)
    # 0 is a value, never "the default".
    weights = a.weights
    if weights is None:
        from supnerf_bench.models.registry import CARD_DIR

        weights = str(CARD_DIR / "maskrcnn-demo.pt")
    refuse_out_in_inputs(a.out, {"--weights": weights})
    check_out_path(a.out)
    every_class, names = _masks_class_names(a)
    if a.weights is None:
        log(f"no --weights given: the demo detector {weights} (trained on the synthetic world only)")
    loaded = load_detector(weights, arch=a.arch, trust=a.trust_weights)
    if a.classes is None:  # COCO's vehicle classes, those the detector knows
        classes: tuple[str, ...] | None = tuple(c for c in COCO_VEHICLE_CLASSES if c in loaded.classes)
    elif names is None:  # all
        classes = None
    else:
        classes = names
        unknown = [c for c in classes if c not in loaded.classes]
        if unknown:
            raise ValueError(
                f"--classes: {', '.join(unknown)} not among the {loaded.arch} classes "
                f"({', '.join(c for c in loaded.classes[1:] if c != 'N/A')})"
            )
    cfg = replace(every_class, classes=classes)
    dataroot = a.dataroot
    if dataroot is None:
        from supnerf_bench.synth.cache import ensure_synthetic_world

        dataroot = str(ensure_synthetic_world(log=log) / dataset)
        log(f"no --dataroot given: the embedded synthetic {dataset} dataset at {dataroot}")
    cameras = tuple(c.strip() for c in a.cameras.split(",")) if a.cameras else None
    images = list_images(dataset, dataroot, a.split, version=getattr(a, "version", None), cameras=cameras)
    detector = TorchvisionDetector(loaded, device=a.device)
    inputs = {
        "weights_sha256": loaded.sha256,
        "arch": loaded.arch,
        "device": a.device,
        "mask_threshold": detector.mask_threshold,
        **versions(),
    }
    if loaded.published is False:
        spec = ARCHITECTURES[loaded.arch]
        log(
            f"note: {weights} is not torchvision's published {spec.published_file} (its SHA-256 does not "
            "start with the file's hash); using it as the weights of this architecture"
        )
    m = predict_masks(images, detector, a.out, inputs, cfg, overwrite=a.overwrite, progress=not a.quiet, log=log)
    return Result("masks", Path(a.out), m)


def run(config: RunConfig | str | Path | None = None, *, log: Callable[[str], None] = print, **opts: object) -> Result:
    """Evaluate a method (``supbench run``): FF, then test-time optimisation, metrics per object and iteration.

    ``opts``: ``out`` (required) and ``quiet``, and the fields of :class:`RunConfig` by name
    (``method``, ``data``, ``checkpoint``, ``iters``, ``record``, ``limit``, ...; :func:`options` lists
    them). ``config``: a :class:`RunConfig`, or a YAML file of one (``--config``); options given here
    override it. Without ``checkpoint`` the method's demo checkpoint is used, without ``data`` the
    synthetic nuScenes val split (curated on first use), as on the command line.

    Returns the run folder (``path``), ``run.json`` (``record``; ``summary``: metrics per recorded
    iteration) and the results rows (``table``, read on first use). Raises ``ValueError``,
    ``KeyError``, ``FileNotFoundError`` or ``RuntimeError`` for bad input.
    """
    from dataclasses import replace

    from supnerf_bench.run.config import RunConfig, given_options

    a = _resolve("run", opts)
    # Only the options given reach the tree: the config file (or object) keeps the rest.
    given = given_options(argparse.Namespace(**{k: v for k, v in opts.items() if k not in ("out", "quiet", "config")}))
    if config is None:
        config = a.config
    if isinstance(config, RunConfig):
        tree = config.to_dict()
        owner = {name: section for section, values in tree.items() for name in values}
        for key, value in given.items():
            tree[owner[key]][key] = value
        cfg = RunConfig.from_dict(tree, source="run()")
    else:
        # The options resolved and checked first: a bad one is refused before the default table is curated.
        cfg = RunConfig.from_sources(given, config)
    cfg.check()
    # No --checkpoint: the driver takes the method's own default (MethodSpec.default_checkpoint).
    if cfg.common.data is None:
        from supnerf_bench.curation.api import curate as curate_split

        log("no --data given: using the embedded synthetic nuScenes val split")
        data = curate_split("nuscenes", split="val", out="data/curated/nuscenes-val", progress=False, log=log)["_out"]
        cfg = replace(cfg, common=replace(cfg.common, data=str(data)))
    from supnerf_bench.run import driver as runner

    record = runner.run(cfg, a.out, progress=not a.quiet, log=log)
    return Result("run", Path(a.out), record)


def export(*, log: Callable[[str], None] = print, **opts: object) -> Result:
    """Export a run (``supbench export``): its refined boxes as nuScenes detection results (``format``
    ``nuscenes-detection``, ``path`` the JSON file) or its objects as meshes and turntables (``format``
    ``mesh``, ``path`` the folder, ``record`` its ``export.json``).

    Raises ``ExportError`` or ``CheckpointError`` for bad input.
    """
    from supnerf_bench.export.detections import export_run

    a = _resolve("export", opts)
    if a.format != "mesh":
        done = export_run(a.run, a.iteration or "FF", a.out, fmt=a.format, data=a.data)
        return Result("export", Path(done["out"]), done)
    from supnerf_bench.export.mesh import MeshExportOptions, export_meshes

    objects = tuple(o.strip() for o in a.objects.split(",") if o.strip()) if a.objects else None
    mesh_options = MeshExportOptions(
        objects=objects,
        limit=a.limit,
        iteration=a.iteration,
        frame=a.frame,
        resolution=a.resolution,
        level=a.level,
        turntable=a.turntable,
    )
    index = export_meshes(
        a.run,
        a.out,
        mesh_options,
        data=a.data,
        checkpoint=a.checkpoint,
        overwrite=a.overwrite,
        trust_checkpoint=a.trust_checkpoint,
        log=log,
    )
    return Result("export", Path(a.out), index)


def report(*, log: Callable[[str], None] = print, **opts: object) -> Result:
    """The paper's tables, plots and published numbers from run folders (``supbench report``); ``path``: the
    report folder (``index.html``, ``README.md``, ``tables/``, ``plots/``).

    ``results``, ``detection_eval`` and ``exports`` take a list (or one path). Raises ``ReportError``,
    ``FileNotFoundError`` or ``ValueError`` for bad input.
    """
    from supnerf_bench.report import ReportConfig, write_report

    a = _resolve("report", opts)
    written = write_report(
        ReportConfig(
            results=[str(p) for p in a.results],
            out=a.out,
            formats=tuple(a.format.split(",")),
            paper_reference=a.paper_reference == "on",
            runtime=a.runtime,
            detection_eval=[str(p) for p in a.detection_eval],
            claims=a.claims,
            exports=[Path(p) for p in a.exports],
        ),
        log=log,
    )
    return Result("report", Path(a.out), written if isinstance(written, dict) else {})


__all__ = [
    "COMMANDS",
    "Option",
    "Result",
    "curate",
    "export",
    "load_results",
    "load_table",
    "masks",
    "options",
    "report",
    "run",
    "synth",
]
