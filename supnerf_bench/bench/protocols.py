"""The two run protocols behind one interface: what differs between the toolkit's run and the release's.

:func:`supnerf_bench.bench.runner.run` is the one driver loop (select objects, fingerprint the
settings, resume, evaluate batches, write parts and renders, cross-view, summary, ``run.json``).
A :class:`Protocol` supplies the rest:

* :meth:`~Protocol.prepare`: the model, the table, the detections and the resolved iterations;
* :meth:`~Protocol.settings`: what decides its results (the fingerprint of ``run_settings.json``,
  kept bit-for-bit as each protocol wrote it before, so old run folders still resume);
* :meth:`~Protocol.evaluate_chunks`: result rows (``RESULTS_SCHEMA``) and renders per batch;
* :meth:`~Protocol.write_cross_view`, :meth:`~Protocol.run_fields`: the folder's last files.

Each protocol declares the option sections of :class:`~supnerf_bench.bench.run_config.RunConfig`
it reads; a non-default option of another section is refused by :meth:`Protocol.refuse_foreign_options`
(no hand-written list), as are the engines and devices it does not support.

A new protocol is a subclass registered in :data:`PROTOCOLS_BY_NAME`.
"""

from __future__ import annotations

import json
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields
from functools import partial
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from supnerf_bench.bench.detections import detections_sha256, resolve_start_poses
from supnerf_bench.bench.metrics import (
    depth_error_sums,
    psnr_foreground,
    rotation_error_deg,
    translation_error_m,
)
from supnerf_bench.bench.run_config import SECTIONS, RunConfig, flag_of
from supnerf_bench.bench.run_folder import CROSS_VIEW_SCHEMA, ResultRow, read_result_parts, result_parts
from supnerf_bench.fileio import CheckpointFile, atomic_write_bytes
from supnerf_bench.models.data import ObjectBatch, ObjectTable

Chunk = list[int]  # table row indices evaluated as one batch
Render = tuple[dict, int, np.ndarray, np.ndarray]  # (table row, iteration, rgb [G*G, 3], depth [G*G])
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


def resolve_iterations(
    cfg: RunConfig, default_iters: int, default_record: tuple[int, ...]
) -> tuple[int, tuple[int, ...]]:
    """``--iters`` and ``--record`` of ``cfg``, or the protocol's defaults, checked against each other."""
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


def resolve_init(cfg: RunConfig, default_init: str) -> tuple[str, dict | None]:
    """The initial pose of ``cfg`` (or the method's) and, for ``detections``, the loaded detections."""
    init = cfg.common.init or default_init
    if init not in ("random", "gt", "detections"):
        raise ValueError(f"--init {init!r}: choose random, detections or gt")
    if init != "detections":
        return init, None
    from supnerf_bench.bench.detections import load_detections

    if cfg.common.detections is None:
        raise ValueError(
            "--init detections needs --detections PATH: a nuScenes detection-results JSON (the synthetic "
            "world's <world>/<dataset>/detections/fcos3d_simulated.json) or the authors' per-image folder "
            "<dataroot>/pred_det3d/<CHANNEL>/<image>.json (the world writes <world>/<dataset>/pred_det3d)"
        )
    return init, load_detections(cfg.common.detections)


def load_run_table(cfg: RunConfig, input_size: int = 128) -> ObjectTable:
    """The object table of ``cfg``; an empty one is an error before anything is written."""
    table = ObjectTable(cfg.common.data, input_size=input_size)
    if len(table) == 0:
        raise ValueError(
            f"{cfg.common.data}: the object table has no rows (see its manifest.json for what the rules removed)"
        )
    return table


def base_settings(run: PreparedRun, cfg: RunConfig) -> dict:
    """The settings both protocols fingerprint first, in the order they always had."""
    c = cfg.common
    return {
        "method": c.method,
        "checkpoint_sha256": run.checkpoint_sha256,
        "data_manifest": json.loads((Path(c.data) / "manifest.json").read_text())["shards"],
        "iters": run.iters,
        "record": list(run.record),
        "init": run.init,
        "detections_sha256": detections_sha256(c.detections) if c.detections else None,
    }


