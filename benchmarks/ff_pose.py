"""Feed-forward pose of a checkpoint on every view of an object table, against its random initial pose.

Usage: python benchmarks/ff_pose.py --checkpoint models/supnerf-demo.pt --data data/demo/curated/nuscenes-val

FF = the encoder and the pose module (SUP-NeRF: refiner iterations from the seeded random initial pose of
SPEC 5, the one ``supbench run`` uses); no test-time optimisation. Prints mean and median RE and TE of the
initial and the FF pose (and the RE above 90 degrees: front/back flips): the quick check of a pose module
during or after training. A pose network alone (PNet) works as any model with a pose module.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from supnerf_bench.evaluation.metrics import rotation_error_deg, translation_error_m
from supnerf_bench.models.data import ObjectTable
from supnerf_bench.models.train import load_checkpoint
from supnerf_bench.protocols.test_time import feed_forward, random_initial_poses


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, help="checkpoint file or training folder")
    ap.add_argument("--data", required=True, help="object table folder")
    ap.add_argument("--seed", type=int, default=0, help="initial-pose seed (supbench run's --seed)")
    ap.add_argument("--batch-size", type=int, default=64)
    args = ap.parse_args()
    model, ckpt = load_checkpoint(args.checkpoint)
    model.eval()
    table = ObjectTable(args.data, input_size=model.cfg.encoder.input_size)
    errors: dict[str, list[torch.Tensor]] = {"init RE": [], "init TE": [], "FF RE": [], "FF TE": []}
    for start in range(0, len(table), args.batch_size):
        idx = np.arange(start, min(start + args.batch_size, len(table)))
        batch = table.batch(idx)
        R0, T0 = random_initial_poses(batch, [table.rows[i]["object_id"] for i in idx], args.seed)
        ff = feed_forward(model, batch, R0, T0)
        errors["init RE"].append(rotation_error_deg(R0, batch.R_o2c))
        errors["init TE"].append(translation_error_m(T0, batch.T_o2c))
        errors["FF RE"].append(rotation_error_deg(ff.R, batch.R_o2c))
        errors["FF TE"].append(translation_error_m(ff.T, batch.T_o2c))
    print(f"{args.checkpoint} (step {ckpt.get('step')}) on {len(table)} views of {args.data}")
    for name, parts in errors.items():
        e = torch.cat(parts)
        flips = (
            f", above 90 deg {int((e > 90).sum())} ({100 * float((e > 90).float().mean()):.1f} %)"
            if "RE" in name
            else ""
        )
        print(f"  {name}: mean {float(e.mean()):.2f}, median {float(e.median()):.2f}{flips}")


if __name__ == "__main__":
    main()
