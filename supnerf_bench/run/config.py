"""The run configuration of ``supbench run``: one typed tree, from which the command line is generated.

Every option of a run is written once, here, as a field of a frozen dataclass with its help text
and its choices (taken from the constants that define them, never retyped):

* :class:`CommonOptions`: what every protocol reads (method, table, checkpoint, iterations,
  initial pose, selection, device, engine);
* :class:`ToolkitOptions`: the toolkit protocol's render and ablation settings;
* :class:`ReleaseOptions`: the release protocol's settings;
* :class:`TestTimeVariants`: the controlled variants of the claims experiments (toolkit protocol).

:func:`add_run_options` turns the tree into ``argparse`` options, :meth:`RunConfig.from_sources`
resolves defaults, a ``--config`` YAML file of the same tree, and the options given on the command
line (in that order of precedence, the command line last), and :meth:`RunConfig.check` validates
the result once, before any model is built. The run folder stores the resolved tree
(``run.json``'s ``config``). This module needs no torch: every ``supbench`` command builds the
parser.
"""

from __future__ import annotations

import argparse
import math
import typing
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import ClassVar, Literal, get_args

from supnerf_bench.evaluation.starts import MATCH_RULES, MatchRule
from supnerf_bench.models.registry import method_names
from supnerf_bench.options import INPUT, add_field_argument, convert_value, device_type, flag_of, load_yaml_file, option
from supnerf_bench.protocols.release_options import ReleaseOptions
from supnerf_bench.protocols.toolkit_options import (  # noqa: F401 (the variants' choices, where they were)
    BOX_CODES,
    DEPTH_METRICS,
    ENCODER_BN,
    INIT_AXES,
    POSE_FRAMES,
    POSE_TRANSLATIONS,
    PRECISIONS,
    ROTATION_UPDATES,
    TEST_TIME_POSE_MODULES,
    TestTimeVariants,
    ToolkitOptions,
)

# The built-in protocols (a method from a plugin brings its own): those of the option sections.
PROTOCOLS = tuple(dict.fromkeys(p for s in (ToolkitOptions, ReleaseOptions) for p in s.protocols))

Init = Literal["random", "detections", "gt", "pose-network"]
INITS: tuple[str, ...] = get_args(Init)
Engine = Literal["local", "ray"]
ENGINES: tuple[str, ...] = get_args(Engine)


@dataclass(frozen=True)
class CommonOptions:
    """Options every protocol reads."""

    protocols: ClassVar[tuple[str, ...] | None] = None
    title: ClassVar[str | None] = None

    method: str = option(None, "method of the model zoo (required)", tuple(method_names()), results=True)
    data: str | None = option(
        None,
        "object table folder (default: the synthetic nuScenes val split)",
        results=INPUT,
        input_key="data_manifest",
    )
    checkpoint: str | None = option(
        None, "checkpoint (default models/<method>-demo.pt)", results=INPUT, input_key="checkpoint_sha256"
    )
    iters: int | None = option(None, "test-time iterations (default 50)", results=True)
    record: tuple[int, ...] | None = option(None, "iterations to record, e.g. 0,20,50", results=True)
    init: Init | None = option(None, "initial pose (default: the method's)", INITS, results=True)
    detections: str | None = option(
        None,
        "for --init detections: a nuScenes detection-results JSON, or the authors' per-image FCOS3D outputs "
        "(a pred_det3d folder, a dataroot holding one, or KITTI's training/pred)",
        results=INPUT,
        input_key="detections_sha256",
    )
    pose_network: str | None = option(
        None,
        "for --init pose-network: a toolkit checkpoint with a pose module (supbench train --method pnet, the "
        "paper's PNet = E + P; any SUP-NeRF checkpoint too) whose FF pose, from each object's random start, starts "
        "the method (default models/pnet-demo.pt)",
        metavar="CHECKPOINT",
        results=INPUT,
        input_key="pose_network_sha256",
    )
    match_radius: float = option(
        2.0,
        "for --init detections from a results file: the largest distance (m) between a detection's centre and the "
        "object's for a match (nuScenes' 2 m threshold; farther cars are detected less precisely)",
        metavar="M",
        results=True,
    )
    match_rule: MatchRule = option(
        "centre",
        "for --init detections from a results file: centre (the nearest detection centre within --match-radius of "
        "the object's true centre, nuScenes' matching) or mask-iou (the authors' association: the detection whose "
        "projected box overlaps the target mask most; no ground truth used)",
        MATCH_RULES,
        results=True,
    )
    objects: str | None = option(
        None,
        "only the objects of an index in the authors' format (e.g. their nusc.*.json, or the "
        "objects_index.json that curate writes); entries not in the table are counted",
        metavar="INDEX.json",
        results=INPUT,
        input_key="objects_index",
    )
    limit: int | None = option(None, "evaluate N objects drawn with --seed", results=True)
    seed: int = option(0, "seed of the object sample and the random initial poses", results=True)
    device: str = option("cpu", "cpu, cuda or cuda:N", results=device_type)
    batch_size: int = option(8, "objects per batch (results do not depend on it)", results=False)
    engine: Engine = option(
        "local", "local (this process) or ray (batches as Ray tasks; same results table)", ENGINES, results=False
    )
    workers: int | None = option(
        None,
        "local engine: evaluate the batches in N processes of one thread each (on the CPU; batches are "
        "then at most objects/N); --engine ray: CPUs of the local Ray instance",
        results=False,
    )
    protocol: str | None = option(
        None,
        "toolkit (the paper's text, our corrected metrics) or release (the authors' code, step by step; "
        "for their checkpoints). Default: the one the checkpoint file is made for",
        PROTOCOLS,
        results=False,
    )
    trust_checkpoint: bool = option(
        False,
        "DANGEROUS: load a checkpoint that holds arbitrary Python objects (a pickle can run any code); "
        "only for files you made or trust",
        results=False,
    )


