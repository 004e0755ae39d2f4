"""Run time per object of FF, FF+20it and FF+50it: the paper's protocol against the batched fast path.

For each method and configuration (``paper``: the published sizes, random weights given the box
support; ``demo``: the committed demo checkpoints, trained with it) it measures, in this one process
run:

* ``sequential``: the paper's protocol, one object at a time, every ray of the ROI grid through
  the network, samples between the near and far points of the box-diagonal sphere
  (``render.sampling = sphere``, float32);
* ``batched`` at each ``B`` of ``--batches``: ``B`` objects per optimisation with the fast path
  (``--sampling``, ``--min-weight``, ``--precision``; default ``box``, 1e-4, ``auto``: bfloat16 where
  the CPU or GPU multiplies it natively, else float32; with the box support ``box`` computes the
  field the paper's protocol computes, without the zero samples).

and writes ``OUT/runtime.csv`` (the report's run-time table; columns below), ``OUT/runtime.json``
(machine, settings, column meanings) and prints the table and the batched/sequential ratios.

Columns: ``method,config,device,mode,batch,params_m,ff_s,ff20_s,ff50_s,peak_rss_mb,peak_gpu_mb``:
seconds per object (amortised over the batch); ``peak_rss_mb`` the peak resident memory of the
process during that measurement (MB, model and interpreter included); ``peak_gpu_mb`` the peak
CUDA memory allocated during the measurement above what was allocated before it, per object in
flight (MB; empty on CPU); ``params_m`` the parameters of encoder, refiner and decoder (millions).

Inputs are synthetic objects of the right shapes (a car-sized box 8-30 m ahead of a nuScenes-like
half-resolution camera, its ROI, colour and occupancy labels with 8 % unknown pixels), or the rows
of a curated table with ``--data``. With synthetic inputs the optimisation starts from a
detector-like pose (0.5 m, 10 degrees from the truth) rather than the random-weight refiner's, so
the share of rays that hit the object, which the fast path depends on, is realistic.

Usage (the CPU default, demo configuration, B = 1 and 8 on 8 objects, takes a few minutes on 2 cores):
  python benchmarks/runtime.py --out reports/runtime [--data data/curated/nuscenes-val]
The README's CPU figures (bfloat16 decoder weights pay on CPUs with AMX; one thread, as the paper's
protocol runs one object at a time):
  python benchmarks/runtime.py --data data/demo/curated/nuscenes-val --precision bfloat16 \
    --batches 1,8,16,32 --objects 32 --sequential-objects 16 --threads 1 --out reports/runtime
Paper configuration on a CPU (about 1.5 s per object and iteration on one core):
  python benchmarks/runtime.py --config paper --batches 1 --objects 1 --out DIR
Full sweep (GPU; the default with --device cuda; benchmarks/gpu_check.sh runs the paper half):
  python benchmarks/runtime.py --device cuda --config paper,demo --batches 1,8,32,128 --objects 128 --out DIR
Accuracy of the fast path (demo checkpoints on a curated table, both ways, metric deltas; ``--workers N``
runs the fast half on N local Ray workers):
  python benchmarks/runtime.py --accuracy --data data/curated/nuscenes-val --limit 64 --out DIR
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import resource
import shutil
import sys
import threading
import time
from pathlib import Path

import torch

from supnerf_bench.models.data import ObjectBatch, ObjectTable
from supnerf_bench.models.methods import CARD_DIR, get_method
from supnerf_bench.models.model import ObjectReconstructor
from supnerf_bench.models.pose_ops import axis_angle_to_matrix, project_box_corners
from supnerf_bench.models.rendering import box_near_far, camera_rays, rays_to_object
from supnerf_bench.models.train import load_checkpoint
from supnerf_bench.protocols.test_time import ObjectState, feed_forward, optimise, random_initial_poses
from supnerf_bench.report.model import RUNTIME_COLUMNS

COLUMNS = list(RUNTIME_COLUMNS)  # the report reads this CSV by the same columns (report/runtime.py)
PAPER_A5000 = {"supnerf": (0.018, 0.608, 1.493), "autorf-fcos": (0.123, None, 1.599)}  # SPEC 7, s/object


class NoCuda(RuntimeError):
    pass


# ---------------------------------------------------------------- synthetic inputs
class SyntheticObjects:
    """``n`` car-sized objects in front of a nuScenes-like camera; ``pixel_targets`` as ObjectTable's."""

    def __init__(self, n: int, input_size: int, seed: int = 0) -> None:
        g = torch.Generator().manual_seed(seed)

        def u(lo: float, hi: float, *shape: int) -> torch.Tensor:
            return lo + (hi - lo) * torch.rand(*shape, generator=g)

        self.K = torch.tensor([[633.0, 0.0, 408.0], [0.0, 633.0, 245.0], [0.0, 0.0, 1.0]]).expand(n, 3, 3).clone()
        z = u(8.0, 30.0, n)
        self.T = torch.stack([u(-0.35, 0.35, n) * z, u(0.4, 0.8, n), z], dim=-1)
        self.wlh = torch.tensor([1.9, 4.8, 1.8]) * u(0.9, 1.1, n, 3)
        self.R = _yaw_pose(u(-math.pi, math.pi, n))
        uv = project_box_corners(self.wlh, self.R, self.T, self.K)  # [n, 8, 2]
        lo, hi = uv.amin(1), uv.amax(1)
        c, side = (lo + hi) / 2, (hi - lo).amax(-1) + 10.0
        self.roi = torch.stack([c[:, 0] - side / 2, c[:, 1] - side / 2, c[:, 0] + side / 2, c[:, 1] + side / 2], -1)
        self.colour = u(0.2, 0.9, n, 3)
        self.image = torch.rand(n, 4, input_size, input_size, generator=g)
        # A detector-like start: 10 degrees of yaw and 0.5 m from the truth.
        self.R_start = self.R @ _yaw_matrix(torch.randn(n, generator=g) * math.radians(10.0))
        self.T_start = self.T + 0.5 * torch.randn(n, 3, generator=g) / math.sqrt(3.0)
        self.unknown_seed = seed

    def batch(self, indices: list[int]) -> ObjectBatch:
        i = torch.as_tensor(indices)
        return ObjectBatch(
            image=self.image[i],
            roi=self.roi[i],
            K=self.K[i],
            R_o2c=self.R[i],
            T_o2c=self.T[i],
            wlh=self.wlh[i],
            instance=torch.zeros(len(i), dtype=torch.int64),
            index=i.clone(),
        )

    def pixel_targets(self, indices, uv: torch.Tensor, background: float = 0.0) -> tuple[torch.Tensor, ...]:
        i = torch.as_tensor(indices)
        o, d = rays_to_object(camera_rays(uv, self.K[i]), self.R[i], self.T[i])
        _, _, hit = box_near_far(o, d, self.wlh[i])
        g = torch.Generator().manual_seed(self.unknown_seed + 1)
        unknown = (~hit) & (torch.rand(hit.shape, generator=g) < 0.16)  # about 8 % of the ROI
        occ = torch.where(unknown, 2, hit.long())
        rgb = torch.where(hit[..., None], self.colour[i][:, None, :], torch.full_like(uv[..., :1], background))
        return rgb.expand(*hit.shape, 3).contiguous(), occ, occ == 1


