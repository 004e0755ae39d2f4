"""``supbench run``: FF and test-time optimisation over an object table, per object and iteration.

Results go to ``<out>/results/part-<k>.parquet`` (one part per batch, written
atomically with its checksum record, see :mod:`supnerf_bench.bench.run_folder`), so a
killed run, rerun, skips finished objects and ends with the same table; ``<out>/run.json``
records the settings and versions.

The order of a run's writes, each step a named commit point of the kill tests: per batch, the
renders of its objects (``run-renders``), then its part (``run-part-written``,
``run-part-recorded``, ``run-part``); after the last batch ``cross_view.parquet``
(``run-cross-view``), then ``run.json``, the switch that says the folder is complete (a resumed
run with objects left removes it first). A part in place therefore means its renders are too.
"""

from __future__ import annotations

import errno
import json
import math
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from supnerf_bench import __version__
from supnerf_bench.bench.metrics import (
    depth_error_sums,
    psnr_foreground,
    rotation_error_deg,
    translation_error_m,
)
from supnerf_bench.bench.run_folder import (
    CROSS_VIEW_SCHEMA,
    check_run_settings,
    part_batch_sizes,
    result_parts,
    settings_fingerprint,
    write_result_part,
)
from supnerf_bench.bench.summary import summarise_results
from supnerf_bench.bench.tto import ObjectState, feed_forward, grid_targets, optimise, random_initial_poses
from supnerf_bench.bench.variants import (
    TestTimeVariants,
    native_roi_scale,
    perturbed_initial_poses,
    scale_intrinsics,
)
from supnerf_bench.fileio import (
    atomic_write_bytes,
    atomic_write_text,
    commit_point,
    dumps_json,
    output_lock,
    refuse_out_in_inputs,
    sha256_file,
)
from supnerf_bench.models.data import ObjectBatch, ObjectTable
from supnerf_bench.models.methods import SAMPLING_MODES
from supnerf_bench.models.model import ObjectReconstructor
from supnerf_bench.models.train import load_checkpoint

PROTOCOLS = ("toolkit", "release")
RENDERED_OBJECTS = 6  # objects whose FF and final renders are saved for the report


@torch.no_grad()
def evaluate_state(model: ObjectReconstructor, table: ObjectTable, batch: ObjectBatch, state: ObjectState,
                   targets: tuple, depth_metric: str = "z") -> dict[str, np.ndarray]:
    """Per-object metrics of ``state``: PSNR on the ROI grid, DE at the lidar points, RE, TE.

    ``depth_metric="ray"``: DE of the rendered distance along the ray (the release's convention)
    instead of the rendered z-depth, both against lidar z-depth.
    """
    uv, rgb, occ, fg = targets
    out = model.render_rays(state.shape, state.texture, state.R, state.T, batch.K, uv, batch.wlh)
    psnr = psnr_foreground(out["rgb"], rgb, fg)
    pts = [np.asarray(table.rows[int(i)]["lidar_uvz"], dtype=np.float32).reshape(-1, 3) for i in batch.index]
    p = max(1, max(len(x) for x in pts))
    lidar = np.zeros((len(pts), p, 3), dtype=np.float32)
    valid = np.zeros((len(pts), p), dtype=bool)
    for b, x in enumerate(pts):
        lidar[b, : len(x)] = x
        valid[b, : len(x)] = True
        if len(x) == 0:
            lidar[b, :, :2] = uv[b, 0].cpu().numpy()  # any pixel: masked out below
    lidar_t = torch.from_numpy(lidar).to(batch.K)
    depth = model.render_rays(state.shape, state.texture, state.R, state.T, batch.K, lidar_t[..., :2],
                              batch.wlh)["depth"]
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


@dataclass(frozen=True)
class RunSpec:
    """Everything that decides a run's per-object results (picklable and hashable, for Ray workers)."""

    method: str
    data: str
    checkpoint: str
    iters: int | None = None
    record: tuple[int, ...] | None = None
    init: str | None = None
    freeze_pose: bool = False
    detections: str | None = None
    pose_module: str | None = None
    refiner_iterations: int | None = None
    seed: int = 0
    device: str = "cpu"
    sampling: str | None = None
    min_weight: float | None = None
    precision: str | None = None
    trust_checkpoint: bool = False
    protocol: str = "toolkit"
    standardize_quaternion: bool = False
    variants: TestTimeVariants = TestTimeVariants()


