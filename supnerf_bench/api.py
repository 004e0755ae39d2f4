"""The Python API: the ``supbench`` commands as functions, for notebooks and scripts.

Each function takes the options of its command as typed keyword arguments (lists, bools, numbers,
paths), named as the option's field (``--on-error`` is ``on_error``) and with the same defaults, because
both come from one declaration:

* ``run``: the typed tree :class:`~supnerf_bench.run.config.RunConfig` (the command line is
  generated from it by ``add_run_options``);
* the nine others: their options classes in :mod:`supnerf_bench.command_options` (``SynthOptions``,
  ``CurateOptions``, ...), from which ``supbench``'s parser, the functions' signatures, the
  ``config=FILE`` files (``--config FILE`` on the command line) and the option table on each command's
  docs page are generated.
  :func:`options` reads a command's options back from the same declaration.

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
import inspect
import typing
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from dataclasses import fields as dataclass_fields
from functools import cached_property
from pathlib import Path

from supnerf_bench.command_options import (  # noqa: F401 (the splits, where they were)
    COMMAND_OPTIONS,
    CURATE_SPLITS,
    DATASETS,
    MASKS_SPLITS,
    CurateOptions,
    EvaluateDetectionsOptions,
    ExportOptions,
    InspectOptions,
    MasksOptions,
    ReportOptions,
    SynthOptions,
    TrainMasksOptions,
    TrainOptions,
)
from supnerf_bench.options import (
    add_options,
    command_fields,
    field_choices,
    field_default,
    field_type,
    flag_of,
    options_markdown,
    resolve_options,
    typed_options,
)

if typing.TYPE_CHECKING:
    import pandas as pd

    from supnerf_bench.run.config import RunConfig
    from supnerf_bench.segmentation.predict import MasksConfig

# The ten commands, in the order of the pipeline.
COMMANDS = (
    "synth",
    "curate",
    "masks",
    "train",
    "train-masks",
    "inspect",
    "run",
    "export",
    "evaluate-detections",
    "report",
)


# --- the options (declared once in command_options and run.config; the CLI's parser is built from them) ---------


# run's own two options beside its RunConfig tree, described once for its parser, options() and docs table.
_RUN_OUT_HELP = "result folder (results/, renders/, run.json); reruns resume"
_QUIET_HELP = "no progress bars"


def add_run_command_options(p: argparse.ArgumentParser) -> None:
    """The options of ``supbench run``: ``--out`` and ``--quiet``, then the :class:`RunConfig` tree's."""
    from supnerf_bench.run.config import add_run_options

    p.add_argument("--out", required=True, help=_RUN_OUT_HELP)
    p.add_argument("--quiet", action="store_true", help=_QUIET_HELP)
    add_run_options(p)


def add_command_options(p: argparse.ArgumentParser, command: str, dataset: str | None = None) -> None:
    """The options of ``supbench <command> [dataset]``, generated from their declaration."""
    if command == "run":
        add_run_command_options(p)
        return
    add_options(p, _options_class(command), dataset)


def _options_class(command: str) -> type:
    if command not in COMMANDS:
        raise ValueError(f"unknown command {command!r}: one of {', '.join(COMMANDS)}")
    return COMMAND_OPTIONS[command]


@dataclass(frozen=True)
class Option:
    """One option of a command, as it is declared."""

    name: str  # the keyword argument (the field's name)
    flag: str  # the command-line flag, e.g. --on-error
    default: object
    required: bool
    choices: tuple | None
    help: str
    many: bool = False  # a list (given as several values or one comma-separated text on the command line)
    type: str = "str"  # the field's type, as declared (``int | None``, ``tuple[str, ...]``)


