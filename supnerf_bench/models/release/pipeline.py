"""The release's test-time pipeline (``optimize_nuscenes.py --add_pose_err 2 --reg_iter 3``), step by step.

Every step of FORMAT.md secs. 4-7 is a small function in the release's float32 arithmetic and
order of operations, batched over ``B`` independent objects, in one module per part:
:mod:`.config` (settings, iteration indexing), :mod:`.preprocess` (ROIs, crops, targets, lidar
pixels), :mod:`.refiner` (encoder, start pose, pose refiner), :mod:`.rendering` (rays, volume
rendering, loss). This module is the optimisation loop, :func:`run_release_protocol`, which chains
them and returns what it rendered and estimated; the metrics (both conventions) are the benchmark
stage's (:func:`supnerf_bench.protocols.release.release_metrics`). The parts' functions are
re-exported here.

Choices where the release leaves room (each stated once here):

* **BatchNorm.** The release runs its encoder in training mode on one image at a time. Here each
  object is normalised with its own statistics (:class:`~.network.ReleaseBatchNorm2d`
  ``"per_sample"``), the loaded running statistics are left untouched (the release overwrites
  them in place, which changes no output), and the encoder runs ``encoder_chunk`` = 1 image per
  call by default: oneDNN picks different convolution kernels for different batch sizes (last-bit
  differences, ~2e-6), and the encoder is < 1 % of the run time, so one image per call is what
  makes a batch of ``B`` objects give every object bit-for-bit its one-object result.
* **pytorch3d.** ``standardize_quaternion=False`` (default) = pytorch3d <= 0.7.5, the behaviour
  of the reference's ``ref_poses`` and of the newest PyPI wheel (0.7.4); ``True`` = >= 0.7.6.
* **Randomness.** Each object owns its generators: a ``random.Random(seed)`` for the random start
  (the release's python ``random`` draws, in its order) and a ``torch.Generator`` seeded with
  ``seed`` for the sample jitter (one ``rand(64)`` per render, shared by all rays of that render,
  first the render's, then the depth metric's), so results do not depend on the batch. The
  generators live on the run's device (a CPU generator's stream and a CUDA one's differ: a result
  is reproducible on a given device type, bit for bit the release's on the CPU).
* **Devices.** Everything runs where the model is (:func:`~.checkpoint.load_release_checkpoint`'s
  ``device``). The loop reads nothing back to the host: near / far and the stratified depths are
  computed on the device (:func:`~.rendering.stratified_depths_batched`) except on the CPU, which
  keeps the release's host arithmetic (numpy's float64 norm, torch's CPU ``linspace``, whose vector
  lanes round differently from an elementwise formula by up to a few ulps); the lidar pixels are
  device tensors made once; the renders stay on the device until the metrics read each recorded
  iteration in one copy.
* **Precision.** ``float32`` (default; TF32 off on CUDA), ``tf32`` (CUDA matmuls and convolutions
  in TensorFloat-32) or ``bfloat16`` (autocast of the decoder's forward and backward on any
  device; the encoder, refiner, compositing, loss and optimiser stay float32).
* **Decoder batching.** Rays of several objects are decoded together with a per-ray code index;
  the decoder's MLP is row-wise, so this is the release's computation per object. Bit-exact
  batching also needs each object's tensors to fill whole SIMD blocks of torch's elementwise
  kernels (softplus, sin, exp round differently in the scalar tail of a tensor): true whenever
  ``n_samples`` is a multiple of 64 (the release's 64), else equal to ~1e-7. The small pose
  operations (refiner, axis-angle) run per object for the same reason.
  ``render_chunk`` objects go through the decoder (forward and backward) at a time, which bounds
  memory (about 1.3 GB of activations per object at 1024 rays x 64 samples).


Memory: the per-iteration renders (:class:`IterationRenders`) are kept only for the loop indices
in ``keep_renders`` (all by default); the depth metric's render at the lidar pixels runs only
there (its jitter is still drawn at every iteration, so the results do not depend on the choice).
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass, field, fields, replace
from functools import partial

import numpy as np
import torch

from supnerf_bench.models.release.config import ReleaseProtocolConfig, iteration_after_steps
from supnerf_bench.models.release.network import EncoderOutput, ReleaseModel
from supnerf_bench.models.release.preprocess import (
    PreparedObjects,
    ReleaseInputs,
    lidar_pixels,
    masked_crop,
    prepare_objects,
    preprocess_img_square,
    process_roi,
    resize_targets,
)
from supnerf_bench.models.release.refiner import (
    R_UNIT,
    RefinerTrace,
    box_corners,
    encode_objects,
    initial_codes,
    invert_pose,
    random_start_pose,
    refiner_step,
    run_refiner,
    start_poses,
)
from supnerf_bench.models.release.rendering import (
    PRECISION_MODES,
    grid_pixels,
    grid_rays,
    matmul_precision,
    near_far,
    object_generators,
    pixel_rays,
    release_loss,
    render_grid,
    render_lidar_depth,
    render_rays,
    sample_depths,
    stratified_depths,
    stratified_depths_batched,
    volume_rendering2,
)
from supnerf_bench.models.release.rotations import axis_angle_to_matrix, matrix_to_axis_angle

# The parts' names, re-exported: callers import the pipeline's steps from this module.
__all__ = [
    "PRECISION_MODES",
    "R_UNIT",
    "IterationRenders",
    "PreparedObjects",
    "RefinerTrace",
    "ReleaseInputs",
    "ReleaseOptimiser",
    "ReleaseProtocolConfig",
    "ReleaseRun",
    "box_corners",
    "encode_objects",
    "grid_pixels",
    "grid_rays",
    "initial_codes",
    "invert_pose",
    "iteration_after_steps",
    "lidar_pixels",
    "masked_crop",
    "near_far",
    "object_generators",
    "pixel_rays",
    "prepare_objects",
    "preprocess_img_square",
    "process_roi",
    "random_start_pose",
    "refiner_step",
    "release_loss",
    "render_grid",
    "render_lidar_depth",
    "render_rays",
    "resize_targets",
    "run_refiner",
    "run_release_protocol",
    "sample_depths",
    "start_poses",
    "stratified_depths",
    "stratified_depths_batched",
    "volume_rendering2",
]


# --------------------------------------------------------------------------- results


@dataclass
class IterationRenders:
    """What one loop iteration rendered of ``B`` objects (``R`` grid rays, ``P_b`` lidar pixels).

    Attributes:
        rgb: ``[B, R, 3]``; depth ``[B, R]`` (expected ray distance); acc_trans ``[B, R]``.
        lidar_ray_depth: ``B`` float32 ``[P_b]``: the depth metric's render at the lidar pixels,
            expected ray distance (what the release compares with the lidar z-depth).
        lidar_z_depth: ``B`` float32 ``[P_b]``: the same render as camera z-depth.

    All tensors on the run's device (the loop reads nothing back; :meth:`ReleaseRun.to_host`).
    """

    rgb: torch.Tensor
    depth: torch.Tensor
    acc_trans: torch.Tensor
    lidar_ray_depth: list[torch.Tensor]
    lidar_z_depth: list[torch.Tensor]


@dataclass
class ReleaseRun:
    """What :func:`run_release_protocol` returns: ``N`` loop iterations of ``B`` objects.

    Per iteration (before that iteration's step): ``c2o, o2c [N, B, 3, 4]`` (the rendered pose;
    ``o2c`` is the inverse of ``c2o``, as the release evaluates it), ``shape, texture [N, B, 256]``,
    ``z_vals, depth_z_vals [N, B, S]``, ``loss, loss_rgb, loss_occ [N, B]``, ``n_steps [N]`` (AdamW
    steps taken before the render). ``renders``: loop index -> :class:`IterationRenders`, for the
    indices asked (the metrics' inputs beside ``rgb_tgt``, ``occ_tgt``, ``pose_gt``, ``lidar_z``).
    Optimiser trace: ``step_iters [k]``, ``opt_shape/opt_texture [k+1, B, 256]``, ``opt_rotvec,
    opt_trans [k+1, B, 3]`` (index 0 = start, j = after step j), ``grad_* [k, B, ...]``.
    Set-up: ``roi_enc, roi_render [B, 4]``, ``enc_in [B, 3, 128, 128]``, ``enc`` codes,
    ``rgb_tgt [B, R, 3]``, ``occ_tgt [B, R]``, ``refiner`` (SUP-NeRF), ``pose_init, pose_gt [B, 3, 4]``,
    ``lidar_xy`` (B arrays ``[P_b, 2]``, ROI-relative), ``lidar_z`` (B float32 ``[P_b]``, the lidar
    z-depth there) and ``lidar_count [B]``.
    """

    cfg: ReleaseProtocolConfig
    c2o: torch.Tensor
    o2c: torch.Tensor
    shape: torch.Tensor
    texture: torch.Tensor
    z_vals: torch.Tensor
    depth_z_vals: torch.Tensor
    loss: torch.Tensor
    loss_rgb: torch.Tensor
    loss_occ: torch.Tensor
    n_steps: np.ndarray
    step_iters: np.ndarray
    opt_shape: torch.Tensor
    opt_texture: torch.Tensor
    opt_rotvec: torch.Tensor
    opt_trans: torch.Tensor
    grad_shape: torch.Tensor
    grad_texture: torch.Tensor
    grad_rotvec: torch.Tensor
    grad_trans: torch.Tensor
    roi_enc: np.ndarray
    roi_render: np.ndarray
    enc_in: torch.Tensor
    enc: EncoderOutput
    rgb_tgt: torch.Tensor
    occ_tgt: torch.Tensor
    pose_init: torch.Tensor
    pose_gt: torch.Tensor
    refiner: RefinerTrace | None
    lidar_xy: list[np.ndarray]
    lidar_z: list[np.ndarray]
    lidar_count: np.ndarray
    renders: dict[int, IterationRenders] = field(default_factory=dict)

    def final_codes(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Codes after the last step ``[B, 256]`` each."""
        return self.opt_shape[-1], self.opt_texture[-1]

    def to_host(self) -> ReleaseRun:
        """The same run with every tensor on the CPU (one copy per tensor; itself on the CPU)."""
        return _to_device(self, torch.device("cpu"))


def _to_device(obj, device: torch.device):
    """``obj`` with its tensors on ``device``: tensors, lists / tuples / dicts of them and the
    dataclasses of this module (others, e.g. numpy arrays and numbers, as they are)."""
    if isinstance(obj, torch.Tensor):
        return obj.to(device)
    if isinstance(obj, EncoderOutput):
        return EncoderOutput(*(_to_device(v, device) for v in obj))
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_device(v, device) for v in obj)
    if isinstance(obj, dict):
        return {k: _to_device(v, device) for k, v in obj.items()}
    if isinstance(obj, (ReleaseRun, IterationRenders, RefinerTrace)):
        return replace(obj, **{f.name: _to_device(getattr(obj, f.name), device) for f in fields(obj) if f.init})
    return obj