def _yaw_matrix(yaw: torch.Tensor) -> torch.Tensor:
    return axis_angle_to_matrix(torch.stack([torch.zeros_like(yaw), torch.zeros_like(yaw), yaw], -1))


def _yaw_pose(yaw: torch.Tensor) -> torch.Tensor:
    """Object-to-camera rotations of upright objects (object x forward, z up; camera y down, z forward)."""
    base = torch.tensor([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    return base @ _yaw_matrix(yaw)


# ---------------------------------------------------------------- measurement
class PeakRSS:
    """Peak resident set size of this process while the context is open (polled /proc, else getrusage)."""

    def __enter__(self) -> PeakRSS:
        self.peak, self._stop = _rss_mb(), threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()
        return self

    def _poll(self) -> None:
        while not self._stop.wait(0.005):
            self.peak = max(self.peak, _rss_mb())

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, _rss_mb())


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def build_model(method: str, config: str, device: str, checkpoints: Path = CARD_DIR) -> ObjectReconstructor:
    """The demo checkpoint for ``demo`` (random weights if it is missing), random weights for ``paper``."""
    if config == "demo":
        ckpt = checkpoints / f"{'autorf' if method.startswith('autorf') else method}-demo.pt"
        if ckpt.exists():
            model, _ = load_checkpoint(ckpt, device)
            if method == "autorf-fcos":
                model.cfg.init = "detections"
            return model.eval()
    torch.manual_seed(0)
    cfg = get_method(method, config)
    # Random weights fill the whole sphere; the box support makes both paths compute the same field,
    # as they do for the demo checkpoints (trained with it).
    cfg.render.support = "box"
    return ObjectReconstructor(cfg).to(device).eval()


def parameters_m(model: ObjectReconstructor) -> float:
    parts = [model.encoder, model.decoder] + ([model.refiner] if model.refiner is not None else [])
    return sum(p.numel() for m in parts for p in m.parameters()) / 1e6


def set_render(model: ObjectReconstructor, sampling: str, min_weight: float, precision: str) -> None:
    r = model.cfg.render
    r.sampling, r.min_weight, r.precision = sampling, min_weight, precision
    model.set_decoder_precision(precision)


def time_objects(
    model: ObjectReconstructor,
    source,
    indices: list[int],
    batch: int,
    marks: tuple[int, int],
    device: str,
    synthetic: bool,
    seed: int = 0,
) -> dict:
    """Seconds per object of FF, FF + marks[0] and FF + marks[1] iterations over ``indices`` in batches."""
    totals = [0.0, 0.0, 0.0]
    gpu_peak = 0.0
    with PeakRSS() as rss:
        for s in range(0, len(indices), batch):
            chunk = indices[s : s + batch]
            b = source.batch(chunk).to(device)
            if device.startswith("cuda"):
                torch.cuda.reset_peak_memory_stats()
                before = torch.cuda.memory_allocated()
            _sync(device)
            t0 = time.perf_counter()
            if synthetic and model.cfg.init == "detections":
                R0, T0 = source.R_start[chunk].to(device), source.T_start[chunk].to(device)
            else:
                R0, T0 = random_initial_poses(b, [f"object-{i}" for i in chunk], seed)
            ff = feed_forward(model, b, R0, T0)
            _sync(device)
            t_ff = time.perf_counter() - t0
            start = ff
            if synthetic:
                start = ObjectState(
                    ff.shape, ff.texture, source.R_start[chunk].to(device), source.T_start[chunk].to(device)
                )
            stamps: dict[int, float] = {}

            def on_record(k: int, _state: ObjectState, stamps=stamps, t0=t0) -> None:
                _sync(device)
                stamps[k] = time.perf_counter() - t0

            optimise(model, source, b, start, marks[1], marks, on_record)
            totals[0] += t_ff
            totals[1] += stamps[marks[0]]
            totals[2] += stamps[marks[1]]
            if device.startswith("cuda"):
                gpu_peak = max(gpu_peak, (torch.cuda.max_memory_allocated() - before) / len(chunk) / 2**20)
    n = len(indices)
    return {
        "ff_s": totals[0] / n,
        "ff20_s": totals[1] / n,
        "ff50_s": totals[2] / n,
        "peak_rss_mb": rss.peak,
        "peak_gpu_mb": gpu_peak if device.startswith("cuda") else None,
    }


def machine_info(device: str) -> dict:
    from supnerf_bench.hardware import cpu_model

    cpu = cpu_model()
    info = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "torch_threads": torch.get_num_threads(),
        "device": device,
        "device_name": cpu,
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
    }
    if device.startswith("cuda"):
        info["device_name"] = torch.cuda.get_device_name()
        info["cuda"] = torch.version.cuda
    return info