def options(command: str, dataset: str | None = None) -> dict[str, Option]:
    """The options of ``command`` (one of :data:`COMMANDS`) by keyword name, read from their declaration (the
    one the CLI's parser is built from). ``curate`` and ``masks`` take a ``dataset`` (their options differ:
    ``version`` is nuScenes' only). For ``run``: the fields of :class:`RunConfig`, ``out``, ``quiet`` and
    ``config``."""
    if command in ("curate", "masks") and dataset not in DATASETS:
        raise ValueError(f"{command}: dataset {dataset!r}: one of {', '.join(DATASETS)}")
    if command == "run":
        return _run_options()
    cls = _options_class(command)
    found = {
        f.name: Option(
            name=f.name,
            flag=flag_of(f),
            default=field_default(cls, f, dataset),
            required=bool(f.metadata.get("required")),
            choices=field_choices(cls, f, dataset),
            help=f.metadata.get("help") or "",
            many=field_type(cls, f.name).startswith("tuple"),
            type=field_type(cls, f.name),
        )
        for f in command_fields(cls, dataset)
    }
    found["config"] = Option("config", "--config", None, False, None, "a YAML file of the command's options")
    return found


def _run_options() -> dict[str, Option]:
    from dataclasses import fields

    from supnerf_bench.run.config import SECTIONS

    found = {
        "out": Option("out", "--out", None, True, None, _RUN_OUT_HELP),
        "quiet": Option("quiet", "--quiet", False, False, None, _QUIET_HELP, type="bool"),
        "config": Option("config", "--config", None, False, None, "a run configuration file"),
    }
    for section in SECTIONS.values():
        for f in fields(section):
            found[f.name] = Option(
                name=f.name,
                flag=flag_of(f),
                default=f.default,
                required=False,
                choices=f.metadata.get("choices"),
                help=f.metadata.get("help") or "",
                type=field_type(section, f.name),
            )
    return found


def _resolve(command: str, given: dict[str, object], dataset: str | None = None) -> typing.Any:
    """``given`` keyword options (and a ``config`` file among them) checked against the command's declaration,
    converted to their types and completed with the defaults: an instance of the command's options class."""
    if command in ("curate", "masks") and dataset not in DATASETS:
        raise ValueError(f"{command}: dataset {dataset!r}: one of {', '.join(DATASETS)}")
    where = f"{command}({dataset!r})" if dataset else f"{command}()"
    return resolve_options(_options_class(command), given, where, dataset)


def given_options(args: argparse.Namespace, command: str, dataset: str | None = None) -> dict[str, object]:
    """The options of ``command`` typed on a command line (and ``config``), by keyword name."""
    return typed_options(args, _options_class(command), dataset)


def _takes(cls: type, *leading: str) -> Callable[[Callable], Callable]:
    """Give an API function the signature of its command's options: typed keyword arguments with their
    defaults (what ``help()`` and an editor show), declared once in ``cls``."""

    def decorate(fn: Callable) -> Callable:
        params = [inspect.Parameter(name, inspect.Parameter.POSITIONAL_OR_KEYWORD) for name in leading]
        for f in dataclass_fields(cls):
            if f.name in leading:
                continue
            params.append(
                inspect.Parameter(
                    f.name, inspect.Parameter.KEYWORD_ONLY, default=f.default, annotation=field_type(cls, f.name)
                )
            )
        params.append(
            inspect.Parameter("config", inspect.Parameter.KEYWORD_ONLY, default=None, annotation="str | None")
        )
        params.append(inspect.Parameter("log", inspect.Parameter.KEYWORD_ONLY, default=print))
        fn.__signature__ = inspect.Signature(params, return_annotation="Result")  # type: ignore[attr-defined]
        return fn

    return decorate


# --- results ------------------------------------------------------------------------------------------------------


@dataclass
class Result:
    """What a command wrote: ``path`` (the folder or file), ``record`` (its manifest, run.json, export index,
    training summary, metrics) and ``options`` (what it ran with, defaults and ``--config`` file resolved)."""

    command: str
    path: Path
    record: dict = field(repr=False)
    # The options the command ran with, resolved (its options class; run: the RunConfig).
    options: object = field(default=None, repr=False)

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