def write_parquet_atomic(table: pa.Table, path: Path) -> Path:
    """``table`` as Parquet at ``path``, all or nothing; a failure (a full disk) names the file."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return atomic_write_bytes(path, sink.getvalue().to_pybytes())


@dataclass
class PreparedRun:
    """What a protocol loaded for a run: its own context object, the table, and the resolved schedule."""

    context: Any
    table: ObjectTable
    iters: int
    record: tuple[int, ...]
    init: str
    checkpoint_sha256: str  # of the bytes the model was built from (the file is read once per run)


class Protocol(ABC):
    """One way of evaluating a checkpoint on an object table (see the module docstring)."""

    name: ClassVar[str]
    sections: ClassVar[tuple[str, ...]]  # the RunConfig sections it reads besides "common"
    engines: ClassVar[tuple[str, ...]] = ("local", "ray")
    cpu_only: ClassVar[bool] = False
    foreign_hint: ClassVar[str] = ""  # added to the refusal of another protocol's option
    # Objects whose FF and final renders are saved for the report (0: none).
    rendered_objects: ClassVar[int] = 0

    def refuse_foreign_options(self, cfg: RunConfig) -> None:
        """A non-default option of another protocol's section, an engine or device it lacks: one ``ValueError``."""
        c = cfg.common
        if c.engine not in self.engines:
            raise ValueError(
                f"--engine {c.engine}: the {self.name} protocol runs with the local engine in this version"
            )
        if self.cpu_only and c.device != "cpu":
            check_device(c.device)
            raise ValueError(f"--device {c.device}: the {self.name} protocol runs on the CPU in this version")
        for section in SECTIONS:
            if section == "common" or section in self.sections:
                continue
            changed = cfg.non_default(section)
            if changed:
                owner = next(p.name for p in PROTOCOLS_BY_NAME.values() if section in p.sections)
                name = next(flag_of(f) for f in fields(SECTIONS[section]) if f.name in changed)
                raise ValueError(f"{name}: an option of the {owner} protocol{self.foreign_hint}")

    @abstractmethod
    def prepare(self, cfg: RunConfig, checkpoint: CheckpointFile) -> PreparedRun:
        """Build the model of ``checkpoint`` (read once by the driver), load the table, apply the
        options; everything checked before any write."""

    @abstractmethod
    def settings(self, run: PreparedRun, cfg: RunConfig, index_info: dict | None) -> dict:
        """What decides the results (``run_settings.json``; its fingerprint stamps every part)."""

    @abstractmethod
    def describe(self, run: PreparedRun, cfg: RunConfig, objects: int, done: int) -> str:
        """The run's first log line."""

    @abstractmethod
    def evaluate_chunk(
        self, run: PreparedRun, chunk: Chunk, render_ids: frozenset[str], progress: Progress | None = None
    ) -> tuple[list[ResultRow], list[Render]]:
        """Result rows and renders of one batch (the table rows ``chunk``), in this process;
        ``progress(share)`` is called as the batch's work advances (``share`` in ``(0, 1]``)."""

    def evaluate_chunks(
        self,
        run: PreparedRun,
        cfg: RunConfig,
        chunks: list[Chunk],
        render_ids: frozenset[str],
        progress: Callable[[int, float], None] | None = None,
    ) -> Iterator[tuple[list[ResultRow], list[Render]]]:
        """Result rows and renders of each batch, in order, whichever engine computes them.

        ``progress(i, share)``: the share of batch ``i`` done, as it advances where the batch runs in
        this process (other engines report nothing before a batch's results arrive).

        Every engine runs :meth:`evaluate_chunk` on the same batches and the driver writes the parts,
        so the results table is the same: ``engine="ray"`` runs each batch as a Ray task (``workers``:
        CPUs of a local Ray instance started when none is running; one GPU per task on CUDA); the local
        engine with ``workers`` N > 1 runs them in N processes of one thread each (on a CPU, where
        the gain is in the cores, not in the batch); else in this process.
        """
        c = cfg.common
        items = [(self.name, cfg, chunk, frozenset(render_ids)) for chunk in chunks]
        if c.engine == "ray":
            from supnerf_bench.ray_engine import run_on_ray

            gpus = 1.0 if str(c.device).startswith("cuda") else 0.0
            return run_on_ray(evaluate_chunk_task, items, num_cpus=c.workers, num_gpus_per_task=gpus)
        if (c.workers or 1) > 1 and len(chunks) > 1 and c.device == "cpu":
            from supnerf_bench.parallel import map_in_order, tune_torch_worker_process

            # Fresh interpreters, not forks of this one (whose OpenMP threads a fork would deadlock on):
            # each worker prepares the run once, from the same files, for all its batches.
            return map_in_order(
                evaluate_chunk_task,
                items,
                workers=c.workers or 1,
                progress=False,
                start_method="spawn",
                initializer=tune_torch_worker_process,
            )
        return (
            self.evaluate_chunk(run, chunk, render_ids, None if progress is None else partial(progress, i))
            for i, chunk in enumerate(chunks)
        )

    @abstractmethod
    def write_cross_view(self, run: PreparedRun, cfg: RunConfig, out: Path) -> None:
        """``out/cross_view.parquet`` (written all or nothing)."""

    def render_grid(self, run: PreparedRun) -> int:
        """The side of the square render grid of a saved render."""
        raise NotImplementedError

    def run_fields(self, run: PreparedRun, cfg: RunConfig) -> dict:
        """Fields of ``run.json`` particular to the protocol (after the common ones)."""
        return {}

    @abstractmethod
    def model_card(self, run: PreparedRun) -> dict:
        """What the report needs of the model (``run.json``'s ``model``), so it never opens the checkpoint."""

    #: How the run's rows count iterations and define metrics (``run.json``'s ``conventions``).
    conventions: ClassVar[dict[str, str]] = {}


