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
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from supnerf_bench.evaluation.rows import RESULTS_SCHEMA, ResultRow
from supnerf_bench.fileio import (
    atomic_write_json,
    atomic_write_text,
    checked_inside,
    commit_point,
    dumps_json,
    iter_files_inside,
    read_bytes_inside,
    replace_file,
    sha256_file,
    write_temporary,
)


def read_result_parts(parts: list[Path], columns: list[str] | None = None) -> pa.Table:
    """The rows of result ``parts`` (checked by :func:`result_parts`), cast to ``RESULTS_SCHEMA``.

    The one reader of parts. A part of another layout (a folder of another ``format_version`` is
    refused before its parts are read) names its file. ``columns``: only these, in this order.
    """
    tables = []
    for part in parts:
        try:
            table = pq.read_table(part)
        except (OSError, pa.ArrowException) as exc:
            raise ValueError(f"{part}: not a readable Parquet file ({exc})") from None
        try:
            tables.append(table.select(RESULTS_SCHEMA.names).cast(RESULTS_SCHEMA))
        except (KeyError, pa.ArrowException) as exc:
            raise ValueError(f"{part}: not a results part of supbench run ({type(exc).__name__}: {exc})") from None
    table = pa.concat_tables(tables) if tables else RESULTS_SCHEMA.empty_table()
    return table.select(columns) if columns is not None else table


RUN_SETTINGS = "run_settings.json"
# The layout of a run folder: its settings' keys, the parts' columns. A folder of another version is
# refused by name (:func:`read_run_settings`), never read through a compatibility layer.
FORMAT_VERSION = 2
SETTINGS_MAX_BYTES = 64 << 20  # a run's settings are kilobytes; an object index listed in them, megabytes
PART_FINGERPRINT = b"supbench.settings_sha256"
PART_BATCH_SIZE = b"supbench.batch_size"


def settings_fingerprint(settings: dict) -> str:
    """SHA-256 of the canonical JSON of a run's settings: stamped into every result part."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()


def part_record_path(part: Path) -> Path:
    """The checksum record of the results part ``part``: ``_<name>.checksum.json`` beside it."""
    return part.with_name(f"_{part.name}.checksum.json")


def admit_result_files(out: Path, max_bytes: int) -> None:
    """Apply the reading rule to every file of the result folder ``out`` that this module's readers open by
    path: ``run_settings.json``, ``results/part-*.parquet`` and their checksum records, each at most
    ``max_bytes``. A refused one is an :class:`~supnerf_bench.fileio.InputFileError` naming it, before any
    is read (the report and the Claims page word it as theirs)."""
    names = [RUN_SETTINGS] if os.path.lexists(out / RUN_SETTINGS) else []
    for part in iter_files_inside(out, "results", "part-*.parquet", max_bytes=max_bytes):
        names.append(str(part.relative_to(out)))
        if os.path.lexists(part_record_path(part)):
            names.append(str(part_record_path(part).relative_to(out)))
    for name in names:
        checked_inside(out, name, max_bytes=max_bytes)


def write_result_part(path: Path, rows: list[ResultRow | dict], fingerprint: str, batch_size: int) -> None:
    """One results part, stamped with the run's settings and the batch size it was made with, and
    its checksum record; committed as the module docstring says (the rename is the switch).

    ``rows``: :class:`ResultRow` (the evaluator's), or dicts of all its columns (hand-made folders).

    A write failure (a full disk) raises an ``OSError`` naming the file; no part is then in place.
    """
    records = [r.to_dict() if isinstance(r, ResultRow) else dict(r) for r in rows]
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


def verify_part_checksums(parts: list[Path]) -> None:
    """Check every part against its checksum record: a part without one, or an edited one, is an error naming it."""
    for part in parts:
        record = _part_record(part)
        if record is None:
            raise ValueError(
                f"{part}: has no checksum record ({part_record_path(part).name}), so it cannot be verified: "
                "delete the part and rerun supbench run with the same --out to compute it again"
            )
        # The size first: a cut or grown part is found without reading it.
        if part.stat().st_size != record["bytes"] or sha256_file(part) != record["sha256"]:
            raise ValueError(
                f"{part}: changed since supbench run wrote it (its size or SHA-256 differs from "
                f"{part_record_path(part).name}): delete it and rerun supbench run with the same --out "
                "to compute it again"
            )


def read_run_settings(out: str | Path) -> dict:
    """``out/run_settings.json`` of a run folder of this :data:`FORMAT_VERSION`; any other folder is refused
    with the command that makes a current one (runs are not converted: their numbers would be of older code)."""
    out = Path(out)
    path = out / RUN_SETTINGS
    if not path.exists() and not path.is_symlink():
        raise ValueError(f"{out}: no {RUN_SETTINGS}: not a result folder of supbench run")
    try:
        # The reading rule of user-supplied folders: a regular file inside the folder, a bounded read.
        settings = json.loads(read_bytes_inside(out, RUN_SETTINGS, max_bytes=SETTINGS_MAX_BYTES))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc}); delete {out} to start afresh") from None
    if not isinstance(settings, dict):
        raise ValueError(f"{path}: not a run's settings (a JSON object); delete {out} to start afresh")
    version = settings.get("format_version")
    if version != FORMAT_VERSION:
        raise ValueError(
            f"{out}: a run folder of format {version or 1} (this supnerf-bench reads format {FORMAT_VERSION}): "
            f"run it again into a fresh folder, `supbench run --config {out}/run.json --out NEW` "
            "(run.json's 'config' is that run's options), or delete it and rerun with the same --out"
        )
    return settings


def result_parts(out: str | Path, fingerprint: str | None = None) -> list[Path]:
    """The result parts of a run folder, each checked to come from this folder's run settings and to
    be unchanged since it was written (:func:`verify_part_checksums`).

    ``fingerprint`` defaults to that of ``out/run_settings.json`` (:func:`read_run_settings`: a
    folder of another format is refused). A part of another run (copied in) is an error naming it:
    it is never mixed into the results.
    """
    out = Path(out)
    if fingerprint is None:
        fingerprint = settings_fingerprint(read_run_settings(out))
    parts = sorted((out / "results").glob("part-*.parquet"))
    for part in parts:
        checked_inside(out, part.relative_to(out))  # no link out of the folder, a regular file
        try:
            meta = pq.read_schema(part).metadata or {}
        except (OSError, pa.ArrowInvalid) as exc:
            raise ValueError(f"{part}: not a readable Parquet file ({exc}); delete it and rerun") from None
        if meta.get(PART_FINGERPRINT) != fingerprint.encode():
            raise ValueError(
                f"{part}: not made with this folder's {RUN_SETTINGS} (its settings fingerprint "
                "differs): delete it and rerun, or use a fresh --out"
            )
    verify_part_checksums(parts)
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
        old = read_run_settings(out)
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
