"""What the hardware multiplies natively, and the precision ``--precision auto`` resolves to on it.

bfloat16 pays only where the hardware multiplies it natively: on a CPU, the AMX tiles or AVX512-BF16
(Intel Sapphire Rapids and newer, AMD Zen 4 and newer); on CUDA, devices of compute capability 8.0
and up. Elsewhere torch emulates it, and the fast path ran at 0.16x the paper protocol instead of 2.25x
on this project's 2-core AMD EPYC (AVX2 only; 456 s against 82 s for 64 objects, 20 iterations), so
``auto`` picks float32 there (tf32 on a CUDA device without bf16, where the protocol has it). Needs no torch
for the CPU's side (the flags of ``/proc/cpuinfo``).
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

# The CPU flags (Linux /proc/cpuinfo names) of native bfloat16 matrix products.
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")
# What explicit bfloat16 costs on a CPU without them, measured (docs/speed-and-scale.md).
EMULATED_BF16_NOTE = (
    "bfloat16 on this CPU is emulated (no AMX or AVX512-BF16): measured 6x slower than float32 on a 2-core "
    "AMD EPYC (the fast path at 0.16x the paper protocol instead of 2.25x); --precision auto picks float32 here"
)


@functools.cache
def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags (Linux); empty where they cannot be read (then nothing counts as native)."""
    if not sys.platform.startswith("linux"):
        return frozenset()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


@functools.cache
def cpu_model() -> str:
    """The CPU's model name (Linux ``/proc/cpuinfo``), else the platform's machine name; for benchmarks' headers."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_description() -> str:
    """``model, N cores, flags: ...``: the CPU and the flags that decide the fast paths (AVX2, AVX-512,
    bfloat16), as every benchmark prints it."""
    import os

    relevant = sorted(f for f in cpu_flags() if f in ("avx2", "fma", "avx512f", "avx512_vnni", *BF16_CPU_FLAGS))
    return f"{cpu_model()}, {os.cpu_count()} cores, flags: {' '.join(relevant) or 'none read'}"


def cpu_has_native_bf16(flags: frozenset[str] | None = None) -> bool:
    """Whether the CPU multiplies bfloat16 natively (``flags``: the CPU's, by default :func:`cpu_flags`)."""
    return any(f in (cpu_flags() if flags is None else flags) for f in BF16_CPU_FLAGS)


def cuda_has_native_bf16(device: str) -> bool:
    """Whether the CUDA ``device`` multiplies bfloat16 natively (compute capability 8.0 and up)."""
    import torch

    return bool(torch.cuda.is_available() and torch.cuda.get_device_capability(device)[0] >= 8)


def resolve_precision(requested: str | None, device: str, default: str = "float32", tf32: bool = False) -> str:
    """The precision a run computes in: ``requested`` as given, ``default`` where None, and for ``auto``
    bfloat16 only where the hardware multiplies it natively, else tf32 on CUDA (``tf32``: the protocol has
    it) or float32."""
    if requested is None:
        return default
    if requested != "auto":
        return requested
    cuda = str(device).startswith("cuda")
    if (cuda and cuda_has_native_bf16(device)) or (not cuda and cpu_has_native_bf16()):
        return "bfloat16"
    return "tf32" if cuda and tf32 else "float32"


def precision_warning(precision: str, device: str) -> str | None:
    """A warning for explicit bfloat16 where the hardware emulates it (None where it is native or not asked)."""
    if precision == "bfloat16" and not str(device).startswith("cuda") and not cpu_has_native_bf16():
        return f"warning: --precision bfloat16: {EMULATED_BF16_NOTE}"
    return None
