"""The result folder of ``supbench run``: its schemas, its settings file and its stamped parts.

``<out>/run_settings.json`` holds what decides a run's results; each ``<out>/results/part-*.parquet``
carries that file's fingerprint in its schema metadata, so parts of another run are never mixed in.
This is the contract the runner writes and the report, the claims page and the exports read; it
needs pyarrow only.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from supnerf_bench.fileio import atomic_write_text

RESULTS_SCHEMA = pa.schema([
    ("method", pa.string()), ("dataset", pa.string()), ("split", pa.string()), ("object_id", pa.string()),
    ("instance_id", pa.string()), ("iteration", pa.int32()), ("psnr", pa.float64()),
    ("depth_error", pa.float64()), ("depth_error_sum", pa.float64()), ("depth_points", pa.int64()),
    ("rot_error_deg", pa.float64()), ("trans_error_m", pa.float64()), ("R_o2c", pa.list_(pa.float64(), 9)),
    ("T_o2c", pa.list_(pa.float64(), 3)), ("seconds", pa.float64()), ("init_matched", pa.bool_()),
    ("shape_code", pa.list_(pa.float32())), ("texture_code", pa.list_(pa.float32())),
    # The release protocol also stores its own loop index and the paper's metric conventions
    # (PSNR on the channel-summed error, DE of ray distance against lidar z-depth); null otherwise.
    ("protocol", pa.string()), ("release_iteration", pa.int32()), ("psnr_release", pa.float64()),
    ("depth_error_release", pa.float64()),
])
CROSS_VIEW_SCHEMA = pa.schema([
    ("method", pa.string()), ("instance_id", pa.string()), ("source_object_id", pa.string()),
    ("target_object_id", pa.string()), ("iteration", pa.int32()), ("psnr", pa.float64()),
    ("depth_error_sum", pa.float64()), ("depth_points", pa.int64()),
])


RUN_SETTINGS = "run_settings.json"
PART_FINGERPRINT = b"supbench.settings_sha256"
PART_BATCH_SIZE = b"supbench.batch_size"


def settings_fingerprint(settings: dict) -> str:
    """SHA-256 of the canonical JSON of a run's settings: stamped into every result part."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()


def write_result_part(path: Path, rows: list[dict], fingerprint: str, batch_size: int) -> None:
    """One results part, atomically, stamped with the run's settings and the batch size it was made with."""
    table = pa.Table.from_pylist(rows, schema=RESULTS_SCHEMA).replace_schema_metadata(
        {PART_FINGERPRINT: fingerprint.encode(), PART_BATCH_SIZE: str(batch_size).encode()})
    tmp = path.with_name("." + path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def result_parts(out: str | Path, fingerprint: str | None = None, allow_legacy: bool = False) -> list[Path]:
    """The result parts of a run folder, each checked to come from this folder's run settings.

    ``fingerprint`` defaults to that of ``out/run_settings.json``. A part of another run (copied
    in) is an error naming it: it is never mixed into the results. ``allow_legacy`` accepts a
    folder whose parts all predate the fingerprint (written by toolkit 0.x before it; for reading
    only: such a folder is never resumed).
    """
    out = Path(out)
    if fingerprint is None:
        path = out / RUN_SETTINGS
        if not path.is_file():
            raise ValueError(f"{out}: no {RUN_SETTINGS}: not a result folder of supbench run")
        fingerprint = settings_fingerprint(json.loads(path.read_text()))
    parts = sorted((out / "results").glob("part-*.parquet"))
    metas = []
    for part in parts:
        try:
            metas.append(pq.read_schema(part).metadata or {})
        except (OSError, pa.ArrowInvalid) as exc:
            raise ValueError(f"{part}: not a readable Parquet file ({exc}); delete it and rerun") from None
    if allow_legacy and parts and not any(PART_FINGERPRINT in m for m in metas):
        return parts
    for part, meta in zip(parts, metas):
        if meta.get(PART_FINGERPRINT) != fingerprint.encode():
            raise ValueError(f"{part}: not made with this folder's {RUN_SETTINGS} (its settings fingerprint "
                             "differs): delete it and rerun, or use a fresh --out")
    return parts


def part_batch_sizes(out: str | Path) -> int | list[int]:
    """The batch size the results were computed with (a list when resumed runs used several)."""
    sizes = sorted({int(pq.read_schema(p).metadata[PART_BATCH_SIZE]) for p in result_parts(out)})
    return sizes[0] if len(sizes) == 1 else sizes


def check_run_settings(out: Path, settings: dict) -> None:
    """Record what decides a run's results in ``out/run_settings.json``, or check a resumed run
    against it: finished parts of another checkpoint, table or protocol must not be mixed in.

    Batch size, device and engine are left out: results do not depend on them.
    """
    path = out / RUN_SETTINGS
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc}); delete {out} to start afresh") from exc
        changed = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
        if changed:
            raise ValueError(f"{out} holds results of another run ({path} differs in {', '.join(changed)}): "
                             "use a fresh --out, or delete that folder")
    else:
        atomic_write_text(path, json.dumps(settings, indent=2))
