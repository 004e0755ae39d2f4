#!/usr/bin/env python3
"""The authors' nuScenes preprocess and our ``supbench curate``, timed end to end side by side.

    python benchmarks/authors_preprocess.py --authors-code DIR --dataroot NUSC_ROOT [--split val]
        [--repeat 2] [--work DIR] [--json OUT.json]

``DIR`` is a work tree of the authors' release (github abhi1kumar/SUP-NeRF; its ``src/``, ``jsonfiles/``
and ``data/NuScenes/data_splits_nusc.py`` are read, nothing is copied into this repository and nothing
in ``DIR`` is written). ``NUSC_ROOT`` is a nuScenes-format dataroot with the masks in their layout
(``pred_instance/<camera>/<image>.json`` and ``_<k>.png``), e.g. ``supbench synth --out W --datasets
nuscenes --pred-instance`` (``W/nuscenes``).

Both sides run in processes of their own with one thread (``OMP_NUM_THREADS=1``, one worker), from the
same masks files, each timed from the process's start to its exit (Python start-up and imports
included: that is what a user waits for), with the bytecode of every module cached as on an installed
system (one cache folder in the working folder for both sides, filled by an untimed run of each first;
``--no-warm-up`` times those runs too):

- theirs: ``NuScenesData(hpams, NUSC_ROOT, NUSC_ROOT/pred_instance, version, split)`` of
  ``src/data_nuscenes.py`` with ``jsonfiles/supnerf.nusc.vehicle.car.json``, in a working folder without
  an index file, so that it runs ``preprocess_dataset`` over every car instance of the split and writes
  its index ``data/NuScenes/nusc.<version>.<split>.vehicle.car.json``. Modules their files import that
  this environment lacks (pytorch3d, skimage, imageio, cityscapesscripts) get the stand-ins of
  ``benchmarks/authors_release_loop.py`` (shims 2 and 3 there; none of them is called by the preprocess);
- ours: ``supbench curate nuscenes --dataroot NUSC_ROOT --split SPLIT --masks NUSC_ROOT/pred_instance
  --workers 1``, into a fresh folder.

The two order alternates over ``--repeat`` rounds (theirs first in odd rounds), so that a load that moves
during the window weighs on both. Prints the CPU, each round's seconds, the ratio of the medians, and how
which views each kept (their index's ``all_valid_samples``; our ``objects_index.json``, the same
format): on the embedded mini world both keep the same 156 (sample_annotation, camera) pairs of the
mini val split. Their ``split='val'`` on a ``mini`` version reads the devkit's ``mini_val`` scenes, so
ours runs with ``--split mini_val`` there (``our_split``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHILD_FLAG = "--_authors-preprocess-child"


def authors_child(spec: dict) -> dict:
    """Their ``NuScenesData`` built with no index file (so it preprocesses the split); its counts and times."""
    t0 = time.perf_counter()
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from authors_release_loop import _install_missing_module_shims

    torch.set_num_threads(1)
    code = Path(spec["authors_code"]).resolve()
    shims = _install_missing_module_shims(torch)
    sys.path[:0] = [str(code / "src"), str(code)]
    work = Path(spec["work"])
    (work / "data" / "NuScenes").mkdir(parents=True, exist_ok=True)
    os.chdir(work)  # their index file is written relative to the working directory
    import data_nuscenes

    if not str(Path(data_nuscenes.__file__).resolve()).startswith(str(code)):
        raise RuntimeError(f"imported {data_nuscenes.__file__}, not the one in {code}")
    with open(code / "jsonfiles" / "supnerf.nusc.vehicle.car.json") as f:
        hpams = json.load(f)
    hpams["dataset"]["test_data_dir"] = spec["dataroot"]
    index = work / f"data/NuScenes/nusc.{spec['version']}.{spec['split']}.{hpams['dataset']['nusc_cat']}.json"
    if index.exists():
        index.unlink()
    t_import = time.perf_counter()
    dataset = data_nuscenes.NuScenesData(
        hpams,
        spec["dataroot"],
        os.path.join(spec["dataroot"], "pred_instance"),
        spec["version"],
        split=spec["split"],
        debug=False,
    )
    t_built = time.perf_counter()
    kept = json.loads(index.read_text())["all_valid_samples"]
    return {
        "imports_s": t_import - t0,
        "dataset_s": t_built - t_import,
        "kept_views": len(kept),
        "kept": sorted(kept),
        "dataloader_views": int(dataset.lenids),
        "shims": shims,
    }


_PYCACHE: dict[str, str] = {}  # {"prefix": folder} once main has chosen one


def _env_one_thread() -> dict:
    """One thread, and Python's bytecode kept: both sides read their modules' bytecode from one cache
    folder in the working folder (``PYTHONPYCACHEPREFIX``), as an installed package does from its
    ``__pycache__``. Where ``PYTHONDONTWRITEBYTECODE`` is set (these machines set it), every process
    would compile every module it imports again: seconds that measure the compiler, not the code."""
    env = dict(os.environ)
    for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[k] = "1"
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if "prefix" in _PYCACHE:
        env["PYTHONPYCACHEPREFIX"] = _PYCACHE["prefix"]
    return env


def run_theirs(spec: dict, work: Path) -> dict:
    spec = dict(spec, work=str(work))
    work.mkdir(parents=True, exist_ok=True)
    (work / "spec.json").write_text(json.dumps(spec))
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, __file__, CHILD_FLAG, str(work / "spec.json")],
        check=True,
        env=_env_one_thread(),
        stdout=subprocess.DEVNULL,
        stderr=open(work / "stderr.log", "w"),  # their tqdm bar; read it there
    )
    result = json.loads((work / "result.json").read_text())
    result["wall_s"] = time.perf_counter() - t0
    return result


def run_ours(dataroot: Path, version: str, split: str, out: Path) -> dict:
    cmd = [sys.executable, "-m", "supnerf_bench.cli", "curate", "nuscenes", "--dataroot", str(dataroot)]
    cmd += ["--version", version, "--split", split, "--masks", str(dataroot / "pred_instance")]
    cmd += ["--workers", "1", "--out", str(out), "--quiet"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env=_env_one_thread(), stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    kept = json.loads((out / "objects_index.json").read_text())["all_valid_samples"]
    return {"wall_s": wall, "kept_views": len(kept), "kept": sorted(kept), "command": " ".join(cmd[2:])}


def our_split(split: str, version: str) -> str:
    """Our split of the scenes their ``preprocess_dataset`` takes for ``split``: on a ``mini`` version their
    code reads ``data_splits_nusc.mini_train`` / ``mini_val`` (2 val scenes), which are our ``mini_*``."""
    return f"mini_{split}" if "mini" in version and split in ("train", "val") else split


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--authors-code", required=True, help="work tree of the authors' release (read only)")
    ap.add_argument("--dataroot", required=True, help="nuScenes-format dataroot with pred_instance/")
    ap.add_argument("--split", default="val")
    ap.add_argument("--repeat", type=int, default=2, help="rounds, the order alternating")
    ap.add_argument("--work", default=None, help="working folder (default: a temporary one, removed)")
    ap.add_argument("--json", default=None, help="also write every figure here")
    ap.add_argument(
        "--no-warm-up",
        action="store_true",
        help="time the first run of each side too (with an empty bytecode cache: Python compiles every module)",
    )
    args = ap.parse_args(argv)
    code = Path(args.authors_code).resolve()
    if not (code / "src" / "data_nuscenes.py").is_file():
        ap.error(f"--authors-code {code}: no src/data_nuscenes.py")
    if code == ROOT or ROOT in code.parents:
        ap.error("--authors-code: their work tree must live outside this repository")
    dataroot = Path(args.dataroot).resolve()
    if not (dataroot / "pred_instance").is_dir():
        ap.error(f"--dataroot {dataroot}: no pred_instance/ (write the world with --pred-instance)")
    sys.path.insert(0, str(ROOT))
    from authors_release_loop import _version_of

    from supnerf_bench.hardware import cpu_description

    version = _version_of(dataroot, None)
    tmp = None if args.work else tempfile.TemporaryDirectory(prefix="authors-preprocess-")
    work = Path(args.work or tmp.name).resolve()
    spec = {"authors_code": str(code), "dataroot": str(dataroot), "version": version, "split": args.split}
    _PYCACHE["prefix"] = str(work / "pycache")  # nothing is written into their work tree or our package
    if not args.no_warm_up:  # an untimed run of each side fills the bytecode cache of every module
        run_theirs(spec, work / "warm-up-theirs")
        run_ours(dataroot, version, our_split(args.split, version), work / "warm-up-ours")
    load_before = os.getloadavg()[0]
    rounds = []
    for r in range(args.repeat):
        sides = ("theirs", "ours") if r % 2 == 0 else ("ours", "theirs")
        got = {}
        for side in sides:
            if side == "theirs":
                got[side] = run_theirs(spec, work / f"theirs-{r}")
            else:
                got[side] = run_ours(dataroot, version, our_split(args.split, version), work / f"ours-{r}")
            print(
                f"round {r + 1} {side}: {got[side]['wall_s']:.1f} s, {got[side]['kept_views']} views kept", flush=True
            )
        rounds.append(got)
    load_after = os.getloadavg()[0]
    theirs = statistics.median(g["theirs"]["wall_s"] for g in rounds)
    ours = statistics.median(g["ours"]["wall_s"] for g in rounds)
    cpu = cpu_description()
    cache = "bytecode cached (after an untimed run of each)" if not args.no_warm_up else "first runs timed"
    print(f"\nmachine: {cpu}; one thread each; {cache}; load {load_before:.2f} -> {load_after:.2f}")
    print(f"dataroot {dataroot} ({version}), split {args.split}")
    print("| side | seconds, end to end (median of rounds) | each round | views kept |")
    print("|---|---|---|---|")
    last = rounds[-1]
    inner = f" (imports {last['theirs']['imports_s']:.1f} s, NuScenesData {last['theirs']['dataset_s']:.1f} s)"
    each = ", ".join(f"{g['theirs']['wall_s']:.1f}" for g in rounds)
    print(
        f"| theirs: NuScenesData + preprocess_dataset{inner} | {theirs:.1f} | {each} | {last['theirs']['kept_views']} |"
    )
    each = ", ".join(f"{g['ours']['wall_s']:.1f}" for g in rounds)
    print(f"| ours: supbench curate --workers 1 | {ours:.1f} | {each} | {last['ours']['kept_views']} |")
    print(f"ratio (theirs / ours): {theirs / ours:.1f}x")
    a, b = {tuple(v) for v in last["theirs"]["kept"]}, {tuple(v) for v in last["ours"]["kept"]}
    same = "the same" if a == b else f"{len(a & b)} in common, {len(a - b)} theirs only, {len(b - a)} ours only"
    print(f"kept views (sample_annotation, camera): {same}; our split {our_split(args.split, version)}")
    if args.json:
        record = {"cpu": cpu, "load_before": load_before, "load_after": load_after, "rounds": rounds, "bytecode": cache,
                  "theirs_median_s": theirs, "ours_median_s": ours, "ratio": theirs / ours}  # fmt: skip
        Path(args.json).write_text(json.dumps(record, indent=1))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from authors_release_loop import child_or_main

    raise SystemExit(child_or_main(CHILD_FLAG, authors_child, main, "result.json"))
