"""The predictor interface: a protocol loads a method on an object table, its predictor predicts batches.

:func:`supnerf_bench.run.driver.run` is the one driver (select objects, fingerprint, resume, batches,
parts, renders, cross-view, summary, ``run.json``) and :mod:`supnerf_bench.evaluation.evaluator` the
one evaluator. Between them:

* a :class:`Protocol` says which checkpoints it runs (:meth:`~Protocol.recognises`) and loads one
  (:meth:`~Protocol.load`) into a :class:`Predictor`;
* a :class:`Predictor` predicts a batch of objects into per-object estimates at each recorded
  iteration (:meth:`~Predictor.predict`, :class:`~supnerf_bench.evaluation.estimates.BatchEstimates`),
  from start poses decided per object by :func:`~supnerf_bench.evaluation.starts.decide_starts`; it
  never computes a metric. What an export needs (the network of a checkpoint, an object's field, its
  renders from other views) the protocol gives: :meth:`~Protocol.load_model`, :meth:`~Protocol.field`,
  :meth:`~Protocol.render_views`.

A protocol never reads the run's options by name outside its own: options are declared once with the
protocols that accept them (:mod:`supnerf_bench.run.config`), which refuses the others and derives the
fingerprint. A method from outside the package brings its own protocol through the registry
(:mod:`supnerf_bench.protocols.registry`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from supnerf_bench.evaluation.estimates import BatchEstimates, CrossViewEstimate
from supnerf_bench.evaluation.starts import StartPose
from supnerf_bench.fileio import CheckpointFile

Progress = Callable[[float], None]  # the share of one batch's work done, in (0, 1]


def checkpoint_path(checkpoint: str | Path) -> Path:
    """The checkpoint file of ``checkpoint`` (a file, or a training folder)."""
    p = Path(checkpoint)
    return p / "checkpoint.pt" if p.is_dir() else p


def check_device(device: str) -> None:
    """``device`` must be ``cpu``, or ``cuda``/``cuda:N`` on a machine that has that GPU."""
    if device == "cpu":
        return
    if device == "cuda" or (device.startswith("cuda:") and device[5:].isdigit()):
        if not torch.cuda.is_available():
            raise ValueError(f"--device {device}: no CUDA GPU is available on this machine (use --device cpu)")
        if device != "cuda" and int(device[5:]) >= torch.cuda.device_count():
            raise ValueError(f"--device {device}: this machine has {torch.cuda.device_count()} CUDA GPU(s)")
        return
    raise ValueError(f"--device {device!r}: cpu, cuda or cuda:N")


def resolve_iterations(cfg: Any, default_iters: int, default_record: tuple[int, ...]) -> tuple[int, tuple[int, ...]]:
    """``--iters`` and ``--record`` of ``cfg``, or the method's defaults, checked against each other."""
    c = cfg.common
    iters = default_iters if c.iters is None else c.iters
    if iters < 0:
        raise ValueError(f"--iters {iters}: must be 0 or more")
    if c.record is None:
        # Default iterations beyond a shorter --iters are simply not reached.
        return iters, tuple(k for k in sorted(set(default_record)) if k <= iters) or (0,)
    bad = [k for k in c.record if k < 0 or k > iters]
    if bad or not c.record:
        raise ValueError(
            f"--record {','.join(map(str, c.record))}: iterations must lie in 0..{iters} "
            f"(--iters {iters}); {bad[0] if bad else 'none given'} does not"
        )
    return iters, tuple(sorted(set(c.record)))


def resolve_init(
    cfg: Any, default_init: str, accepted: tuple[str, ...] = ("random", "gt", "detections")
) -> tuple[str, Any]:
    """The initial pose of ``cfg`` (or the method's) and, for ``detections``, the loaded detections.

    ``accepted``: the starts the protocol can run (``pose-network`` is the toolkit protocol's alone).
    """
    init = cfg.common.init or default_init
    if init not in accepted:
        raise ValueError(f"--init {init!r}: this protocol runs {', '.join(accepted)}")
    if getattr(cfg.common, "pose_network", None) and init != "pose-network":
        raise ValueError(f"--pose-network: only with --init pose-network (this run starts from {init})")
    if init != "detections":
        return init, None
    from supnerf_bench.evaluation.starts import load_detections

    if cfg.common.detections is None:
        raise ValueError(
            "--init detections needs --detections PATH: a nuScenes detection-results JSON (the synthetic "
            "world's <world>/<dataset>/detections/fcos3d_simulated.json) or the authors' per-image folder "
            "<dataroot>/pred_det3d/<CHANNEL>/<image>.json (the world writes <world>/<dataset>/pred_det3d)"
        )
    return init, load_detections(cfg.common.detections)


def load_run_table(cfg: Any, input_size: int = 128):
    """The object table of ``cfg``; an empty one is an error before anything is written."""
    from supnerf_bench.models.data import ObjectTable

    table = ObjectTable(cfg.common.data, input_size=input_size)
    if len(table) == 0:
        raise ValueError(
            f"{cfg.common.data}: the object table has no rows (see its manifest.json for what the rules removed)"
        )
    return table


