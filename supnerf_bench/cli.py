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
    from supnerf_bench.synth.generate import SynthError, generate_world

    t0 = time.perf_counter()
    try:
        manifest = generate_world(
            args.out,
            seed=args.seed,
            scale=args.scale,
            workers=args.workers,
            datasets=tuple(args.datasets.split(",")),
            progress=not args.quiet,
            log=print,
            pred_instance=args.pred_instance,
            nuscenes_split=args.nuscenes_split,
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


def _cmd_curate(args: argparse.Namespace) -> int:
    from supnerf_bench.curation.api import curate
    from supnerf_bench.curation.views import CurationError
    from supnerf_bench.parallel import WorkerError

    try:
        m = curate(
            args.dataset,
            dataroot=args.dataroot,
            version=getattr(args, "version", None),
            split=args.split,
            masks=args.masks,
            out=args.out,
            recipe=args.recipe,
            workers=args.workers,
            engine=args.engine,
            on_error=args.on_error,
            limit=args.limit,
            seed=args.seed,
            box2d=args.box2d,
            progress=not args.quiet,
            log=print,
            overwrite=args.overwrite,
            strict=args.strict,
        )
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
    from supnerf_bench.curation.inspect import describe_table, draw_object

    try:
        print(describe_table(args.table))
        if args.object or args.png:
            path = draw_object(args.table, args.object, args.png or "object.png")
            print(f"drew {args.object or 'the first object'} -> {path}")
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
    from supnerf_bench.curation.views import CurationError
    from supnerf_bench.fileio import refuse_out_in_inputs
    from supnerf_bench.segmentation.architectures import ARCHITECTURES, COCO_VEHICLE_CLASSES
    from supnerf_bench.segmentation.images import list_images
    from supnerf_bench.segmentation.predict import (
        MasksConfig,
        MasksRunError,
        check_out_path,
        predict_masks,
        versions,
    )
    from supnerf_bench.segmentation.weights import TorchvisionDetector, WeightsError, load_detector

    try:
        # Every option is checked before anything is loaded or written (0 is a value, never "the default").
        weights = args.weights
        if weights is None:
            from supnerf_bench.models.registry import CARD_DIR

            weights = str(CARD_DIR / "maskrcnn-demo.pt")
        refuse_out_in_inputs(args.out, {"--weights": weights})
        check_out_path(args.out)
        MasksConfig(
            score_threshold=args.score_threshold,
            classes=None,
            batch_size=args.batch_size,
            workers=args.workers,
            limit=args.limit,
            shard_size=args.shard_size,
        )
        names = (
            None if args.classes in (None, "all") else tuple(c.strip() for c in args.classes.split(",") if c.strip())
        )
        if names == ():
            raise ValueError(
                f"--classes {args.classes!r}: names no class (give comma-separated names, e.g. car,truck, or 'all')"
            )
        if args.device.startswith("cuda"):
            import torch

            if not torch.cuda.is_available():
                raise ValueError(f"--device {args.device}: no CUDA device is available here")
        if args.weights is None:
            print(f"no --weights given: the demo detector {weights} (trained on the synthetic world only)")
        loaded = load_detector(weights, arch=args.arch, trust=args.trust_weights)
        if args.classes is None:  # COCO's vehicle classes, those the detector knows
            classes: tuple[str, ...] | None = tuple(c for c in COCO_VEHICLE_CLASSES if c in loaded.classes)
        elif names is None:  # all
            classes = None
        else:
            classes = names
            unknown = [c for c in classes if c not in loaded.classes]
            if unknown:
                raise ValueError(
                    f"--classes: {', '.join(unknown)} not among the {loaded.arch} classes "
                    f"({', '.join(c for c in loaded.classes[1:] if c != 'N/A')})"
                )
        cfg = MasksConfig(
            score_threshold=args.score_threshold,
            classes=classes,
            batch_size=args.batch_size,
            workers=args.workers,
            limit=args.limit,
            shard_size=args.shard_size,
        )
        dataroot = args.dataroot
        if dataroot is None:
            from supnerf_bench.synth.cache import ensure_synthetic_world

            dataroot = str(ensure_synthetic_world(log=print) / args.dataset)
            print(f"no --dataroot given: the embedded synthetic {args.dataset} dataset at {dataroot}")
        cameras = tuple(c.strip() for c in args.cameras.split(",")) if args.cameras else None
        images = list_images(
            args.dataset, dataroot, args.split, version=getattr(args, "version", None), cameras=cameras
        )
        detector = TorchvisionDetector(loaded, device=args.device)
        inputs = {
            "weights_sha256": loaded.sha256,
            "arch": loaded.arch,
            "device": args.device,
            "mask_threshold": detector.mask_threshold,
            **versions(),
        }
        if loaded.published is False:
            spec = ARCHITECTURES[loaded.arch]
            print(
                f"note: {weights} is not torchvision's published {spec.published_file} (its SHA-256 does not "
                "start with the file's hash); using it as the weights of this architecture"
            )
        m = predict_masks(
            images, detector, args.out, inputs, cfg, overwrite=args.overwrite, progress=not args.quiet, log=print
        )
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
    from dataclasses import replace

    from supnerf_bench.bench.run_config import RunConfig, given_options
    from supnerf_bench.models.registry import CARD_DIR

    try:
        # The options resolved and checked first: a bad one is refused before the default table is curated.
        cfg = RunConfig.from_sources(given_options(args), args.config)
        cfg.check()
        c = cfg.common
        if c.checkpoint is None:
            default = "autorf" if c.method == "autorf-fcos" else c.method
            cfg = replace(cfg, common=replace(c, checkpoint=str(CARD_DIR / f"{default}-demo.pt")))
        if cfg.common.data is None:
            from supnerf_bench.curation.api import curate

            print("no --data given: using the embedded synthetic nuScenes val split")
            data = curate("nuscenes", split="val", out="data/curated/nuscenes-val", progress=False, log=print)["_out"]
            cfg = replace(cfg, common=replace(cfg.common, data=str(data)))
        from supnerf_bench.bench import runner

        run = runner.run(cfg, args.out, progress=not args.quiet)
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
    print(f"results -> {args.out}/results, {args.out}/run.json ({run['seconds']:.0f} s)")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from supnerf_bench.report import ReportConfig, ReportError, write_report

    try:
        write_report(
            ReportConfig(
                results=args.results,
                out=args.out,
                formats=tuple(args.format.split(",")),
                paper_reference=args.paper_reference == "on",
                runtime=args.runtime,
                detection_eval=args.detection_eval,
                claims=args.claims,
                exports=[Path(p) for p in args.exports],
            ),
            log=print,
        )
    except (ReportError, FileNotFoundError, ValueError) as exc:
        print(f"supbench report: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from supnerf_bench.bench.detection_export import ExportError, export_run

    if args.format == "mesh":
        return _cmd_export_mesh(args)
    try:
        done = export_run(args.run, args.iteration or "FF", args.out, fmt=args.format, data=args.data)
    except ExportError as exc:
        print(f"supbench export: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"exported {done['boxes']} boxes ({done['views']} views, {done['samples']} samples) of {done['method']} at "
        f"iteration {args.iteration} -> {done['out']} (sizes are the run's ground-truth sizes: ASE is 0 by "
        "construction)"
    )
    return 0


def _cmd_export_mesh(args: argparse.Namespace) -> int:
    from supnerf_bench.bench.detection_export import ExportError
    from supnerf_bench.bench.mesh_export import MeshExportOptions, export_meshes
    from supnerf_bench.fileio import CheckpointError

    objects = tuple(o.strip() for o in args.objects.split(",") if o.strip()) if args.objects else None
    options = MeshExportOptions(
        objects=objects,
        limit=args.limit,
        iteration=args.iteration,
        frame=args.frame,
        resolution=args.resolution,
        level=args.level,
        turntable=args.turntable,
    )
    try:
        index = export_meshes(
            args.run,
            args.out,
            options,
            data=args.data,
            checkpoint=args.checkpoint,
            overwrite=args.overwrite,
            trust_checkpoint=args.trust_checkpoint,
            log=print,
        )
    except (ExportError, CheckpointError) as exc:
        print(f"supbench export: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"exported {len(index['objects'])} mesh(es) of {index['method']} at {index['iteration_name']} "
        f"({index['inputs']['frame']} frame) -> {args.out}/export.json"
    )
    return 0


def _cmd_evaluate_detections(args: argparse.Namespace) -> int:
    from supnerf_bench.bench.detection_eval import DetectionEvalError, evaluate_detections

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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="supbench", description="Object-level benchmarks for monocular 3D reconstruction.")
    from supnerf_bench import __version__

    parser.add_argument("--version", action="version", version=f"supnerf-bench {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", metavar="command", parser_class=_Parser)
    p = sub.add_parser("synth", help="write the embedded synthetic nuScenes, KITTI and Waymo datasets")
    p.add_argument("--out", required=True, help="output folder (gets nuscenes/, kitti/, waymo/)")
    p.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    p.add_argument("--scale", choices=("mini", "train"), default="mini", help="mini (default) or train")
    p.add_argument("--workers", type=int, default=None, help="processes (default: CPU count)")
    p.add_argument("--datasets", default="nuscenes,kitti,waymo", help="comma-separated subset to write")
    p.add_argument(
        "--pred-instance",
        action="store_true",
        help="also write the nuScenes and KITTI masks in the authors' pred_instance layouts",
    )
    p.add_argument(
        "--nuscenes-split",
        default=None,
        metavar="SPLIT",
        help="write only the nuScenes scenes of this devkit split (e.g. val; the same scenes as in the whole world)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_synth)

    p = sub.add_parser("curate", help="curate a dataset split into a Parquet object table")
    ds = p.add_subparsers(dest="dataset", metavar="dataset", parser_class=_Parser, required=True)
    for name, splits in (
        ("nuscenes", ("train", "val", "mini_train", "mini_val", "all")),
        ("kitti", ("val", "train", "all")),
        ("waymo", ("validation", "training")),
    ):
        q = ds.add_parser(name, help=f"curate {name} (embedded synthetic data when no dataroot is given)")
        q.add_argument("--dataroot", "--root", dest="dataroot", default=None, help="dataset root folder")
        if name == "nuscenes":
            q.add_argument("--version", default=None, help="version folder, e.g. v1.0-trainval")
        q.add_argument("--split", choices=splits, default=None)
        q.add_argument("--masks", default=None, help="masks table (.jsonl/.parquet) or pred_instance folder")
        q.add_argument("--out", default=None, help="output folder (default data/curated/<dataset>-<split>)")
        q.add_argument("--recipe", default=None, help=f"recipe YAML (default curation/{name}.yaml)")
        q.add_argument("--workers", type=int, default=None)
        q.add_argument("--engine", choices=("local", "ray"), default="local")
        q.add_argument("--on-error", choices=("error", "skip"), default="error")
        q.add_argument("--limit", type=int, default=None, help="keep N random objects (with --seed)")
        q.add_argument("--seed", type=int, default=0)
        q.add_argument("--box2d", choices=("gt", "mask"), default="mask", help="box the ROI crop is cut around")
        q.add_argument(
            "--overwrite",
            action="store_true",
            help="rebuild --out from scratch when it holds a table made from other inputs",
        )
        q.add_argument(
            "--strict",
            action="store_true",
            help="make a masks source that covers under half of the split's images an error",
        )
        q.add_argument("--quiet", action="store_true")
        q.set_defaults(func=_cmd_curate)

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

    p = sub.add_parser("masks", help="run a Mask R-CNN over a dataset split into the canonical masks table")
    ds = p.add_subparsers(dest="dataset", metavar="dataset", parser_class=_Parser, required=True)
    for name, splits, default in (
        ("nuscenes", ("train", "val", "mini_train", "mini_val", "all"), "val"),
        ("kitti", ("val", "train", "all"), "val"),
        ("waymo", ("validation", "training"), "validation"),
    ):
        q = ds.add_parser(name, help=f"instance masks of {name} images (embedded synthetic data without --dataroot)")
        q.add_argument("--dataroot", "--root", dest="dataroot", default=None, help="dataset root folder")
        if name == "nuscenes":
            q.add_argument("--version", default=None, help="version folder, e.g. v1.0-trainval")
        q.add_argument("--split", choices=splits, default=default, help=f"default {default}")
        q.add_argument(
            "--cameras",
            default=None,
            help="comma-separated cameras (default: all; nuScenes CAM_* names, Waymo numbers 1-5)",
        )
        q.add_argument("--out", required=True, help="masks table to write (.parquet or .jsonl); reruns resume")
        q.add_argument(
            "--weights",
            default=None,
            help="weights file: torchvision's COCO Mask R-CNN file, or the "
            "demo detector (default models/maskrcnn-demo.pt); never downloaded",
        )
        q.add_argument(
            "--arch",
            default=None,
            choices=("maskrcnn_resnet50_fpn", "maskrcnn_resnet50_fpn_v2", "maskrcnn_demo"),
            help="network (default: the one the weights file states or fits)",
        )
        q.add_argument(
            "--score-threshold",
            type=float,
            default=0.5,
            help="keep instances of at least this score (default 0.5, the paper's Mask R-CNN setting)",
        )
        q.add_argument(
            "--classes",
            default=None,
            help="comma-separated class names to keep, or 'all' "
            "(default: COCO's vehicle classes that the detector knows: bicycle, car, motorcycle, "
            "airplane, bus, train, truck, boat)",
        )
        q.add_argument("--device", default="cpu", help="cpu (default) or cuda")
        q.add_argument("--batch-size", type=int, default=2, help="images per forward pass (default 2)")
        q.add_argument("--workers", type=int, default=2, help="threads decoding images ahead (default 2)")
        q.add_argument("--limit", type=int, default=None, help="keep N images, evenly spaced over the split")
        q.add_argument(
            "--shard-size", type=int, default=32, help="images per shard, the unit a rerun resumes from (default 32)"
        )
        q.add_argument("--overwrite", action="store_true", help="replace a table (or unfinished run) of other inputs")
        q.add_argument(
            "--trust-weights",
            action="store_true",
            help="DANGEROUS: load a weights file that holds arbitrary Python objects (a pickle can run "
            "any code); only for files you made or trust",
        )
        q.add_argument("--quiet", action="store_true")
        q.set_defaults(func=_cmd_masks)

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

    p = sub.add_parser("run", help="evaluate a method: FF, then test-time optimisation, metrics per iteration")
    from supnerf_bench.bench.run_config import add_run_options

    p.add_argument("--out", required=True, help="result folder (results/, renders/, run.json); reruns resume")
    p.add_argument("--quiet", action="store_true")
    add_run_options(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("inspect", help="print an object table's counts and draw one object")
    p.add_argument("table", help="object table folder (with manifest.json)")
    p.add_argument("--object", default=None, help="object_id to draw")
    p.add_argument("--png", default=None, help="where to draw it")
    p.set_defaults(func=_cmd_inspect)

    p = sub.add_parser(
        "export", help="a run's refined boxes as nuScenes detection results, or its objects as meshes (docs/meshes.md)"
    )
    p.add_argument(
        "--run", "--results", dest="run", required=True, metavar="DIR", help="result folder of `supbench run --out`"
    )
    p.add_argument("--format", choices=("nuscenes-detection", "mesh"), default="nuscenes-detection")
    p.add_argument(
        "--iteration",
        default=None,
        help="recorded iteration: FF, 20, 50 (or 20it, 50it); default FF (nuscenes-detection), last recorded (mesh)",
    )
    p.add_argument("--out", required=True, help="results JSON to write (nuscenes-detection), or a folder (mesh)")
    p.add_argument(
        "--data", default=None, metavar="TABLE", help="the run's object table, when it moved from the path in run.json"
    )
    m = p.add_argument_group("--format mesh")
    m.add_argument("--objects", default=None, metavar="ID,...", help="object ids to export (default: the first ones)")
    m.add_argument("--limit", type=int, default=None, help="at most N objects (default 3 without --objects)")
    m.add_argument(
        "--frame",
        choices=("object", "camera", "world"),
        default="object",
        help="object frame (default), camera frame by the refined pose, or the dataset's global frame",
    )
    m.add_argument("--resolution", type=int, default=64, help="grid cells along the longest axis (default 64)")
    m.add_argument("--level", type=float, default=3.0, help="iso-density of the surface, per metre (default 3)")
    m.add_argument("--turntable", type=int, default=0, metavar="N", help="also render N views around each object")
    m.add_argument("--checkpoint", default=None, help="the run's checkpoint, when it moved from the path in run.json")
    m.add_argument("--overwrite", action="store_true", help="replace an export of other inputs in --out")
    m.add_argument(
        "--trust-checkpoint",
        action="store_true",
        help="DANGEROUS: load a checkpoint that holds arbitrary Python objects (a pickle can run any code)",
    )
    p.set_defaults(func=_cmd_export)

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

    p = sub.add_parser("report", help="the paper's tables, plots and published numbers from `run` result folders")
    p.add_argument(
        "--results",
        nargs="+",
        action="extend",
        default=[],
        metavar="DIR",
        help="result folders of `supbench run --out` (any number, methods x datasets)",
    )
    p.add_argument("--out", required=True, help="report folder (index.html, README.md, tables/, plots/)")
    p.add_argument("--format", default="md,tex,csv,html", help="comma-separated subset of md,tex,csv,html")
    p.add_argument(
        "--paper-reference",
        choices=("on", "off"),
        default="on",
        help="rows with the paper's published numbers (default on)",
    )
    p.add_argument(
        "--runtime",
        default=None,
        metavar="FILE",
        help="run-time CSV of benchmarks/runtime.py (default: timings from the results)",
    )
    p.add_argument(
        "--detection-eval",
        nargs="+",
        action="extend",
        default=[],
        metavar="FILE",
        help='metrics files of `supbench evaluate-detections`: the "as detections" tables',
    )
    p.add_argument(
        "--claims",
        default=None,
        metavar="DIR",
        help="write the Claims page from the folder of benchmarks/claims.py (docs/claims.md)",
    )
    p.add_argument(
        "--exports",
        nargs="+",
        action="extend",
        default=[],
        metavar="DIR",
        help="folders of `supbench export --format mesh` of these runs: the per-object rows link their meshes",
    )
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
