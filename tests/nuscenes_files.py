"""Files of the tiny nuScenes-synth world that a test breaks on purpose."""

from __future__ import annotations

import json
from pathlib import Path

from supnerf_bench.curation.table import read_object_table


def kept_sweep(root: Path, table: Path) -> Path:
    """The LIDAR_TOP keyframe file of the sample of ``table``'s first row (curated from ``root``).

    Curation reads a sweep only for a sample where some view passes the rules that need neither masks
    nor lidar, so a test of a bad sweep breaks one that is read."""
    sample = read_object_table(table, ["frame_id"]).column("frame_id").to_pylist()[0]
    version = next(root.glob("v1.0-*"))
    for sd in json.loads((version / "sample_data.json").read_text()):
        if sd["sample_token"] == sample and sd["is_key_frame"] and sd["filename"].startswith("samples/LIDAR_TOP/"):
            return root / sd["filename"]
    raise LookupError(f"no LIDAR_TOP keyframe for sample {sample} in {version}")