def accepting_protocols(section: str, f: typing.Any) -> tuple[str, ...] | None:
    """The protocols that accept option ``f`` of ``section``: its own declaration, else its section's
    (``protocols`` of the section class; None: every protocol, a plugin method's included)."""
    declared = f.metadata.get("protocols")
    return declared if declared is not None else SECTIONS[section].protocols


def declared_options() -> list[tuple[str, typing.Any]]:
    """Every run option as ``(section, field)``, in the tree's order."""
    return [(name, f) for name, section in SECTIONS.items() for f in fields(section)]


@dataclass(frozen=True)
class RunConfig:
    """The whole configuration of one run (hashable: a Ray worker keys its loaded context by it)."""

    common: CommonOptions = CommonOptions()
    toolkit: ToolkitOptions = ToolkitOptions()
    release: ReleaseOptions = ReleaseOptions()
    variants: TestTimeVariants = TestTimeVariants()

    @classmethod
    def from_flat(cls, **options: object) -> RunConfig:
        """The tree from keyword options named as the fields (``run_benchmark``'s keywords); ``variants`` may be
        given whole. An unknown name is a ``TypeError`` naming it, as for any keyword argument."""
        variants = options.pop("variants", None)
        sections: dict[str, dict[str, object]] = {name: {} for name in SECTIONS}
        owner = {f.name: name for name, section in SECTIONS.items() for f in fields(section)}
        for key, value in options.items():
            if key not in owner:
                raise TypeError(f"unknown run option {key!r}")
            sections[owner[key]][key] = value
        built = {name: _build(SECTIONS[name], values) for name, values in sections.items()}
        if variants is not None:
            if not isinstance(variants, TestTimeVariants):
                raise TypeError("variants: a TestTimeVariants")
            built["variants"] = replace(variants, **{k: v for k, v in sections["variants"].items()})
        return cls(**built)  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls, tree: dict, source: str = "config") -> RunConfig:
        """The tree from its dict form (``{"common": {...}, <section>: {...}, ...}``), every name checked."""
        if isinstance(tree, dict) and "config" in tree and "summary" in tree:
            tree = tree["config"]  # a run folder's run.json: the options that run was given
        if not isinstance(tree, dict):
            raise ValueError(f"{source}: a run configuration is a mapping of sections {', '.join(SECTIONS)}")
        unknown = sorted(set(tree) - set(SECTIONS))
        if unknown:
            raise ValueError(f"{source}: unknown section {unknown[0]!r} (sections: {', '.join(SECTIONS)})")
        built = {}
        for name, section in SECTIONS.items():
            values = tree.get(name) or {}
            if not isinstance(values, dict):
                raise ValueError(f"{source} [{name}]: a mapping of option names to values")
            names = {f.name for f in fields(section)}
            bad = sorted(set(values) - names)
            if bad:
                raise ValueError(f"{source} [{name}]: unknown option {bad[0]!r} (options: {', '.join(sorted(names))})")
            built[name] = _build(section, values)
        return cls(**built)

    @classmethod
    def from_yaml(cls, path: str | Path) -> RunConfig:
        """The tree of a ``--config`` YAML file."""
        return cls.from_dict(load_yaml_file(path), source=f"--config {Path(path)}")

    @classmethod
    def from_sources(cls, given: dict[str, object], config_file: str | Path | None = None) -> RunConfig:
        """Defaults, then the ``--config`` file, then the options given on the command line (``given``:
        only those the user typed, by field name)."""
        base = cls.from_yaml(config_file) if config_file else cls()
        tree = base.to_dict()
        owner = {f.name: name for name, section in SECTIONS.items() for f in fields(section)}
        for key, value in given.items():
            tree[owner[key]][key] = value
        return cls.from_dict(tree, source="supbench run")

    def to_dict(self) -> dict:
        """The tree as plain JSON/YAML values (``record`` as a list)."""
        out = {}
        for name in SECTIONS:
            values = asdict(getattr(self, name))
            out[name] = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
        return out

    def non_default(self, section: str) -> dict[str, object]:
        """The options of ``section`` that differ from their defaults."""
        current, default = getattr(self, section), SECTIONS[section]()
        return {
            f.name: getattr(current, f.name)
            for f in fields(current)
            if getattr(current, f.name) != getattr(default, f.name)
        }

    def refuse_options_not_of(self, protocol: str, hint: str = "") -> None:
        """A non-default option that ``protocol`` does not accept (its declaration says which do): one
        ``ValueError`` naming the option and the protocols it belongs to (``hint`` added)."""
        for section, f in declared_options():
            allowed = accepting_protocols(section, f)
            if allowed is None or protocol in allowed:
                continue
            if getattr(getattr(self, section), f.name) != f.default:
                raise ValueError(f"{flag_of(f)}: an option of the {' and '.join(allowed)} protocol{hint}")

    def settings(self, protocol: str, inputs: dict[str, object], resolved: dict) -> dict:
        """What decides this run's results (``run_settings.json``; its SHA-256 stamps every part), derived
        from the declarations: every option that changes results and that ``protocol`` accepts (the
        variants as one section), each :data:`INPUT` option by the content fingerprint the driver read
        (``inputs``, by ``input_key``: a missing one is an error, never a silent gap), and what the
        options ``resolved`` to for this checkpoint (the predictor's, overriding the raw values it
        resolves). Nothing here is listed by hand."""
        from supnerf_bench.run.folder import FORMAT_VERSION

        out: dict[str, object] = {"format_version": FORMAT_VERSION, "protocol": protocol}
        for section, f in declared_options():
            kind, allowed = f.metadata["results"], accepting_protocols(section, f)
            if kind is False or (allowed is not None and protocol not in allowed):
                continue
            value = getattr(getattr(self, section), f.name)
            if kind == INPUT:
                out[f.metadata["input_key"]] = None if value is None else inputs[f.metadata["input_key"]]
                continue
            value = kind(value) if callable(kind) else value
            value = list(value) if isinstance(value, tuple) else value
            if section == "variants":
                out.setdefault("variants", {})[f.name] = value  # type: ignore[union-attr]
            else:
                out[f.name] = value
        return {**out, **resolved}

    def check(self) -> None:
        """Every option in range and among its choices: one ``ValueError`` naming the option, before anything is
        loaded or written."""
        c, t = self.common, self.toolkit
        if not c.method:
            raise ValueError("--method: required")
        for section in SECTIONS:
            current = getattr(self, section)
            for f in fields(current):
                value, allowed = getattr(current, f.name), f.metadata.get("choices")
                if allowed and value is not None and value not in allowed:
                    raise ValueError(f"{flag_of(f)} {value!r}: one of {', '.join(allowed)}")
        if not c.batch_size >= 1:
            raise ValueError(f"--batch-size {c.batch_size}: must be at least 1")
        if c.limit is not None and not c.limit >= 1:
            raise ValueError(f"--limit {c.limit}: must be at least 1")
        if c.workers is not None and not c.workers >= 1:
            raise ValueError(f"--workers {c.workers}: must be at least 1")
        if c.iters is not None and not c.iters >= 0:
            raise ValueError(f"--iters {c.iters}: must be 0 or more")
        if not c.seed >= 0:
            raise ValueError(f"--seed {c.seed}: must be 0 or more")
        if not (math.isfinite(c.match_radius) and c.match_radius > 0):
            raise ValueError(f"--match-radius {c.match_radius}: must be a positive number of metres")
        if t.min_weight is not None and not (math.isfinite(t.min_weight) and t.min_weight >= 0):
            raise ValueError(f"--min-weight {t.min_weight}: must be a finite number, 0 or more (e.g. 1e-4)")
        # 0 is a real ablation: FF keeps the initial pose (feed_forward uses the refiner's last step, if any).
        if t.refiner_iterations is not None and not t.refiner_iterations >= 0:
            raise ValueError(
                f"--refiner-iterations {t.refiner_iterations}: must be 0 or more (0: the initial pose is kept)"
            )
        self.variants.check_ranges()