@dataclass
class RunContext:
    """A loaded run: the model set up for the spec, the object table, detections, resolved settings."""

    spec: RunSpec
    model: ObjectReconstructor
    table: ObjectTable
    dets: dict | None
    iters: int
    record: tuple[int, ...]
    init: str


def prepare_run(spec: RunSpec) -> RunContext:
    """Load the checkpoint and the table of ``spec``, apply its test-time ablations, check its settings."""
    check_device(spec.device)
    model, ckpt = load_checkpoint(spec.checkpoint, spec.device, trust=spec.trust_checkpoint)
    method = spec.method
    # autorf and autorf-fcos are one network: they differ only in the initial pose.
    family = {"autorf-fcos": "autorf"}
    if family.get(ckpt["method"], ckpt["method"]) != family.get(method, method):
        raise ValueError(f"{spec.checkpoint} holds a {ckpt['method']!r} model, not {method!r}")
    if method == "autorf-fcos":
        model.cfg.init = "detections"
    model.eval()
    cfg = model.cfg
    if spec.sampling is not None:
        if spec.sampling not in SAMPLING_MODES:
            raise ValueError(f"--sampling {spec.sampling!r}: one of {', '.join(SAMPLING_MODES)}")
        cfg.render.sampling = spec.sampling
    if spec.min_weight is not None:
        cfg.render.min_weight = float(spec.min_weight)
    if spec.precision is not None:
        if spec.precision not in ("float32", "bfloat16"):
            raise ValueError(f"--precision {spec.precision!r}: float32 or bfloat16")
        cfg.render.precision = spec.precision
    model.set_decoder_precision(cfg.render.precision)
    # Ablations at test time: PnP on the trained corner head instead of the refiner, or a
    # different number of refiner iterations.
    if spec.pose_module == "pnp":
        if model.encoder.corner_head is None:
            raise ValueError(f"{spec.checkpoint}: --pose-module pnp needs a model with a corner head")
        model.refiner, model.direct_pose, cfg.pose_module = None, None, "pnp"
    elif spec.pose_module not in (None, cfg.pose_module):
        raise ValueError(f"--pose-module {spec.pose_module!r} at test time: only 'pnp' can replace a trained module")
    if spec.refiner_iterations is not None:
        if model.refiner is None:
            raise ValueError("--refiner-iterations needs a model with a refiner")
        model.refiner.config.iterations = spec.refiner_iterations
    iters, record = resolve_iterations(spec, cfg.test_time.iters, cfg.test_time.record)
    init, dets = resolve_init(spec, cfg.init)
    v = spec.variants
    v.check(init, spec.freeze_pose, model.refiner is not None)
    if model.refiner is not None:
        model.refiner.rotation_update = v.refiner_rotation_update
    table = load_run_table(spec, cfg.encoder.input_size)
    if v.intrinsics_scale is not None:
        scale_intrinsics(table, v.intrinsics_scale)
    return RunContext(spec, model, table, dets, iters, record, init)


def resolve_iterations(spec: RunSpec, default_iters: int, default_record: tuple[int, ...]) -> tuple[int, tuple[int, ...]]:
    """``--iters`` and ``--record`` of ``spec``, or the protocol's defaults, checked against each other."""
    iters = default_iters if spec.iters is None else spec.iters
    if iters < 0:
        raise ValueError(f"--iters {iters}: must be 0 or more")
    if spec.record is None:
        # Default iterations beyond a shorter --iters are simply not reached.
        return iters, tuple(k for k in sorted(set(default_record)) if k <= iters) or (0,)
    bad = [k for k in spec.record if k < 0 or k > iters]
    if bad or not spec.record:
        raise ValueError(f"--record {','.join(map(str, spec.record))}: iterations must lie in 0..{iters} "
                         f"(--iters {iters}); {bad[0] if bad else 'none given'} does not")
    return iters, tuple(sorted(set(spec.record)))


def resolve_init(spec: RunSpec, default_init: str) -> tuple[str, dict | None]:
    """The initial pose of ``spec`` (or the method's) and, for ``detections``, the loaded detections."""
    init = spec.init or default_init
    if init not in ("random", "gt", "detections"):
        raise ValueError(f"--init {init!r}: choose random, detections or gt")
    if init != "detections":
        return init, None
    from supnerf_bench.bench.detections import load_detections

    if spec.detections is None:
        raise ValueError("--init detections needs --detections FILE (a nuScenes detection-results JSON)")
    return init, load_detections(spec.detections)


