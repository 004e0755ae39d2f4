"""``benchmarks/release_parity.py`` reproduces both shipped references of the authors' code."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

from tests.release_support import release_checkpoint, release_dir

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "release_parity.py"


def _parity_module():
    spec = importlib.util.spec_from_file_location("release_parity", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["release_parity"] = mod  # dataclasses resolve their module by name
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("arch", ["autorfmix", "supnerf"])
def test_parity_benchmark_passes(arch, capsys):
    """Every array of the reference within the README's tolerance (SUP-NeRF: ~45 s on 2 cores, the
    paper-size network rendering 6 x 1024 rays x 64 samples)."""
    torch.set_num_threads(2)
    ref = release_dir() / f"reference_{arch}.npz"
    rc = _parity_module().main(["--arch", arch, "--reference", str(ref), "--checkpoint", str(release_checkpoint(arch))])
    out = capsys.readouterr().out
    last = out.strip().splitlines()[-1]
    n = {"supnerf": 62, "autorfmix": 49}[arch]
    assert last == f"parity: {n} of {n} arrays within tolerance", out
    assert rc == 0 and "FAIL" not in out, out
    assert "# skipped (inputs, not recomputed): in_image" in out


def test_parity_fails_on_a_wrong_checkpoint(capsys):
    """A checkpoint from another seed does not pass (the benchmark is not vacuous)."""
    torch.set_num_threads(2)
    mod = _parity_module()
    rows, _ = mod.run_parity(
        "autorfmix",
        release_dir() / "reference_autorfmix.npz",
        release_checkpoint("autorfmix", seed=1),
        log=lambda _m: None,
    )
    bad = {r.name for r in rows if not r.ok}
    assert {"enc_A_shape", "rend_rgb", "code_mean_shape", "dec_rgb"} <= bad