@_takes(SynthOptions)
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
        datasets=tuple(a.datasets),
        progress=not a.quiet,
        log=log,
        pred_instance=a.pred_instance,
        nuscenes_split=a.nuscenes_split,
    )
    return Result("synth", Path(a.out), manifest, options=a)


@_takes(CurateOptions, "dataset")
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
        version=a.version,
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
    return Result("curate", Path(m["_out"]), m, options=a)


def _masks_class_names(a: MasksOptions) -> tuple[MasksConfig, tuple[str, ...] | None]:
    """The options of ``masks`` as a ``MasksConfig`` of every class and ``--classes`` as names (None: the
    default or all), all checked before the detector is loaded: ``MasksConfig``'s ranges, a class list
    that names none, a CUDA device that is absent."""
    from supnerf_bench.segmentation.predict import MasksConfig

    cfg = MasksConfig(
        score_threshold=a.score_threshold,
        classes=None,
        batch_size=a.batch_size,
        workers=a.decode_threads,
        limit=a.max_images,
        shard_size=a.shard_size,
    )
    names = None if a.classes is None or a.classes == ("all",) else a.classes
    if names == ():
        raise ValueError("--classes '': names no class (give comma-separated names, e.g. car,truck, or 'all')")
    if a.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ValueError(f"--device {a.device}: no CUDA device is available here")
    return cfg, names


@_takes(MasksOptions, "dataset")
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
    images = list_images(dataset, dataroot, a.split, version=a.version, cameras=a.cameras)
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
    return Result("masks", Path(a.out), m, options=a)


def _refuse_a_model_card_as_config(config: object) -> None:
    """``train --config`` named a model card before ``--card`` existed: say so, rather than a list of
    unknown options (a card's top level is its presets)."""
    if config is None:
        return
    from supnerf_bench.options import read_options_file

    try:
        keys = set(read_options_file(config))
    except (FileNotFoundError, ValueError):
        return  # resolve_options reports it
    if keys and keys <= {"demo", "paper", "description"}:
        raise ValueError(
            f"--config {config}: a model card (presets {', '.join(sorted(keys))}); pass it as --card "
            "(--config is a file of train's options)"
        )


@_takes(TrainOptions)
def train(*, log: Callable[[str], None] = print, **opts: object) -> Result:
    """Train a method of the model zoo on an object table (``supbench train``); ``path``: the training folder,
    ``record``: the training summary (``steps``, ``seconds``, ``parameters``, last ``losses``, ``checkpoint``).

    Without ``data`` the embedded synthetic nuScenes train split is curated first (into ``<out>-data``).
    Raises ``KeyError``, ``ValueError`` or ``FileNotFoundError`` for bad input.
    """
    from supnerf_bench.models.methods import get_method
    from supnerf_bench.models.train import train as train_method

    _refuse_a_model_card_as_config(opts.get("config"))
    a = _resolve("train", opts)
    cfg = get_method(a.method, preset=a.preset, config_path=a.card)
    if a.seed is not None:
        cfg.train.seed = a.seed
    if a.no_shortcut:
        cfg.encoder.shortcut = False
    if a.pose_module:
        cfg.pose_module = a.pose_module
        cfg.encoder.pose_branch = a.pose_module != "none"
    if a.refiner_iterations is not None:
        cfg.refiner.iterations = a.refiner_iterations
    data = a.data
    if data is None:
        from supnerf_bench.curation.api import curate as curate_split

        log("no --data given: curating the embedded synthetic nuScenes train split")
        data = curate_split("nuscenes", split="train", out=a.out.rstrip("/") + "-data", progress=False, log=log)["_out"]
    summary = train_method(cfg, data, a.out, device=a.device, steps=a.steps, progress=not a.quiet, init_from=a.init)
    return Result("train", Path(a.out), summary, options=a)


