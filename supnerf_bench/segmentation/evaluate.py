"""Mask AP of a masks table against the true instance masks, with pycocotools' ``COCOeval`` (segm).

Both tables are the canonical masks table (SPEC 4.2); the truth is the embedded world's
``instance_masks_gt.jsonl`` (every instance of a COCO class with at least 40 visible pixels).
Only the images of ``keys`` and the instances of ``label`` count, so AP is "mask AP for cars on
the val split". COCO's usual area ranges and 100 detections per image apply.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterable

import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from supnerf_bench.masks import MaskRecord


def _coco(records: list[MaskRecord], image_ids: dict[str, int], label: str, with_scores: bool) -> list[dict]:
    anns = []
    for r in records:
        if r.label != label or r.image not in image_ids:
            continue
        rle = {"size": [r.height, r.width], "counts": r.rle}
        ann = {
            "id": len(anns) + 1,
            "image_id": image_ids[r.image],
            "category_id": 1,
            "segmentation": rle,
            "area": float(mask_utils.area(rle)),
            "bbox": [float(v) for v in mask_utils.toBbox(rle)],
            "iscrowd": 0,
        }
        if with_scores:
            ann["score"] = float(r.score)
        anns.append(ann)
    return anns


def mask_ap(truth: list[MaskRecord], predicted: list[MaskRecord], keys: Iterable[str], label: str = "car") -> dict:
    """COCO mask AP (IoU 0.5:0.95), AP50, AP75 and AP by COCO area range of ``predicted`` against ``truth``.

    Returns ``{"AP", "AP50", "AP75", "AP_small", "AP_medium", "AP_large", "images",
    "truth_instances", "predicted_instances"}``; APs are in ``[0, 1]`` (COCOeval's -1, "no truth
    instances in that range", becomes NaN). COCO's ranges: small < 32^2, medium < 96^2 pixels.
    """
    keys = sorted(set(keys))
    image_ids = {k: i + 1 for i, k in enumerate(keys)}
    sizes = {r.image: (r.height, r.width) for r in [*truth, *predicted]}
    gt = {
        "images": [
            {"id": i, "file_name": k, "height": sizes.get(k, (0, 0))[0], "width": sizes.get(k, (0, 0))[1]}
            for k, i in image_ids.items()
        ],
        "categories": [{"id": 1, "name": label}],
        "annotations": _coco(truth, image_ids, label, with_scores=False),
    }
    dets = _coco(predicted, image_ids, label, with_scores=True)
    result = {"images": len(keys), "truth_instances": len(gt["annotations"]), "predicted_instances": len(dets)}
    names = ("AP", "AP50", "AP75", "AP_small", "AP_medium", "AP_large")
    if not gt["annotations"]:
        return {**result, **{n: float("nan") for n in names}}
    if not dets:
        return {**result, **{n: 0.0 for n in names}}
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints its progress
        coco_gt = COCO()
        coco_gt.dataset = gt
        coco_gt.createIndex()
        coco_dt = coco_gt.loadRes(dets)
        ev = COCOeval(coco_gt, coco_dt, iouType="segm")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    stats = [float(v) if v >= 0 else float("nan") for v in np.asarray(ev.stats[:6])]
    return {**result, **dict(zip(names, stats))}