# --- the toolkit protocol ----------------------------------------------------------------------


@torch.no_grad()
def evaluate_state(
    model, table: ObjectTable, batch: ObjectBatch, state, targets: tuple, depth_metric: str = "z"
) -> dict[str, np.ndarray]:
    """Per-object metrics of ``state``: PSNR on the ROI grid, DE at the lidar points, RE, TE.

    ``depth_metric="ray"``: DE of the rendered distance along the ray (the release's convention)
    instead of the rendered z-depth, both against lidar z-depth.
    """
    uv, rgb, occ, fg = targets
    out = model.render_rays(state.shape, state.texture, state.R, state.T, batch.K, uv, batch.wlh)
    psnr = psnr_foreground(out["rgb"], rgb, fg)
    pts = [np.asarray(table.rows[int(i)]["lidar_uvz"], dtype=np.float32).reshape(-1, 3) for i in batch.index]
    p = max(1, max(len(x) for x in pts))
    lidar = np.zeros((len(pts), p, 3), dtype=np.float32)  # [B, P, 3] (u, v, z), padded
    valid = np.zeros((len(pts), p), dtype=bool)  # [B, P]
    for b, x in enumerate(pts):
        lidar[b, : len(x)] = x
        valid[b, : len(x)] = True
        if len(x) == 0:
            lidar[b, :, :2] = uv[b, 0].cpu().numpy()  # any pixel: masked out below
    lidar_t = torch.from_numpy(lidar).to(batch.K)
    depth = model.render_rays(state.shape, state.texture, state.R, state.T, batch.K, lidar_t[..., :2], batch.wlh)[
        "depth"
    ]
    if depth_metric == "ray":
        from supnerf_bench.models.rendering import camera_rays

        # The renderer's depth is z-depth (rays with z = 1): ray distance = z * |K^-1 [u, v, 1]|.
        depth = depth * torch.linalg.norm(camera_rays(lidar_t[..., :2], batch.K), dim=-1)
    de_sum, de_n = depth_error_sums(depth, lidar_t[..., 2], torch.from_numpy(valid).to(batch.K.device))
    return {
        "psnr": psnr.cpu().numpy(),
        "depth_error_sum": de_sum.cpu().numpy(),
        "depth_points": de_n.cpu().numpy(),
        "rot_error_deg": rotation_error_deg(state.R, batch.R_o2c).cpu().numpy(),
        "trans_error_m": translation_error_m(state.T, batch.T_o2c).cpu().numpy(),
        "R": state.R.reshape(-1, 9).cpu().numpy(),
        "T": state.T.cpu().numpy(),
        "shape": state.shape.cpu().numpy(),
        "texture": state.texture.cpu().numpy(),
        "render_rgb": out["rgb"].cpu().numpy(),
        "render_depth": out["depth"].cpu().numpy(),
    }


