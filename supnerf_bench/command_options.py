"""The options of every ``supbench`` command but ``run``, declared once (``run``: :mod:`supnerf_bench.run.config`).

One frozen dataclass per command; each field is one option, with its type, default, help and choices
(:func:`~supnerf_bench.options.command_option`). The command line (``add_options``), the Python API's
keyword arguments (:mod:`supnerf_bench.api`), the ``--config FILE`` of every command and the option table
on each command's docs page are generated from these classes, so an option is written in one place.

One meaning per flag name across commands: ``--workers`` is processes (``run``, ``curate``: or a Ray
instance's CPUs with ``--engine ray``; ``synth``), ``--limit N`` is N objects drawn with ``--seed``
(``curate``, ``run``), ``--results`` a result folder of ``supbench run`` (``report``; ``export``'s alias
of ``--run``), ``--detections`` a nuScenes detection-results file (``run``, ``evaluate-detections``),
``--config`` a file of the command's own options. The flags that meant something else were renamed,
their former names still accepted with a warning: ``masks --workers`` is ``--decode-threads``, ``masks
--limit`` is ``--max-images``, ``export --limit`` is ``--max-objects``, ``evaluate-detections --results``
is ``--detections``, and ``train --config`` (a model card) is ``--card``.

Needs no torch: every command builds its parser from here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from supnerf_bench.options import command_option as opt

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
REPORT_FORMATS = ("md", "tex", "csv", "html")
DETECTOR_ARCHS = ("maskrcnn_resnet50_fpn", "maskrcnn_resnet50_fpn_v2", "maskrcnn_demo")
POSE_MODULES = ("refiner", "direct", "pnp", "none")


@dataclass(frozen=True)
class SynthOptions:
    """``supbench synth``: write the embedded synthetic world."""

    command: ClassVar[str] = "synth"
    out: str | None = opt(None, "output folder (gets nuscenes/, kitti/, waymo/)", required=True)
    seed: int = opt(0, "world seed")
    scale: str = opt(
        "mini",
        "mini, train or varied (the demo models' train world: more scenes, three camera rigs)",
        ("mini", "train", "varied"),
    )
    workers: int | None = opt(None, "processes (default: CPU count)")
    datasets: tuple[str, ...] = opt(("nuscenes", "kitti", "waymo"), "comma-separated subset to write", DATASETS)
    pred_instance: bool = opt(False, "also write the nuScenes and KITTI masks in the authors' pred_instance layouts")
    nuscenes_split: str | None = opt(
        None,
        "write only the nuScenes scenes of this devkit split (e.g. val; the same scenes as in the whole world)",
        metavar="SPLIT",
    )
    quiet: bool = opt(False, "no progress bars")


@dataclass(frozen=True)
class CurateOptions:
    """``supbench curate <dataset>``: a dataset split into an object table."""

    command: ClassVar[str] = "curate"
    dataroot: str | None = opt(None, "dataset root folder", aliases=("--root",))
    version: str | None = opt(None, "version folder, e.g. v1.0-trainval", datasets=("nuscenes",))
    split: str | None = opt(None, "split to curate (default: the dataset's own, val or validation)")
    masks: str | None = opt(None, "masks table (.jsonl/.parquet) or pred_instance folder")
    out: str | None = opt(None, "output folder (default data/curated/<dataset>-<split>)")
    recipe: str | None = opt(None, "recipe YAML (default curation/{dataset}.yaml)")
    workers: int | None = opt(
        None, "processes (with --engine ray: CPUs of the local Ray instance; default: CPUs, at most 8)"
    )
    engine: str = opt("local", "local processes or Ray tasks", ("local", "ray"))
    on_error: str = opt(
        "error", "a bad record: stop with an error naming it, or skip it and count it", ("error", "skip")
    )
    limit: int | None = opt(None, "keep N random objects (with --seed)")
    seed: int = opt(0, "seed of --limit's draw")
    box2d: str = opt("mask", "box the ROI crop is cut around", ("gt", "mask"))
    overwrite: bool = opt(False, "rebuild --out from scratch when it holds a table made from other inputs")
    strict: bool = opt(False, "make a masks source that covers under half of the split's images an error")
    quiet: bool = opt(False, "no progress bars")

    @staticmethod
    def dataset_choices(dataset: str) -> dict[str, tuple[str, ...]]:
        return {"split": CURATE_SPLITS[dataset]}


@dataclass(frozen=True)
class MasksOptions:
    """``supbench masks <dataset>``: a Mask R-CNN over a split, into the canonical masks table."""

    command: ClassVar[str] = "masks"
    dataroot: str | None = opt(None, "dataset root folder", aliases=("--root",))
    version: str | None = opt(None, "version folder, e.g. v1.0-trainval", datasets=("nuscenes",))
    split: str | None = opt(None, "split to run over")
    cameras: tuple[str, ...] | None = opt(
        None, "comma-separated cameras (default: all; nuScenes CAM_* names, Waymo numbers 1-5)"
    )
    out: str | None = opt(None, "masks table to write (.parquet or .jsonl); reruns resume", required=True)
    weights: str | None = opt(
        None,
        "weights file: torchvision's COCO Mask R-CNN file, or the demo detector (default "
        "models/maskrcnn-demo.pt); never downloaded",
    )
    arch: str | None = opt(None, "network (default: the one the weights file states or fits)", DETECTOR_ARCHS)
    score_threshold: float = opt(
        0.5, "keep instances of at least this score (default 0.5, the paper's Mask R-CNN setting)"
    )
    classes: tuple[str, ...] | None = opt(
        None,
        "comma-separated class names to keep, or 'all' (default: COCO's vehicle classes that the detector "
        "knows: bicycle, car, motorcycle, airplane, bus, train, truck, boat)",
        empty="names no class (give comma-separated names, e.g. car,truck, or 'all')",
    )
    device: str = opt("cpu", "cpu or cuda")
    batch_size: int = opt(2, "images per forward pass")
    decode_threads: int = opt(2, "threads decoding images ahead", renamed_from=("--workers",))
    max_images: int | None = opt(None, "keep N images, evenly spaced over the split", renamed_from=("--limit",))
    shard_size: int = opt(32, "images per shard, the unit a rerun resumes from")
    overwrite: bool = opt(False, "replace a table (or unfinished run) of other inputs")
    trust_weights: bool = opt(
        False,
        "DANGEROUS: load a weights file that holds arbitrary Python objects (a pickle can run any code); only "
        "for files you made or trust",
    )
    quiet: bool = opt(False, "no progress bars")

    @staticmethod
    def dataset_choices(dataset: str) -> dict[str, tuple[str, ...]]:
        return {"split": MASKS_SPLITS[dataset][0]}

    @staticmethod
    def dataset_defaults(dataset: str) -> dict[str, object]:
        return {"split": MASKS_SPLITS[dataset][1]}


@dataclass(frozen=True)
class TrainOptions:
    """``supbench train``: train a method of the model zoo on an object table."""

    command: ClassVar[str] = "train"
    method: str | None = opt(None, "the method (a preset of the model zoo)", required=True)
    data: str | None = opt(None, "object table folder (default: curate the synthetic train split)")
    out: str | None = opt(None, "training folder (checkpoint.pt, metrics.jsonl); reruns resume", required=True)
    card: str | None = opt(None, "a model card YAML (default models/<method>.yaml)")
    preset: str = opt("demo", "the model card's configuration", ("demo", "paper"))
    steps: int | None = opt(None, "train to this step (default: the card's)")
    seed: int | None = opt(None, "training seed (default: the card's)")
    device: str = opt("cpu", "cpu or cuda")
    no_shortcut: bool = opt(False, "ablation: no cross-task shortcut")
    pose_module: str | None = opt(None, "ablation: the pose module (direct MLP pose, corners + PnP)", POSE_MODULES)
    refiner_iterations: int | None = opt(None, "ablation: refiner iterations")
    init: str | None = opt(
        None, "fine-tune: start from the weights of this checkpoint (same network), fresh optimiser", metavar="CKPT"
    )
    quiet: bool = opt(False, "no progress bars")

    @staticmethod
    def dynamic_choices() -> dict[str, tuple[str, ...]]:
        from supnerf_bench.models.registry import METHODS

        return {"method": tuple(sorted(METHODS))}


@dataclass(frozen=True)
class TrainMasksOptions:
    """``supbench train-masks``: train the small demo Mask R-CNN on a split with exact instance masks."""

    command: ClassVar[str] = "train-masks"
    dataroot: str | None = opt(
        None, "nuScenes dataroot (default: the embedded synthetic world's, with its exact masks)"
    )
    version: str | None = opt(None, "version folder (default: the dataroot's only v1.0-*)")
    split: str = opt("train", "split to train on")
    gt_masks: str | None = opt(None, "masks table of the true instances (default <dataroot>/instance_masks_gt.jsonl)")
    out: str | None = opt(
        None, "training folder (checkpoint.pt, metrics.jsonl, detector.pt); reruns resume", required=True
    )
    steps: int | None = opt(None, "optimiser steps (default 700)")
    batch_size: int | None = opt(None, "images per step (default 2)")
    seed: int = opt(0, "training seed")
    threads: int | None = opt(None, "CPU threads of torch (default: torch's)")
    quiet: bool = opt(False, "no progress bars")


@dataclass(frozen=True)
class InspectOptions:
    """``supbench inspect``: an object table's counts, and one object drawn."""

    command: ClassVar[str] = "inspect"
    table: str | None = opt(None, "object table folder (with manifest.json)", required=True, positional=True)
    object: str | None = opt(None, "object_id to draw")
    png: str | None = opt(None, "where to draw it (default object.png when --object is given)")