class Predictor(ABC):
    """A method loaded on an object table (one run's model, table, detections and schedule).

    Attributes every predictor sets: ``table`` (:class:`~supnerf_bench.models.data.ObjectTable`),
    ``iters`` (AdamW steps after FF), ``record`` (the recorded iterations), ``init`` (random,
    detections or gt), ``detections`` (the loaded ones, or None), ``seed``, ``method``.
    """

    table: Any
    iters: int
    record: tuple[int, ...]
    init: str
    detections: Any = None
    seed: int = 0
    method: str = ""
    #: A line the driver prints before the run (an emulated bfloat16, say), or None.
    warning: str | None = None
    #: Objects whose FF and final renders are saved for the report (0: none).
    rendered_objects: ClassVar[int] = 0
    #: How its rows count iterations and define metrics (``run.json``'s ``conventions``).
    conventions: ClassVar[dict[str, str]] = {}

    @abstractmethod
    def predict(self, indices: list[int], starts: list[StartPose], progress: Progress | None = None) -> BatchEstimates:
        """Estimates of the table rows ``indices`` as one batch, started from ``starts`` (one per row),
        at every recorded iteration; ``progress(share)`` as the batch's work advances."""

    @abstractmethod
    def describe(self, objects: int, done: int, cfg: Any) -> str:
        """The run's first log line."""

    def resolved(self) -> dict:
        """What the options resolved to for this checkpoint (``run_settings.json``'s ``resolved``: the
        defaults a checkpoint supplies, for a reader; the fingerprint covers the options and inputs)."""
        return {"iters": self.iters, "record": list(self.record), "init": self.init}

    def model_card(self) -> dict:
        """What the report needs of the model (``run.json``'s ``model``), so it never opens the checkpoint."""
        return {"method": self.method, "config_sections": None, "parameters": None}

    def run_fields(self) -> dict:
        """Fields of ``run.json`` particular to the protocol (after the common ones)."""
        return {}

    def render_grid(self) -> int:
        """The side of the square render grid of a saved render."""
        raise NotImplementedError(f"{type(self).__name__} keeps no renders")

    def cross_view(self, results: Any) -> Iterator[tuple[CrossViewEstimate, list[dict]]]:
        """For PSNR-C / DE-C: each view's codes (from the ``results`` table) rendered into the other views of
        its instance with their true poses, with those views' table rows. Default: none."""
        return iter(())


def cross_view_pairs(results: Any) -> Iterator[tuple[str, int, Any, int, list[int]]]:
    """What a :meth:`Predictor.cross_view` renders (PSNR-C / DE-C): for each instance and recorded
    iteration with two or more views in ``results`` (a result table), each view in turn as the source
    and the others as its targets: ``(instance_id, iteration, group, source, targets)``, ``group`` the
    instance's rows at that iteration and ``source`` / ``targets`` positions in it."""
    for (inst, k), g in results.groupby(["instance_id", "iteration"]):
        if len(g) < 2:
            continue
        for s in range(len(g)):
            yield str(inst), int(k), g, s, [t for t in range(len(g)) if t != s]


@dataclass
class ObjectField:
    """One object's refined field in object-frame metres (what the mesh export evaluates).

    Attributes:
        density: ``points [P, 3] -> sigma [P]`` (per metre; 0 outside the rendered region).
        colour: ``(points [P, 3], view directions [P, 3]) -> rgb [P, 3]`` in [0, 1].
        half_extent: ``[3]`` half sizes of the box the grid covers (the rendered region's).
        region: what that region is (for ``export.json``).
    """

    density: Callable[[np.ndarray], np.ndarray]
    colour: Callable[[np.ndarray, np.ndarray], np.ndarray]
    half_extent: np.ndarray
    region: str


class Protocol(ABC):
    """One way of running checkpoints of one kind (see the module docstring)."""

    name: ClassVar[str]
    engines: ClassVar[tuple[str, ...]] = ("local", "ray")
    cpu_only: ClassVar[bool] = False
    #: Progress-bar and log suffix, e.g. " (release)".
    label: ClassVar[str] = ""
    #: Added to the refusal of another protocol's option.
    foreign_hint: ClassVar[str] = ""

    @abstractmethod
    def recognises(self, checkpoint: CheckpointFile) -> bool:
        """Whether ``checkpoint`` (read once by the driver) is a file this protocol runs."""

    @abstractmethod
    def load(self, cfg: Any, checkpoint: CheckpointFile) -> Predictor:
        """The predictor of ``checkpoint`` on ``cfg``'s table; everything checked before any write."""

    def check(self, cfg: Any) -> None:
        """Engine and device checks of ``cfg`` for this protocol (one ``ValueError`` naming the option)."""
        c = cfg.common
        if c.engine not in self.engines:
            raise ValueError(
                f"--engine {c.engine}: the {self.name} protocol runs with the local engine in this version"
            )
        check_device(c.device)
        if self.cpu_only and c.device != "cpu":
            raise ValueError(f"--device {c.device}: the {self.name} protocol runs on the CPU in this version")

    def default_workers(self, cfg: Any, cores: int) -> int | None:
        """Local worker processes when ``--workers`` is not given (None: this process)."""
        return None

    def batch_size(self, cfg: Any, size: int) -> int:
        """Objects per batch given the driver's choice ``size`` (results never depend on it)."""
        return size

    # --- what the exports use (meshes, turntables), from a run's codes --------------------------

    def load_model(self, path: Path, trust: bool = False, loaded: CheckpointFile | None = None) -> Any:
        """The network of a checkpoint, in float32 on the CPU, for :meth:`field` and :meth:`render_views`."""
        raise NotImplementedError(f"the {self.name} protocol exports no meshes")

    def field(self, model: Any, shape_code: np.ndarray, texture_code: np.ndarray, wlh: np.ndarray, sampling: str):
        """The :class:`ObjectField` of one object's codes ``[C]`` and box size ``wlh [3]``."""
        raise NotImplementedError(f"the {self.name} protocol exports no meshes")

    def render_views(self, model: Any, codes: tuple[np.ndarray, np.ndarray], wlh: np.ndarray, cameras: tuple, **kw):
        """``[n, size, size, 3]`` renders in [0, 1] of one object from the O2C ``cameras = (R [n, 3, 3],
        T [n, 3], K [3, 3], size)``; ``kw``: ``sampling``."""
        raise NotImplementedError(f"the {self.name} protocol renders no turntables")