# --------------------------------------------------------------------------- the optimiser


def _adamw(cfg: ReleaseProtocolConfig, params: list[torch.Tensor], lrs: list[float]) -> torch.optim.AdamW:
    return torch.optim.AdamW([{"params": [p], "lr": lr} for p, lr in zip(params, lrs)], weight_decay=cfg.weight_decay)


LEAVES = ("shape", "texture", "rotvec", "trans")


class ReleaseOptimiser:
    """The release's test-time AdamW over ``B`` objects' codes and poses, with its trace.

    Leaves: ``shape, texture [B, 256]``, ``rotvec [B, 3]`` (axis-angle of the O2C rotation) and
    ``trans [B, 3]``; one parameter group each (rates ``lr_shape, lr_texture, lr_pose, lr_pose``).
    Every ``lr_half_interval`` iterations AdamW is rebuilt (fresh moments) with scaled rates.
    """

    def __init__(self, cfg: ReleaseProtocolConfig, shape: torch.Tensor, texture: torch.Tensor, start_o2c: torch.Tensor):
        self.cfg = cfg
        B = start_o2c.shape[0]
        self.shape = shape.detach().clone().requires_grad_()
        self.texture = texture.detach().clone().requires_grad_()
        self.rotvec = (
            torch.cat([matrix_to_axis_angle(start_o2c[b : b + 1, :, :3], cfg.standardize_quaternion) for b in range(B)])
            .detach()
            .clone()
            .requires_grad_()
        )
        self.trans = start_o2c[:, :, 3].detach().clone().requires_grad_()
        self.params = [self.shape, self.texture, self.rotvec, self.trans]
        self.lrs = [cfg.lr_shape, cfg.lr_texture, cfg.lr_pose, cfg.lr_pose]
        self.opt = _adamw(cfg, self.params, self.lrs)
        # Index 0: the start values; j: after step j.
        self.values = {n: [p.detach().clone()] for n, p in zip(LEAVES, self.params)}
        self.grads: dict[str, list[torch.Tensor]] = {n: [] for n in LEAVES}
        self.step_iters: list[int] = []

    @property
    def n_steps(self) -> int:
        """AdamW steps taken so far."""
        return len(self.step_iters)

    def o2c(self, lo: int, hi: int) -> torch.Tensor:
        """The current O2C ``[hi - lo, 3, 4]`` of objects ``lo:hi`` (a fresh graph per call)."""
        # Per object: sin/cos of a 1-element tensor vs the same element in a longer one can take
        # different (vectorised / scalar) kernel paths.
        R_obj = torch.cat([axis_angle_to_matrix(self.rotvec[b : b + 1]) for b in range(lo, hi)])
        return torch.cat([R_obj, self.trans[lo:hi].unsqueeze(-1)], dim=-1)

    def zero_grad(self) -> None:
        """Clear the leaves' gradients (before an iteration's backward passes)."""
        self.opt.zero_grad(set_to_none=True)

    def step(self, it: int) -> None:
        """One AdamW step on the gradients of loop iteration ``it``; both recorded."""
        for name, p in zip(LEAVES, self.params):
            self.grads[name].append(p.grad.detach().clone())
        self.opt.step()
        self.step_iters.append(it)
        for name, p in zip(LEAVES, self.params):
            self.values[name].append(p.detach().clone())

    def end_iteration(self, it: int) -> None:
        """The release's schedule after loop iteration ``it``."""
        if (it + 1) % self.cfg.lr_half_interval == 0:
            # The release rebuilds AdamW (fresh moments) with rates scaled by 2^-(iters // interval).
            self.lrs = [lr * 2.0 ** (-((it + 1) // self.cfg.lr_half_interval)) for lr in self.lrs]
            self.opt = _adamw(self.cfg, self.params, self.lrs)

    def trace(self) -> dict[str, torch.Tensor]:
        """``opt_<leaf> [k+1, B, ...]`` and ``grad_<leaf> [k, B, ...]`` (:class:`ReleaseRun`'s fields)."""
        out = {f"opt_{n}": torch.stack(self.values[n]) for n in LEAVES}
        for n, p in zip(LEAVES, self.params):
            g = self.grads[n]
            out[f"grad_{n}"] = torch.stack(g) if g else p.new_zeros((0,) + tuple(p.shape))
        return out


# --------------------------------------------------------------------------- the loop


def _render_and_backprop(
    model: ReleaseModel,
    objs: PreparedObjects,
    cfg: ReleaseProtocolConfig,
    pose_of: Callable[[int, int], torch.Tensor],
    z: torch.Tensor,
    shape: torch.Tensor,
    texture: torch.Tensor,
    stepping: bool,
    precision: str = "float32",
) -> tuple[torch.Tensor, ...]:
    """One iteration's grid renders and losses, ``render_chunk`` objects at a time; with ``stepping``
    each chunk's loss is backpropagated (into the leaves' ``.grad``) before the next is built.

    ``pose_of(lo, hi)`` gives the C2O ``[hi - lo, 3, 4]`` rendered for objects ``lo:hi``. Returns
    (detached) ``rgb [B, R, 3]``, ``depth, acc_trans [B, R]``, ``loss, loss_rgb, loss_occ [B]``.
    """
    B = len(objs)
    diag_t = objs.diag_t
    parts: list[list[torch.Tensor]] = [[] for _ in range(6)]
    ch = max(1, cfg.render_chunk)
    for s in range(0, B, ch):
        e = min(B, s + ch)
        with torch.set_grad_enabled(stepping):
            # The pose -> rays part is rebuilt per chunk: each chunk's backward frees its graph.
            rgb, depth, acc = render_grid(
                model,
                objs.K[s:e],
                pose_of(s, e),
                objs.grid[s:e],
                z[s:e],
                diag_t[s:e],
                shape[s:e],
                texture[s:e],
                precision,
            )
            L, L_rgb, L_occ = release_loss(rgb, objs.rgb_tgt[s:e], objs.occ_tgt[s:e], acc, cfg.loss_occ_coef)
            if stepping:
                # Objects are independent: the sum's gradient is each object's own gradient.
                L.sum().backward()
        for acc_list, t in zip(parts, (rgb, depth, acc, L, L_rgb, L_occ)):
            acc_list.append(t.detach())
    return tuple(torch.cat(p) for p in parts)


def _rendered_c2o(
    cfg: ReleaseProtocolConfig, trace: RefinerTrace | None, opt: ReleaseOptimiser, it: int, lo: int, hi: int
) -> torch.Tensor:
    """C2O ``[hi - lo, 3, 4]`` rendered at loop iteration ``it`` for objects ``lo:hi``: the refiner's
    poses up to ``n_refiner_iters`` (SUP-NeRF), then the optimiser's (a fresh graph per call)."""
    on_refiner = trace is not None and it <= cfg.n_refiner_iters
    return invert_pose(trace.poses[it, lo:hi] if on_refiner else opt.o2c(lo, hi))


def _check(model: ReleaseModel, cfg: ReleaseProtocolConfig, B: int, seeds: list[int] | None) -> list[int]:
    if cfg.arch != model.cfg.arch:
        raise ValueError(f"protocol for {cfg.arch!r}, model is {model.cfg.arch!r}")
    seeds = list(range(B)) if seeds is None else list(seeds)
    if len(seeds) != B:
        raise ValueError(f"{len(seeds)} seeds for {B} objects")
    return seeds


def run_release_protocol(
    model: ReleaseModel,
    mean_shape: torch.Tensor,
    mean_texture: torch.Tensor,
    inputs: ReleaseInputs,
    cfg: ReleaseProtocolConfig,
    seeds: list[int] | None = None,
    z_vals: torch.Tensor | None = None,
    depth_z_vals: torch.Tensor | None = None,
    keep_renders: Collection[int] | None = None,
    enc_in: torch.Tensor | None = None,
    enc: EncoderOutput | None = None,
    precision: str = "float32",
    on_iteration: Callable[[int], None] | None = None,
) -> ReleaseRun:
    """The release's test-time pipeline for ``B`` objects at once (results independent of ``B``).

    Args:
        model: a release network (:func:`~.checkpoint.load_release_checkpoint`); its weights are
            not changed.
        mean_shape, mean_texture: ``[1, 256]`` mean training codes (SUP-NeRF's start codes).
        inputs: the objects.
        cfg: protocol settings; ``cfg.arch`` must match the model.
        seeds: per-object seeds of the random start and of the sample jitter (default ``0..B-1``).
        z_vals: ``[N, B, S]`` sample distances of each render, replacing the jitter (e.g. a
            reference's recorded ones); ``depth_z_vals`` likewise for the depth-metric renders.
        keep_renders: loop indices whose :class:`IterationRenders` are kept (``None``: every one;
            memory about ``N B R`` floats x 5 plus the lidar pixels).
        enc_in: ``[B, 3, 128, 128]`` encoder inputs to use instead of the ones built from the
            images (e.g. a reference's recorded tensor; ``ReleaseRun.enc_in`` keeps the built ones).
        enc: encoder outputs to use instead of running the encoder (e.g. a reference's).
        precision: the decoder's arithmetic, one of :data:`PRECISION_MODES`: ``float32`` (the
            release's, exact), ``bfloat16`` (autocast of the decoder, on any device) or ``tf32``
            (TensorFloat-32 CUDA matmuls; refused elsewhere).
        on_iteration: called with the loop index at the end of each loop iteration (progress, and
            the time up to a recorded one); the loop itself never waits for the device for it.

    The run happens on the model's device: the inputs (host tensors, or anywhere) are copied there
    once, and from the first loop iteration to the last nothing is read back to the host (the jitter
    comes from per-object generators on the device; the returned tensors stay there:
    :meth:`ReleaseRun.to_host`). On the CPU every result is the release's arithmetic bit for bit;
    elsewhere it is the same computation in that device's kernels.

    Returns:
        :class:`ReleaseRun` (see there; iteration indexing in :mod:`.config`).
    """
    B = len(inputs)
    seeds = _check(model, cfg, B, seeds)
    device = next(model.parameters()).device
    for p in model.parameters():
        p.requires_grad_(False)
    with matmul_precision(precision, device):
        if precision not in PRECISION_MODES:
            raise ValueError(f"precision {precision!r}: one of {', '.join(PRECISION_MODES)}")
        objs = prepare_objects(inputs, cfg, device)
        enc, shape0, texture0, pose_init, trace = _feed_forward(
            model, inputs, objs, cfg, seeds, (mean_shape, mean_texture), enc, enc_in, device
        )
        opt = ReleaseOptimiser(cfg, shape0, texture0, trace.poses[-1] if trace is not None else pose_init)
        z_vals, depth_z_vals = (None if t is None else t.to(device) for t in (z_vals, depth_z_vals))
        rec = _loop(model, objs, cfg, opt, trace, seeds, z_vals, depth_z_vals, keep_renders, precision, on_iteration)
    return ReleaseRun(
        cfg=cfg,
        **rec,
        step_iters=np.asarray(opt.step_iters, dtype=np.int64),
        **opt.trace(),
        **_object_fields(objs),
        enc=enc,
        pose_init=pose_init,
        refiner=trace,
    )


def _feed_forward(
    model: ReleaseModel,
    inputs: ReleaseInputs,
    objs: PreparedObjects,
    cfg: ReleaseProtocolConfig,
    seeds: list[int],
    means: tuple[torch.Tensor, torch.Tensor],
    enc: EncoderOutput | None,
    enc_in: torch.Tensor | None,
    device: torch.device,
) -> tuple[EncoderOutput, torch.Tensor, torch.Tensor, torch.Tensor, RefinerTrace | None]:
    """The encoder's outputs (or the given ones), the start codes ``[B, 256]`` x 2, the start pose and
    (SUP-NeRF) the refiner's trace from it."""
    if enc is None:
        enc = encode_objects(
            model,
            objs.enc_in if enc_in is None else enc_in.to(device=device, dtype=torch.float32),
            cfg.bn_mode,
            cfg.encoder_chunk,
        )
    else:
        enc = _to_device(enc, device)
    shape0, texture0 = initial_codes(cfg.arch, enc, *(m.to(device=device, dtype=torch.float32) for m in means))
    # The random start is host arithmetic (python's random, numpy) on the host's K.
    pose_init = start_poses(inputs.K.to(torch.float32).cpu(), inputs.box2d, inputs.pose_init, seeds, cfg).to(device)
    trace = None
    if cfg.arch == "supnerf":
        roi_enc = torch.from_numpy(objs.roi_enc.astype(np.int64)).to(device)
        trace = run_refiner(
            model, enc.pose, pose_init, objs.wlh, roi_enc, objs.K, cfg.n_refiner_iters, cfg.standardize_quaternion
        )
    return enc, shape0, texture0, pose_init, trace


def _object_fields(objs: PreparedObjects) -> dict[str, object]:
    """The per-object inputs a :class:`ReleaseRun` keeps: ROIs, encoder inputs, targets, true pose, lidar."""
    return {
        "roi_enc": objs.roi_enc,
        "roi_render": objs.roi_render,
        "enc_in": objs.enc_in,
        "rgb_tgt": objs.rgb_tgt,
        "occ_tgt": objs.occ_tgt,
        "pose_gt": objs.pose_gt,
        "lidar_xy": [np.stack([x, y], axis=1).astype(np.int32) for x, y, _ in objs.lidar],
        "lidar_z": [z for _, _, z in objs.lidar],
        "lidar_count": np.asarray([len(x) for x, _, _ in objs.lidar], dtype=np.int64),
    }


def _loop(
    model: ReleaseModel,
    objs: PreparedObjects,
    cfg: ReleaseProtocolConfig,
    opt: ReleaseOptimiser,
    trace: RefinerTrace | None,
    seeds: list[int],
    z_vals: torch.Tensor | None,
    depth_z_vals: torch.Tensor | None,
    keep_renders: Collection[int] | None,
    precision: str = "float32",
    on_iteration: Callable[[int], None] | None = None,
) -> dict:
    """The ``cfg.num_iters`` loop iterations: render, (maybe) keep the renders, (maybe) step.

    Returns :class:`ReleaseRun`'s per-iteration fields (``c2o`` ... ``n_steps``, ``renders``).
    Everything stays on the device: no iteration reads a value back to the host (its control flow
    depends only on the iteration number), so the device is never waited for inside the loop.
    """
    B, S = len(objs), cfg.n_samples
    gens = object_generators(seeds, objs.diag_t.device)
    diag_t = objs.diag_t
    keep = None if keep_renders is None else set(keep_renders)
    rec: dict[str, list] = {
        k: []
        for k in ("c2o", "o2c", "shape", "texture", "z_vals", "depth_z_vals", "loss", "loss_rgb", "loss_occ", "n_steps")
    }
    renders: dict[int, IterationRenders] = {}
    for it in range(cfg.num_iters):
        stepping = it >= cfg.first_step_iter
        opt.zero_grad()
        pose_of = partial(_rendered_c2o, cfg, trace, opt, it)
        with torch.no_grad():
            c2o = pose_of(0, B)
        z_it = sample_depths(c2o, objs.diag, gens, S, None if z_vals is None else z_vals[it], diag_t)
        rgb, depth, acc, loss, l_rgb, l_occ = _render_and_backprop(
            model, objs, cfg, pose_of, z_it, opt.shape, opt.texture, stepping, precision
        )
        # The depth metric's render has its own jitter, drawn at every iteration.
        dz_it = sample_depths(c2o, objs.diag, gens, S, None if depth_z_vals is None else depth_z_vals[it], diag_t)
        if keep is None or it in keep:
            ray_d, z_d = render_lidar_depth(
                model, objs.K, c2o, objs.lidar_px, dz_it, diag_t, opt.shape.detach(), opt.texture.detach(), precision
            )
            renders[it] = IterationRenders(rgb, depth, acc, ray_d, z_d)
        for k, v in (
            ("c2o", c2o),
            ("o2c", invert_pose(c2o)),
            ("shape", opt.shape.detach().clone()),
            ("texture", opt.texture.detach().clone()),
            ("z_vals", z_it),
            ("depth_z_vals", dz_it),
            ("loss", loss),
            ("loss_rgb", l_rgb),
            ("loss_occ", l_occ),
        ):
            rec[k].append(v)
        rec["n_steps"].append(opt.n_steps)
        if stepping:
            opt.step(it)
        opt.end_iteration(it)
        if on_iteration is not None:
            on_iteration(it)
    out = {k: torch.stack(v) for k, v in rec.items() if k != "n_steps"}
    return {**out, "n_steps": np.asarray(rec["n_steps"], dtype=np.int64), "renders": renders}
