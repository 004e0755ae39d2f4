#!/usr/bin/env python3
"""Seconds per object of the release protocol at the paper configuration (CPU).

    python benchmarks/release_runtime.py --arch supnerf --checkpoint FILE [--batch 1 8 32] [--iters 50]
        [--ff-only] [--out JSON]

FF = crops, encoder and (SUP-NeRF) the 3 refiner iterations: everything before the first render.
FF+50it = one :func:`run_release_protocol` call with ``first_step_iter + 50`` loop iterations, i.e.
50 AdamW steps after FF (SUP-NeRF also renders its 4 evaluation-only iterations, as the release
does), 1024 rays x 64 samples per render, with the per-iteration metrics (including the release's
separate depth render at the lidar pixels). Objects: the sample of ``reference_<arch>.npz`` with
its box shifted per object, batched ``B`` at a time. The machine is shared: report it beside the
figures. On CUDA: `benchmarks/gpu_check.py` (`make gpu-check`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from supnerf_bench.hardware import cpu_model
from supnerf_bench.models.release import (  # noqa: E402
    ReleaseInputs,
    ReleaseProtocolConfig,
    load_release_checkpoint,
    run_release_protocol,
)
from supnerf_bench.models.release.pipeline import (  # noqa: E402
    encode_objects,
    masked_crop,
    preprocess_img_square,
    process_roi,
    run_refiner,
)

RELEASE = Path(__file__).resolve().parents[2] / "shared" / "release"


def objects(arch: str, n: int) -> ReleaseInputs:
    """``n`` objects from the reference sample, boxes shifted by a few pixels each."""
    ref = np.load(RELEASE / f"reference_{arch}.npz")
    img, mask = torch.from_numpy(ref["in_image"]), torch.from_numpy(ref["in_mask_occ"])
    box = ref["in_box2d"].astype(np.int64)
    boxes = np.stack([box + np.array([i % 5 - 2, i % 3 - 1, i % 5 - 2, i % 3 - 1]) for i in range(n)])
    rep = lambda k: torch.from_numpy(ref[k])[None].repeat(n, *([1] * ref[k].ndim))  # noqa: E731
    return ReleaseInputs(
        [img] * n,
        [mask] * n,
        [ref["in_depth_map"]] * n,
        rep("in_K"),
        boxes,
        rep("in_wlh"),
        rep("in_obj_pose_gt"),
        rep("in_obj_pose_init"),
    )


def time_ff(ck, objs: ReleaseInputs, cfg: ReleaseProtocolConfig) -> float:
    """Seconds for FF of all of ``objs``."""
    t0 = time.perf_counter()
    enc_in, rois = [], []
    for b in range(len(objs)):
        img, mask = objs.images[b], objs.masks_occ[b]
        H, W = img.shape[:2]
        roi = process_roi(objs.box2d[b], H, W, cfg.roi_margin, sq_pad=cfg.arch != "supnerf")
        crop, _ = masked_crop(img, mask, roi)
        enc_in.append(preprocess_img_square(crop, cfg.in_img_sz, cfg.antialias))
        rois.append(roi)
    enc = encode_objects(ck.model, torch.stack(enc_in), cfg.bn_mode, cfg.encoder_chunk)
    if cfg.arch == "supnerf":
        run_refiner(
            ck.model,
            enc.pose,
            objs.pose_init,
            objs.wlh,
            torch.from_numpy(np.stack(rois).astype(np.int64)),
            objs.K,
            cfg.reg_iters,
            cfg.standardize_quaternion,
        )
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arch", default="supnerf", choices=["supnerf", "autorfmix"])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 8, 32])
    ap.add_argument("--iters", type=int, default=50, help="AdamW steps after FF")
    ap.add_argument("--ff-only", action="store_true")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--out", default=None, help="write the figures as JSON here")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    ck = load_release_checkpoint(args.checkpoint, arch=args.arch)
    machine = {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }
    print(f"# machine: {machine}")
    results = []
    for B in args.batch:
        cfg = ReleaseProtocolConfig.paper(args.arch)
        objs = objects(args.arch, B)
        time_ff(ck, objects(args.arch, 1), cfg)  # warm-up
        ff = time_ff(ck, objs, cfg) / B
        row = {"arch": args.arch, "batch": B, "ff_s_per_object": ff}
        if not args.ff_only:
            cfg_it = ReleaseProtocolConfig.paper(args.arch, num_iters=cfg.first_step_iter + args.iters)
            t0 = time.perf_counter()
            run = run_release_protocol(ck.model, ck.mean_shape, ck.mean_texture, objs, cfg_it)
            total = (time.perf_counter() - t0) / B
            assert int(run.n_steps[-1]) == args.iters - 1 and len(run.step_iters) == args.iters
            row[f"ff_plus_{args.iters}it_s_per_object"] = total
        print(json.dumps(row), flush=True)
        results.append(row)
    if args.out:
        Path(args.out).write_text(json.dumps({"machine": machine, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