@dataclass
class ToolkitContext:
    """A loaded toolkit run: the model set up for the config, the object table, detections, resolved settings."""

    cfg: RunConfig
    model: Any  # ObjectReconstructor
    table: ObjectTable
    dets: dict | None
    iters: int
    record: tuple[int, ...]
    init: str
    checkpoint: dict | None = None  # the loaded checkpoint (its config sections and state dict)


def prepare_toolkit_context(cfg: RunConfig, checkpoint: CheckpointFile | None = None) -> ToolkitContext:
    """Load the checkpoint and the table of ``cfg``, apply its test-time ablations, check its settings.

    ``checkpoint``: the file already read (the driver's); a Ray worker reads it itself.
    """
    from supnerf_bench.bench.variants import scale_intrinsics
    from supnerf_bench.models.train import load_checkpoint

    c, t, v = cfg.common, cfg.toolkit, cfg.variants
    check_device(c.device)
    if t.precision == "tf32":  # before the model is built
        raise ValueError(
            "--precision tf32: a mode of the release protocol on CUDA; the toolkit protocol runs float32 or bfloat16"
        )
    model, ckpt = load_checkpoint(c.checkpoint, c.device, trust=c.trust_checkpoint, loaded=checkpoint)
    # autorf and autorf-fcos are one network: they differ only in the initial pose.
    family = {"autorf-fcos": "autorf"}
    if family.get(ckpt["method"], ckpt["method"]) != family.get(c.method, c.method):
        raise ValueError(f"{c.checkpoint} holds a {ckpt['method']!r} model, not {c.method!r}")
    if c.method == "autorf-fcos":
        model.cfg.init = "detections"
    model.eval()
    mcfg = model.cfg
    if t.sampling is not None:
        mcfg.render.sampling = t.sampling
    if t.min_weight is not None:
        mcfg.render.min_weight = float(t.min_weight)
    if t.precision is not None:
        mcfg.render.precision = t.precision
    model.set_decoder_precision(mcfg.render.precision)
    # Ablations at test time: PnP on the trained corner head instead of the refiner, or a
    # different number of refiner iterations.
    if t.pose_module == "pnp":
        if model.encoder.corner_head is None:
            raise ValueError(f"{c.checkpoint}: --pose-module pnp needs a model with a corner head")
        model.refiner, model.direct_pose, mcfg.pose_module = None, None, "pnp"
    elif t.pose_module not in (None, mcfg.pose_module):
        raise ValueError(f"--pose-module {t.pose_module!r} at test time: only 'pnp' can replace a trained module")
    if t.refiner_iterations is not None:
        if model.refiner is None:
            raise ValueError("--refiner-iterations needs a model with a refiner")
        model.refiner.config.iterations = t.refiner_iterations
    iters, record = resolve_iterations(cfg, mcfg.test_time.iters, mcfg.test_time.record)
    init, dets = resolve_init(cfg, mcfg.init)
    v.check(init, t.freeze_pose, model.refiner is not None)
    if model.refiner is not None:
        model.refiner.rotation_update = v.refiner_rotation_update
    table = load_run_table(cfg, mcfg.encoder.input_size)
    if v.intrinsics_scale is not None:
        scale_intrinsics(table, v.intrinsics_scale)
    return ToolkitContext(cfg, model, table, dets, iters, record, init, ckpt)