def run_runtime(args: argparse.Namespace) -> list[dict]:
    device = args.device
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise NoCuda(
                f"no CUDA device: torch {torch.__version__} sees none "
                f"(CUDA build {torch.version.cuda}); use --device cpu"
            )
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    elif args.threads:
        torch.set_num_threads(args.threads)
    batches = [int(x) for x in args.batches.split(",")]
    marks = tuple(int(x) for x in args.iters.split(","))
    rows: list[dict] = []
    for config in args.config.split(","):
        for method in args.methods.split(","):
            model = build_model(method, config, device, Path(args.checkpoints))
            for p in model.parameters():
                p.requires_grad_(False)
            synthetic = args.data is None
            n = max([args.objects, *batches])
            if synthetic:
                source = SyntheticObjects(n, model.cfg.encoder.input_size, seed=args.seed)
                indices = list(range(n))
            else:
                source = ObjectTable(args.data, input_size=model.cfg.encoder.input_size)
                indices = list(range(min(n, len(source))))
            common = {"method": method, "config": config, "device": device, "params_m": round(parameters_m(model), 3)}
            # Warm-up (allocator, kernels, lazy imports) on one object with the fast path, outside the clock.
            set_render(model, args.sampling, args.min_weight, args.precision)
            time_objects(model, source, indices[:1], 1, (1, 2), device, synthetic, args.seed)
            set_render(model, "sphere", 0.0, "float32")
            seq = time_objects(
                model,
                source,
                indices[: args.sequential_objects or args.objects],
                1,
                marks,
                device,
                synthetic,
                args.seed,
            )
            rows.append({**common, "mode": "sequential", "batch": 1, **seq})
            print(_fmt(rows[-1]), flush=True)
            set_render(model, args.sampling, args.min_weight, args.precision)
            for bsz in batches:
                m = max(bsz, min(args.objects, args.batches_per_size * bsz) // bsz * bsz)
                res = time_objects(model, source, indices[:m], bsz, marks, device, synthetic, args.seed)
                rows.append({**common, "mode": "batched", "batch": bsz, **res})
                print(_fmt(rows[-1]), flush=True)
    return rows


def _fmt(r: dict) -> str:
    gpu = "" if r["peak_gpu_mb"] is None else f"{r['peak_gpu_mb']:9.1f}"
    return (
        f"{r['method']:<12} {r['config']:<6} {r['device']:<5} {r['mode']:<10} {r['batch']:>5} {r['params_m']:>8.2f} "
        f"{r['ff_s']:>9.4f} {r['ff20_s']:>9.4f} {r['ff50_s']:>9.4f} {r['peak_rss_mb']:>9.0f} {gpu:>9}"
    )


def write_outputs(rows: list[dict], out: Path, args: argparse.Namespace) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "runtime.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow(
                {k: ("" if r[k] is None else (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k])) for k in COLUMNS}
            )
    info = machine_info(args.device)
    info.update(
        {
            "settings": {k: v for k, v in vars(args).items() if k != "func"},
            "iterations_measured": [int(x) for x in args.iters.split(",")],
            "inputs": "synthetic" if args.data is None else str(args.data),
            "columns": {
                "ff_s/ff20_s/ff50_s": "seconds per object (amortised over the batch) for FF, "
                "FF + the first and FF + the second of iterations_measured",
                "peak_rss_mb": "peak resident memory of the process during the measurement, MB",
                "peak_gpu_mb": "peak CUDA memory allocated during the measurement above what was "
                "allocated before it, per object in flight, MB (empty on CPU)",
                "sequential": "paper protocol: B = 1, sphere sampling, every ray, float32",
                "batched": f"fast path: sampling {args.sampling}, min_weight {args.min_weight}, "
                f"precision {args.precision}",
            },
            "paper_a5000_s_per_object": PAPER_A5000,
        }
    )
    (out / "runtime.json").write_text(json.dumps(info, indent=2))


