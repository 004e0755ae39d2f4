"""``supbench train-masks``: train the demo detector on a split whose instance masks are exact.

The embedded world writes its true instance masks (``instance_masks_gt.jsonl``, the canonical
masks table with score 1); any masks table of a split's images can serve as the training truth.
Training starts from random weights (nothing is downloaded). Each step draws ``batch_size``
images, cuts a random ``crop`` out of each (the network is fully convolutional, so it is then
run on whole images), flips half of them and scales their brightness (the world has night
scenes), and takes one AdamW step on torchvision's Mask R-CNN losses. A warm-up and a cosine
decay of the learning rate; gradients clipped.

Resumable: ``checkpoint.pt`` (weights, optimiser, step, random state) is written atomically
every ``save_every`` steps, and a rerun with the same settings goes on from it (``metrics.jsonl``
cut back to the checkpoint's step, so no step is listed twice); other settings are refused once
a checkpoint exists (before that nothing was trained, and the folder is simply started afresh).
The images and the true masks are all read and checked before the first file is written, and
the folder is written under its lock (:func:`~supnerf_bench.fileio.output_lock`). The end product
is ``detector.pt``: the weights, the network's configuration and how it was trained, in the
format ``supbench masks --weights`` reads.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from pycocotools import mask as mask_utils

from supnerf_bench.fileio import (
    CheckpointError,
    atomic_torch_save,
    atomic_write_text,
    check_out_folder,
    output_lock,
    refuse_out_in_inputs,
    safe_torch_load,
    sha256_file,
    write_failure,
)
from supnerf_bench.masks import decode_rle, read_masks_table
from supnerf_bench.segmentation.architectures import DemoDetectorConfig, build_demo_detector
from supnerf_bench.segmentation.images import ImageReader, list_images
from supnerf_bench.segmentation.weights import write_demo_detector


@dataclass
class MaskTrainConfig:
    """How the demo detector is trained (all of it is recorded in the checkpoint).

    Attributes:
        steps: optimiser steps.
        batch_size: images per step.
        crop: ``(width, height)`` of the random crop of each image, pixels.
        lr: peak AdamW learning rate; ``warmup`` steps of linear warm-up, then cosine decay to
            ``lr * final_lr_share``.
        weight_decay: AdamW weight decay.
        grad_clip: gradient norm clip.
        min_instance_pixels: instances with fewer pixels left in a crop are dropped from it.
        seed: draws of images, crops and flips; the network's initial weights.
        save_every: steps between checkpoints.
        network: the network's sizes.
    """

    steps: int = 700
    batch_size: int = 2
    crop: tuple[int, int] = (512, 320)
    lr: float = 2e-3
    warmup: int = 100
    final_lr_share: float = 0.05
    weight_decay: float = 1e-4
    grad_clip: float = 10.0
    min_instance_pixels: int = 20
    seed: int = 0
    save_every: int = 50
    network: DemoDetectorConfig = field(default_factory=DemoDetectorConfig)

    def __post_init__(self) -> None:
        # 0 is a value here, never "the default": each count is checked as given.
        for name, least in (("steps", 1), ("batch_size", 1), ("seed", 0), ("save_every", 1), ("warmup", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"--{name.replace('_', '-')} {value}: must be >= {least}")


@dataclass
class TrainingImage:
    """One training image: ``rgb [H, W, 3]`` uint8, its instances' masks as COCO RLE (decoded when the
    image is drawn, so thousands of images fit in memory) and ``labels [N]`` class indices."""

    key: str
    rgb: np.ndarray
    rles: list[dict]  # pycocotools' {"size": [H, W], "counts": bytes}, one per instance
    labels: np.ndarray

    @property
    def masks(self) -> np.ndarray:
        """``[N, H, W]`` bool."""
        h, w = self.rgb.shape[:2]
        if not self.rles:
            return np.zeros((0, h, w), bool)
        return np.moveaxis(mask_utils.decode(self.rles), -1, 0).astype(bool)


def load_training_images(
    dataset: str,
    dataroot: str | Path,
    split: str,
    gt_masks: str | Path,
    classes: tuple[str, ...],
    version: str | None = None,
) -> list[TrainingImage]:
    """The split's images with their true masks of ``classes`` (background first; others ignored).

    Every RLE is decoded once here (a bad one names the file and record, before anything is
    written); only its compressed form is kept.
    """
    images = list_images(dataset, dataroot, split, version=version)
    by_image: dict[str, list] = {}
    for r in read_masks_table(gt_masks):
        by_image.setdefault(r.image, []).append(r)
    reader = ImageReader(images)
    out = []
    for key in images.keys:
        rgb = reader.read(key)
        recs = [r for r in by_image.get(key, []) if r.label in classes]
        h, w = rgb.shape[:2]
        for r in recs:
            decode_rle(r.rle, r.height, r.width, where=f"{gt_masks}: {r.source_record}")
            if (r.height, r.width) != (h, w):
                raise ValueError(f"{gt_masks}: masks of {key} are {(r.height, r.width)} but the image is {(h, w)}")
        rles = [{"size": [h, w], "counts": r.rle.encode("ascii")} for r in recs]
        out.append(TrainingImage(key, rgb, rles, np.array([classes.index(r.label) for r in recs], np.int64)))
    if not out:
        raise ValueError(f"no images in the {split} split of {dataroot}")
    return out


def augmented_sample(
    image: TrainingImage,
    cfg: MaskTrainConfig,
    rng: np.random.Generator,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """A random crop of one image (flipped, brightness scaled) and its targets.

    Returns ``image [3, h, w]`` float in ``[0, 1]`` and torchvision's target dict: ``boxes
    [N, 4]`` (``x1, y1, x2, y2``, the cropped masks' extents), ``labels [N]``, ``masks [N, h, w]`` uint8.
    """
    H, W = image.rgb.shape[:2]
    cw, ch = min(cfg.crop[0], W), min(cfg.crop[1], H)
    x0, y0 = int(rng.integers(0, W - cw + 1)), int(rng.integers(0, H - ch + 1))
    flip, gain = bool(rng.random() < 0.5), float(rng.uniform(0.6, 1.4))
    rgb = image.rgb[y0 : y0 + ch, x0 : x0 + cw]
    masks = image.masks[:, y0 : y0 + ch, x0 : x0 + cw]
    if flip:
        rgb, masks = rgb[:, ::-1], masks[:, :, ::-1]
    keep = masks.reshape(len(masks), -1).sum(1) >= cfg.min_instance_pixels
    masks, labels = np.ascontiguousarray(masks[keep]), image.labels[keep]
    boxes = np.zeros((len(masks), 4), np.float32)
    for i, m in enumerate(masks):
        cols, rows = np.flatnonzero(m.any(0)), np.flatnonzero(m.any(1))
        boxes[i] = (cols[0], rows[0], cols[-1] + 1, rows[-1] + 1)
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div(255.0).mul(gain).clamp(0, 1)
    target = {
        "boxes": torch.from_numpy(boxes),
        "labels": torch.from_numpy(labels),
        "masks": torch.from_numpy(masks.astype(np.uint8)),
    }
    return x, target


def learning_rate(step: int, cfg: MaskTrainConfig) -> float:
    """Linear warm-up to ``cfg.lr`` over ``cfg.warmup`` steps, then cosine decay to ``lr * final_lr_share``."""
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    t = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    floor = cfg.lr * cfg.final_lr_share
    return floor + 0.5 * (cfg.lr - floor) * (1 + math.cos(math.pi * min(1.0, t)))


def _settings(cfg: MaskTrainConfig, dataset: str, dataroot: str, split: str, gt_masks: str) -> dict:
    return {
        "config": json.loads(json.dumps(asdict(cfg))),
        "dataset": dataset,
        "dataroot": str(Path(dataroot).resolve()),
        "split": split,
        "gt_masks_sha256": sha256_file(gt_masks),
    }


def train_demo_detector(
    out: str | Path,
    dataroot: str | Path,
    gt_masks: str | Path,
    cfg: MaskTrainConfig | None = None,
    dataset: str = "nuscenes",
    split: str = "train",
    version: str | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict:
    """Train (or resume) the demo detector into ``out``; returns a summary (steps, seconds, losses, file)."""
    cfg = cfg or MaskTrainConfig()
    out = check_out_folder(out)
    refuse_out_in_inputs(out, {"--dataroot": dataroot, "--gt-masks": gt_masks})
    with output_lock(out, "train-masks"):
        # Every image and true mask is read and checked before anything is written, so a refused
        # run leaves nothing (a train_settings.json) that its corrected rerun would be refused by.
        classes = tuple(cfg.network.classes)
        data = load_training_images(dataset, dataroot, split, gt_masks, classes, version=version)
        settings = _settings(cfg, dataset, str(dataroot), split, str(gt_masks))
        _check_settings(out, settings)
        return _train(out, data, cfg, settings, progress, log)


def _check_settings(out: Path, settings: dict) -> None:
    """Record ``settings`` in ``out``, or refuse a folder that holds a training with other settings.

    A folder whose settings differ but that holds no checkpoint and no detector (a run killed or
    refused before its first checkpoint) holds nothing trained: it is started afresh.
    """
    settings_path = out / "train_settings.json"
    previous = None
    if settings_path.exists():
        try:
            previous = json.loads(settings_path.read_text())
        except (OSError, ValueError):
            previous = None
        if previous == settings:
            return
        trained = [n for n in ("checkpoint.pt", "detector.pt") if (out / n).exists()]
        if trained:
            changed = sorted(k for k in settings if not isinstance(previous, dict) or previous.get(k) != settings[k])
            raise ValueError(
                f"{out} holds a training with other settings ({', '.join(changed)} differ): "
                "choose another --out or delete it"
            )
    atomic_write_text(settings_path, json.dumps(settings, indent=1, sort_keys=True))


def _cut_metrics(path: Path, step: int) -> None:
    """Keep the lines of ``metrics.jsonl`` up to ``step`` (a resumed run writes the later ones again)."""
    if not path.exists():
        return
    text = path.read_text()
    kept = []
    for line in text.splitlines():
        try:
            if int(json.loads(line)["step"]) <= step:
                kept.append(line + "\n")
        except (ValueError, KeyError, TypeError):  # a line cut by a kill, or not ours: dropped
            continue
    if "".join(kept) != text:
        atomic_write_text(path, "".join(kept))


def _train(
    out: Path,
    data: list[TrainingImage],
    cfg: MaskTrainConfig,
    settings: dict,
    progress: bool,
    log: Callable[[str], None],
) -> dict:
    """The training loop of :func:`train_demo_detector` (under the folder's lock, settings recorded)."""
    torch.manual_seed(cfg.seed)
    model = build_demo_detector(cfg.network)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    rng = np.random.default_rng(cfg.seed)
    ckpt_path = out / "checkpoint.pt"
    step, seconds = _resume(out, ckpt_path, model, opt, rng, log)
    _cut_metrics(out / "metrics.jsonl", step)

    model.train()
    metrics_path = out / "metrics.jsonl"
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=step, desc="train-masks", unit="step")
    losses: dict[str, float] = {}
    t_start = time.perf_counter() - seconds
    while step < cfg.steps:
        loss, losses = _train_step(model, opt, data, cfg, rng, step)
        step += 1
        if step % 10 == 0 or step == cfg.steps:
            _append_metrics(metrics_path, step, cfg, losses, t_start)
        if step % cfg.save_every == 0 or step == cfg.steps:
            atomic_torch_save(
                {
                    "model": model.state_dict(),
                    "optimizer": opt.state_dict(),
                    "step": step,
                    "seconds": time.perf_counter() - t_start,
                    "rng": json.dumps(rng.bit_generator.state),
                },
                ckpt_path,
            )
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{float(loss):.3f}")
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - t_start
    final = out / "detector.pt"
    write_demo_detector(
        final,
        model,
        cfg.network,
        {
            **settings,
            "seconds": round(seconds, 1),
            "threads": torch.get_num_threads(),
            "torch": str(torch.__version__),
            "images": len(data),
            "instances": int(sum(len(d.labels) for d in data)),
            "last_losses": losses,
        },
    )
    return {
        "steps": step,
        "seconds": seconds,
        "losses": losses,
        "detector": str(final),
        "parameters": sum(p.numel() for p in model.parameters()),
        "images": len(data),
    }


def _resume(
    out: Path,
    ckpt_path: Path,
    model: torch.nn.Module,
    opt: torch.optim.Optimizer,
    rng: np.random.Generator,
    log: Callable[[str], None],
) -> tuple[int, float]:
    """Load ``ckpt_path`` (if there is one) into ``model``, ``opt`` and ``rng``; returns the step
    reached and the seconds trained so far (``0, 0.0`` without a checkpoint)."""
    step, seconds = 0, 0.0
    if ckpt_path.exists():
        state = safe_torch_load(ckpt_path)
        try:
            model.load_state_dict(state["model"])  # type: ignore[index]
            opt.load_state_dict(state["optimizer"])  # type: ignore[index]
            step, seconds = int(state["step"]), float(state["seconds"])  # type: ignore[index]
            rng.bit_generator.state = json.loads(state["rng"])  # type: ignore[index]
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(
                f"checkpoint {ckpt_path} is not a train-masks checkpoint of these settings "
                f"({type(exc).__name__}: {str(exc).splitlines()[0][:120] if str(exc) else ''}): "
                "delete it to start afresh"
            ) from None
        log(f"resuming {out} at step {step}")
    return step, seconds


def _train_step(
    model: torch.nn.Module,
    opt: torch.optim.Optimizer,
    data: list[TrainingImage],
    cfg: MaskTrainConfig,
    rng: np.random.Generator,
    step: int,
) -> tuple[torch.Tensor, dict[str, float]]:
    """One optimiser step (``step`` counts those before it) on a batch drawn from ``data`` with ``rng``;
    returns the total loss (a scalar tensor) and its parts."""
    for group in opt.param_groups:
        group["lr"] = learning_rate(step, cfg)
    picks = rng.integers(0, len(data), size=cfg.batch_size)
    batch = [augmented_sample(data[int(i)], cfg, rng) for i in picks]
    loss_parts = model([b[0] for b in batch], [b[1] for b in batch])
    loss = sum(loss_parts.values())
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
    opt.step()
    return loss, {k: float(v.detach()) for k, v in loss_parts.items()}


def _append_metrics(
    metrics_path: Path, step: int, cfg: MaskTrainConfig, losses: dict[str, float], t_start: float
) -> None:
    """Append the line of ``step`` (learning rate, losses, seconds since ``t_start``) to ``metrics.jsonl``."""
    line = (
        json.dumps(
            {
                "step": step,
                "lr": learning_rate(step - 1, cfg),
                **losses,
                "seconds": round(time.perf_counter() - t_start, 1),
            }
        )
        + "\n"
    )
    try:
        with open(metrics_path, "a") as fh:
            fh.write(line)
    except OSError as exc:  # a full disk fails in write(), which names no file
        raise write_failure(metrics_path, exc) from None
