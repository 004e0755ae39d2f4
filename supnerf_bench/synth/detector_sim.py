"""A stand-in for Mask R-CNN: instance masks with a detector's imperfections.

Masks start from the rendered instance map (what is truly visible) and are then
eroded or dilated by a pixel or two, shifted by up to a pixel, and sometimes
missed (more often when small or dark), with a score that grows with size.
"""

from __future__ import annotations

import cv2
import numpy as np

from supnerf_bench.synth.shapes import KIND_TO_COCO_LABEL

MIN_VISIBLE_PIXELS = 40
SCORE_THRESHOLD = 0.5


def shift_mask(mask: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """Shift an ``[H, W]`` mask by whole pixels, filling with zeros (no wrap-around)."""
    out = np.zeros_like(mask)
    h, w = mask.shape
    out[max(dy, 0) : h + min(dy, 0), max(dx, 0) : w + min(dx, 0)] = mask[
        max(-dy, 0) : h + min(-dy, 0), max(-dx, 0) : w + min(-dx, 0)
    ]
    return out


def simulate_instance_masks(
    instance: np.ndarray,
    actor_kinds: dict[int, str],
    rng: np.random.Generator,
    night: bool = False,
) -> list[tuple[str, float, np.ndarray]]:
    """Detector-like masks of one image.

    Args:
        instance: ``[H, W]`` int32 actor id per pixel (negative: ground or sky).
        actor_kinds: actor id -> kind; kinds outside ``KIND_TO_COCO_LABEL`` are never detected.
        rng: the image's own generator (determinism per image).
        night: dark images miss more.

    Returns:
        ``(label, score, mask [H, W] bool)`` sorted by descending score, scores >= 0.5.
    """
    ids, counts = np.unique(instance[instance >= 0], return_counts=True)
    out: list[tuple[str, float, np.ndarray]] = []
    kernel = np.ones((3, 3), np.uint8)
    for actor_id, count in zip(ids.tolist(), counts.tolist()):
        label = KIND_TO_COCO_LABEL.get(actor_kinds.get(actor_id, ""))
        if label is None or count < MIN_VISIBLE_PIXELS:
            continue
        p_miss = 0.03 + 0.25 * np.exp(-count / 400.0) + (0.08 if night else 0.0)
        # Draw every random number whatever the branch, so one image's masks do not
        # shift the randomness of the next instance.
        u_miss, u_morph, n_iter, dx, dy, u_score = (
            rng.random(), rng.random(), int(rng.integers(1, 3)), int(rng.integers(-1, 2)),
            int(rng.integers(-1, 2)), rng.random(),
        )
        if u_miss < p_miss:
            continue
        m = (instance == actor_id).astype(np.uint8)
        if u_morph < 0.35:
            m = cv2.erode(m, kernel, iterations=n_iter)
        elif u_morph < 0.7:
            m = cv2.dilate(m, kernel, iterations=n_iter)
        m = shift_mask(m, dx, dy)
        if m.sum() < MIN_VISIBLE_PIXELS // 2:
            continue
        score = float(np.clip(0.5 + 0.5 * (1 - np.exp(-count / 1500.0)) * (0.75 + 0.25 * u_score), 0.5, 0.999))
        out.append((label, round(score, 4), m.astype(bool)))
    out.sort(key=lambda x: -x[1])
    return out