def print_ratios(rows: list[dict]) -> None:
    print("\nratios measured in this run (sequential/sphere seconds per object over batched/fast):")
    for r in rows:
        if r["mode"] != "batched":
            continue
        seq = next(
            s for s in rows if s["mode"] == "sequential" and all(s[k] == r[k] for k in ("method", "config", "device"))
        )
        print(
            f"  {r['method']:<12} {r['config']:<6} B={r['batch']:<4} FF {seq['ff_s'] / r['ff_s']:6.2f}x  "
            f"FF+20it {seq['ff20_s'] / r['ff20_s']:6.2f}x  FF+50it {seq['ff50_s'] / r['ff50_s']:6.2f}x"
        )


# ---------------------------------------------------------------- accuracy mode
def per_object_deltas(ref_folder: Path, other_folder: Path, iteration: int) -> dict:
    """Mean and median of the per-object PSNR and RE changes between two runs, and the largest RE change."""
    import pandas as pd

    def load(folder: Path):
        parts = sorted((folder / "results").glob("part-*.parquet"))
        frame = pd.concat(
            [pd.read_parquet(p, columns=["object_id", "iteration", "psnr", "rot_error_deg"]) for p in parts]
        )
        return frame[frame.iteration == iteration].set_index("object_id")

    a, b = load(ref_folder), load(other_folder)
    b = b.loc[a.index]
    d_re = b.rot_error_deg - a.rot_error_deg
    d_psnr = b.psnr - a.psnr
    return {
        "dpsnr_mean": float(d_psnr.mean()),
        "dre_mean": float(d_re.mean()),
        "dre_median": float(d_re.median()),
        "dre_abs_max": float(d_re.abs().max()),
        "objects_re_changed_over_1deg": int((d_re.abs() > 1.0).sum()),
    }


