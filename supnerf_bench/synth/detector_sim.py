"""A stand-in for Mask R-CNN: instance masks with a detector's imperfections.

Masks start from the rendered instance map (what is truly visible) and are then
eroded or dilated by a pixel or two, shifted by up to a pixel, and sometimes
missed (more often when small or dark), with a score that grows with size.

Each mask comes with the detector's box, as Mask R-CNN outputs one: its box head and
mask head are separate, so the box is not the mask's extent. Mask R-CNN pastes the mask
into its box, so the box mostly reaches a little beyond the mask (and sometimes falls a
fraction of a pixel short of it): each side moves out by ``BOX_PAD_PX`` plus a share of
the box size up to ``BOX_PAD_SHARE``, clipped to the image.
"""

from __future__ import annotations

import cv2
import numpy as np

from supnerf_bench.synth.shapes import KIND_TO_COCO_LABEL

MIN_VISIBLE_PIXELS = 40
SCORE_THRESHOLD = 0.5
BOX_PAD_PX = (-0.5, 1.0)  # uniform range of each side's fixed outward move, pixels
BOX_PAD_SHARE = 0.025  # plus up to this share of the box's width (x sides) or height (y sides)

Detection = tuple[str, float, np.ndarray, tuple[float, float, float, float]]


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
) -> list[Detection]:
    """Detector-like masks (and their boxes) of one image.

    Args:
        instance: ``[H, W]`` int32 actor id per pixel (negative: ground or sky).
        actor_kinds: actor id -> kind; kinds outside ``KIND_TO_COCO_LABEL`` are never detected.
        rng: the image's own generator (determinism per image).
        night: dark images miss more.

    Returns:
        ``(label, score, mask [H, W] bool, box)`` sorted by descending score, scores >= 0.5;
        ``box`` is the detector's ``(x1, y1, x2, y2)`` in continuous pixel coordinates
        (2 decimals), which differs from the mask's extent by a few pixels.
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
            rng.random(),
            rng.random(),
            int(rng.integers(1, 3)),
            int(rng.integers(-1, 2)),
            int(rng.integers(-1, 2)),
            rng.random(),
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
    # The boxes draw their randomness after every mask is made, so the masks themselves are
    # the same random draws as before boxes existed.
    h, w = instance.shape
    with_boxes: list[Detection] = []
    for label, score, m in out:
        with_boxes.append((label, score, m, _detector_box(m, rng, w, h)))
    with_boxes.sort(key=lambda x: -x[1])
    return with_boxes


def _detector_box(
    mask: np.ndarray,
    rng: np.random.Generator,
    width: int,
    height: int,
) -> tuple[float, float, float, float]:
    """A detector's box around a non-empty ``[H, W]`` mask: its extent moved out a few pixels per side."""
    cols = np.flatnonzero(mask.any(axis=0))
    rows = np.flatnonzero(mask.any(axis=1))
    x0, y0, x1, y1 = float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1)
    pad = rng.uniform(*BOX_PAD_PX, size=4) + rng.uniform(0.0, BOX_PAD_SHARE, size=4) * np.array(
        [x1 - x0, y1 - y0, x1 - x0, y1 - y0]
    )
    box = (
        max(0.0, x0 - pad[0]),
        max(0.0, y0 - pad[1]),
        min(float(width), x1 + pad[2]),
        min(float(height), y1 + pad[3]),
    )
    return tuple(round(float(v), 2) for v in box)  # type: ignore[return-value]


def exact_instance_masks(instance: np.ndarray, actor_kinds: dict[int, str]) -> list[Detection]:
    """The true instance masks of one image, in the detector's record shape (score 1, box = extent).

    What a perfect detector would return: one mask per actor whose kind has a COCO label and
    that shows at least ``MIN_VISIBLE_PIXELS`` pixels. It is the ground truth that the demo
    detector is trained on and that mask AP is scored against.

    Args:
        instance: ``[H, W]`` int32 actor id per pixel (negative: ground or sky).
        actor_kinds: actor id -> kind.

    Returns:
        ``(label, 1.0, mask [H, W] bool, box)`` in increasing actor id order.
    """
    ids, counts = np.unique(instance[instance >= 0], return_counts=True)
    out: list[Detection] = []
    for actor_id, count in zip(ids.tolist(), counts.tolist()):
        label = KIND_TO_COCO_LABEL.get(actor_kinds.get(actor_id, ""))
        if label is None or count < MIN_VISIBLE_PIXELS:
            continue
        m = instance == actor_id
        cols = np.flatnonzero(m.any(axis=0))
        rows = np.flatnonzero(m.any(axis=1))
        box = (float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1))
        out.append((label, 1.0, m, box))
    return out