@dataclass(frozen=True)
class ExportOptions:
    """``supbench export``: a run's refined boxes as nuScenes detection results, or its objects as meshes."""

    command: ClassVar[str] = "export"
    run: str | None = opt(
        None, "result folder of `supbench run --out`", metavar="DIR", aliases=("--results",), required=True
    )
    format: str = opt("nuscenes-detection", "what to write", ("nuscenes-detection", "mesh"))
    iteration: str | None = opt(
        None,
        "recorded iteration: FF, 20, 50 (or 20it, 50it); default FF (nuscenes-detection), last recorded (mesh)",
    )
    out: str | None = opt(None, "results JSON to write (nuscenes-detection), or a folder (mesh)", required=True)
    data: str | None = opt(None, "the run's object table, when it moved from the path in run.json", metavar="TABLE")
    objects: tuple[str, ...] | None = opt(
        None, "object ids to export (default: the first ones)", metavar="ID,...", group="--format mesh"
    )
    max_objects: int | None = opt(
        None, "at most N objects (default 3 without --objects)", renamed_from=("--limit",), group="--format mesh"
    )
    frame: str = opt(
        "object",
        "object frame, camera frame by the refined pose, or the dataset's global frame",
        ("object", "camera", "world"),
        group="--format mesh",
    )
    resolution: int = opt(64, "grid cells along the longest axis", group="--format mesh")
    level: float = opt(3.0, "iso-density of the surface, per metre", group="--format mesh")
    turntable: int = opt(0, "also render N views around each object", metavar="N", group="--format mesh")
    checkpoint: str | None = opt(
        None, "the run's checkpoint, when it moved from the path in run.json", group="--format mesh"
    )
    overwrite: bool = opt(False, "replace an export of other inputs in --out", group="--format mesh")
    trust_checkpoint: bool = opt(
        False,
        "DANGEROUS: load a checkpoint that holds arbitrary Python objects (a pickle can run any code)",
        group="--format mesh",
    )