def accuracy_variants(args: argparse.Namespace, bsz: int) -> list[tuple[str, dict]]:
    """The runs compared: the paper's protocol, the fast path at batch ``bsz``, and with ``--noise-floor``
    the paper's protocol at that batch."""
    variants = [
        ("paper", {"batch_size": 1, "sampling": "sphere", "min_weight": 0.0, "precision": "float32"}),
        (
            "fast",
            {
                "batch_size": bsz,
                "sampling": args.sampling,
                "min_weight": args.min_weight,
                "precision": args.precision,
                "engine": "ray" if args.workers else "local",
                "workers": args.workers,
            },
        ),
    ]
    if args.noise_floor:
        variants.append(
            ("paper-batched", {"batch_size": bsz, "sampling": "sphere", "min_weight": 0.0, "precision": "float32"})
        )
    return variants


def run_variants(
    method: str, args: argparse.Namespace, variants: list[tuple[str, dict]], out: Path
) -> tuple[dict[str, dict], dict[str, Path]]:
    """Each variant's benchmark run of ``method`` (FF + 50 iterations, a fresh folder each): results and folders."""
    from supnerf_bench.run.driver import run_benchmark

    ckpt = Path(args.checkpoints) / f"{method}-demo.pt"
    runs, folders = {}, {}
    for name, kw in variants:
        folders[name] = folder = out / "accuracy" / f"{method}-{name}"
        shutil.rmtree(folder, ignore_errors=True)  # a fresh run: its time is the whole run's
        runs[name] = run_benchmark(
            method,
            args.data,
            ckpt,
            folder,
            iters=50,
            record=(0, 20, 50),
            limit=args.limit,
            seed=args.seed,
            device=args.device,
            progress=False,
            log=lambda _m: None,
            **kw,
        )
    return runs, folders


def print_accuracy_table(
    method: str, args: argparse.Namespace, bsz: int, runs: dict[str, dict], folders: dict[str, Path]
) -> dict:
    """Print the metrics of each run at iterations 0, 20 and 50 and their deltas to the paper's protocol;
    returns them per run and iteration."""
    print(
        f"\n{method} on {args.limit} objects of {args.data} (demo checkpoint): paper protocol (B=1, sphere) "
        f"vs fast path (B={bsz}, {args.sampling}, min_weight {args.min_weight}, {args.precision})"
        + (f" and vs the paper protocol at B={bsz} (the noise floor)" if args.noise_floor else "")
    )
    print(
        f"{'run':<14} {'iteration':>9} {'PSNR':>7} {'dPSNR':>7} {'RE':>7} {'dRE':>7} {'dRE med':>7} "
        f"{'|dRE| max':>9} {'>1 deg':>6}"
    )
    rows: dict = {}
    for name in runs:
        for k in (0, 20, 50):
            s = runs[name]["summary"][k]
            row = {"psnr": s["psnr"], "rot_error_deg": s["rot_error_deg"]}
            if name != "paper":
                row.update(per_object_deltas(folders["paper"], folders[name], k))
            rows.setdefault(name, {})[k] = row
            line = f"{name:<14} {k:>9} {s['psnr']:>7.3f} "
            if name == "paper":
                print(line + f"{'':>7} {s['rot_error_deg']:>7.3f}")
                continue
            d_re = s["rot_error_deg"] - rows["paper"][k]["rot_error_deg"]
            print(
                line + f"{row['dpsnr_mean']:>+7.3f} {s['rot_error_deg']:>7.3f} {d_re:>+7.3f} "
                f"{row['dre_median']:>+7.3f} {row['dre_abs_max']:>9.2f} {row['objects_re_changed_over_1deg']:>6}"
            )
    return rows


