#!/usr/bin/env python3
"""The release protocol on CUDA: parity with the CPU references, then seconds per object.

    python benchmarks/gpu_check.py --out reports/gpu-check [--device cuda] [--batches 1,8,32,128]
        [--precisions float32,tf32,bfloat16] [--archs supnerf] [--dry-run]

1. Parity: both architectures' reference samples (``../shared/release/reference_<arch>.npz``, made
   by the authors' code on a CPU) through :func:`run_release_protocol` on the device, fed what
   ``benchmarks/release_parity.py`` feeds (the reference's encoder outputs and recorded sample
   depths), checkpoints from ``make_state_dict.py --seed 0``. Per array: the largest absolute
   deviation, the largest relative to the array's scale, and a verdict. CUDA is not bit-exact (other
   kernels, other summation orders; float32 with TF32 off): tolerance ``1e-4 x max(max|r|, 1)``,
   ``5e-2`` relative for the pose gradients and ``5e-3`` absolute for the optimiser's rows after its
   second step (where AdamW amplifies gradient noise; the CPU's tolerances are 10x tighter).
2. Speed: seconds per object of FF (crops, encoder, refiner) and of FF + 50 AdamW steps (renders,
   steps, the depth renders and metrics at the recorded iterations), one batch of ``B`` objects per
   figure, for each ``B`` and precision, after an untimed warm-up, CUDA synchronised.

Writes ``release_parity.csv``, ``release_runtime.csv`` and ``README.md`` (both tables, with the
toolkit fast path's ``runtime.csv`` of ``benchmarks/runtime.py`` beside them when the folder holds
one) into ``--out``. Exits 3 with ``no CUDA device: ...`` when there is none (unless ``--dry-run``),
1 when an array is outside its tolerance. ``--dry-run``: on the CPU at toy sizes (1 parity
iteration, 4x4 renders, 2 steps, B = 1, 2; tf32 skipped there), for CI.
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import math
import platform
import subprocess
import sys
import time
import types
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import torch
from numpy.lib.npyio import NpzFile

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from supnerf_bench.models.release import (  # noqa: E402
    ReleaseInputs,
    ReleaseProtocolConfig,
    iteration_after_steps,
    load_release_checkpoint,
    run_release_protocol,
)
from supnerf_bench.models.release.checkpoint import ReleaseCheckpoint  # noqa: E402
from supnerf_bench.models.release.network import EncoderOutput  # noqa: E402
from supnerf_bench.models.release.pipeline import (  # noqa: E402
    ReleaseRun,
    encode_objects,
    matmul_precision,
    prepare_objects,
    run_refiner,
    start_poses,
)
from supnerf_bench.protocols.release import ReleaseMetrics, release_metrics  # noqa: E402

HERE = Path(__file__).resolve().parent
RELEASE = HERE.parents[1] / "shared" / "release"
ARCHS = ("supnerf", "autorfmix")
RTOL = 1e-4
GRAD_RTOL = 5e-2
POSE_ATOL_AFTER_STEP2 = 5e-3


def _parity_module():
    spec = importlib.util.spec_from_file_location("release_parity", HERE / "release_parity.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["release_parity"] = mod
    spec.loader.exec_module(mod)
    return mod


def checkpoint(arch: str, folder: Path) -> Path:
    """``make_state_dict.py --arch ARCH --seed 0`` (the references' weights), made once per folder."""
    out = folder / f"{arch}_s0.pth"
    if not out.exists():
        subprocess.run(
            [sys.executable, str(RELEASE / "make_state_dict.py"), "--arch", arch, "--seed", "0", "--out", str(out)],
            check=True,
            capture_output=True,
        )
    return out


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


# --------------------------------------------------------------------------- parity


def _reference_tensor(ref: NpzFile, key: str) -> torch.Tensor:
    """One array of the reference as a contiguous (host) tensor."""
    return torch.from_numpy(np.ascontiguousarray(ref[key]))


def _reference_inputs(ref: NpzFile) -> ReleaseInputs:
    """The reference's dataset sample (``in_*``) as the protocol's one-object inputs."""
    t = partial(_reference_tensor, ref)
    return ReleaseInputs(
        [t("in_image")],
        [t("in_mask_occ")],
        [ref["in_depth_map"]],
        t("in_K")[None],
        ref["in_box2d"][None].astype(np.int64),
        t("in_wlh")[None],
        t("in_obj_pose_gt")[None],
        t("in_obj_pose_init")[None],
    )


def _run_on_device(
    ck: ReleaseCheckpoint,
    ref: NpzFile,
    cfg: ReleaseProtocolConfig,
    heads: tuple[str, ...],
    n: int,
    device: torch.device,
) -> tuple[ReleaseRun, ReleaseMetrics, EncoderOutput]:
    """The protocol on ``device`` in float32, fed the reference's encoder outputs and recorded depths (first
    ``n`` iterations): the run (on the host), its metrics, and the encoder's own output for ``enc_in_A``."""
    t = partial(_reference_tensor, ref)
    inputs = _reference_inputs(ref)
    ref_enc = EncoderOutput(*([t(f"enc_A_{h}") for h in heads] + [None] * (4 - len(heads))))
    total = int(ref["rend_z_vals"].shape[0])
    z = t("rend_z_vals").reshape(total, 1, -1)[:n]
    dz = t("log_depth_z_vals").reshape(total, 1, -1)[:n]
    with matmul_precision("float32", device):
        enc_dev = encode_objects(ck.model, t("enc_in_A").to(device), "per_sample")
        run = run_release_protocol(
            ck.model, ck.mean_shape, ck.mean_texture, inputs, cfg, seeds=[0], z_vals=z, depth_z_vals=dz, enc=ref_enc
        )
    m = release_metrics(run)
    return run.to_host(), m, enc_dev


def _recomputed(
    arch: str, run: ReleaseRun, m: ReleaseMetrics, enc_dev: EncoderOutput, heads: tuple[str, ...], n: int
) -> dict[str, tuple]:
    """Array name -> (recomputed value, how many leading rows of the reference it covers; None: all)."""
    rend = [run.renders[i] for i in range(n)]
    steps = len(run.step_iters)
    got = {
        "enc_in_A": (run.enc_in, None),
        "rend_cam_pose": (run.c2o[:, 0], n),
        "rend_obj_pose": (run.o2c[:, 0], n),
        "rend_shape_code": (run.shape, n),
        "rend_texture_code": (run.texture, n),
        "rend_rgb": (torch.stack([r.rgb[0] for r in rend]), n),
        "rend_depth": (torch.stack([r.depth[0] for r in rend]), n),
        "rend_acc_trans": (torch.stack([r.acc_trans[0] for r in rend]), n),
        "rend_rgb_tgt": (run.rgb_tgt[0], None),
        "rend_loss": (run.loss[:, 0], n),
        "rend_loss_rgb": (run.loss_rgb[:, 0], n),
        "rend_loss_occ": (run.loss_occ[:, 0], n),
        "tto_shape": (run.opt_shape, steps + 1),
        "tto_texture": (run.opt_texture, steps + 1),
        "tto_rotvec": (run.opt_rotvec, steps + 1),
        "tto_trans": (run.opt_trans, steps + 1),
        "tto_grad_shape": (run.grad_shape, steps),
        "tto_grad_rotvec": (run.grad_rotvec, steps),
        "tto_grad_trans": (run.grad_trans, steps),
        "log_psnr": (m.psnr_release[:, 0], n),
        "log_rot_err": (m.rot_err_rad[:, 0], n),
        "log_trans_err": (m.trans_err[:, 0], n),
        "log_depth_err": (m.depth_err_release[:, 0], n),
        "log_depth_pred": (np.stack([np.asarray(r.lidar_ray_depth[0]) for r in rend]), n),
    }
    for i, h in enumerate(heads):
        got[f"enc_A_{h}"] = (enc_dev[i].cpu(), None)
    if arch == "supnerf":
        got["ref_poses"] = (run.refiner.poses[:, 0], None)
        got["ref_delta_raw"] = (run.refiner.delta_raw[:, 0], None)
    return got


def _parity_rows(par: types.ModuleType, arch: str, ref: NpzFile, got: dict[str, tuple]) -> list[dict]:
    """One row per recomputed array, judged by the CUDA tolerances with ``release_parity.compare``."""
    rows = []
    for name, (value, rows_n) in got.items():
        r = ref[name] if rows_n is None else ref[name][:rows_n]
        g = np.asarray(value.detach().numpy() if isinstance(value, torch.Tensor) else value)
        if name in ("tto_grad_rotvec", "tto_grad_trans"):
            row = par.compare(name, g, r, GRAD_RTOL, floor=0.0)
        elif name.startswith("tto_") and not name.startswith("tto_grad"):
            row = par.compare(name, g, r, RTOL, atol_rows=(2, POSE_ATOL_AFTER_STEP2))
        else:
            row = par.compare(name, g, r, RTOL)
        rows.append(
            {
                "arch": arch,
                "array": name,
                "shape": "x".join(map(str, r.shape)),
                "max_abs": row.max_abs,
                "max_rel": row.max_rel,
                "tol": row.tol,
                "ok": row.ok,
            }
        )
    return rows


def parity(arch: str, ckpt_path: Path, device: torch.device, iters: int | None) -> list[dict]:
    """Rows ``{arch, array, shape, max_abs, max_rel, tol, ok}`` of the reference's arrays recomputed
    on ``device`` (``iters``: only the first loop iterations, for the dry run)."""
    par = _parity_module()
    ref = np.load(RELEASE / f"reference_{arch}.npz")
    meta = json.loads(str(ref["meta_json"]))
    cfg = par.protocol_from_meta(meta, arch)
    n = cfg.num_iters if iters is None else min(iters, cfg.num_iters)
    cfg = replace(cfg, num_iters=n)
    ck = load_release_checkpoint(ckpt_path, arch=arch, device=device)
    heads = ("shape", "texture", "pose", "uv") if arch == "supnerf" else ("shape", "texture")
    run, m, enc_dev = _run_on_device(ck, ref, cfg, heads, n, device)
    return _parity_rows(par, arch, ref, _recomputed(arch, run, m, enc_dev, heads, n))


# --------------------------------------------------------------------------- speed


def objects(arch: str, n: int) -> ReleaseInputs:
    """``n`` objects from the reference sample (host tensors): those of ``release_runtime.py``."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from release_runtime import objects as reference_objects

    return reference_objects(arch, n)


def time_ff(ck, objs: ReleaseInputs, cfg: ReleaseProtocolConfig, device: torch.device) -> float:
    """Seconds of FF for all of ``objs``: preparation, encoder, random start and refiner."""
    sync(device)
    t0 = time.perf_counter()
    prep = prepare_objects(objs, cfg, device)
    enc = encode_objects(ck.model, prep.enc_in, cfg.bn_mode, cfg.encoder_chunk)
    pose0 = start_poses(objs.K.to(torch.float32), objs.box2d, None, list(range(len(objs))), cfg).to(device)
    if cfg.arch == "supnerf":
        roi = torch.from_numpy(prep.roi_enc.astype(np.int64)).to(device)
        run_refiner(ck.model, enc.pose, pose0, prep.wlh, roi, prep.K, cfg.n_refiner_iters, cfg.standardize_quaternion)
    sync(device)
    return time.perf_counter() - t0


def time_full(ck, objs: ReleaseInputs, cfg: ReleaseProtocolConfig, steps: int, precision: str, device) -> float:
    """Seconds of FF + ``steps`` AdamW steps for all of ``objs``, metrics at FF, steps/2 and steps."""
    cfg = replace(cfg, num_iters=iteration_after_steps(cfg, steps) + 1)
    keep = {iteration_after_steps(cfg, k) for k in (0, steps // 2, steps)}
    sync(device)
    t0 = time.perf_counter()
    run = run_release_protocol(
        ck.model,
        ck.mean_shape,
        ck.mean_texture,
        objs,
        cfg,
        seeds=list(range(len(objs))),
        keep_renders=keep,
        precision=precision,
    )
    release_metrics(run)
    sync(device)
    return time.perf_counter() - t0


def speed(arch, ckpt_path, device, batches, precisions, steps, render_im_sz, render_chunk, log) -> list[dict]:
    ck = load_release_checkpoint(ckpt_path, arch=arch, device=device)
    cfg = ReleaseProtocolConfig.paper(arch, render_im_sz=render_im_sz)
    # Untimed warm-up (CUDA context, kernels, autotuning) at the smallest size in every precision.
    for p in precisions:
        with matmul_precision(p, device):
            time_ff(ck, objects(arch, 1), cfg, device)
        time_full(ck, objects(arch, 1), cfg, 1, p, device)
    rows = []
    for B in batches:
        objs = objects(arch, B)
        bcfg = replace(cfg, render_chunk=min(B, render_chunk))
        for p in precisions:
            with matmul_precision(p, device):
                ff = time_ff(ck, objs, bcfg, device) / B
            full = time_full(ck, objs, bcfg, steps, p, device) / B
            rows.append(
                {"arch": arch, "precision": p, "batch": B, "ff_s_per_object": ff, "ff_steps_s_per_object": full}
            )
            log(f"  {arch:<9} {p:<8} B={B:<4} FF {ff:8.4f} s/object   FF+{steps}it {full:8.4f} s/object")
    return rows


# --------------------------------------------------------------------------- report


def write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def readme(out: Path, machine: str, parity_rows: list[dict], speed_rows: list[dict], steps: int) -> str:
    lines = [f"# GPU check: the release protocol on {machine}", ""]
    lines += ["## Parity with the CPU references (max deviation per array)", ""]
    lines += ["| arch | array | shape | max abs | max rel | tolerance | ok |", "|---|---|---|---|---|---|---|"]
    for r in parity_rows:
        lines.append(
            f"| {r['arch']} | {r['array']} | {r['shape']} | {r['max_abs']:.2e} | {r['max_rel']:.2e} | {r['tol']} | "
            f"{'ok' if r['ok'] else 'FAIL'} |"
        )
    lines += ["", f"## Seconds per object: FF and FF + {steps} AdamW steps", ""]
    lines += ["| arch | precision | B | FF (s/object) | FF+it (s/object) |", "|---|---|---|---|---|"]
    for r in speed_rows:
        lines.append(
            f"| {r['arch']} | {r['precision']} | {r['batch']} | {r['ff_s_per_object']:.4f} | "
            f"{r['ff_steps_s_per_object']:.4f} |"
        )
    toolkit = out / "runtime.csv"
    if toolkit.exists():
        lines += ["", "## The toolkit fast path beside it (benchmarks/runtime.py, runtime.csv)", ""]
        with toolkit.open() as f:
            rows = list(csv.reader(f))
        if rows:
            lines += ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
            lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--batches", default="1,8,32,128")
    ap.add_argument("--precisions", default="float32,tf32,bfloat16")
    ap.add_argument("--archs", default="supnerf", help="architectures timed (parity always runs both)")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--render-chunk", type=int, default=32, help="objects per decoder pass (memory: ~1.3 GB each)")
    ap.add_argument("--dry-run", action="store_true", help="CPU, toy sizes: what CI runs")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.dry_run:
        device = torch.device("cpu")
        batches, steps, render_im_sz, parity_iters = [1, 2], 2, 4, 1
        precisions = [p for p in args.precisions.split(",") if p != "tf32"]
    else:
        if not torch.cuda.is_available():
            print(
                "gpu-check: no CUDA device: torch sees no GPU on this machine (run it where one is, or "
                "--dry-run for the CPU check)",
                file=sys.stderr,
            )
            return 3
        device = torch.device(args.device)
        batches, steps, render_im_sz, parity_iters = (
            [int(b) for b in args.batches.split(",")],
            args.steps,
            32,
            None,
        )
        precisions = args.precisions.split(",")
    out.mkdir(parents=True, exist_ok=True)
    machine = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU ({platform.processor() or 'cpu'})"
    print(f"# gpu-check (release protocol) on {machine}{' - dry run' if args.dry_run else ''}")
    t0 = time.perf_counter()
    ckpts = {a: checkpoint(a, out) for a in ARCHS}
    parity_rows = []
    for arch in ARCHS:
        rows = parity(arch, ckpts[arch], device, parity_iters)
        parity_rows += rows
        worst = max(rows, key=lambda r: r["max_rel"] if math.isfinite(r["max_rel"]) else math.inf)
        print(
            f"  parity {arch}: {sum(r['ok'] for r in rows)} of {len(rows)} arrays within tolerance "
            f"(largest relative deviation {worst['max_rel']:.2e} in {worst['array']})"
        )
    speed_rows = []
    for arch in args.archs.split(","):
        speed_rows += speed(
            arch, ckpts[arch], device, batches, precisions, steps, render_im_sz, args.render_chunk, print
        )
    for p in ckpts.values():
        p.unlink()
    write_csv(out / "release_parity.csv", parity_rows)
    write_csv(out / "release_runtime.csv", speed_rows)
    (out / "README.md").write_text(readme(out, machine, parity_rows, speed_rows, steps))
    ok = all(r["ok"] for r in parity_rows)
    print(f"# {time.perf_counter() - t0:.0f} s; tables in {out}; parity {'ok' if ok else 'FAILED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