def load_run_table(spec: RunSpec, input_size: int = 128) -> ObjectTable:
    """The object table of ``spec``; an empty one is an error before anything is written."""
    table = ObjectTable(spec.data, input_size=input_size)
    if len(table) == 0:
        raise ValueError(f"{spec.data}: the object table has no rows (see its manifest.json for what the rules "
                         "removed)")
    return table


def checkpoint_protocol(checkpoint: str | Path, trust: bool = False) -> str:
    """``"release"`` for an authors' released checkpoint file, ``"toolkit"`` for one of ``supbench train``."""
    from supnerf_bench.fileio import CheckpointError, safe_torch_load
    from supnerf_bench.models.release import is_release_checkpoint

    path = checkpoint_path(checkpoint)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} not found")
    return "release" if is_release_checkpoint(safe_torch_load(path, trust=trust)) else "toolkit"


RELEASE_ARCH = {"supnerf": "supnerf", "autorf": "autorfmix", "autorf-fcos": "autorfmix"}


def prepare_release_run(spec: RunSpec):
    """Load a released checkpoint and the table of ``spec`` for the release protocol."""
    from dataclasses import replace

    from supnerf_bench.bench.release_protocol import ReleaseContext, default_steps
    from supnerf_bench.models.release import ReleaseProtocolConfig, load_release_checkpoint

    check_device(spec.device)
    if spec.device != "cpu":
        raise ValueError(f"--device {spec.device}: the release protocol runs on the CPU in this version")
    for name, value in (("--sampling", spec.sampling), ("--min-weight", spec.min_weight),
                        ("--precision", spec.precision), ("--pose-module", spec.pose_module),
                        ("--refiner-iterations", spec.refiner_iterations)):
        if value is not None:
            raise ValueError(f"{name}: an option of the toolkit protocol; the release protocol has the release's "
                             "fixed settings")
    if spec.freeze_pose:
        raise ValueError("--freeze-pose: an option of the toolkit protocol")
    if spec.variants.non_default():
        raise ValueError(f"--{next(iter(spec.variants.non_default())).replace('_', '-')}: an option of the toolkit "
                         "protocol")
    ckpt = load_release_checkpoint(checkpoint_path(spec.checkpoint), arch=RELEASE_ARCH[spec.method],
                                   trust=spec.trust_checkpoint)
    cfg = replace(ReleaseProtocolConfig.paper(ckpt.arch), standardize_quaternion=spec.standardize_quaternion)
    iters, record = resolve_iterations(spec, *default_steps(ckpt.arch))
    from supnerf_bench.models.release.pipeline import iteration_after_steps

    cfg = replace(cfg, num_iters=iteration_after_steps(cfg, iters) + 1)
    init, dets = resolve_init(spec, "detections" if spec.method == "autorf-fcos" else "random")
    table = load_run_table(spec)
    return ReleaseContext(ckpt, cfg, table, dets, iters, record, init, spec.method, spec.seed)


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


def check_numeric_options(batch_size: int = 8, limit: int | None = None, workers: int | None = None,
                          iters: int | None = None, seed: int = 0, min_weight: float | None = None,
                          refiner_iterations: int | None = None, variants: TestTimeVariants | None = None) -> None:
    """Range checks of ``run``'s numeric options: one ``ValueError`` naming the option, before anything is
    loaded or written (the CLI calls it before it curates a default table, :func:`run_benchmark` again).

    A NaN fails every comparison, so each test asks "inside the range" and refuses otherwise.
    """
    if not batch_size >= 1:
        raise ValueError(f"--batch-size {batch_size}: must be at least 1")
    if limit is not None and not limit >= 1:
        raise ValueError(f"--limit {limit}: must be at least 1")
    if workers is not None and not workers >= 1:
        raise ValueError(f"--workers {workers}: must be at least 1")
    if iters is not None and not iters >= 0:
        raise ValueError(f"--iters {iters}: must be 0 or more")
    if not seed >= 0:
        raise ValueError(f"--seed {seed}: must be 0 or more")
    if min_weight is not None and not (math.isfinite(min_weight) and min_weight >= 0):
        raise ValueError(f"--min-weight {min_weight}: must be a finite number, 0 or more (e.g. 1e-4)")
    # 0 is a real ablation: FF keeps the initial pose (feed_forward uses the refiner's last step, if any).
    if refiner_iterations is not None and not refiner_iterations >= 0:
        raise ValueError(f"--refiner-iterations {refiner_iterations}: must be 0 or more (0: the initial pose is "
                         "kept)")
    (variants or TestTimeVariants()).check_ranges()


