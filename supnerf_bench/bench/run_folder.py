"""The result folder of ``supbench run``: its schemas, its settings file and its stamped parts.

``<out>/run_settings.json`` holds what decides a run's results; each ``<out>/results/part-*.parquet``
carries that file's fingerprint in its schema metadata, so parts of another run are never mixed in,
and has a checksum record ``<out>/results/_part-*.parquet.checksum.json`` (its SHA-256 and size),
so a part changed after it was written is never read. The leading underscore keeps Parquet readers
of the folder (``pq.ParquetDataset``, ``pd.read_parquet``) from taking the record for data, as they
skip ``_metadata`` and ``_SUCCESS``. This is the contract the runner writes and the report, the
claims page and the exports read; it needs pyarrow only.

A part is committed in three steps, each followed by a named commit point (the kill tests stop the
process there): its bytes go to a hidden temporary file (``run-part-written``), its checksum record
is written (``run-part-recorded``), and the rename of the temporary file into place is the switch
(``run-part``). A killed run leaves either no part (the rerun computes it again, replacing the
record) or a part with its record; never a part without one.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
from dataclasses import dataclass, fields
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from supnerf_bench.fileio import (
    atomic_write_json,
    atomic_write_text,
    commit_point,
    dumps_json,
    replace_file,
    sha256_file,
    write_temporary,
)

RESULTS_SCHEMA = pa.schema(
    [
        ("method", pa.string()),
        ("dataset", pa.string()),
        ("split", pa.string()),
        ("object_id", pa.string()),
        ("instance_id", pa.string()),
        ("iteration", pa.int32()),
        ("psnr", pa.float64()),
        ("depth_error", pa.float64()),
        ("depth_error_sum", pa.float64()),
        ("depth_points", pa.int64()),
        ("rot_error_deg", pa.float64()),
        ("trans_error_m", pa.float64()),
        ("R_o2c", pa.list_(pa.float64(), 9)),
        ("T_o2c", pa.list_(pa.float64(), 3)),
        ("seconds", pa.float64()),
        ("init_matched", pa.bool_()),
        ("shape_code", pa.list_(pa.float32())),
        ("texture_code", pa.list_(pa.float32())),
        ("protocol", pa.string()),
        ("release_iteration", pa.int32()),
        ("psnr_release", pa.float64()),
        ("depth_error_release", pa.float64()),
        ("metric_convention", pa.string()),
        ("reported_iteration", pa.int32()),
        ("reported_psnr", pa.float64()),
        ("reported_depth_error_sum", pa.float64()),
    ]
)


@dataclass(frozen=True)
class ResultRow:
    """One object at one recorded iteration: a row of ``results/part-*.parquet`` (``RESULTS_SCHEMA``).

    Both protocols write this row. ``iteration`` counts AdamW steps of test-time optimisation
    after FF (0: FF) in both; ``psnr`` and ``depth_error*`` use the toolkit's definitions (SPEC 6)
    in both, so two protocols' rows compare column for column.

    The ``reported_*`` columns are what a results table shows for the row, in the definitions its
    ``metric_convention`` names: ``"toolkit"`` (the columns above, again) or ``"release"`` (the
    paper's: PSNR of the channel-summed squared error, non-positive or infinite values counted 0 as
    the release's ``collect_eval_results`` does; DE of ray distance against lidar z-depth; the
    iteration by the release's loop index, FF staying 0). The protocol fills them, so a reader of
    a run folder converts nothing.
    """

    method: str
    dataset: str
    split: str
    object_id: str
    instance_id: str
    iteration: int
    psnr: float
    depth_error: float  # metres per lidar point (NaN without points)
    depth_error_sum: float  # metres, summed over the object's lidar points
    depth_points: int
    rot_error_deg: float
    trans_error_m: float
    R_o2c: list[float]  # [9], row-major
    T_o2c: list[float]  # [3], metres
    seconds: float
    init_matched: bool
    shape_code: list[float]
    texture_code: list[float]
    protocol: str  # "toolkit" | "release"
    metric_convention: str  # "toolkit" | "release": the definitions of the reported_* columns
    reported_iteration: int
    reported_psnr: float
    reported_depth_error_sum: float
    # The release protocol's own loop index and its per-object metrics as its code computes them.
    release_iteration: int | None = None
    psnr_release: float | None = None
    depth_error_release: float | None = None

    @classmethod
    def reported_as_toolkit(cls, **values) -> ResultRow:
        """A row whose reported columns are its toolkit columns (the toolkit protocol)."""
        return cls(**values, metric_convention="toolkit", **toolkit_reported(values))

    @classmethod
    def reported_as_release(cls, **values) -> ResultRow:
        """A row whose reported columns are the paper's, from its ``release_*`` values (the release protocol)."""
        return cls(**values, metric_convention="release", **release_reported(values))

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def toolkit_reported(row: dict) -> dict:
    """The ``reported_*`` columns of a toolkit-protocol row: its own columns (see :class:`ResultRow`)."""
    return {
        "reported_iteration": row["iteration"],
        "reported_psnr": row["psnr"],
        "reported_depth_error_sum": row["depth_error_sum"],
    }


def release_reported(row: dict) -> dict:
    """The ``reported_*`` columns of a release-protocol row (see :class:`ResultRow`)."""
    psnr, de, n = row["psnr_release"], row["depth_error_release"], row["depth_points"]
    finite = psnr is not None and math.isfinite(psnr) and psnr > 0
    return {
        "reported_iteration": 0 if row["iteration"] == 0 else int(row["release_iteration"]),
        "reported_psnr": float(psnr) if finite else 0.0,
        "reported_depth_error_sum": float(de) * n if n and de is not None and not math.isnan(de) else 0.0,
    }


def read_result_parts(parts: list[Path], columns: list[str] | None = None) -> pa.Table:
    """The rows of result ``parts`` (checked by :func:`result_parts`), cast to ``RESULTS_SCHEMA``.

    The one reader of parts. A part written before a column existed gets it here: no protocol
    column means the toolkit protocol (nothing else wrote parts then), null release columns, and
    the ``reported_*`` columns the protocol now fills (:class:`ResultRow`), computed from the
    part's own columns by the same rule. ``columns``: only these, in this order.
    """
    tables = []
    for part in parts:
        try:
            table = pq.read_table(part)
        except (OSError, pa.ArrowException) as exc:
            raise ValueError(f"{part}: not a readable Parquet file ({exc})") from None
        tables.append(_upgraded(table, part))
    table = pa.concat_tables(tables) if tables else RESULTS_SCHEMA.empty_table()
    return table.select(columns) if columns is not None else table


def _upgraded(table: pa.Table, path: Path) -> pa.Table:
    if all(n in table.column_names for n in RESULTS_SCHEMA.names) and not table["metric_convention"].null_count:
        return table.select(RESULTS_SCHEMA.names).cast(RESULTS_SCHEMA)
    try:
        rows = [_upgraded_row(row) for row in table.to_pylist()]
        return pa.Table.from_pylist(rows, schema=RESULTS_SCHEMA)
    except (KeyError, TypeError, pa.ArrowException) as exc:
        raise ValueError(f"{path}: not a results part of supbench run ({type(exc).__name__}: {exc})") from None


def _upgraded_row(row: dict) -> dict:
    if row.get("protocol") is None:
        row["protocol"] = "toolkit"
    for name in ("release_iteration", "psnr_release", "depth_error_release"):
        row.setdefault(name, None)
    if row.get("metric_convention") is None:
        if row["protocol"] == "release":
            row.update(metric_convention="release", **release_reported(row))
        else:
            row.update(metric_convention="toolkit", **toolkit_reported(row))
    return row


CROSS_VIEW_SCHEMA = pa.schema(
    [
        ("method", pa.string()),
        ("instance_id", pa.string()),
        ("source_object_id", pa.string()),
        ("target_object_id", pa.string()),
        ("iteration", pa.int32()),
        ("psnr", pa.float64()),
        ("depth_error_sum", pa.float64()),
        ("depth_points", pa.int64()),
    ]
)


RUN_SETTINGS = "run_settings.json"
PART_FINGERPRINT = b"supbench.settings_sha256"
PART_BATCH_SIZE = b"supbench.batch_size"


def settings_fingerprint(settings: dict) -> str:
    """SHA-256 of the canonical JSON of a run's settings: stamped into every result part."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()


def part_record_path(part: Path) -> Path:
    """The checksum record of the results part ``part``: ``_<name>.checksum.json`` beside it."""
    return part.with_name(f"_{part.name}.checksum.json")


def write_result_part(path: Path, rows: list[ResultRow | dict], fingerprint: str, batch_size: int) -> None:
    """One results part, stamped with the run's settings and the batch size it was made with, and
    its checksum record; committed as the module docstring says (the rename is the switch).

    ``rows``: :class:`ResultRow` (the protocols), or dicts of its columns (hand-made folders: the
    columns they lack are filled as :func:`read_result_parts` fills those of older parts).

    A write failure (a full disk) raises an ``OSError`` naming the file; no part is then in place.
    """
    records = [r.to_dict() if isinstance(r, ResultRow) else _upgraded_row(dict(r)) for r in rows]
    table = pa.Table.from_pylist(records, schema=RESULTS_SCHEMA).replace_schema_metadata(
        {PART_FINGERPRINT: fingerprint.encode(), PART_BATCH_SIZE: str(batch_size).encode()}
    )
    # Encoded in memory (a part is one batch: kilobytes), so the checksum is of the bytes written.
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    data = sink.getvalue().to_pybytes()
    tmp = write_temporary(path, data)
    try:
        commit_point("run-part-written")
        atomic_write_json(
            part_record_path(path),
            {"part": path.name, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)},
            indent=1,
        )
        commit_point("run-part-recorded")
        replace_file(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    commit_point("run-part")


def _part_record(part: Path) -> dict | None:
    """The checksum record of ``part`` (None: there is none); an unreadable one names its file."""
    path = part_record_path(part)
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(
            f"{path}: not valid JSON ({exc}): delete it and {part.name}, and rerun supbench run "
            "to compute the part again"
        ) from None
    if (
        not isinstance(record, dict)
        or not isinstance(record.get("sha256"), str)
        or not isinstance(record.get("bytes"), int)
    ):
        raise ValueError(
            f"{path}: not a checksum record of a results part (no 'sha256' and 'bytes'): delete it "
            f"and {part.name}, and rerun supbench run to compute the part again"
        )
    return record


def record_part_checksum(part: Path) -> None:
    """Write the checksum record of an existing part (a part of a toolkit that wrote none)."""
    data = part.read_bytes()
    atomic_write_json(
        part_record_path(part),
        {"part": part.name, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)},
        indent=1,
    )


def verify_part_checksums(parts: list[Path], adopt: bool = False) -> None:
    """Check every part against its checksum record: an edited part is an error naming it.

    A folder whose parts have no records at all was written before parts carried them: it is read
    as it is (``adopt``: the records are written now, which is what a resumed run does before it adds
    parts of its own). Once a folder has records, a part without one is an error too.
    """
    records = {part: _part_record(part) for part in parts}
    legacy = [p for p, r in records.items() if r is None]
    if legacy and (adopt or len(legacy) == len(parts)):
        if adopt:
            for part in legacy:
                record_part_checksum(part)
        legacy = []
    if legacy:
        raise ValueError(
            f"{legacy[0]}: has no checksum record ({part_record_path(legacy[0]).name}), though the other "
            "parts of its folder have one, so it cannot be verified: rerun supbench run with the same "
            "--out (it records the checksums of such parts), or delete the part and rerun to compute "
            "it again"
        )
    for part, record in records.items():
        if record is None:
            continue
        # The size first: a cut or grown part is found without reading it.
        if part.stat().st_size != record["bytes"] or sha256_file(part) != record["sha256"]:
            raise ValueError(
                f"{part}: changed since supbench run wrote it (its size or SHA-256 differs from "
                f"{part_record_path(part).name}): delete it and rerun supbench run with the same --out "
                "to compute it again"
            )


def result_parts(
    out: str | Path, fingerprint: str | None = None, allow_legacy: bool = False, adopt: bool = False
) -> list[Path]:
    """The result parts of a run folder, each checked to come from this folder's run settings and to
    be unchanged since it was written (:func:`verify_part_checksums`).

    ``fingerprint`` defaults to that of ``out/run_settings.json``. A part of another run (copied
    in) is an error naming it: it is never mixed into the results. ``allow_legacy`` accepts a
    folder whose parts all predate the fingerprint (written by toolkit 0.x before it; for reading
    only: such a folder is never resumed). ``adopt`` (the resuming runner): write the checksum
    records of parts that predate them.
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
        verify_part_checksums(parts)
        return parts
    for part, meta in zip(parts, metas):
        if meta.get(PART_FINGERPRINT) != fingerprint.encode():
            raise ValueError(
                f"{part}: not made with this folder's {RUN_SETTINGS} (its settings fingerprint "
                "differs): delete it and rerun, or use a fresh --out"
            )
    verify_part_checksums(parts, adopt=adopt)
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
    # With no results part yet, the settings file of a run that stopped before its first part (or of
    # a toolkit that wrote it before checking everything) holds nothing to protect: it is replaced.
    no_parts = not any((out / "results").glob("part-*.parquet"))
    if path.exists() and not no_parts:
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc}); delete {out} to start afresh") from exc
        changed = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
        if changed:
            raise ValueError(
                f"{out} holds results of another run ({path} differs in {', '.join(changed)}): "
                "use a fresh --out, or delete that folder"
            )
    elif not path.exists() or path.read_bytes() != dumps_json(settings, indent=2).encode():
        # dumps_json is json.dumps for settings without NaN (every checked option is finite), so the
        # file, and the fingerprint read back from it, are what they were.
        atomic_write_text(path, dumps_json(settings, indent=2))