def evaluate_toolkit_chunk(
    ctx: ToolkitContext,
    chunk: Chunk,
    render_ids: frozenset[str] = frozenset(),
    progress: Progress | None = None,
) -> tuple[list[ResultRow], list[Render]]:
    """FF and test-time optimisation of the table rows ``chunk`` as one batch (``progress(share)``
    at each recorded iteration).

    Returns the result rows (``RESULTS_SCHEMA``) and the renders of the objects in ``render_ids``
    at FF and at the last recorded iteration. The same code runs in the local engine and in every
    Ray task, so both give the same table.
    """
    from supnerf_bench.bench.tto import (
        ObjectState,
        feed_forward,
        grid_targets,
        optimise,
        random_initial_poses,
    )
    from supnerf_bench.bench.variants import native_roi_scale, perturbed_initial_poses

    model, table, cfg = ctx.model, ctx.table, ctx.cfg
    c, v = cfg.common, cfg.variants
    rows = [table.rows[i] for i in chunk]
    ids = [r["object_id"] for r in rows]
    batch = table.batch(chunk).to(c.device)
    t0 = time.perf_counter()
    R0, T0 = random_initial_poses(batch, ids, c.seed)
    # Objects without a start (random init, unmatched detections) keep the random pose; unmatched
    # ones are counted in run.json.
    starts, matched = resolve_start_poses(rows, ctx.init, ctx.dets)
    for b, start in enumerate(starts):
        if start is not None:
            R0[b] = torch.as_tensor(start[0], dtype=R0.dtype)
            T0[b] = torch.as_tensor(start[1], dtype=T0.dtype)
    if v.perturbs_init:  # only with --init gt (TestTimeVariants.check)
        R0, T0 = perturbed_initial_poses(R0, T0, ids, c.seed, v)
    code_scale = native_roi_scale(table, chunk, batch.roi) if v.box_code == "pixels" else None
    ff = feed_forward(model, batch, R0, T0, encoder_bn=v.encoder_bn, code_scale=code_scale)
    targets = grid_targets(model, table, batch)
    recorded: dict[int, tuple[dict, float]] = {}

    def on_record(k: int, state: ObjectState) -> None:
        recorded[k] = (evaluate_state(model, table, batch, state, targets, v.depth_metric), time.perf_counter() - t0)
        if progress is not None and ctx.iters:
            progress(k / ctx.iters)

    optimise(
        model,
        table,
        batch,
        ff,
        ctx.iters,
        ctx.record,
        on_record,
        optimise_pose=not cfg.toolkit.freeze_pose,
        pose_frame=v.pose_frame,
        pose_translation=v.pose_translation,
    )
    out_rows, renders = [], []
    for k, (m, secs) in sorted(recorded.items()):
        for b, r in enumerate(rows):
            n = int(m["depth_points"][b])
            out_rows.append(
                ResultRow.reported_as_toolkit(
                    method=c.method,
                    dataset=r["dataset"],
                    split=r["split"],
                    object_id=r["object_id"],
                    instance_id=r["instance_id"],
                    iteration=k,
                    psnr=float(m["psnr"][b]),
                    depth_error=float(m["depth_error_sum"][b] / n) if n else float("nan"),
                    depth_error_sum=float(m["depth_error_sum"][b]),
                    depth_points=n,
                    rot_error_deg=float(m["rot_error_deg"][b]),
                    trans_error_m=float(m["trans_error_m"][b]),
                    R_o2c=m["R"][b].astype(float).tolist(),
                    T_o2c=m["T"][b].astype(float).tolist(),
                    seconds=secs / len(rows),
                    init_matched=matched[b],
                    shape_code=m["shape"][b].tolist(),
                    texture_code=m["texture"][b].tolist(),
                    protocol="toolkit",
                )
            )
            if (k == 0 or k == max(recorded)) and r["object_id"] in render_ids:
                renders.append((r, k, m["render_rgb"][b], m["render_depth"][b]))
    return out_rows, renders


# A worker process or a Ray worker (prepared there, once) keeps the prepared run for the next
# batches of the same run (one run per worker at a time).
_WORKER_RUNS: dict = {}


def evaluate_chunk_task(item: tuple) -> tuple[list[ResultRow], list[Render]]:
    """One batch in a worker: ``item = (protocol name, RunConfig, chunk, render ids)``."""
    from supnerf_bench.fileio import read_checkpoint

    name, cfg, chunk, render_ids = item
    protocol = PROTOCOLS_BY_NAME[name]
    if cfg not in _WORKER_RUNS:
        _WORKER_RUNS.clear()
        c = cfg.common
        _WORKER_RUNS[cfg] = protocol.prepare(
            cfg, read_checkpoint(checkpoint_path(c.checkpoint), trust=c.trust_checkpoint)
        )
    return protocol.evaluate_chunk(_WORKER_RUNS[cfg], chunk, render_ids)