def prepare_out_folder(out: Path) -> None:
    """Create ``out/results``; one clear error when ``out`` is a file or cannot be written."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: is a file, not a folder")
    try:
        (out / "results").mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None


def evaluate_chunk(ctx: RunContext, chunk: list[int], render_ids: frozenset[str] = frozenset()) -> tuple[list, list]:
    """FF and test-time optimisation of the table rows ``chunk`` as one batch.

    Returns the result rows (``RESULTS_SCHEMA``) and the renders ``(row, iteration, rgb, depth)`` of the
    objects in ``render_ids`` at FF and at the last recorded iteration. The same code runs in the
    local engine and in every Ray task, so both give the same table.
    """
    model, table, spec = ctx.model, ctx.table, ctx.spec
    rows = [table.rows[i] for i in chunk]
    ids = [r["object_id"] for r in rows]
    batch = table.batch(chunk).to(spec.device)
    t0 = time.perf_counter()
    R0, T0 = random_initial_poses(batch, ids, spec.seed)
    matched = [True] * len(rows)
    v = spec.variants
    if ctx.init == "gt":
        R0, T0 = batch.R_o2c, batch.T_o2c
        if v.perturbs_init:
            R0, T0 = perturbed_initial_poses(R0, T0, ids, spec.seed, v)
    elif ctx.init == "detections":
        from supnerf_bench.bench.detections import match_detections

        # Unmatched objects keep the random pose; they are counted in run.json.
        for b, m in enumerate(match_detections(rows, ctx.dets)):
            matched[b] = m is not None
            if m is not None:
                R0[b] = torch.as_tensor(m[0], dtype=R0.dtype)
                T0[b] = torch.as_tensor(m[1], dtype=T0.dtype)
    code_scale = native_roi_scale(table, chunk, batch.roi) if v.box_code == "pixels" else None
    ff = feed_forward(model, batch, R0, T0, encoder_bn=v.encoder_bn, code_scale=code_scale)
    targets = grid_targets(model, table, batch)
    recorded: dict[int, tuple[dict, float]] = {}

    def on_record(k: int, state: ObjectState) -> None:
        recorded[k] = (evaluate_state(model, table, batch, state, targets, v.depth_metric),
                       time.perf_counter() - t0)

    optimise(model, table, batch, ff, ctx.iters, ctx.record, on_record, optimise_pose=not spec.freeze_pose,
             pose_frame=v.pose_frame, pose_translation=v.pose_translation)
    out_rows, renders = [], []
    for k, (m, secs) in sorted(recorded.items()):
        for b, r in enumerate(rows):
            n = int(m["depth_points"][b])
            out_rows.append({
                "method": spec.method, "dataset": r["dataset"], "split": r["split"], "object_id": r["object_id"],
                "instance_id": r["instance_id"], "iteration": k, "psnr": float(m["psnr"][b]),
                "depth_error": float(m["depth_error_sum"][b] / n) if n else float("nan"),
                "depth_error_sum": float(m["depth_error_sum"][b]), "depth_points": n,
                "rot_error_deg": float(m["rot_error_deg"][b]), "trans_error_m": float(m["trans_error_m"][b]),
                "R_o2c": m["R"][b].astype(float).tolist(), "T_o2c": m["T"][b].astype(float).tolist(),
                "seconds": secs / len(rows), "init_matched": matched[b],
                "shape_code": m["shape"][b].tolist(), "texture_code": m["texture"][b].tolist(),
                "protocol": "toolkit",
            })
            if (k == 0 or k == max(recorded)) and r["object_id"] in render_ids:
                renders.append((r, k, m["render_rgb"][b], m["render_depth"][b]))
    return out_rows, renders


# A Ray worker loads the checkpoint and the table once and keeps them for the next batches of the
# same run (one run per worker at a time).
_RAY_CONTEXTS: dict = {}


def _ray_chunk_task(item: tuple) -> tuple[list, list]:
    spec, chunk, render_ids = item
    if spec not in _RAY_CONTEXTS:
        _RAY_CONTEXTS.clear()
        _RAY_CONTEXTS[spec] = prepare_run(spec)
    return evaluate_chunk(_RAY_CONTEXTS[spec], chunk, render_ids)


def evaluate_chunks_on_ray(spec: RunSpec, chunks: list[list[int]], render_ids: frozenset[str],
                           workers: int | None = None):
    """``supbench run --engine ray``: yield :func:`evaluate_chunk`'s ``(rows, renders)`` per batch, in order.

    Each batch is a Ray task running the local engine's code; the driver writes the parts, so the
    results table is the local engine's. ``workers``: CPUs of the local Ray instance started when
    none is running (ignored on a cluster named by ``RAY_ADDRESS``). On CUDA every task takes one GPU.
    """
    from supnerf_bench.curation.ray_engine import run_on_ray

    items = [(spec, chunk, frozenset(render_ids)) for chunk in chunks]
    gpus = 1.0 if str(spec.device).startswith("cuda") else 0.0
    yield from run_on_ray(_ray_chunk_task, items, num_cpus=workers, num_gpus_per_task=gpus)


def run_benchmark(
    method: str,
    data: str | Path,
    checkpoint: str | Path,
    out: str | Path,
    iters: int | None = None,
    record: tuple[int, ...] | None = None,
    init: str | None = None,
    freeze_pose: bool = False,
    detections: str | Path | None = None,
    pose_module: str | None = None,
    refiner_iterations: int | None = None,
    limit: int | None = None,
    seed: int = 0,
    device: str = "cpu",
    batch_size: int = 8,
    progress: bool = True,
    log: Callable[[str], None] = print,
    sampling: str | None = None,
    min_weight: float | None = None,
    precision: str | None = None,
    engine: str = "local",
    workers: int | None = None,
    trust_checkpoint: bool = False,
    protocol: str | None = None,
    standardize_quaternion: bool = False,
    objects: str | Path | None = None,
    variants: TestTimeVariants | None = None,
) -> dict:
    """Evaluate a checkpoint on an object table; returns the summary (also in ``run.json``).

    ``engine="ray"`` shards the batches over Ray tasks (``workers`` CPUs for a local Ray
    instance; one GPU per task with ``device="cuda"``); the driver writes the same parts, so
    the results table is the one the local engine writes. ``sampling`` overrides the
    checkpoint's ``render.sampling`` (``sphere``, the paper's protocol; ``packed``; ``box``), and
    ``min_weight`` and ``precision`` its other render settings (see ``RenderConfig``). ``variants``:
    the controlled test-time variants of :mod:`supnerf_bench.bench.variants` (default: none).
    """
    if engine not in ("local", "ray"):
        raise ValueError(f"--engine {engine!r}: local or ray")
    check_numeric_options(batch_size=batch_size, limit=limit, workers=workers, iters=iters, seed=seed,
                          min_weight=min_weight, refiner_iterations=refiner_iterations, variants=variants)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: is a file, not a folder")
    # Never among what is read (results and renders inside the object table, say).
    refuse_out_in_inputs(out, {"--data": data, "--checkpoint": checkpoint_path(checkpoint),
                               "--detections": detections, "--objects": objects})
    if protocol is not None and protocol not in PROTOCOLS:
        raise ValueError(f"--protocol {protocol!r}: toolkit or release")
    found = checkpoint_protocol(checkpoint, trust_checkpoint)
    if protocol is not None and protocol != found:
        raise ValueError(f"--protocol {protocol}: {checkpoint_path(checkpoint)} is a "
                         f"{'release' if found == 'release' else 'supnerf-bench'} checkpoint, which runs with "
                         f"--protocol {found}")
    spec = RunSpec(method=method, data=str(data), checkpoint=str(checkpoint), iters=iters,
                   record=None if record is None else tuple(record), init=init, freeze_pose=freeze_pose,
                   detections=None if detections is None else str(detections), pose_module=pose_module,
                   refiner_iterations=refiner_iterations, seed=seed, device=device, sampling=sampling,
                   min_weight=min_weight, precision=precision, trust_checkpoint=trust_checkpoint,
                   protocol=found, standardize_quaternion=standardize_quaternion,
                   variants=variants or TestTimeVariants())
    if found == "release":
        if engine != "local":
            raise ValueError("--engine ray: the release protocol runs with the local engine in this version")
        return _run_release(spec, out, limit, batch_size, progress, log, objects)
    if standardize_quaternion:
        raise ValueError("--standardize-quaternion: an option of the release protocol")
    # Everything is loaded and checked before the first file is written.
    ctx = prepare_run(spec)
    model, table, cfg, iters, record, init = ctx.model, ctx.table, ctx.model.cfg, ctx.iters, ctx.record, ctx.init
    indices, index_info = select_objects(table, objects, limit, seed, log)
    render_ids = frozenset(table.rows[int(i)]["object_id"] for i in indices[:RENDERED_OBJECTS])
    # What decides the results: checked on resume, and the start of run.json.
    settings = {
        "method": method, "checkpoint_sha256": sha256_file(checkpoint_path(checkpoint)),
        "data_manifest": json.loads((Path(data) / "manifest.json").read_text())["shards"],
        "iters": iters, "record": list(record), "init": init,
        "detections_sha256": sha256_file(Path(detections)) if detections else None, "freeze_pose": freeze_pose,
        "pose_module": cfg.pose_module, "refiner_iterations": model.refiner.config.iterations if model.refiner else None,
        "seed": seed, "limit": limit, "sampling": cfg.render.sampling, "min_weight": cfg.render.min_weight,
        "precision": cfg.render.precision, "protocol": "toolkit", "objects_index": index_info}
    if spec.variants.non_default():
        # Only when used, so that the fingerprints of runs without variants stay what they were.
        settings["variants"] = spec.variants.non_default()
    prepare_out_folder(out)
    with output_lock(out, "run"):  # one writer per folder: a second run into it is refused by name
        fingerprint, todo = start_or_resume(out, settings, table, indices)
        if todo:
            (out / "run.json").unlink(missing_ok=True)  # the switch of a complete folder, written again last
        log(f"run {method} on {len(indices)} objects of {data} ({len(indices) - len(todo)} already done), "
            f"FF + {iters} iterations, init {init}, device {device}, sampling {cfg.render.sampling} "
            f"(min_weight {cfg.render.min_weight}, {cfg.render.precision}), engine {engine}")
        t_start = time.perf_counter()
        from tqdm import tqdm

        chunks = [todo[start : start + batch_size] for start in range(0, len(todo), batch_size)]
        if engine == "ray":
            results = evaluate_chunks_on_ray(spec, chunks, render_ids, workers=workers)
        else:
            results = (evaluate_chunk(ctx, chunk, render_ids) for chunk in chunks)
        bar = tqdm(total=len(todo), desc=f"run {method}", disable=not progress)
        for chunk, (out_rows, renders) in zip(chunks, results):
            # Renders before the part: a resumed run skips the objects of finished parts, renders included.
            for r, k, rgb, depth in renders:
                save_render(out / "renders", r, k, rgb, depth, cfg.render.grid)
            commit_point("run-renders")
            write_result_part(out / "results" / f"part-{chunk[0]:06d}.parquet", out_rows, fingerprint, batch_size)
            bar.update(len(chunk))
        bar.close()
        cross_view(model, table, out, method, spec.variants.depth_metric)
        commit_point("run-cross-view")
        summary = summarise(out)
        run = {**settings, "checkpoint": str(checkpoint), "data": str(data),
               "detections": str(detections) if detections else None,
               "unmatched_objects": unmatched_count(out) if init == "detections" else 0, "device": device,
               "batch_size": part_batch_sizes(out), "engine": engine, "toolkit_version": __version__,
               "torch": torch.__version__, "python": platform.python_version(), "summary": summary,
               "seconds": time.perf_counter() - t_start}
        # Strict JSON: a NaN metric (no lidar point) is written as null.
        atomic_write_text(out / "run.json", dumps_json(run, indent=2))
    return run


def start_or_resume(out: Path, settings: dict, table: ObjectTable, indices: np.ndarray) -> tuple[str, list[int]]:
    """Create ``out`` (or check a resumed one against ``settings``); the settings' fingerprint and
    the table rows of ``indices`` that no finished part of this run holds yet."""
    prepare_out_folder(out)
    check_run_settings(out, settings)
    fingerprint = settings_fingerprint(settings)
    done: set[str] = set()
    # Parts of a toolkit that wrote no checksum records get them now, before this run adds its own.
    for part in result_parts(out, fingerprint, adopt=True):
        done |= set(pq.read_table(part, columns=["object_id"]).column("object_id").to_pylist())
    return fingerprint, [int(i) for i in indices if table.rows[int(i)]["object_id"] not in done]


def select_objects(table: ObjectTable, objects: str | Path | None, limit: int | None, seed: int,
                   log: Callable[[str], None]) -> tuple[np.ndarray, dict | None]:
    """The table rows a run evaluates: those of an ``--objects`` index (if given), then ``limit``
    of them drawn with ``seed``. Also what the index matched, for ``run.json``."""
    indices = np.arange(len(table))
    info = None
    if objects is not None:
        from supnerf_bench.curation.object_index import read_object_index, select_rows

        pairs = read_object_index(objects)
        keep, missing = select_rows(table.rows, pairs)
        info = {"file": str(objects), "sha256": sha256_file(Path(objects)), "entries": len(pairs),
                "found": len(keep), "missing": len(missing), "missing_examples": [list(p) for p in missing[:20]]}
        if missing:
            log(f"--objects {objects}: {len(missing)} of {len(pairs)} entries are not in the table, e.g. "
                f"{', '.join('/'.join(p) for p in missing[:3])}")
        if not keep:
            raise ValueError(f"--objects {objects}: none of its {len(pairs)} entries is in the table {table.folder}")
        indices = np.asarray(keep)
    if limit is not None and limit < len(indices):
        indices = np.sort(np.random.default_rng(seed).choice(indices, size=limit, replace=False))
    return indices, info


def _run_release(spec: RunSpec, out: Path, limit: int | None, batch_size: int, progress: bool,
                 log: Callable[[str], None], objects: str | Path | None = None) -> dict:
    """:func:`run_benchmark` for a released checkpoint (see :mod:`supnerf_bench.bench.release_protocol`)."""
    from dataclasses import asdict

    from tqdm import tqdm

    from supnerf_bench.bench.release_protocol import evaluate_release_chunk
    from supnerf_bench.models.release.pipeline import iteration_after_steps

    ctx = prepare_release_run(spec)
    table = ctx.table
    indices, index_info = select_objects(table, objects, limit, spec.seed, log)
    protocol_cfg = {k: v for k, v in asdict(ctx.cfg).items() if k not in ("render_chunk", "encoder_chunk")}
    settings = {
        "method": spec.method, "checkpoint_sha256": sha256_file(checkpoint_path(spec.checkpoint)),
        "data_manifest": json.loads((Path(spec.data) / "manifest.json").read_text())["shards"],
        "iters": ctx.iters, "record": list(ctx.record), "init": ctx.init,
        "detections_sha256": sha256_file(Path(spec.detections)) if spec.detections else None,
        "seed": spec.seed, "limit": limit, "protocol": "release", "release": protocol_cfg,
        "objects_index": index_info}
    prepare_out_folder(out)
    with output_lock(out, "run"):
        fingerprint, todo = start_or_resume(out, settings, table, indices)
        if todo:
            (out / "run.json").unlink(missing_ok=True)  # written again last, as in the toolkit protocol
        log(f"run {spec.method} (release protocol, {ctx.ckpt.arch} checkpoint) on {len(indices)} objects of "
            f"{spec.data} ({len(indices) - len(todo)} already done), FF + {ctx.iters} AdamW steps (release loop "
            f"iterations 0..{ctx.cfg.num_iters - 1}), init {ctx.init}")
        t_start = time.perf_counter()
        chunks = [todo[start : start + batch_size] for start in range(0, len(todo), batch_size)]
        bar = tqdm(total=len(todo), desc=f"run {spec.method} (release)", disable=not progress)
        for chunk in chunks:
            rows = evaluate_release_chunk(ctx, chunk)
            write_result_part(out / "results" / f"part-{chunk[0]:06d}.parquet", rows, fingerprint, batch_size)
            bar.update(len(chunk))
        bar.close()
        # Cross-view renders need the release's renderer at other views' poses: not part of this
        # protocol's run yet (an empty table says so to the report).
        write_parquet_atomic(pa.Table.from_pylist([], schema=CROSS_VIEW_SCHEMA), out / "cross_view.parquet")
        commit_point("run-cross-view")
        summary = summarise(out)
        run = {**settings, "checkpoint": str(spec.checkpoint), "data": str(spec.data),
               "detections": spec.detections,
               "unmatched_objects": unmatched_count(out) if ctx.init == "detections" else 0,
               "device": spec.device, "batch_size": part_batch_sizes(out), "engine": "local",
               "toolkit_version": __version__, "torch": torch.__version__, "python": platform.python_version(),
               "summary": summary, "seconds": time.perf_counter() - t_start,
               "release_iterations": {str(k): iteration_after_steps(ctx.cfg, k) for k in ctx.record}}
        atomic_write_text(out / "run.json", dumps_json(run, indent=2))
    return run


def checkpoint_path(checkpoint: str | Path) -> Path:
    """The checkpoint file of ``checkpoint`` (a file, or a training folder)."""
    p = Path(checkpoint)
    return p / "checkpoint.pt" if p.is_dir() else p


def write_parquet_atomic(table: pa.Table, path: Path) -> Path:
    """``table`` as Parquet at ``path``, all or nothing; a failure (a full disk) names the file."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return atomic_write_bytes(path, sink.getvalue().to_pybytes())


