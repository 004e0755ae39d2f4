"""The ``supbench`` command line: argument parsing and messages only.

Every command's options are declared once (:mod:`supnerf_bench.command_options`, and ``run``'s in
:mod:`supnerf_bench.run.config`); its parser is generated from them, and its handler here calls the
command's function in :mod:`supnerf_bench.api` and prints what it returns.
"""

from __future__ import annotations

import argparse
import sys
import time
import typing

from supnerf_bench.options import ConfigFileError, OptionsError, OptionValueError


class _Parser(argparse.ArgumentParser):
    """Bad arguments give one clear line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _call(command: str, errors: tuple[type[BaseException], ...], fn, *args: object, **kwargs: object):  # type: ignore[no-untyped-def]
    """``fn(*args, **kwargs)``, or None after one line ``supbench <command>: error: ...`` on stderr."""
    try:
        return fn(*args, **kwargs, log=print)
    except (OptionsError, OptionValueError, ConfigFileError, FileNotFoundError, *errors) as exc:
        print(f"supbench {command}: error: {exc}", file=sys.stderr)
        return None


def _cmd_synth(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.synth.generate import SynthError

    t0 = time.perf_counter()
    r = _call("synth", (SynthError,), api.synth, **api.given_options(args, "synth"))
    if r is None:
        return 2
    a, total = r.options, sum(d["bytes"] for d in r.record["datasets"].values())
    print(
        f"wrote the synthetic world (scale {a.scale}, seed {a.seed}) to {a.out}: "
        f"{total / 1e6:.1f} MB in {time.perf_counter() - t0:.1f} s; manifest {a.out}/synth_manifest.json"
    )
    return 0


def _cmd_curate(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.curation.views import CurationError
    from supnerf_bench.parallel import WorkerError

    errors = (CurationError, ValueError, FileNotFoundError, WorkerError)
    r = _call("curate", errors, api.curate, args.dataset, **api.given_options(args, "curate", args.dataset))
    if r is None:
        return 2
    m = r.record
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
    from supnerf_bench import api

    # An empty table: the counts, then exit 2.
    r = _call(
        "inspect", (FileNotFoundError, KeyError, ValueError), api.inspect_table, **api.given_options(args, "inspect")
    )
    return 2 if r is None else 0


def _cmd_train(args: argparse.Namespace) -> int:
    from supnerf_bench import api

    r = _call("train", (KeyError, ValueError, FileNotFoundError), api.train, **api.given_options(args, "train"))
    if r is None:
        return 2
    a, summary = r.options, r.record
    losses = ", ".join(f"{k} {v:.4f}" for k, v in summary["losses"].items())
    print(
        f"trained {a.method} ({a.preset}, {summary['parameters'] / 1e6:.2f} M parameters) to step "
        f"{summary['steps']} in {summary['seconds']:.0f} s; last losses: {losses}; -> {summary['checkpoint']}"
    )
    return 0


def _cmd_masks(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.curation.views import CurationError
    from supnerf_bench.segmentation.predict import MasksRunError
    from supnerf_bench.segmentation.weights import WeightsError

    errors = (CurationError, WeightsError, MasksRunError, ValueError, FileNotFoundError)
    r = _call("masks", errors, api.masks, args.dataset, **api.given_options(args, "masks", args.dataset))
    if r is None:
        return 2
    m, out = r.record, r.options.out
    per_class = ", ".join(f"{k} {v}" for k, v in m["masks_per_class"].items()) or "none"
    spi = f"{m['seconds_per_image']:.2f} s/image" if m.get("seconds_per_image") else "nothing left to run"
    print(
        f"{m['images']} images, {m['masks']} masks ({per_class}) in {m['seconds']:.0f} s ({spi}, "
        f"{m['shards_resumed']} of {m['shards']} shard(s) resumed) -> {out}, manifest {out}.manifest.json"
    )
    return 0


def _cmd_train_masks(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.curation.views import CurationError
    from supnerf_bench.fileio import CheckpointError
    from supnerf_bench.masks import MasksFormatError

    errors = (CurationError, MasksFormatError, CheckpointError, ValueError, FileNotFoundError)
    r = _call("train-masks", errors, api.train_masks, **api.given_options(args, "train-masks"))
    if r is None:
        return 2
    summary = r.record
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

    r = _call("report", (ReportError, FileNotFoundError, ValueError), api.report, **api.given_options(args, "report"))
    return 2 if r is None else 0


def _cmd_export(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.export.detections import ExportError
    from supnerf_bench.fileio import CheckpointError

    r = _call("export", (ExportError, CheckpointError), api.export, **api.given_options(args, "export"))
    if r is None:
        return 2
    a, done = r.options, r.record
    if a.format == "mesh":
        print(
            f"exported {len(done['objects'])} mesh(es) of {done['method']} at {done['iteration_name']} "
            f"({done['inputs']['frame']} frame) -> {a.out}/export.json"
        )
        return 0
    print(
        f"exported {done['boxes']} boxes ({done['views']} views, {done['samples']} samples) of {done['method']} at "
        f"iteration {a.iteration} -> {done['out']} (sizes are the run's ground-truth sizes: ASE is 0 by "
        "construction)"
    )
    return 0


def _cmd_evaluate_detections(args: argparse.Namespace) -> int:
    from supnerf_bench import api
    from supnerf_bench.export.detection_eval import DetectionEvalError

    options = api.given_options(args, "evaluate-detections")
    r = _call("evaluate-detections", (DetectionEvalError,), api.evaluate_detections, **options)
    if r is None:
        return 2
    m, eval_set = r.record, r.options.eval_set
    car = m["car"]
    scope = (
        f"the annotations of {m['restrict']['table']} ({m['restrict']['annotations_in_eval_set']} in {eval_set})"
        if m["restrict"]
        else f"all ground truth of {eval_set}"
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
            f"samples: {m['padded_samples']} of {eval_set} not in the file (no boxes); "
            f"{m['samples_outside_eval_set']} of the file outside {eval_set} left out "
            f"({m['boxes_outside_eval_set']} boxes)"
        )
    print(f"metrics -> {m['out']}")
    return 0


# (command, help, handler, per-dataset subcommands), in the pipeline's order.
_COMMANDS: tuple[tuple[str, str, typing.Callable[[argparse.Namespace], int], bool], ...] = (
    ("synth", "write the embedded synthetic nuScenes, KITTI and Waymo datasets", _cmd_synth, False),
    ("curate", "curate a dataset split into a Parquet object table", _cmd_curate, True),
    ("train", "train a method of the model zoo on an object table", _cmd_train, False),
    ("masks", "run a Mask R-CNN over a dataset split into the canonical masks table", _cmd_masks, True),
    (
        "train-masks",
        "train the small demo Mask R-CNN on a split with exact instance masks",
        _cmd_train_masks,
        False,
    ),
    ("run", "evaluate a method: FF, then test-time optimisation, metrics per iteration", _cmd_run, False),
    ("inspect", "print an object table's counts and draw one object", _cmd_inspect, False),
    (
        "export",
        "a run's refined boxes as nuScenes detection results, or its objects as meshes (docs/meshes.md)",
        _cmd_export,
        False,
    ),
    (
        "evaluate-detections",
        "the nuScenes devkit's DetectionEval on a detection-results file",
        _cmd_evaluate_detections,
        False,
    ),
    ("report", "the paper's tables, plots and published numbers from `run` result folders", _cmd_report, False),
)
_DATASET_HELP = {
    "curate": "curate {name} (embedded synthetic data when no dataroot is given)",
    "masks": "instance masks of {name} images (embedded synthetic data without --dataroot)",
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """``supbench`` and its ten commands, each generated from its options' declaration.

    ``only``: a command whose options alone are built (the others keep their name and help): what
    :func:`main` asks for, since generating ``run``'s option tree imports its configuration modules,
    which no other command needs (a fifth of ``supbench curate``'s start-up).
    """
    parser = _Parser(prog="supbench", description="Object-level benchmarks for monocular 3D reconstruction.")
    from supnerf_bench import __version__, api

    parser.add_argument("--version", action="version", version=f"supnerf-bench {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", metavar="command", parser_class=_Parser)
    for name, text, handler, per_dataset in _COMMANDS:
        p = sub.add_parser(name, help=text)
        if only is not None and name != only:
            continue
        if not per_dataset:
            api.add_command_options(p, name)
            p.set_defaults(func=handler)
            continue
        ds = p.add_subparsers(dest="dataset", metavar="dataset", parser_class=_Parser, required=True)
        for dataset in api.DATASETS:
            q = ds.add_parser(dataset, help=_DATASET_HELP[name].format(name=dataset))
            api.add_command_options(q, name, dataset)
            q.set_defaults(func=handler)
    return parser


def _command_of(argv: list[str]) -> str | None:
    """The command named on a command line (its first word that is not an option), if it is one."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in {c[0] for c in _COMMANDS} else None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(only=_command_of(argv))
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
