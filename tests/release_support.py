"""Shared helpers of the ``test_release_*`` tests: the fixture folder and checkpoints made once.

The authors' release fixture lives beside the clone, in ``../shared/release`` (``make_state_dict.py``,
the key tables and the reference NPZs); tests that need it skip when it is absent.
"""

from __future__ import annotations

import atexit
import functools
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

RELEASE_DIR = Path(__file__).resolve().parents[2] / "shared" / "release"


def release_dir() -> Path:
    """``../shared/release``, or skip the calling test."""
    if not (RELEASE_DIR / "make_state_dict.py").is_file():
        pytest.skip(f"the release fixture {RELEASE_DIR} is absent (it lives beside the clone, in ../shared)")
    return RELEASE_DIR


@functools.cache
def _workdir() -> Path:
    d = Path(tempfile.mkdtemp(prefix="supbench-release-tests-"))
    atexit.register(shutil.rmtree, d, True)
    return d


@functools.cache
def release_checkpoint(arch: str, seed: int = 0) -> Path:
    """A checkpoint with the release's exact structure, written by ``make_state_dict.py`` (once per
    test session and (arch, seed))."""
    src = release_dir() / "make_state_dict.py"
    out = _workdir() / f"{arch}_s{seed}" / "models.pth"
    subprocess.run(
        [sys.executable, str(src), "--arch", arch, "--seed", str(seed), "--out", str(out)],
        check=True,
        capture_output=True,
        text=True,
    )
    return out


def key_table(arch: str) -> list[tuple[str, tuple[int, ...], str]]:
    """``release_keys_<arch>.tsv``: (key, shape, dtype) rows."""
    rows = []
    lines = (release_dir() / f"release_keys_{arch}.tsv").read_text().splitlines()
    for line in lines[1:]:
        key, shape, dtype = line.split("\t")
        rows.append((key, tuple(int(s) for s in shape.split(",")) if shape else (), dtype))
    return rows