@_takes(TrainMasksOptions)
def train_masks(*, log: Callable[[str], None] = print, **opts: object) -> Result:
    """Train the small demo Mask R-CNN on a split with exact instance masks (``supbench train-masks``); ``path``:
    the training folder, ``record``: the summary (``images``, ``steps``, ``seconds``, ``losses``, ``detector``).

    Every option is checked before anything is written. Raises ``CurationError``, ``MasksFormatError``,
    ``CheckpointError``, ``ValueError`` or ``FileNotFoundError`` for bad input.
    """
    from supnerf_bench.segmentation.train import MaskTrainConfig, train_demo_detector

    a = _resolve("train-masks", opts)
    # 0 is a value, never "the default".
    for flag, value, least in (
        ("--steps", a.steps, 1),
        ("--batch-size", a.batch_size, 1),
        ("--threads", a.threads, 1),
        ("--seed", a.seed, 0),
    ):
        if value is not None and value < least:
            raise ValueError(f"{flag} {value}: must be >= {least}")
    if a.threads is not None:
        import torch

        torch.set_num_threads(a.threads)
    dataroot = a.dataroot
    if dataroot is None:
        from supnerf_bench.synth.cache import ensure_synthetic_world

        dataroot = str(ensure_synthetic_world(log=log) / "nuscenes")
        log(f"no --dataroot given: training on the embedded synthetic nuScenes ({dataroot})")
    gt_masks = a.gt_masks or str(Path(dataroot) / "instance_masks_gt.jsonl")
    defaults = MaskTrainConfig()
    cfg = MaskTrainConfig(
        steps=defaults.steps if a.steps is None else a.steps,
        batch_size=defaults.batch_size if a.batch_size is None else a.batch_size,
        seed=a.seed,
    )
    summary = train_demo_detector(
        a.out, dataroot, gt_masks, cfg, split=a.split, version=a.version, progress=not a.quiet, log=log
    )
    return Result("train-masks", Path(a.out), summary, options=a)


@_takes(InspectOptions, "table")
def inspect_table(table: str | Path | None = None, *, log: Callable[[str], None] = print, **opts: object) -> Result:
    """An object table's counts (logged), and one object drawn when ``object`` or ``png`` is given
    (``supbench inspect``); ``path``: the drawing (or the table when none was asked for), ``record``:
    ``{"table": ..., "drawing": ... or None}``.

    Raises ``EmptyTableError`` (a ``ValueError``) after the counts when the table has no rows,
    ``FileNotFoundError`` or ``KeyError`` (an unknown object) for bad input.
    """
    from supnerf_bench.curation.inspect import inspect_table as inspect_folder

    if table is not None:
        opts["table"] = table
    a = _resolve("inspect", opts)
    drawing = inspect_folder(a.table, a.object, a.png, log=log)
    record = {"table": str(a.table), "drawing": None if drawing is None else str(drawing)}
    return Result("inspect", Path(drawing or a.table), record, options=a)


@_takes(EvaluateDetectionsOptions)
def evaluate_detections(*, log: Callable[[str], None] = print, **opts: object) -> Result:
    """The nuScenes devkit's DetectionEval on a detection-results file (``supbench evaluate-detections``);
    ``path``: the metrics JSON written, ``record``: its content (``car``, ``mean_ap``, ``nd_score``, ...).

    Raises ``DetectionEvalError`` for bad input.
    """
    from supnerf_bench.export.detection_eval import evaluate_detections as evaluate

    a = _resolve("evaluate-detections", opts)
    m = evaluate(a.detections, a.dataroot, a.version, a.eval_set, restrict=a.restrict, out=a.out)
    return Result("evaluate-detections", Path(m["out"]), m, options=a)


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

    spec = _run_options()
    unknown = sorted(set(opts) - set(spec))
    if unknown:
        raise TypeError(f"run(): unknown option {unknown[0]!r}; the valid ones: {', '.join(sorted(spec))}")
    if opts.get("out") is None:
        raise TypeError("run(): missing the required option 'out' (--out)")
    a = argparse.Namespace(out=opts["out"], quiet=bool(opts.get("quiet", False)), config=opts.get("config"))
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
    return Result("run", Path(a.out), record, options=cfg)