def save_render(folder: Path, row: dict, iteration: int, rgb: np.ndarray, depth: np.ndarray, grid: int) -> Path:
    """The rendered ROI (RGB and depth, side by side, upsampled) of one object at one iteration, as PNG.

    Encoded in memory and written all or nothing: a failure (a full disk) raises an ``OSError``
    naming the file (``cv2.imwrite`` only returns False, which a run would not notice).
    """
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    img = (np.clip(rgb.reshape(grid, grid, 3), 0, 1) * 255).astype(np.uint8)[:, :, ::-1]
    d = depth.reshape(grid, grid)
    z0, z1 = np.percentile(d, 2), np.percentile(d, 98)
    dv = (np.clip((d - z0) / max(z1 - z0, 1e-6), 0, 1) * 255).astype(np.uint8)
    dv = cv2.applyColorMap(dv, cv2.COLORMAP_VIRIDIS)
    both = cv2.resize(np.concatenate([img, dv], axis=1), (256, 128), interpolation=cv2.INTER_NEAREST)
    safe = row["object_id"].replace("/", "_")
    path = folder / f"{safe}_it{iteration:03d}.png"
    ok, png = cv2.imencode(".png", both)
    if not ok:
        raise OSError(errno.EIO, "the PNG encoder failed", str(path))
    return atomic_write_bytes(path, png.tobytes())


