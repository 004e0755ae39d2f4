"""Reading an object table folder: only the shards its manifest lists, each verified.

A folder may hold stray files (an interrupted run's temporaries, a part copied in by
hand, a shard edited since): none of them may reach a reader. The manifest lists every
shard with its row count, size and SHA-256; a shard that is missing or differs is an
error naming the file.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

from supnerf_bench.curation.schema import OBJECT_SCHEMA
from supnerf_bench.fileio import read_json, sha256_file

MANIFEST = "manifest.json"

# (resolved path, size, mtime_ns) -> sha256: a file read twice in one process is hashed once.
_VERIFIED: dict[tuple[str, int, int], str] = {}


class TableError(ValueError):
    """An object table folder that is incomplete or does not match its manifest."""


def read_manifest(folder: str | Path) -> dict:
    """The manifest of an object table folder (``FileNotFoundError`` if it has none)."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"{folder} is not an object table (no {MANIFEST})")
    manifest = read_json(path, TableError)
    if not isinstance(manifest, dict) or not isinstance(manifest.get("shards"), list):
        raise TableError(f"{path}: no 'shards' list: not an object table manifest")
    return manifest


def file_sha256_cached(path: Path) -> str:
    """SHA-256 of ``path``, remembered for as long as its size and modification time stay the same."""
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _VERIFIED:
        _VERIFIED[key] = sha256_file(path)
    return _VERIFIED[key]


def verified_shard_paths(folder: str | Path, manifest: dict | None = None) -> list[Path]:
    """The shard files the manifest of ``folder`` lists, each checked for size and SHA-256."""
    folder = Path(folder)
    manifest = manifest if manifest is not None else read_manifest(folder)
    paths = []
    for i, shard in enumerate(manifest["shards"]):
        rel = shard.get("file") if isinstance(shard, dict) else None
        if not isinstance(rel, str) or Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise TableError(f"{folder / MANIFEST}: shard {i} has no valid relative 'file' ({rel!r})")
        path = folder / rel
        if not path.is_file():
            raise TableError(f"{path}: listed in {folder / MANIFEST} but missing")
        size = shard.get("bytes")
        if size is not None and path.stat().st_size != size:
            raise TableError(
                f"{path}: {path.stat().st_size} bytes, the manifest says {size}: the shard changed "
                "since it was written; curate again"
            )
        if file_sha256_cached(path) != shard.get("sha256"):
            raise TableError(
                f"{path}: SHA-256 differs from {folder / MANIFEST}: the shard changed since it was "
                "written; curate again"
            )
        paths.append(path)
    return paths


def read_object_table(folder: str | Path, columns: list[str] | None = None) -> pa.Table:
    """The object table of ``folder`` as a pyarrow Table cast to :data:`OBJECT_SCHEMA`.

    Only the shards listed in ``manifest.json`` are read, after checking their checksums.
    """
    paths = verified_shard_paths(folder)
    if not paths:
        return OBJECT_SCHEMA.empty_table().select(columns) if columns else OBJECT_SCHEMA.empty_table()
    # Imported here: pyarrow.dataset loads pandas (0.7 s), which no command needs before it reads a table.
    import pyarrow.dataset as pads

    data = pads.dataset([str(p) for p in paths], format="parquet", schema=OBJECT_SCHEMA)
    return data.to_table(columns=columns)