def run_accuracy(args: argparse.Namespace) -> int:
    """The paper's protocol and the fast path on the same objects; with ``--noise-floor`` also the paper's
    protocol at the fast path's batch size, which changes nothing but the floating-point order."""
    if args.data is None:
        print("runtime.py: --accuracy needs --data TABLE (a curated object table)", file=sys.stderr)
        return 2
    out = Path(args.out)
    if args.threads:
        torch.set_num_threads(args.threads)
    bsz = int(args.batches.split(",")[-1])
    variants = accuracy_variants(args, bsz)
    report = {}
    for method in args.methods.split(","):
        if method == "autorf-fcos":
            print("accuracy: autorf-fcos needs detections; measured as autorf (same network)")
            method = "autorf"
        runs, folders = run_variants(method, args, variants, out)
        rows = print_accuracy_table(method, args, bsz, runs, folders)
        secs = {name: runs[name]["seconds"] / args.limit for name in runs}
        print(
            "wall time per object (FF + 50 it, metrics included): "
            + ", ".join(f"{name} {v:.3f} s" for name, v in secs.items())
            + f"; paper/fast {secs['paper'] / secs['fast']:.2f}x"
        )
        report[method] = {"iterations": rows, "seconds_per_object": secs}
    out.mkdir(parents=True, exist_ok=True)
    (out / "accuracy.json").write_text(
        json.dumps(
            {
                "settings": {k: v for k, v in vars(args).items()},
                "machine": machine_info(args.device),
                "methods": report,
            },
            indent=2,
        )
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__
    )
    ap.add_argument("--out", required=True, help="folder for runtime.csv and runtime.json")
    ap.add_argument("--config", default=None, help="comma-separated: demo, paper (default: demo on CPU, both on CUDA)")
    ap.add_argument("--methods", default="supnerf,autorf-fcos", help="comma-separated methods of the zoo")
    ap.add_argument(
        "--batches",
        default=None,
        help="batch sizes of the fast path (default 1,8 on CPU; 1,8,32,128 on CUDA, the full sweep)",
    )
    ap.add_argument("--device", default="cpu", help="cpu or cuda")
    ap.add_argument(
        "--objects",
        type=int,
        default=None,
        help="objects per measurement, at least one batch (default 8 on CPU, 128 on CUDA)",
    )
    ap.add_argument(
        "--batches-per-size",
        type=int,
        default=4,
        help="at most this many batches per batch size (objects: max(B, min(--objects, this * B)))",
    )
    ap.add_argument(
        "--sequential-objects", type=int, default=None, help="objects for the sequential protocol (default --objects)"
    )
    ap.add_argument("--iters", default="20,50", help="the two iteration counts measured (FF+20it, FF+50it)")
    ap.add_argument("--sampling", default="box", choices=("sphere", "packed", "box"), help="fast path sampling")
    ap.add_argument("--min-weight", type=float, default=1e-4, help="fast path: skip samples below this weight")
    ap.add_argument(
        "--precision",
        default="auto",
        choices=("auto", "float32", "bfloat16"),
        help="fast path precision (auto: bfloat16 where the hardware multiplies it natively, else float32)",
    )
    ap.add_argument("--data", default=None, help="a curated object table instead of synthetic inputs")
    ap.add_argument(
        "--checkpoints",
        default=str(CARD_DIR),
        help="folder of the demo checkpoints <method>-demo.pt (default: the committed models/)",
    )
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (of both runs with --accuracy)")
    ap.add_argument(
        "--workers",
        type=int,
        default=None,
        help="--accuracy: run the fast path on this many local Ray workers (one thread each)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--accuracy", action="store_true", help="metric deltas of the fast path on --data")
    ap.add_argument("--limit", type=int, default=24, help="--accuracy: objects of the table")
    ap.add_argument(
        "--noise-floor",
        action="store_true",
        help="--accuracy: also run the paper protocol at the fast batch size (float order only)",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    cuda = args.device.startswith("cuda")
    args.config = args.config or ("paper,demo" if cuda else "demo")
    args.batches = args.batches or ("1,8,32,128" if cuda else "1,8")
    args.objects = args.objects or (128 if cuda else 8)
    from supnerf_bench.hardware import cpu_description, precision_warning, resolve_precision

    args.precision_requested = args.precision
    args.precision = resolve_precision(args.precision, args.device)
    print(f"machine: {cpu_description()}; fast path precision {args.precision} ({args.precision_requested})")
    if precision_warning(args.precision, args.device):
        print(precision_warning(args.precision, args.device))
    if args.accuracy:
        return run_accuracy(args)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(
            f"runtime.py: no CUDA device: torch {torch.__version__} (CUDA build {torch.version.cuda}) sees none; "
            "use --device cpu",
            file=sys.stderr,
        )
        return 3
    print(
        f"{'method':<12} {'config':<6} {'dev':<5} {'mode':<10} {'batch':>5} {'params M':>8} {'FF s':>9} "
        f"{'FF+20 s':>9} {'FF+50 s':>9} {'RSS MB':>9} {'GPU MB/obj':>9}"
    )
    try:
        rows = run_runtime(args)
    except NoCuda as exc:
        print(f"runtime.py: {exc}", file=sys.stderr)
        return 3
    write_outputs(rows, Path(args.out), args)
    print_ratios(rows)
    print(f"-> {Path(args.out) / 'runtime.csv'}, {Path(args.out) / 'runtime.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
