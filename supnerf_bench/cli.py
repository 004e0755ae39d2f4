"""The ``supbench`` command line: argument parsing and messages only."""

from __future__ import annotations

import argparse
import sys
import time


class _Parser(argparse.ArgumentParser):
    """Bad arguments give one clear line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _cmd_synth(args: argparse.Namespace) -> int:
    from supnerf_bench.synth.generate import SynthError, generate_world

    t0 = time.perf_counter()
    try:
        manifest = generate_world(
            args.out, seed=args.seed, scale=args.scale, workers=args.workers,
            datasets=tuple(args.datasets.split(",")), progress=not args.quiet, log=print,
        )
    except SynthError as exc:
        print(f"supbench synth: error: {exc}", file=sys.stderr)
        return 2
    total = sum(d["bytes"] for d in manifest["datasets"].values())
    print(
        f"wrote the synthetic world (scale {args.scale}, seed {args.seed}) to {args.out}: "
        f"{total / 1e6:.1f} MB in {time.perf_counter() - t0:.1f} s; manifest {args.out}/synth_manifest.json"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="supbench", description="Object-level benchmarks for monocular 3D reconstruction.")
    from supnerf_bench import __version__

    parser.add_argument("--version", action="version", version=f"supnerf-bench {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="command", parser_class=_Parser)
    p = sub.add_parser("synth", help="write the embedded synthetic nuScenes, KITTI and Waymo datasets")
    p.add_argument("--out", required=True, help="output folder (gets nuscenes/, kitti/, waymo/)")
    p.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    p.add_argument("--scale", choices=("mini", "train"), default="mini", help="mini (default) or train")
    p.add_argument("--workers", type=int, default=None, help="processes (default: CPU count)")
    p.add_argument("--datasets", default="nuscenes,kitti,waymo", help="comma-separated subset to write")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_synth)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