@torch.no_grad()
def cross_view(model, table: ObjectTable, out: Path, method: str, depth_metric: str = "z") -> int:
    """PSNR-C and DE-C: the codes of each view rendered into every other view of the same instance
    with that view's true pose (off-diagonal pairs only). Writes ``<out>/cross_view.parquet``
    and returns its number of pairs."""
    from supnerf_bench.bench.tto import ObjectState, grid_targets

    parts = result_parts(out)
    res = read_result_parts(parts).to_pandas()
    index_of = {r["object_id"]: i for i, r in enumerate(table.rows)}
    rows: list[dict] = []
    for (inst, k), g in res.groupby(["instance_id", "iteration"]):
        if len(g) < 2:
            continue
        ids = list(g.object_id)
        targets = [index_of[o] for o in ids]
        batch = table.batch(targets).to(next(model.parameters()).device)
        tgt = grid_targets(model, table, batch)
        shape = torch.tensor(np.stack(g.shape_code.to_numpy()), dtype=batch.K.dtype, device=batch.K.device)
        texture = torch.tensor(np.stack(g.texture_code.to_numpy()), dtype=batch.K.dtype, device=batch.K.device)
        for s, src in enumerate(ids):
            state = ObjectState(
                shape[s : s + 1].expand_as(shape), texture[s : s + 1].expand_as(texture), batch.R_o2c, batch.T_o2c
            )
            m = evaluate_state(model, table, batch, state, tgt, depth_metric)
            for t, dst in enumerate(ids):
                if t == s:
                    continue
                rows.append(
                    {
                        "method": method,
                        "instance_id": inst,
                        "source_object_id": src,
                        "target_object_id": dst,
                        "iteration": int(k),
                        "psnr": float(m["psnr"][t]),
                        "depth_error_sum": float(m["depth_error_sum"][t]),
                        "depth_points": int(m["depth_points"][t]),
                    }
                )
    write_parquet_atomic(pa.Table.from_pylist(rows, schema=CROSS_VIEW_SCHEMA), Path(out) / "cross_view.parquet")
    return len(rows)


class ToolkitProtocol(Protocol):
    """The paper's text with the toolkit's corrected metrics, for checkpoints of ``supbench train``."""

    name = "toolkit"
    sections = ("toolkit", "variants")
    # Every object of a demo-sized run, so that the report's per-object page and its quantile grid see
    # the failures too; capped so that a run over a whole val list does not write 10,000 images.
    rendered_objects = 200

    def prepare(self, cfg: RunConfig, checkpoint: CheckpointFile) -> PreparedRun:
        ctx = prepare_toolkit_context(cfg, checkpoint)
        return PreparedRun(ctx, ctx.table, ctx.iters, ctx.record, ctx.init, checkpoint.sha256)

    def settings(self, run: PreparedRun, cfg: RunConfig, index_info: dict | None) -> dict:
        ctx: ToolkitContext = run.context
        mcfg, c = ctx.model.cfg, cfg.common
        settings = {
            **base_settings(run, cfg),
            "freeze_pose": cfg.toolkit.freeze_pose,
            "pose_module": mcfg.pose_module,
            "refiner_iterations": ctx.model.refiner.config.iterations if ctx.model.refiner else None,
            "seed": c.seed,
            "limit": c.limit,
            "sampling": mcfg.render.sampling,
            "min_weight": mcfg.render.min_weight,
            "precision": mcfg.render.precision,
            "protocol": "toolkit",
            "objects_index": index_info,
        }
        if cfg.variants.non_default():
            # Only when used, so that the fingerprints of runs without variants stay what they were.
            settings["variants"] = cfg.variants.non_default()
        return settings

    def describe(self, run: PreparedRun, cfg: RunConfig, objects: int, done: int) -> str:
        c, r = cfg.common, run.context.model.cfg.render
        return (
            f"run {c.method} on {objects} objects of {c.data} ({done} already done), FF + {run.iters} iterations, "
            f"init {run.init}, device {c.device}, sampling {r.sampling} (min_weight {r.min_weight}, "
            f"{r.precision}), engine {c.engine}"
        )

    def evaluate_chunk(
        self, run: PreparedRun, chunk: Chunk, render_ids: frozenset[str], progress: Progress | None = None
    ) -> tuple[list[ResultRow], list[Render]]:
        return evaluate_toolkit_chunk(run.context, chunk, render_ids, progress)

    def write_cross_view(self, run: PreparedRun, cfg: RunConfig, out: Path) -> None:
        cross_view(run.context.model, run.table, out, cfg.common.method, cfg.variants.depth_metric)

    def render_grid(self, run: PreparedRun) -> int:
        return run.context.model.cfg.render.grid

    conventions: ClassVar[dict[str, str]] = {
        "iteration": "AdamW steps of test-time optimisation after FF (0: FF)",
        "metrics": "toolkit (SPEC 6): PSNR of the per-channel mean squared error over the target pixels; DE of "
        "rendered z-depth (or ray distance with --depth-metric ray) against lidar z-depth",
        "reported": "metric_convention toolkit: reported_iteration, reported_psnr and reported_depth_error_sum "
        "are iteration, psnr and depth_error_sum",
    }

    def model_card(self, run: PreparedRun) -> dict:
        from supnerf_bench.models.registry import checkpoint_parameter_count

        ckpt = run.context.checkpoint or {}
        state = ckpt.get("model")
        return {
            "method": ckpt.get("method"),
            "config_sections": ckpt.get("config_sections"),
            "parameters": checkpoint_parameter_count(state) if isinstance(state, dict) else None,
        }


