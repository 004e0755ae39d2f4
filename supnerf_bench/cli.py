"""The ``supbench`` command line: argument parsing and messages only."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


class _Parser(argparse.ArgumentParser):
    """Bad arguments give one clear line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _cmd_synth(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.synth.generate import SynthError

    t0 = time.perf_counter()
    try:
        manifest = api.synth(**api.given_options(args, "synth"), log=print).record
    except SynthError as exc:
        print(f"supbench synth: error: {exc}", file=sys.stderr)
        return 2
    total = sum(d["bytes"] for d in manifest["datasets"].values())
    print(
        f"wrote the synthetic world (scale {args.scale}, seed {args.seed}) to {args.out}: "
        f"{total / 1e6:.1f} MB in {time.perf_counter() - t0:.1f} s; manifest {args.out}/synth_manifest.json"
    )
    return 0


def _cmd_curate(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.curation.views import CurationError
    from supnerf_bench.parallel import WorkerError

    try:
        m = api.curate(args.dataset, **api.given_options(args, "curate", args.dataset), log=print).record
    except (CurationError, ValueError, FileNotFoundError, WorkerError) as exc:
        print(f"supbench curate: error: {exc}", file=sys.stderr)
        return 2
    c = m["counts"]
    removed = ", ".join(f"{k} {v}" for k, v in c["removed_by_rule"].items() if v)
    print(
        f"views {c['views']}, rows written {c['rows']}; removed by rule: {removed or 'none'}; "
        f"skipped records {c['skipped_records']}"
        + (f"; removed by --limit {c['removed_by_limit']}" if c["removed_by_limit"] else "")
        + (
            f"; non-finite lidar points dropped {c['nonfinite_lidar_points']}"
            if c.get("nonfinite_lidar_points")
            else ""
        )
    )
    print(
        f"done in {m['_seconds']:.1f} s ({m['_resumed_shards']} shard(s) resumed) -> {m['_out']} "
        f"({len(m['shards'])} shards, manifest.json; the authors' index format: {m['_index']})"
    )
    return 0


def _cmd_inspect(args: argparse.Namespace) -> int:
    from supnerf_bench.curation.inspect import inspect_table

    try:
        inspect_table(args.table, args.object, args.png, log=print)  # an empty table: counts, then exit 2
    except (FileNotFoundError, KeyError, ValueError) as exc:
        print(f"supbench inspect: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from supnerf_bench.models.methods import get_method
    from supnerf_bench.models.train import train

    try:
        cfg = get_method(args.method, preset=args.preset, config_path=args.config)
        if args.seed is not None:
            cfg.train.seed = args.seed
        if args.no_shortcut:
            cfg.encoder.shortcut = False
        if args.pose_module:
            cfg.pose_module = args.pose_module
            cfg.encoder.pose_branch = args.pose_module != "none"
        if args.refiner_iterations is not None:
            cfg.refiner.iterations = args.refiner_iterations
        data = args.data
        if data is None:
            from supnerf_bench.curation.api import curate

            print("no --data given: curating the embedded synthetic nuScenes train split")
            m = curate("nuscenes", split="train", out=args.out.rstrip("/") + "-data", progress=False, log=print)
            data = m["_out"]
        summary = train(
            cfg, data, args.out, device=args.device, steps=args.steps, progress=not args.quiet, init_from=args.init
        )
    except (KeyError, ValueError, FileNotFoundError) as exc:
        print(f"supbench train: error: {exc}", file=sys.stderr)
        return 2
    losses = ", ".join(f"{k} {v:.4f}" for k, v in summary["losses"].items())
    print(
        f"trained {args.method} ({args.preset}, {summary['parameters'] / 1e6:.2f} M parameters) to step "
        f"{summary['steps']} in {summary['seconds']:.0f} s; last losses: {losses}; -> {summary['checkpoint']}"
    )
    return 0


def _cmd_masks(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.curation.views import CurationError
    from supnerf_bench.segmentation.predict import MasksRunError
    from supnerf_bench.segmentation.weights import WeightsError

    try:
        m = api.masks(args.dataset, **api.given_options(args, "masks", args.dataset), log=print).record
    except (CurationError, WeightsError, MasksRunError, ValueError, FileNotFoundError) as exc:
        print(f"supbench masks: error: {exc}", file=sys.stderr)
        return 2
    per_class = ", ".join(f"{k} {v}" for k, v in m["masks_per_class"].items()) or "none"
    spi = f"{m['seconds_per_image']:.2f} s/image" if m.get("seconds_per_image") else "nothing left to run"
    print(
        f"{m['images']} images, {m['masks']} masks ({per_class}) in {m['seconds']:.0f} s ({spi}, "
        f"{m['shards_resumed']} of {m['shards']} shard(s) resumed) -> {args.out}, manifest "
        f"{args.out}.manifest.json"
    )
    return 0


def _cmd_train_masks(args: argparse.Namespace) -> int:
    from supnerf_bench.curation.views import CurationError
    from supnerf_bench.fileio import CheckpointError
    from supnerf_bench.masks import MasksFormatError
    from supnerf_bench.segmentation.train import MaskTrainConfig, train_demo_detector

    try:
        # Every option is checked before anything is written; 0 is a value, never "the default".
        for option, value, least in (
            ("--steps", args.steps, 1),
            ("--batch-size", args.batch_size, 1),
            ("--threads", args.threads, 1),
            ("--seed", args.seed, 0),
        ):
            if value is not None and value < least:
                raise ValueError(f"{option} {value}: must be >= {least}")
        if args.threads is not None:
            import torch

            torch.set_num_threads(args.threads)
        dataroot = args.dataroot
        if dataroot is None:
            from supnerf_bench.synth.cache import ensure_synthetic_world

            dataroot = str(ensure_synthetic_world(log=print) / "nuscenes")
            print(f"no --dataroot given: training on the embedded synthetic nuScenes ({dataroot})")
        gt_masks = args.gt_masks or str(Path(dataroot) / "instance_masks_gt.jsonl")
        defaults = MaskTrainConfig()
        cfg = MaskTrainConfig(
            steps=defaults.steps if args.steps is None else args.steps,
            batch_size=defaults.batch_size if args.batch_size is None else args.batch_size,
            seed=args.seed,
        )
        summary = train_demo_detector(
            args.out,
            dataroot,
            gt_masks,
            cfg,
            split=args.split,
            version=args.version,
            progress=not args.quiet,
            log=print,
        )
    except (CurationError, MasksFormatError, CheckpointError, ValueError, FileNotFoundError) as exc:
        print(f"supbench train-masks: error: {exc}", file=sys.stderr)
        return 2
    losses = ", ".join(f"{k} {v:.3f}" for k, v in summary["losses"].items())
    print(
        f"trained the demo detector ({summary['parameters'] / 1e6:.2f} M parameters) on {summary['images']} "
        f"images to step {summary['steps']} in {summary['seconds']:.0f} s; last losses: {losses}; "
        f"-> {summary['detector']}"
    )
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.run.config import given_options

    try:
        run = api.run(args.config, out=args.out, quiet=args.quiet, **given_options(args), log=print).record
    except (KeyError, ValueError, FileNotFoundError, RuntimeError) as exc:
        print(f"supbench run: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"{'iteration':>9} {'objects':>7} {'PSNR':>7} {'DE (m)':>7} {'RE (deg)':>8} {'TE (m)':>7} "
        f"{'PSNR-C':>7} {'DE-C':>6} {'s/object':>8}"
    )
    for k, m in sorted(run["summary"].items()):
        cross = f"{m['psnr_c']:>7.2f} {m['depth_error_c']:>6.2f}" if "psnr_c" in m else f"{'-':>7} {'-':>6}"
        print(
            f"{k:>9} {m['objects']:>7} {m['psnr']:>7.2f} {m['depth_error']:>7.2f} {m['rot_error_deg']:>8.2f} "
            f"{m['trans_error_m']:>7.2f} {cross} {m['seconds']:>8.3f}"
        )
    if any("psnr_release" in m for m in run["summary"].values()):
        print("release protocol, in the paper's conventions (PSNR channel-summed, DE ray distance vs lidar z):")
        for k, m in sorted(run["summary"].items()):
            print(
                f"  iteration {k} (release loop index {m['release_iteration']}): PSNR {m['psnr_release']:.2f}, "
                f"DE {m['depth_error_release']:.2f} m"
            )
    for line in run_notes(run):
        print(line)
    print(f"results -> {args.out}/results, {args.out}/run.json ({run['seconds']:.0f} s)")
    return 0


def run_notes(run: dict) -> list[str]:
    """What a run's table alone does not say: objects that started without their detection, objects that
    diverged (counted, left out of the means)."""
    notes = []
    unmatched = run.get("unmatched_objects") or 0
    if unmatched:
        radius = (run.get("config") or {}).get("common", {}).get("match_radius", 2.0)
        notes.append(
            f"note: {unmatched} object(s) had no detection within {radius:g} m (or none associated): they started "
            "from their random pose (init_matched false in their rows; --match-radius widens the match)"
        )
    for k, m in sorted(run["summary"].items()):
        if m.get("failed"):
            notes.append(
                f"note: iteration {k}: {m['failed']} of {m['objects']} object(s) diverged (non-finite metrics or "
                f"pose): the means are over the other {m['objects'] - m['failed']}"
            )
    return notes


def _cmd_report(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.report import ReportError

    try:
        api.report(**api.given_options(args, "report"), log=print)
    except (ReportError, FileNotFoundError, ValueError) as exc:
        print(f"supbench report: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.export.detections import ExportError
    from supnerf_bench.fileio import CheckpointError

    mesh = args.format == "mesh"
    errors = (ExportError, CheckpointError) if mesh else (ExportError,)
    try:
        done = api.export(**api.given_options(args, "export"), log=print).record
    except errors as exc:
        print(f"supbench export: error: {exc}", file=sys.stderr)
        return 2
    if mesh:
        print(
            f"exported {len(done['objects'])} mesh(es) of {done['method']} at {done['iteration_name']} "
            f"({done['inputs']['frame']} frame) -> {args.out}/export.json"
        )
        return 0
    print(
        f"exported {done['boxes']} boxes ({done['views']} views, {done['samples']} samples) of {done['method']} at "
        f"iteration {args.iteration} -> {done['out']} (sizes are the run's ground-truth sizes: ASE is 0 by "
        "construction)"
    )
    return 0


def _cmd_evaluate_detections(args: argparse.Namespace) -> int:
    from supnerf_bench.export.detection_eval import DetectionEvalError, evaluate_detections

    try:
        m = evaluate_detections(
            args.results, args.dataroot, args.version, args.eval_set, restrict=args.restrict, out=args.out
        )
    except DetectionEvalError as exc:
        print(f"supbench evaluate-detections: error: {exc}", file=sys.stderr)
        return 2
    car = m["car"]
    scope = (
        f"the annotations of {m['restrict']['table']} ({m['restrict']['annotations_in_eval_set']} in {args.eval_set})"
        if m["restrict"]
        else f"all ground truth of {args.eval_set}"
    )
    print(
        f"nuScenes DetectionEval ({m['devkit']['config']}) on {scope}: {car['predicted_boxes']} predicted and "
        f"{car['ground_truth_boxes']} ground-truth cars"
    )
    aps = ", ".join(f"{k} m {v:.3f}" for k, v in car["ap_by_distance"].items())
    print(
        f"car: AP {car['ap']:.3f} ({aps}), ATE {car['trans_err']:.3f} m, ASE {car['scale_err']:.3f}, "
        f"AOE {car['orient_err']:.3f} rad, AVE {car['vel_err']:.3f} m/s, AAE {car['attr_err']:.3f}, "
        f"NDS {car['nds']:.3f}"
    )
    print(f"all classes: mAP {m['mean_ap']:.3f}, NDS {m['nd_score']:.3f}")
    if m["samples_outside_eval_set"] or m["padded_samples"]:
        print(
            f"samples: {m['padded_samples']} of {args.eval_set} not in the file (no boxes); "
            f"{m['samples_outside_eval_set']} of the file outside {args.eval_set} left out "
            f"({m['boxes_outside_eval_set']} boxes)"
        )
    print(f"metrics -> {m['out']}")
    return 0


class _CurateHelp(argparse.HelpFormatter):
    """``curate --help`` states each option's default where it has one (``--box2d``: ``mask``, ...),
    so that no default is known only from the code."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        no_default = action.default is None or action.default is False or action.default is argparse.SUPPRESS
        if no_default or not action.option_strings or "default" in text:
            return action.help
        return f"{text} (default: %(default)s)".lstrip()


def _add_train_parser(sub: argparse._SubParsersAction) -> None:
    """``supbench train``: the model zoo's training."""
    from supnerf_bench.models.registry import METHODS

    p = sub.add_parser("train", help="train a method of the model zoo on an object table")
    p.add_argument("--method", required=True, choices=sorted(METHODS))
    p.add_argument("--data", default=None, help="object table folder (default: curate the synthetic train split)")
    p.add_argument("--out", required=True, help="training folder (checkpoint.pt, metrics.jsonl); reruns resume")
    p.add_argument("--config", default=None, help="a model card YAML (default models/<method>.yaml)")
    p.add_argument("--preset", choices=("demo", "paper"), default="demo")
    p.add_argument("--steps", type=int, default=None, help="train to this step (default: the config's)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--no-shortcut", action="store_true", help="ablation: no cross-task shortcut")
    p.add_argument(
        "--pose-module",
        choices=("refiner", "direct", "pnp", "none"),
        default=None,
        help="ablation: the pose module (direct MLP pose, corners + PnP)",
    )
    p.add_argument("--refiner-iterations", type=int, default=None, help="ablation: refiner iterations")
    p.add_argument(
        "--init",
        default=None,
        metavar="CKPT",
        help="fine-tune: start from the weights of this checkpoint (same network), fresh optimiser",
    )
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_train)


def _add_train_masks_parser(sub: argparse._SubParsersAction) -> None:
    """``supbench train-masks``: the demo Mask R-CNN's training."""
    p = sub.add_parser("train-masks", help="train the small demo Mask R-CNN on a split with exact instance masks")
    p.add_argument(
        "--dataroot",
        default=None,
        help="nuScenes dataroot (default: the embedded synthetic world's, with its exact masks)",
    )
    p.add_argument("--version", default=None, help="version folder (default: the dataroot's only v1.0-*)")
    p.add_argument("--split", default="train", help="split to train on (default train)")
    p.add_argument(
        "--gt-masks",
        default=None,
        help="masks table of the true instances (default <dataroot>/instance_masks_gt.jsonl)",
    )
    p.add_argument(
        "--out", required=True, help="training folder (checkpoint.pt, metrics.jsonl, detector.pt); reruns resume"
    )
    p.add_argument("--steps", type=int, default=None, help="optimiser steps (default 700)")
    p.add_argument("--batch-size", type=int, default=None, help="images per step (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="CPU threads of torch (default: torch's)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_train_masks)


def _add_inspect_parser(sub: argparse._SubParsersAction) -> None:
    """``supbench inspect``: an object table's counts and one object drawn."""
    p = sub.add_parser("inspect", help="print an object table's counts and draw one object")
    p.add_argument("table", help="object table folder (with manifest.json)")
    p.add_argument("--object", default=None, help="object_id to draw")
    p.add_argument("--png", default=None, help="where to draw it")
    p.set_defaults(func=_cmd_inspect)


def _add_evaluate_detections_parser(sub: argparse._SubParsersAction) -> None:
    """``supbench evaluate-detections``: the devkit's DetectionEval."""
    p = sub.add_parser("evaluate-detections", help="the nuScenes devkit's DetectionEval on a detection-results file")
    p.add_argument("--results", required=True, help="nuScenes detection-results JSON (e.g. of `supbench export`)")
    p.add_argument("--dataroot", required=True, help="nuScenes dataroot")
    p.add_argument(
        "--version", default=None, help="version folder, e.g. v1.0-trainval (default: detected as `curate` does)"
    )
    p.add_argument("--eval-set", required=True, help="devkit split, e.g. val or mini_val (or one of splits.json)")
    p.add_argument(
        "--restrict",
        default=None,
        metavar="TABLE",
        help="score only the annotations of this object table, or of the objects a `supbench run` "
        "folder evaluated (ground truth filtered)",
    )
    p.add_argument(
        "--out", default=None, help="metrics JSON (default: beside --results, <stem>.eval-<set>[-restricted].json)"
    )
    p.set_defaults(func=_cmd_evaluate_detections)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="supbench", description="Object-level benchmarks for monocular 3D reconstruction.")
    from supnerf_bench import __version__, api

    parser.add_argument("--version", action="version", version=f"supnerf-bench {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", metavar="command", parser_class=_Parser)
    p = sub.add_parser("synth", help="write the embedded synthetic nuScenes, KITTI and Waymo datasets")
    api.add_synth_options(p)
    p.set_defaults(func=_cmd_synth)

    p = sub.add_parser("curate", help="curate a dataset split into a Parquet object table")
    ds = p.add_subparsers(dest="dataset", metavar="dataset", parser_class=_Parser, required=True)
    for name in api.CURATE_SPLITS:
        q = ds.add_parser(
            name, help=f"curate {name} (embedded synthetic data when no dataroot is given)", formatter_class=_CurateHelp
        )
        api.add_curate_options(q, name)
        q.set_defaults(func=_cmd_curate)

    _add_train_parser(sub)

    p = sub.add_parser("masks", help="run a Mask R-CNN over a dataset split into the canonical masks table")
    ds = p.add_subparsers(dest="dataset", metavar="dataset", parser_class=_Parser, required=True)
    for name in api.MASKS_SPLITS:
        q = ds.add_parser(name, help=f"instance masks of {name} images (embedded synthetic data without --dataroot)")
        api.add_masks_options(q, name)
        q.set_defaults(func=_cmd_masks)

    _add_train_masks_parser(sub)

    p = sub.add_parser("run", help="evaluate a method: FF, then test-time optimisation, metrics per iteration")
    api.add_run_command_options(p)
    p.set_defaults(func=_cmd_run)

    _add_inspect_parser(sub)

    p = sub.add_parser(
        "export", help="a run's refined boxes as nuScenes detection results, or its objects as meshes (docs/meshes.md)"
    )
    api.add_export_options(p)
    p.set_defaults(func=_cmd_export)

    _add_evaluate_detections_parser(sub)

    p = sub.add_parser("report", help="the paper's tables, plots and published numbers from `run` result folders")
    api.add_report_options(p)
    p.set_defaults(func=_cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_usage(sys.stderr)
        sys.stderr.write("supbench: error: a command is required (supbench --help lists them)\n")
        return 2
    if args.debug:
        return int(args.func(args))
    from supnerf_bench.fileio import OutputError

    try:
        return int(args.func(args))
    except OutputError as exc:
        print(f"supbench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        # A file system failure the command did not anticipate (disk full, read-only, permissions).
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(
            f"supbench {args.command}: error:{where} {exc.strerror or exc} (--debug shows the traceback)",
            file=sys.stderr,
        )
        return 2


def entry_point() -> None:
    """The ``supbench`` console script: :func:`main`, then a clean end of the process.

    After Ray was used, the process ends with ``os._exit``: every output is written and closed
    by then, and skipping interpreter finalisation avoids a crash when Ray's leftover gRPC
    threads race with the C++ static destructors (an intermittent exit code 139 after a run
    that succeeded).
    """
    code = main()
    ray_engine = sys.modules.get("supnerf_bench.ray_engine")
    if getattr(ray_engine, "RAY_CONNECTED", False):
        import os

        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    raise SystemExit(code)


if __name__ == "__main__":
    entry_point()