@dataclass(frozen=True)
class EvaluateDetectionsOptions:
    """``supbench evaluate-detections``: the nuScenes devkit's DetectionEval on a detection-results file."""

    command: ClassVar[str] = "evaluate-detections"
    detections: str | None = opt(
        None,
        "nuScenes detection-results JSON (e.g. of `supbench export`)",
        metavar="FILE",
        renamed_from=("--results",),
        required=True,
    )
    dataroot: str | None = opt(None, "nuScenes dataroot", required=True)
    version: str | None = opt(None, "version folder, e.g. v1.0-trainval (default: detected as `curate` does)")
    eval_set: str | None = opt(None, "devkit split, e.g. val or mini_val (or one of splits.json)", required=True)
    restrict: str | None = opt(
        None,
        "score only the annotations of this object table, or of the objects a `supbench run` folder evaluated "
        "(ground truth filtered)",
        metavar="TABLE",
    )
    out: str | None = opt(None, "metrics JSON (default: beside --detections, <stem>.eval-<set>[-restricted].json)")


@dataclass(frozen=True)
class ReportOptions:
    """``supbench report``: the paper's tables, plots and published numbers from run folders."""

    command: ClassVar[str] = "report"
    results: tuple[str, ...] = opt(
        (), "result folders of `supbench run --out` (any number, methods x datasets)", metavar="DIR", many=True
    )
    out: str | None = opt(None, "report folder (index.html, README.md, tables/, plots/)", required=True)
    # No choices here: the report stage names every unknown format at once (ReportError).
    format: tuple[str, ...] = opt(REPORT_FORMATS, "comma-separated subset of md,tex,csv,html")
    paper_reference: bool = opt(True, "rows with the paper's published numbers", ("on", "off"))
    runtime: str | None = opt(
        None, "run-time CSV of benchmarks/runtime.py (default: timings from the results)", metavar="FILE"
    )
    detection_eval: tuple[str, ...] = opt(
        (),
        'metrics files of `supbench evaluate-detections`: the "as detections" tables',
        metavar="FILE",
        many=True,
    )
    claims: str | None = opt(
        None, "write the Claims page from the folder of benchmarks/claims.py (docs/claims.md)", metavar="DIR"
    )
    exports: tuple[str, ...] = opt(
        (),
        "folders of `supbench export --format mesh` of these runs: the per-object rows link their meshes",
        metavar="DIR",
        many=True,
    )


# Every command's options class but run's (RunConfig), by command name.
COMMAND_OPTIONS: dict[str, type] = {
    cls.command: cls  # type: ignore[attr-defined]
    for cls in (
        SynthOptions,
        CurateOptions,
        MasksOptions,
        TrainOptions,
        TrainMasksOptions,
        InspectOptions,
        ExportOptions,
        EvaluateDetectionsOptions,
        ReportOptions,
    )
}
