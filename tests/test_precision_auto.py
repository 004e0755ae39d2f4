"""``--precision auto``: bfloat16 only where the hardware multiplies it natively, the resolved precision in the
fingerprint, and a warning for an explicit bfloat16 that the CPU would emulate (issue 35)."""

from __future__ import annotations

import json

import pytest

import supnerf_bench.hardware as hardware
from supnerf_bench.run.driver import run_benchmark

AMD_EPYC = frozenset({"fpu", "sse4_2", "avx", "avx2", "fma"})  # this project's CPU: AVX2 only
SAPPHIRE_RAPIDS = AMD_EPYC | {"avx512f", "avx512_bf16", "amx_bf16", "amx_tile"}


@pytest.mark.parametrize(("flags", "native"), [(AMD_EPYC, False), (SAPPHIRE_RAPIDS, True), (frozenset(), False)])
def test_native_bf16_is_read_from_the_cpu_flags(flags, native):
    assert hardware.cpu_has_native_bf16(flags) is native


def test_auto_never_picks_bf16_where_the_cpu_lacks_it(monkeypatch):
    monkeypatch.setattr(hardware, "cpu_flags", lambda: AMD_EPYC)
    assert hardware.resolve_precision("auto", "cpu") == "float32"
    assert hardware.resolve_precision("auto", "cpu", tf32=True) == "float32"  # tf32 is a CUDA mode
    assert hardware.precision_warning("bfloat16", "cpu").startswith("warning: --precision bfloat16: bfloat16 on")
    monkeypatch.setattr(hardware, "cpu_flags", lambda: SAPPHIRE_RAPIDS)
    assert hardware.resolve_precision("auto", "cpu") == "bfloat16"
    assert hardware.precision_warning("bfloat16", "cpu") is None
    # Given values stay as given; none is the model's own default.
    assert hardware.resolve_precision("float32", "cpu") == "float32"
    assert hardware.resolve_precision(None, "cpu", default="bfloat16") == "bfloat16"


def _settings(out) -> dict:
    return json.loads((out / "run_settings.json").read_text())


def test_the_resolved_precision_is_in_the_fingerprint(nuscenes_table, tiny_ckpt, tmp_path, monkeypatch):
    """auto on a CPU without native bf16 is the float32 run (the same settings, so one resumes the other); with
    native bf16 it records bfloat16. An explicit bfloat16 there warns with the measured slowdown."""
    kw = dict(iters=0, limit=1, progress=False)
    monkeypatch.setattr(hardware, "cpu_flags", lambda: AMD_EPYC)
    run_benchmark("supnerf", nuscenes_table, tiny_ckpt, tmp_path / "auto", precision="auto", log=lambda _m: None, **kw)
    run_benchmark(
        "supnerf", nuscenes_table, tiny_ckpt, tmp_path / "f32", precision="float32", log=lambda _m: None, **kw
    )
    auto, f32 = _settings(tmp_path / "auto"), _settings(tmp_path / "f32")
    assert auto["precision"] == "float32" and auto == f32
    lines: list[str] = []
    run_benchmark("supnerf", nuscenes_table, tiny_ckpt, tmp_path / "bf16", precision="bfloat16", log=lines.append, **kw)
    assert any(line.startswith("warning: --precision bfloat16: bfloat16 on this CPU is emulated") for line in lines)
    monkeypatch.setattr(hardware, "cpu_flags", lambda: SAPPHIRE_RAPIDS)
    run_benchmark(
        "supnerf", nuscenes_table, tiny_ckpt, tmp_path / "auto-amx", precision="auto", log=lambda _m: None, **kw
    )
    assert _settings(tmp_path / "auto-amx")["precision"] == "bfloat16"
