"""``supbench train``: joint training of a method on an object table.

Every random choice of step ``k`` (which objects, which rays, the sample jitter,
the random initial poses) is drawn from generators seeded by ``(seed, k)``, so a
run resumed from a checkpoint at step ``k`` continues exactly as the
uninterrupted run would: the checkpoint needs only the weights, the optimiser
state and ``k``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from supnerf_bench import __version__
from supnerf_bench.fileio import CheckpointError, CheckpointFile, atomic_torch_save, safe_torch_load
from supnerf_bench.models.data import ObjectBatch, ObjectTable
from supnerf_bench.models.methods import MethodConfig, TrainConfig, config_from_dict
from supnerf_bench.models.model import ObjectReconstructor
from supnerf_bench.models.pose_ops import (
    geodesic_angle,
    normalised_box_code,
    pose_with_parts,
    project_box_corners,
    sample_initial_pose,
)

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"


def _step_generators(seed: int, step: int) -> tuple[np.random.Generator, torch.Generator]:
    g = torch.Generator().manual_seed(int(np.random.SeedSequence([seed, step]).generate_state(1)[0]))
    return np.random.default_rng([seed, step, 7]), g


def corner_loss(pred_code: torch.Tensor, true_code: torch.Tensor, scale: float) -> torch.Tensor:
    """Mean corner distance (the paper's pose loss) between ``[B, 16]`` normalised box codes.

    Codes are in ROI units (divided by the ROI side); ``scale`` (the encoder's input size)
    turns them into pixels of the encoder's input, the same for every camera.
    """
    d = (pred_code - true_code).reshape(-1, 8, 2) * scale
    return torch.sqrt((d**2).sum(-1) + 1e-12).mean()


def jittered_rois(rois: np.ndarray, cfg: TrainConfig, rng: np.random.Generator) -> np.ndarray:
    """``[B, 4]`` integer square ROIs: each of ``rois [B, 4]`` (``x0, y0, x1, y1``, pixels) with its side
    scaled by ``U(cfg.roi_scale)`` and its centre moved by ``U(-cfg.roi_shift, cfg.roi_shift)`` pixels
    along each axis, rounded to whole pixels (at least 2 pixels a side).

    Why: the encoder sees the ROI resized to a fixed size, so the ROI's margin around the object is part
    of what it learns. The recipes crop with 5 pixels around the mask's box on nuScenes and 15 on KITTI and
    Waymo (the authors' margins), so a car of a KITTI table fills less of the encoder's input than any car
    of a nuScenes training table, by 1.1-1.4x. The authors train with their box jitter (side x U(0.9, 1.1),
    shift U(-5, 5) pixels: ``aug_box2d`` of their released model); a wider scale covers the other margins.
    """
    rois = np.asarray(rois, dtype=np.float64)
    b = rois.shape[0]
    lo, hi = cfg.roi_scale
    scale = rng.uniform(lo, hi, size=b)
    shift = rng.uniform(-cfg.roi_shift, cfg.roi_shift, size=(b, 2))
    side = np.maximum(np.rint((rois[:, 2] - rois[:, 0]) * scale), 2.0)
    centre = (rois[:, :2] + rois[:, 2:]) / 2.0 + shift
    x0y0 = np.rint(centre - side[:, None] / 2.0)
    return np.concatenate([x0y0, x0y0 + side[:, None]], axis=1)


def roi_jitter_enabled(cfg: TrainConfig) -> bool:
    return tuple(cfg.roi_scale) != (1.0, 1.0) or cfg.roi_shift > 0


def jittered_view(table: ObjectTable, batch: ObjectBatch, cfg: TrainConfig, seed: int, step: int) -> ObjectBatch:
    """``batch`` as the encoder and the pose loss see it under the ROI jitter: its ``image`` re-cropped to
    jittered ROIs (:func:`jittered_rois`) and ``roi`` those ROIs. Drawn from its own generator seeded by
    ``(seed, step)``, so the step's other draws are those of a run without the jitter."""
    rng = np.random.default_rng([seed, step, 11])
    rois = jittered_rois(batch.roi.cpu().numpy(), cfg, rng)
    idx = batch.index.tolist()
    image = torch.from_numpy(np.stack([table.encoder_input_at(i, r) for i, r in zip(idx, rois)]))
    return dataclasses.replace(
        batch,
        image=image.to(batch.image.device),
        roi=torch.as_tensor(rois, dtype=batch.roi.dtype, device=batch.roi.device),
    )


def training_losses(
    model: ObjectReconstructor,
    table: ObjectTable,
    batch: ObjectBatch,
    rng: np.random.Generator,
    gen: torch.Generator,
    view: ObjectBatch | None = None,
) -> dict[str, torch.Tensor]:
    """Losses of SPEC 5 for one batch: RGB (foreground and background), occupancy, corners.

    A pose network alone (``nerf: false``) has the pose loss only; a method without an encoder
    (CodeNeRF) the rendering losses only. ``view``: the batch as the encoder and the pose loss see it
    (the ROI jitter, :func:`jittered_view`); the rendering losses draw their rays in ``batch``'s own ROIs,
    whose pixels the table holds.
    """
    cfg = model.cfg
    view = batch if view is None else view
    enc = model.encoder(view.image) if model.encoder is not None else {}
    losses: dict[str, torch.Tensor] = {}
    total = torch.zeros((), device=batch.K.device)
    if cfg.nerf:
        losses = rendering_losses(model, table, batch, enc, gen)
        total = losses["rgb"] + cfg.loss.w_occ * losses["occupancy"]
    if cfg.pose_module in ("refiner", "direct", "pnp"):
        pose = pose_losses(model, view, enc, gen, losses)
        total = total + cfg.loss.w_pose * pose
    losses["total"] = total
    return losses


def rendering_losses(
    model: ObjectReconstructor, table: ObjectTable, batch: ObjectBatch, enc: dict, gen: torch.Generator
) -> dict[str, torch.Tensor]:
    """RGB and occupancy losses of ``train_rays`` random rays per object, rendered at the true pose."""
    cfg = model.cfg
    shape, texture = model.codes(enc, batch.instance)
    b = batch.image.shape[0]
    n = cfg.render.train_rays
    # Random rays over the ROI, as the authors draw 1024 random rays per image.
    x0, y0, x1, y1 = batch.roi.unbind(-1)
    m = cfg.render.margin
    r = torch.rand(b, n, 2, generator=gen)
    uv = torch.stack(
        [
            x0[:, None] + m + r[..., 0] * (x1 - x0 - 2 * m)[:, None],
            y0[:, None] + m + r[..., 1] * (y1 - y0 - 2 * m)[:, None],
        ],
        dim=-1,
    )
    target_rgb, occ, fg = table.pixel_targets(batch.index.tolist(), uv, cfg.render.background)
    # The decoder learns from ground-truth poses (the paper: more reliable training).
    out = model.render_rays(shape, texture, batch.R_o2c, batch.T_o2c, batch.K, uv, batch.wlh, gen, perturb=True)
    known = (occ != 2).float()
    denom = known.sum().clamp(min=1.0)
    rgb = (((out["rgb"] - target_rgb) ** 2).sum(-1) * known).sum() / denom
    occupancy = (((out["occupancy"] - fg.float()) ** 2) * known).sum() / denom
    return {"rgb": rgb, "occupancy": occupancy}


def pose_losses(
    model: ObjectReconstructor, batch: ObjectBatch, enc: dict, gen: torch.Generator, losses: dict[str, torch.Tensor]
) -> torch.Tensor:
    """The pose loss: the corner head's plus every refiner iteration's from a random start (each
    recorded in ``losses``)."""
    cfg = model.cfg
    scale = float(cfg.encoder.input_size)
    true_code = normalised_box_code(project_box_corners(batch.wlh, batch.R_o2c, batch.T_o2c, batch.K), batch.roi)
    direct = corner_loss(enc["corners"], true_code, scale)
    R0, T0 = sample_initial_pose(batch.roi, batch.K, gen, train=True)
    # PnP trains the corner head only (its pose is solved at test time).
    pose = direct
    for k, (R, T, corners) in enumerate(model.refine(enc, R0, T0, batch.K, batch.roi, batch.wlh)):
        if cfg.loss.pose_loss == "disentangled":
            parts = pose_with_parts(R, T, batch.R_o2c, batch.T_o2c, batch.K)
            it = sum(
                corner_loss(
                    normalised_box_code(project_box_corners(batch.wlh, Rp, Tp, batch.K), batch.roi),
                    true_code,
                    scale,
                )
                for Rp, Tp in parts
            ) / len(parts)
        else:
            it = corner_loss(normalised_box_code(corners, batch.roi), true_code, scale)
        losses[f"corners_it{k + 1}"] = it
        if cfg.loss.w_rotation > 0:
            rotation = geodesic_angle(R, batch.R_o2c).mean()
            losses[f"rotation_it{k + 1}"] = rotation
            it = it + cfg.loss.w_rotation * rotation
        pose = pose + it
    losses["corners_direct"] = direct
    return pose


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """The learning rate of step ``step`` (0-based) of a ``cfg.steps``-step run."""
    if cfg.lr_schedule == "constant":
        return cfg.lr
    if cfg.lr_schedule == "cosine":
        return cfg.lr * (0.1 + 0.45 * (1.0 + math.cos(math.pi * min(step, cfg.steps) / cfg.steps)))
    raise ValueError(f"train.lr_schedule {cfg.lr_schedule!r}: constant or cosine")


TOOLKIT_KEYS = ("method", "config_sections", "model", "num_instances")


def _read_checkpoint(
    path: str | Path, device: str = "cpu", trust: bool = False, loaded: CheckpointFile | None = None
) -> tuple[Path, dict]:
    """The checkpoint file of ``path`` (a file, or a training folder) and its contents.

    Read without running code from the file (see :func:`supnerf_bench.fileio.safe_torch_load`);
    raises :class:`CheckpointError` naming the file when it is not a toolkit checkpoint.
    ``loaded``: the file already read (:func:`supnerf_bench.fileio.read_checkpoint`; on the CPU).
    """
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT
    ckpt = loaded.content if loaded is not None else safe_torch_load(path, trust=trust, map_location=device)
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"checkpoint {path} holds a {type(ckpt).__name__}, not a checkpoint dict")
    missing = [k for k in TOOLKIT_KEYS if k not in ckpt]
    if missing:
        raise CheckpointError(
            f"checkpoint {path} is not a supnerf-bench checkpoint: no {missing[0]!r} key "
            f"(top-level keys: {', '.join(map(str, list(ckpt)[:8])) or 'none'})"
        )
    return path, ckpt


def _float32_weights(ckpt: dict) -> dict[str, torch.Tensor]:
    # Released checkpoints store float16 weights: load them back as float32.
    return {k: v.float() if v.is_floating_point() else v for k, v in ckpt["model"].items()}


def load_checkpoint(
    path: str | Path, device: str = "cpu", trust: bool = False, loaded: CheckpointFile | None = None
) -> tuple[ObjectReconstructor, dict]:
    """A model and the checkpoint dict from ``path`` (a file, or a training folder; ``loaded``: its
    contents, already read by :func:`supnerf_bench.fileio.read_checkpoint`)."""
    path, ckpt = _read_checkpoint(path, "cpu", trust, loaded)
    cfg = config_from_dict(ckpt["method"], ckpt["config_sections"], str(path))
    model = ObjectReconstructor(cfg, num_instances=ckpt["num_instances"])
    try:
        model.load_state_dict(_float32_weights(ckpt))
    except RuntimeError as exc:
        first = str(exc).splitlines()[1].strip() if len(str(exc).splitlines()) > 1 else str(exc)
        raise CheckpointError(f"checkpoint {path}: its weights do not fit its own configuration ({first})") from None
    return model.to(device), ckpt


def init_weights(model: ObjectReconstructor, cfg: MethodConfig, path: str | Path, device: str = "cpu") -> None:
    """Load the weights of checkpoint ``path`` into ``model`` (a fine-tuning start).

    The network sections (encoder, decoder, refiner, pose module) must match; losses, rendering,
    training and test-time settings may differ. A table with another instance count is refused where
    the embeddings are the codes (``codes: embedding``); with ``codes: encoder`` every instance's
    embedding starts at the checkpoint's mean embedding (the one test time uses).
    """
    path, ckpt = _read_checkpoint(path, device)
    mine, theirs = _sections(cfg), _stored_sections(ckpt, path)
    for key in ("pose_module", "codes", "nerf", "encoder", "decoder", "refiner"):
        if theirs.get(key) != mine[key]:
            raise ValueError(
                f"{path}: its {key} ({theirs.get(key)}) is not this "
                f"configuration's ({mine[key]}); fine-tuning needs the same network"
            )
    weights = _float32_weights(ckpt)
    n = model.shape_embedding.num_embeddings if model.shape_embedding is not None else None
    if n is not None and int(ckpt["num_instances"]) != n:
        if cfg.codes != "encoder":
            raise ValueError(
                f"{path}: trained on {ckpt['num_instances']} instances, this table has {n}; "
                f"fine-tune on the table it was trained on (codes: {cfg.codes}: the embeddings are the codes)"
            )
        # codes: encoder: an instance's code is the encoder's plus its embedding, and test time uses the
        # mean embedding. On another table every instance starts at that mean, so the fine-tuning starts
        # from the checkpoint's own test-time codes.
        for name in ("shape_embedding.weight", "texture_embedding.weight"):
            weights[name] = weights[name].mean(0, keepdim=True).expand(n, -1).clone()
    model.load_state_dict(weights)


def export_checkpoint(src: str | Path, dst: str | Path, half: bool = True) -> Path:
    """A slim copy of a training checkpoint for release: weights only (float16 by default), no optimiser."""
    _, ckpt = _read_checkpoint(src)
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in ckpt["model"].items()}
    slim = {k: v for k, v in ckpt.items() if k != "optimizer"}
    slim["model"] = state
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    atomic_torch_save(slim, dst)
    return dst


def _sections(cfg: MethodConfig) -> dict:
    d = cfg.to_dict()
    d.pop("name")
    return d


def _stored_sections(ckpt: dict, path: Path) -> dict:
    """A checkpoint's configuration with every key of this version (the defaults filled in for keys
    added since it was written), comparable with :func:`_sections`."""
    return _sections(config_from_dict(ckpt["method"], ckpt["config_sections"], str(path)))


def train(
    cfg: MethodConfig,
    data: str | Path,
    out: str | Path,
    device: str = "cpu",
    steps: int | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
    init_from: str | Path | None = None,
) -> dict:
    """Train ``cfg`` on the object table ``data`` into ``out`` (resuming from ``out/checkpoint.pt``).

    ``init_from``: fine-tune, starting from the weights of that checkpoint (same network and the
    same number of training instances) with a fresh optimiser at step 0. The checkpoint records it;
    a resumed run ignores it.

    Returns a summary: steps done, last losses, seconds, parameter count.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.train.seed)
    table = _training_table(cfg, data)
    model = ObjectReconstructor(cfg, num_instances=len(table.instance_index)).to(device)
    learning_rate(cfg.train, 0)  # an unknown schedule fails before any work
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    ckpt_path = out / CHECKPOINT
    start, init_from = _start(model, opt, cfg, ckpt_path, init_from, device, log)
    total_steps = steps if steps is not None else cfg.train.steps
    use_amp = cfg.train.amp and device.startswith("cuda")
    t0 = time.perf_counter()
    last: dict[str, float] = {}
    bar = tqdm(
        range(start, total_steps), initial=start, total=total_steps, desc=f"train {cfg.name}", disable=not progress
    )
    with open(out / METRICS, "a") as metrics:
        for step in bar:
            last = _training_step(model, opt, table, cfg, step, device, use_amp)
            done = step + 1
            if done % cfg.train.log_every == 0 or done == total_steps:
                metrics.write(json.dumps({"step": done, **last, "seconds": time.perf_counter() - t0}) + "\n")
                metrics.flush()
                bar.set_postfix(loss=f"{last['total']:.4f}")
            if done % cfg.train.checkpoint_every == 0 or done == total_steps:
                _save(model, opt, cfg, table, data, init_from, done, ckpt_path)
    return {
        "steps": total_steps,
        "resumed_from": start,
        "losses": last,
        "seconds": time.perf_counter() - t0,
        "parameters": sum(p.numel() for p in model.parameters()),
        "checkpoint": str(ckpt_path),
    }


def _training_table(cfg: MethodConfig, data: str | Path) -> ObjectTable:
    """The object table of a training, checked against the configuration before any work."""
    table = ObjectTable(data, input_size=cfg.encoder.input_size)
    if len(table) < cfg.train.batch_size:
        raise ValueError(f"{data}: {len(table)} objects, fewer than the batch size {cfg.train.batch_size}")
    if cfg.loss.pose_loss not in ("corners", "disentangled"):
        raise ValueError(f"loss.pose_loss {cfg.loss.pose_loss!r}: choose corners or disentangled")
    if not cfg.loss.w_rotation >= 0:
        raise ValueError(f"loss.w_rotation {cfg.loss.w_rotation!r}: a weight of at least 0 (0 leaves the term out)")
    return table


def _start(
    model: ObjectReconstructor,
    opt: torch.optim.Optimizer,
    cfg: MethodConfig,
    ckpt_path: Path,
    init_from: str | Path | None,
    device: str,
    log: Callable[[str], None],
) -> tuple[int, str | Path | None]:
    """The step a training starts at and its fine-tuning source: resumed from ``ckpt_path`` (same
    configuration only), fine-tuned from ``init_from``, or fresh."""
    if ckpt_path.exists():
        _, ckpt = _read_checkpoint(ckpt_path, device)
        if _stored_sections(ckpt, ckpt_path) != _sections(cfg) or ckpt["method"] != cfg.name:
            raise ValueError(f"{ckpt_path} was trained with another configuration; use a fresh --out")
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        start = int(ckpt["step"])
        log(f"resuming {cfg.name} from step {start} ({ckpt_path})")
        return start, ckpt.get("init_from")
    if init_from is not None:
        init_weights(model, cfg, init_from, device)
        log(f"fine-tuning {cfg.name} from the weights of {init_from}")
    return 0, init_from


def _training_step(
    model: ObjectReconstructor,
    opt: torch.optim.Optimizer,
    table: ObjectTable,
    cfg: MethodConfig,
    step: int,
    device: str,
    use_amp: bool,
) -> dict[str, float]:
    """One optimiser step (its objects, rays and jitter from the step's seeded generators); its losses."""
    rng, gen = _step_generators(cfg.train.seed, step)
    idx = np.sort(rng.choice(len(table), size=cfg.train.batch_size, replace=False))
    batch = table.batch(idx).to(device)
    view = jittered_view(table, batch, cfg.train, cfg.train.seed, step) if roi_jitter_enabled(cfg.train) else None
    with torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=use_amp):
        losses = training_losses(model, table, batch, rng, gen, view)
    opt.zero_grad(set_to_none=True)
    for group in opt.param_groups:  # set every step, so a resumed run follows the same schedule
        group["lr"] = learning_rate(cfg.train, step)
    losses["total"].backward()
    if cfg.train.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip)
    opt.step()
    return {k: float(v.detach()) for k, v in losses.items()}


def _save(
    model: ObjectReconstructor,
    opt: torch.optim.Optimizer,
    cfg: MethodConfig,
    table: ObjectTable,
    data: str | Path,
    init_from: str | Path | None,
    step: int,
    path: Path,
) -> None:
    """The training checkpoint at ``step``: weights, optimiser state and what a resume checks."""
    atomic_torch_save(
        {
            "method": cfg.name,
            "config_sections": _sections(cfg),
            "model": model.state_dict(),
            "optimizer": opt.state_dict(),
            "step": step,
            "num_instances": len(table.instance_index),
            "toolkit_version": __version__,
            "data": str(data),
            "init_from": None if init_from is None else str(init_from),
        },
        path,
    )