@torch.no_grad()
def cross_view(model: ObjectReconstructor, table: ObjectTable, out: Path, method: str,
               depth_metric: str = "z") -> int:
    """PSNR-C and DE-C: the codes of each view rendered into every other view of the same instance
    with that view's true pose (off-diagonal pairs only). Writes ``<out>/cross_view.parquet``
    and returns its number of pairs."""
    parts = result_parts(out)
    res = pa.concat_tables([pq.read_table(p) for p in parts]).to_pandas()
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
            state = ObjectState(shape[s : s + 1].expand_as(shape), texture[s : s + 1].expand_as(texture),
                                batch.R_o2c, batch.T_o2c)
            m = evaluate_state(model, table, batch, state, tgt, depth_metric)
            for t, dst in enumerate(ids):
                if t == s:
                    continue
                rows.append({"method": method, "instance_id": inst, "source_object_id": src, "target_object_id": dst,
                             "iteration": int(k), "psnr": float(m["psnr"][t]),
                             "depth_error_sum": float(m["depth_error_sum"][t]),
                             "depth_points": int(m["depth_points"][t])})
    write_parquet_atomic(pa.Table.from_pylist(rows, schema=CROSS_VIEW_SCHEMA), Path(out) / "cross_view.parquet")
    return len(rows)


def unmatched_count(out: str | Path) -> int:
    """Objects whose detection init found no match (they started from the random pose)."""
    parts = result_parts(out)
    t = pa.concat_tables([pq.read_table(p, columns=["object_id", "init_matched"]) for p in parts]).to_pandas()
    return int((~t.groupby("object_id").init_matched.first()).sum())


def summarise(out: str | Path) -> dict[int, dict[str, float]]:
    """The metrics of a run folder at each recorded iteration (see :func:`summarise_results`)."""
    parts = result_parts(out)
    if not parts:
        return {}
    results = pa.concat_tables([pq.read_table(p) for p in parts]).to_pandas()
    cross = Path(out) / "cross_view.parquet"
    return summarise_results(results, pq.read_table(cross).to_pandas() if cross.exists() else None)