@_takes(ExportOptions)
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
        return Result("export", Path(done["out"]), done, options=a)
    from supnerf_bench.export.mesh import MeshExportOptions, export_meshes

    mesh_options = MeshExportOptions(
        objects=a.objects,
        limit=a.max_objects,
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
    return Result("export", Path(a.out), index, options=a)


@_takes(ReportOptions)
def report(*, log: Callable[[str], None] = print, **opts: object) -> Result:
    """The paper's tables, plots and published numbers from run folders (``supbench report``); ``path``: the
    report folder (``index.html``, ``README.md``, ``tables/``, ``plots/``).

    ``results``, ``detection_eval`` and ``exports`` take a list (or one path). Raises ``ReportError``,
    ``FileNotFoundError`` or ``ValueError`` for bad input.
    """
    from supnerf_bench.report import ReportConfig, write_report

    a = _resolve("report", opts)
    # One field per option, the same names (tests/test_command_options.py): nothing to map by hand.
    written = write_report(ReportConfig(**{f.name: getattr(a, f.name) for f in dataclass_fields(a)}), log=log)
    return Result("report", Path(a.out), written if isinstance(written, dict) else {}, options=a)


__all__ = [
    "COMMANDS",
    "Option",
    "Result",
    "curate",
    "evaluate_detections",
    "export",
    "inspect_table",
    "load_results",
    "load_table",
    "masks",
    "options",
    "report",
    "run",
    "synth",
    "train",
    "train_masks",
]


# --- the docs' option tables ----------------------------------------------------------------------------------------


def options_table(command: str) -> str:
    """The options of ``command`` as the Markdown table its docs page carries (generated, never typed: see
    :func:`update_docs_tables`). ``curate`` and ``masks``: nuScenes' options, with each dataset's splits."""
    if command == "run":
        from supnerf_bench.run.config import SECTIONS

        rows = [
            "| option | type | default | meaning |",
            "|---|---|---|---|",
            f"| `--out` | text | required | {_RUN_OUT_HELP} |",
            f"| `--quiet` | bool | | {_QUIET_HELP} |",
            "| `--config RUN.yaml` | path | | a run configuration file (its sections as below; or a run folder's "
            "run.json); the options given on the command line override it |",
        ]
        for section in SECTIONS.values():
            rows += options_markdown(section).splitlines()[2:]
        return "\n".join(rows) + "\n"
    cls = _options_class(command)
    dataset = "nuscenes" if command in ("curate", "masks") else None
    text = options_markdown(cls, dataset)
    if dataset:
        splits = CURATE_SPLITS if command == "curate" else {k: v[0] for k, v in MASKS_SPLITS.items()}
        text += "\nSplits: " + "; ".join(f"{d} {', '.join(s)}" for d, s in splits.items()) + ".\n"
    return text


_TABLE_MARK = "<!-- options of `supbench {command}`: generated from its declaration (api.update_docs_tables) -->"
_TABLE_END = "<!-- end of the generated options -->"


def update_docs_tables(docs: str | Path, check: bool = False) -> list[str]:
    """Rewrite the generated option table of every command in the pages of ``docs`` that carry its marker;
    with ``check``, write nothing and return the commands whose table is stale (or missing)."""
    stale = []
    for command in COMMANDS:
        mark = _TABLE_MARK.format(command=command)
        pages = [p for p in sorted(Path(docs).glob("*.md")) if mark in p.read_text()]
        if not pages:
            stale.append(command)
            continue
        for page in pages:
            text = page.read_text()
            start = text.index(mark) + len(mark)
            end = text.index(_TABLE_END, start)
            new = text[:start] + "\n" + options_table(command) + text[end:]
            if new != text:
                stale.append(command)
                if not check:
                    page.write_text(new)
    return stale