# The sections of the tree, by name: derived from RunConfig's fields (each a section class that says
# which protocols accept its options and its title in --help).
SECTIONS: dict[str, type] = {f.name: type(f.default) for f in fields(RunConfig)}


def _build(section: type, values: dict[str, object]) -> object:
    """One section from ``values`` (field name -> raw value), each converted to its field's type."""
    converted = {}
    for f in fields(section):
        if f.name in values:
            converted[f.name] = convert_value(section, f, values[f.name])
    return section(**converted)


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """The ``supbench run`` options, generated from the config tree.

    Every option's default is ``argparse.SUPPRESS``: the namespace holds only what was typed, so
    that :meth:`RunConfig.from_sources` lets a ``--config`` file fill the rest.
    """
    parser.add_argument(
        "--config",
        default=None,
        metavar="RUN.yaml",
        help=f"a run configuration file (sections {', '.join(SECTIONS)}; or a run folder's run.json; the "
        "options given here override it)",
    )
    for section in SECTIONS.values():
        group = parser if section.title is None else parser.add_argument_group(section.title)
        for f in fields(section):
            add_field_argument(group, section, f)


def given_options(args: argparse.Namespace) -> dict[str, object]:
    """The run options typed on the command line (by field name), from a namespace of :func:`add_run_options`."""
    names = {f.name for section in SECTIONS.values() for f in fields(section)}
    return {k: v for k, v in vars(args).items() if k in names}