# --- the release protocol ----------------------------------------------------------------------

RELEASE_ARCH = {"supnerf": "supnerf", "autorf": "autorfmix", "autorf-fcos": "autorfmix"}


class ReleaseProtocol(Protocol):
    """The authors' released checkpoints, run as their code runs them (:mod:`supnerf_bench.bench.release_protocol`).

    Runs on ``--device cpu``, ``cuda`` or ``cuda:N`` (on the CPU bit for bit the release's
    arithmetic) with ``--precision float32`` (default), ``bfloat16`` (autocast of the decoder) or
    ``tf32`` (CUDA only). ``--precision`` lives in the toolkit's section of the option tree; it is
    the one option of that section this protocol reads.
    """

    name = "release"
    sections = ("release",)
    foreign_hint = "; the release protocol has the release's fixed settings"
    # Options of other sections that this protocol reads too.
    shared_options: ClassVar[dict[str, tuple[str, ...]]] = {"toolkit": ("precision",)}

    def refuse_foreign_options(self, cfg: RunConfig) -> None:
        from dataclasses import replace

        check_device(cfg.common.device)
        self.precision(cfg)  # tf32 off CUDA: refused before anything is loaded
        shared = {
            section: replace(getattr(cfg, section), **{n: getattr(SECTIONS[section](), n) for n in names})
            for section, names in self.shared_options.items()
        }
        super().refuse_foreign_options(replace(cfg, **shared))

    @staticmethod
    def precision(cfg: RunConfig) -> str:
        """``--precision`` of the run (default float32); ``tf32`` needs a CUDA device."""
        precision = cfg.toolkit.precision or "float32"
        if precision == "tf32" and not str(cfg.common.device).startswith("cuda"):
            raise ValueError(
                f"--precision tf32: TensorFloat-32 is a CUDA matmul mode (got --device {cfg.common.device}); "
                "on the CPU use float32 (exact) or bfloat16"
            )
        return precision

    def prepare(self, cfg: RunConfig, checkpoint: CheckpointFile) -> PreparedRun:
        from dataclasses import replace

        from supnerf_bench.bench.release_protocol import ReleaseContext, default_steps
        from supnerf_bench.models.release import ReleaseProtocolConfig, load_release_checkpoint
        from supnerf_bench.models.release.pipeline import iteration_after_steps

        c = cfg.common
        check_device(c.device)
        ckpt = load_release_checkpoint(
            checkpoint.path,
            arch=RELEASE_ARCH[c.method],
            trust=c.trust_checkpoint,
            loaded=checkpoint,
            device=c.device,
        )
        pcfg = replace(
            ReleaseProtocolConfig.paper(ckpt.arch), standardize_quaternion=cfg.release.standardize_quaternion
        )
        iters, record = resolve_iterations(cfg, *default_steps(ckpt.arch))
        pcfg = replace(pcfg, num_iters=iteration_after_steps(pcfg, iters) + 1)
        init, dets = resolve_init(cfg, "detections" if c.method == "autorf-fcos" else "random")
        table = load_run_table(cfg)
        ctx = ReleaseContext(ckpt, pcfg, table, dets, iters, record, init, c.method, c.seed, self.precision(cfg))
        return PreparedRun(ctx, table, iters, record, init, checkpoint.sha256)

    def settings(self, run: PreparedRun, cfg: RunConfig, index_info: dict | None) -> dict:
        from dataclasses import asdict

        protocol_cfg = {k: v for k, v in asdict(run.context.cfg).items() if k not in ("render_chunk", "encoder_chunk")}
        out = {
            **base_settings(run, cfg),
            "seed": cfg.common.seed,
            "limit": cfg.common.limit,
            "protocol": "release",
            "release": protocol_cfg,
            "objects_index": index_info,
        }
        # Only what changes the numbers, and only when it differs from the CPU in float32, so that
        # the run folders of earlier versions (CPU, float32) keep their fingerprint and resume.
        # cuda:0 and cuda:1 give the same results: the device type is what is recorded.
        device_type = str(cfg.common.device).split(":")[0]
        if device_type != "cpu":
            out["device"] = device_type
        if run.context.precision != "float32":
            out["precision"] = run.context.precision
        return out

    def describe(self, run: PreparedRun, cfg: RunConfig, objects: int, done: int) -> str:
        ctx = run.context
        return (
            f"run {cfg.common.method} (release protocol, {ctx.ckpt.arch} checkpoint) on {objects} objects of "
            f"{cfg.common.data} ({done} already done), FF + {run.iters} AdamW steps (release loop "
            f"iterations 0..{ctx.cfg.num_iters - 1}), init {run.init}, device {cfg.common.device}, "
            f"precision {ctx.precision}"
        )

    def evaluate_chunk(
        self, run: PreparedRun, chunk: Chunk, render_ids: frozenset[str], progress: Progress | None = None
    ) -> tuple[list[ResultRow], list[Render]]:
        from supnerf_bench.bench.release_protocol import evaluate_release_chunk

        return evaluate_release_chunk(run.context, chunk, progress), []

    def write_cross_view(self, run: PreparedRun, cfg: RunConfig, out: Path) -> None:
        # Cross-view renders need the release's renderer at other views' poses: not part of this
        # protocol's run yet (an empty table says so to the report).
        write_parquet_atomic(pa.Table.from_pylist([], schema=CROSS_VIEW_SCHEMA), out / "cross_view.parquet")

    conventions: ClassVar[dict[str, str]] = {
        "iteration": "AdamW steps of test-time optimisation after FF (0: FF), as the toolkit counts",
        "release_iteration": "the release's own loop index of the same state (SUP-NeRF: FF = 3, 4 + k after k steps)",
        "metrics": "psnr, depth_error*: the toolkit's definitions; psnr_release, depth_error_release: the paper's "
        "(PSNR of the channel-summed squared error, DE of ray distance against lidar z-depth)",
        "reported": "metric_convention release: reported_iteration is the loop index (FF: 0), reported_psnr "
        "psnr_release with non-positive or infinite values counted 0 and reported_depth_error_sum "
        "depth_error_release times depth_points, as the release's collect_eval_results aggregates them",
    }

    def model_card(self, run: PreparedRun) -> dict:
        return {
            "method": run.context.method,
            "arch": run.context.ckpt.arch,
            "config_sections": None,
            "parameters": None,
        }

    def run_fields(self, run: PreparedRun, cfg: RunConfig) -> dict:
        from supnerf_bench.models.release.pipeline import iteration_after_steps

        return {"release_iterations": {str(k): iteration_after_steps(run.context.cfg, k) for k in run.record}}


PROTOCOLS_BY_NAME: dict[str, Protocol] = {p.name: p for p in (ToolkitProtocol(), ReleaseProtocol())}


def checkpoint_protocol(checkpoint: CheckpointFile) -> str:
    """``"release"`` for an authors' released checkpoint file, ``"toolkit"`` for one of ``supbench train``."""
    from supnerf_bench.models.release import is_release_checkpoint

    return "release" if is_release_checkpoint(checkpoint.content) else "toolkit"
