"""The release protocol's options (the rest of its settings are the release's, fixed). Needs no torch."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from supnerf_bench.options import option


@dataclass(frozen=True)
class ReleaseOptions:
    """Options of the release protocol."""

    protocols: ClassVar[tuple[str, ...]] = ("release",)
    title: ClassVar[str] = "release protocol"

    standardize_quaternion: bool = option(
        False, "release protocol: the axis-angle of pytorch3d >= 0.7.6 (default: <= 0.7.5, PyPI's newest)", results=True
    )
