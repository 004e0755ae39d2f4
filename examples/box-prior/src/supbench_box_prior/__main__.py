"""``python -m supbench_box_prior write-checkpoint OUT [--depth-scale X | --fit TABLE]``: a box-prior checkpoint."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m supbench_box_prior")
    sub = parser.add_subparsers(dest="command", required=True)
    w = sub.add_parser("write-checkpoint", help="write a box-prior checkpoint file")
    w.add_argument("out", help="the file to write, e.g. box-prior.pt")
    prior = w.add_mutually_exclusive_group()
    prior.add_argument("--depth-scale", type=float, default=None, help="the height-to-depth prior (default 1)")
    prior.add_argument("--fit", metavar="TABLE", default=None, help="fit the prior on an object table (a train split)")
    w.add_argument("--grid", type=int, default=16, help="side of the ROI grid of target pixels (default 16)")
    args = parser.parse_args(argv)

    from supbench_box_prior.checkpoint import fit_depth_scale, write_checkpoint

    try:
        fitted_on = None
        scale = 1.0 if args.depth_scale is None else args.depth_scale
        if args.fit is not None:
            scale, fitted_on = fit_depth_scale(args.fit)
        path = write_checkpoint(args.out, depth_scale=scale, grid=args.grid, fitted_on=fitted_on)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"box-prior checkpoint -> {path} (depth_scale {scale:.4f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
