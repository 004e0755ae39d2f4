"""Run a builder over its work units into a sharded, resumable Parquet dataset with a manifest.

Each unit (a scene, sequence or segment) becomes one shard. A shard is written to a hidden
temporary name, its statistics (row count, SHA-256, input fingerprint) beside it, and renamed
when complete, so a rerun after a kill skips finished shards and the result equals an
uninterrupted run.

**What the folder holds.** ``data/part-*.parquet`` (the table), ``_stats/`` (one JSON per shard),
``_inputs.json``, ``objects_index.json`` and ``manifest.json``. With ``--limit`` the unit shards
are written to ``_full/`` instead and the sample drawn from them to ``data/`` under the same
names (see :func:`_commit_limit`); the unit shards are removed once the table is committed.

**The switch.** ``manifest.json`` is written last, atomically: it is the one pointer that makes
the folder a finished table, and readers (:mod:`supnerf_bench.curation.table`) read only the
shards it lists, verified. Everything before it is resumable work; every step between two
files is a :func:`~supnerf_bench.fileio.commit_point`, at which the tests kill the process.

**Inputs.** ``_inputs.json`` records what decides the table (dataset, dataroot identity,
version, split, masks checksum, recipe, box choice, limit and seed, toolkit version) before the
first shard; every shard's statistics carry its fingerprint. A finished table of other inputs
is refused, naming what changed, unless ``overwrite``; an unfinished one (a killed or refused
run: no manifest) holds only the toolkit's own resumable work and is replaced, so that a
corrected rerun is never blocked by the run that found the bad record.

**Ownership.** A folder is a toolkit table only when its ``manifest.json``, ``_inputs.json`` or
shard statistics are the toolkit's (:func:`_table_state`); other content under the toolkit's
names is refused, ``--overwrite`` or not. Only files the toolkit wrote are ever deleted: those
the manifest or a shard's statistics list with their SHA-256 (and unchanged since), the
statistics and metadata files themselves, and the toolkit's hidden temporaries
(:func:`_owned_files`); anything else is left where it is and named in the log.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from supnerf_bench import __version__
from supnerf_bench.curation.object_index import INDEX_FILE, write_object_index
from supnerf_bench.curation.recipe import RULE_ORDER, Recipe
from supnerf_bench.curation.schema import rows_to_table
from supnerf_bench.curation.views import CurationError
from supnerf_bench.fileio import (
    OutputError,
    atomic_write_text,
    check_out_folder,
    commit_point,
    output_lock,
    remove_owned_files,
    replace_file,
    sha256_file,
    write_failure,
    write_temporary,
)
from supnerf_bench.parallel import map_in_order

SHARD_DIR = "data"
FULL_DIR = "_full"
STATS_DIR = "_stats"
INPUTS = "_inputs.json"
MANIFEST = "manifest.json"
SAMPLE_STATS = ".sample.json"  # suffix of a --limit sample's statistics: _stats/<shard>.sample.json

# Names the toolkit gives its files: shards, their hidden temporaries, the atomic writers' temporaries.
_SHARD_RE = re.compile(r"part-\d{5}-[A-Za-z0-9._-]+\.parquet")
_SHARD_TMP_RE = re.compile(r"\." + _SHARD_RE.pattern + r"\.tmp")
_STATS_TMP_RE = re.compile(r"\." + _SHARD_RE.pattern + r"(\.sample)?\.json\.tmp")
_TOP_FILES = (MANIFEST, INPUTS, INDEX_FILE)


@dataclass
class CurationJob:
    """Everything a worker needs to curate one unit (picklable)."""

    dataset: str
    unit: str
    shard: str
    process: Callable[[str], dict]


def shard_name(index: int, unit: str) -> str:
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", unit)
    return f"part-{index:05d}-{safe}.parquet"


def _write_parquet(table: pa.Table, tmp: Path, final: Path) -> None:
    """``pq.write_table`` into ``tmp``; a failure (a full disk) names ``final`` and removes ``tmp``."""
    try:
        pq.write_table(table, tmp, compression="zstd")
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise write_failure(final, exc) from None


def _run_job(args: tuple[Callable[[str], dict], str, str, str, str, str]) -> dict:
    """Curate one unit into ``<shard_dir>/<shard>``: shard to a temporary, statistics, rename."""
    process, unit, out_dir, shard, fingerprint, shard_dir = args
    out = Path(out_dir)
    result = process(unit)
    rows = sorted(result["rows"], key=lambda r: r["object_id"])
    table = rows_to_table(rows)
    final = out / shard_dir / shard
    tmp = out / shard_dir / f".{shard}.tmp"
    _write_parquet(table, tmp, final)
    commit_point("curate.shard_tmp")
    stats = {
        "unit": unit,
        "rows": len(rows),
        "views": result["views"],
        "removed": result["removed"],
        "skipped": result["skipped"],
        "skipped_views": result.get("skipped_views", 0),
        "nonfinite_lidar_points": result.get("nonfinite_lidar_points", 0),
        "object_ids": [r["object_id"] for r in rows],
        "file": f"{shard_dir}/{shard}",
        "inputs_sha256": fingerprint,
    }
    return _publish(tmp, final, out / STATS_DIR / f"{shard}.json", stats, "curate.shard_stats", "curate.shard_done")


def _publish(tmp: Path, final: Path, stats_path: Path, stats: dict, recorded: str, done: str) -> dict:
    """Record ``stats`` with the checksum and size of ``tmp``, then rename ``tmp`` to ``final``.

    The file's final name appears last: its presence means it is complete and recorded.
    ``recorded`` and ``done`` name the two commit points. Returns the statistics written.
    """
    stats = {**stats, "sha256": sha256_file(tmp), "bytes": tmp.stat().st_size}
    atomic_write_text(stats_path, json.dumps(stats, sort_keys=True))
    commit_point(recorded)
    replace_file(tmp, final)
    commit_point(done)
    return stats


def inputs_fingerprint(inputs: dict) -> str:
    """SHA-256 of the canonical JSON of ``inputs``."""
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()


def _describe_change(old: dict, new: dict) -> str:
    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))

    def short(v: object) -> str:
        text = json.dumps(v, sort_keys=True)
        return text if len(text) <= 60 else text[:57] + "..."

    return "; ".join(f"{k} was {short(old.get(k))}, now {short(new.get(k))}" for k in keys)


# --- what the folder holds --------------------------------------------------------------------


def _read_json(path: Path) -> object:
    """The parsed JSON of ``path``; None when it is missing, unreadable or not JSON."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _is_inputs(obj: object) -> bool:
    """Whether ``obj`` is an ``_inputs.json`` that this toolkit wrote (the keys :func:`run_units` adds)."""
    return isinstance(obj, dict) and {"dataset", "recipe", "limit", "seed", "toolkit_version"} <= set(obj)


def _is_manifest(obj: object) -> bool:
    """Whether ``obj`` is a ``manifest.json`` that this toolkit wrote."""
    return (
        isinstance(obj, dict)
        and isinstance(obj.get("shards"), list)
        and isinstance(obj.get("counts"), dict)
        and isinstance(obj.get("inputs_sha256"), str)
        and "dataset" in obj
        and "toolkit_version" in obj
    )


def _is_stats(obj: object) -> bool:
    """Whether ``obj`` is a shard's (or a sample's) statistics file that this toolkit wrote."""
    return (
        isinstance(obj, dict)
        and isinstance(obj.get("sha256"), str)
        and isinstance(obj.get("inputs_sha256"), str)
        and "unit" in obj
        and "rows" in obj
        and "bytes" in obj
    )


@dataclass
class _TableState:
    """What an ``--out`` folder holds: its toolkit manifest, inputs and statistics, and foreign files."""

    manifest: dict | None
    inputs: dict | None
    stats: dict[str, dict]  # _stats/<name> -> parsed statistics
    foreign: list[str]  # files under the toolkit's names that the toolkit did not write

    @property
    def is_table(self) -> bool:
        return self.manifest is not None or self.inputs is not None or bool(self.stats)


def _table_state(out: Path) -> _TableState:
    """Read what ``out`` holds under the toolkit's names (see the module docstring)."""
    manifest = _read_json(out / MANIFEST)
    inputs = _read_json(out / INPUTS)
    manifest = manifest if _is_manifest(manifest) else None
    inputs = inputs if _is_inputs(inputs) else None
    stats: dict[str, dict] = {}
    foreign: list[str] = []
    stats_dir = out / STATS_DIR
    if stats_dir.is_dir():
        for p in sorted(stats_dir.iterdir()):
            name = f"{STATS_DIR}/{p.name}"
            obj = _read_json(p) if p.is_file() and not p.is_symlink() and p.suffix == ".json" else None
            if _is_stats(obj):
                stats[name] = obj  # type: ignore[assignment]
            elif not (p.is_file() and _STATS_TMP_RE.fullmatch(p.name)):
                foreign.append(name)
    table = manifest is not None or inputs is not None or bool(stats)
    # In a toolkit table the top-level names are the toolkit's (a damaged manifest included: it is
    # rewritten); elsewhere a file of that name is someone else's.
    if not table:
        foreign += [name for name in _TOP_FILES if (out / name).exists()]
    recorded = _recorded_files(manifest, stats)
    for sub in (SHARD_DIR, FULL_DIR):
        folder = out / sub
        if not folder.is_dir():
            continue
        for p in sorted(folder.iterdir()):
            name = f"{sub}/{p.name}"
            if p.is_symlink() or not p.is_file():
                foreign.append(name)
            elif name not in recorded and not (table and _SHARD_TMP_RE.fullmatch(p.name)):
                foreign.append(name)
    return _TableState(manifest, inputs, stats, foreign)


def _recorded_files(manifest: dict | None, stats: dict[str, dict]) -> dict[str, str]:
    """``{relative name: sha256}`` of the shard files the manifest and the statistics list."""
    files: dict[str, str] = {}
    for name, st in stats.items():
        # Statistics written before they named their file describe data/<shard>.
        rel = st.get("file", f"{SHARD_DIR}/{Path(name).name.removesuffix('.json')}")
        if isinstance(rel, str):
            files[rel] = st["sha256"]
    for shard in (manifest or {}).get("shards", []):
        if isinstance(shard, dict) and isinstance(shard.get("file"), str) and isinstance(shard.get("sha256"), str):
            files[shard["file"]] = shard["sha256"]
    return files


def _owned_files(out: Path, state: _TableState) -> dict[str, str]:
    """``{relative name: sha256}`` of every file of ``out`` that the toolkit wrote, in removal order.

    Shard files come first (with the checksum their manifest or statistics recorded), then the
    statistics, temporaries and the index; ``_inputs.json`` and ``manifest.json`` are not listed
    (the caller removes the manifest first and replaces the inputs last). Files the toolkit wrote
    but did not checksum (statistics, temporaries) are listed with their present checksum, after
    their content or name was checked to be the toolkit's.
    """
    owned: dict[str, str] = {}
    for rel, digest in _recorded_files(state.manifest, state.stats).items():
        if (out / rel).is_file():
            owned[rel] = digest
    for sub in (SHARD_DIR, FULL_DIR):
        folder = out / sub
        if folder.is_dir():
            for p in sorted(folder.iterdir()):
                if p.is_file() and not p.is_symlink() and _SHARD_TMP_RE.fullmatch(p.name):
                    owned[f"{sub}/{p.name}"] = sha256_file(p)
    for rel in state.stats:
        owned[rel] = sha256_file(out / rel)
    stats_dir = out / STATS_DIR
    if stats_dir.is_dir():
        for p in sorted(stats_dir.iterdir()):
            if p.is_file() and not p.is_symlink() and _STATS_TMP_RE.fullmatch(p.name):
                owned[f"{STATS_DIR}/{p.name}"] = sha256_file(p)
    index = out / INDEX_FILE
    if index.is_file() and not index.is_symlink():
        owned[INDEX_FILE] = sha256_file(index)
    for name in _TOP_FILES:
        tmp = out / f".{name}.tmp"
        if tmp.is_file() and not tmp.is_symlink():
            owned[tmp.name] = sha256_file(tmp)
    return owned


def _clear_table(out: Path, state: _TableState, log: Callable[[str], None]) -> None:
    """Remove the toolkit's files of the table in ``out``: the manifest first, inputs kept.

    The manifest goes first so that a kill midway leaves an unfinished table (never a manifest
    naming removed shards); shards go before the statistics that record them, so every file
    left by a kill is still recognisably the toolkit's.
    """
    if state.manifest is not None:
        manifest = out / MANIFEST
        remove_owned_files(out, {MANIFEST: sha256_file(manifest)})
        commit_point("curate.clear_manifest")
    left = []
    for name, digest in _owned_files(out, state).items():
        left += remove_owned_files(out, {name: digest})
        commit_point("curate.clear_file")
    for sub in (SHARD_DIR, FULL_DIR, STATS_DIR):
        with contextlib.suppress(OSError):
            (out / sub).rmdir()  # only when empty: a folder holding anything else stays
    kept = sorted(set(left) | set(state.foreign))
    if kept:
        log(
            f"note: {out}: left {len(kept)} file(s) that the toolkit did not write or that changed since it wrote "
            f"them: {', '.join(kept[:5])}{', ...' if len(kept) > 5 else ''}"
        )


def _refuse_foreign(out: Path, state: _TableState, overwrite: bool) -> None:
    """Refuse a folder that holds no toolkit table but has files under the toolkit's names."""
    if state.is_table or not state.foreign:
        return
    names = ", ".join(state.foreign[:3]) + (", ..." if len(state.foreign) > 3 else "")
    hint = "--overwrite replaces only a table the toolkit wrote and " if overwrite else ""
    raise OutputError(
        f"{out} [--out]: holds files that no supnerf-bench table wrote ({names}): "
        f"{hint}nothing there is removed; choose another --out"
    )


def check_out(out: Path, overwrite: bool = False) -> None:
    """Refuse an ``--out`` that is a file, or a folder with others' files under the toolkit's names.

    Called before anything is read or written (the lock file included): such a folder gets
    nothing written. What depends on the inputs is checked later, by :func:`prepare_output`.
    """
    check_out_folder(out)
    if out.is_dir():
        _refuse_foreign(out, _table_state(out), overwrite)


def prepare_output(out: Path, inputs: dict, overwrite: bool = False, log: Callable[[str], None] = print) -> None:
    """Make ``out`` ready for a table of ``inputs``: new, resumable (same inputs) or rebuilt.

    Raises :class:`CurationError` when ``out`` holds a finished table of other inputs (unless
    ``overwrite``, which removes the toolkit's files there first), and
    :class:`~supnerf_bench.fileio.OutputError` when it holds files under the toolkit's names
    that the toolkit did not write (``--overwrite`` or not: it replaces only a toolkit table).
    """
    state = _table_state(out)
    fingerprint = inputs_fingerprint(inputs)
    if not state.is_table:
        _refuse_foreign(out, state, overwrite)
    else:
        if state.manifest is not None:
            same = state.manifest["inputs_sha256"] == fingerprint
        else:
            same = state.inputs == inputs
        if not same:
            why = (
                _describe_change(state.inputs, inputs)
                if state.inputs is not None
                else f"it has no readable {INPUTS}, so its inputs are unknown"
            )
            if state.manifest is not None and not overwrite:
                raise CurationError(
                    str(out),
                    "--out",
                    f"holds a table made from other inputs ({why}): "
                    "pass --overwrite to rebuild it, or choose another --out",
                )
            if state.manifest is None:
                # A killed or refused run's resumable work, not a table anyone can read: replaced.
                log(f"note: {out} holds an unfinished table of other inputs ({why}): starting afresh")
            _clear_table(out, state, log)
        elif state.foreign:
            log(
                f"note: {out}: {len(state.foreign)} file(s) there that the toolkit did not write are left alone: "
                f"{', '.join(state.foreign[:5])}{', ...' if len(state.foreign) > 5 else ''}"
            )
    try:
        # _inputs.json first: whatever a kill leaves after it is recognisably the toolkit's.
        atomic_write_text(out / INPUTS, json.dumps(inputs, indent=2, sort_keys=True))
        commit_point("curate.inputs")
        (out / SHARD_DIR).mkdir(parents=True, exist_ok=True)
        (out / STATS_DIR).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CurationError(str(out), "--out", f"cannot write there ({exc.strerror or exc})") from None


def _finished(out: Path, shard: str, fingerprint: str, shard_dir: str = SHARD_DIR) -> bool:
    """Whether ``shard`` was completed from the same inputs and is unchanged since."""
    stats_path, path = out / STATS_DIR / f"{shard}.json", out / shard_dir / shard
    if not (path.is_file() and stats_path.is_file()):
        return False
    try:
        stats = json.loads(stats_path.read_text())
    except json.JSONDecodeError:
        return False
    return (
        stats.get("inputs_sha256") == fingerprint
        and stats.get("bytes") == path.stat().st_size
        and stats.get("sha256") == sha256_file(path)
    )


def _finished_table(out: Path, fingerprint: str) -> dict | None:
    """The manifest of ``out`` if it is a finished table of these inputs whose listed files all verify."""
    manifest = _read_json(out / MANIFEST)
    if not _is_manifest(manifest) or manifest["inputs_sha256"] != fingerprint:  # type: ignore[index]
        return None
    for shard in manifest["shards"]:  # type: ignore[index]
        path = out / str(shard.get("file"))
        if not (
            path.is_file() and path.stat().st_size == shard.get("bytes") and sha256_file(path) == shard.get("sha256")
        ):
            return None
    return manifest  # type: ignore[return-value]


def _remove_stale(out: Path, shards: list[str], shard_dir: str) -> None:
    """Remove the toolkit's leftovers of a killed run from the shard folders: temporaries, and shards
    that no unit of these inputs names. Files the toolkit did not write stay (:func:`prepare_output`
    has named them)."""
    state = _table_state(out)
    wanted = {f"{shard_dir}/{s}" for s in shards}
    owned = _owned_files(out, state)
    stale = {n: d for n, d in owned.items() if n.split("/")[0] in (SHARD_DIR, FULL_DIR) and n not in wanted}
    remove_owned_files(out, stale)


def run_units(
    dataset: str,
    units: list[str],
    process: Callable[[str], dict],
    out_dir: str | Path,
    recipe: Recipe,
    source: dict,
    inputs: dict | None = None,
    workers: int = 1,
    engine: str = "local",
    limit: int | None = None,
    seed: int = 0,
    progress: bool = True,
    overwrite: bool = False,
    extra: dict | None = None,
    log: Callable[[str], None] = print,
) -> dict:
    """Curate ``units`` with ``process`` (a picklable callable unit -> result) into ``out_dir``.

    ``inputs`` is everything that decides the table (see :func:`prepare_output`); by default
    the dataset, source, recipe, limit, seed and toolkit version. ``extra`` is merged into the
    manifest (facts about the inputs that do not change the rows, e.g. the masks' coverage).
    The whole write phase holds the folder's lock (one writer per ``--out``). Returns the
    manifest (also written to ``out_dir/manifest.json``).
    """
    out = Path(out_dir)
    check_out(out, overwrite)
    with output_lock(out, "curate"):
        return _run_units_locked(
            dataset,
            units,
            process,
            out,
            recipe,
            source,
            inputs,
            workers,
            engine,
            limit,
            seed,
            progress,
            overwrite,
            extra or {},
            log,
        )


def _run_units_locked(
    dataset: str,
    units: list[str],
    process: Callable[[str], dict],
    out: Path,
    recipe: Recipe,
    source: dict,
    inputs: dict | None,
    workers: int,
    engine: str,
    limit: int | None,
    seed: int,
    progress: bool,
    overwrite: bool,
    extra: dict,
    log: Callable[[str], None],
) -> dict:
    t0 = time.perf_counter()
    if inputs is None:
        inputs = {"dataset": dataset, "source": source, "recipe": recipe.to_dict()}
    inputs = {**inputs, "limit": limit, "seed": seed, "toolkit_version": __version__}
    fingerprint = inputs_fingerprint(inputs)
    prepare_output(out, inputs, overwrite, log)
    shards = [shard_name(i, u) for i, u in enumerate(units)]
    # With --limit the unit shards are work files: the table is the sample drawn from them.
    shard_dir = FULL_DIR if limit is not None else SHARD_DIR
    if limit is not None:
        done = _finished_table(out, fingerprint)
        if done is not None:
            # Finished before (its unit shards already removed): nothing to redo but a kill's leftovers.
            return _finish(out, done, source, extra, t0, len(units))
        (out / FULL_DIR).mkdir(exist_ok=True)
    _remove_stale(out, shards, shard_dir)
    todo = [
        (process, u, str(out), s, fingerprint, shard_dir)
        for u, s in zip(units, shards)
        if not _finished(out, s, fingerprint, shard_dir)
    ]
    resumed = len(units) - len(todo)
    _run_todo(todo, engine, workers, dataset, progress)
    stats = [json.loads((out / STATS_DIR / f"{s}.json").read_text()) for s in shards]
    listed = (
        _commit_limit(out, shards, stats, limit, seed, fingerprint)
        if limit is not None
        else [{**st, "removed_by_limit": 0} for st in stats]
    )
    manifest = _manifest(dataset, source, recipe, limit, seed, fingerprint, shards, stats, listed, extra)
    return _finish(out, manifest, source, extra, t0, resumed)


def _run_todo(todo: list[tuple], engine: str, workers: int, dataset: str, progress: bool) -> None:
    """Run the unit jobs ``todo`` (:func:`_run_job`'s arguments) on Ray or on local processes."""
    if engine == "ray":
        from supnerf_bench.ray_engine import run_on_ray

        list(run_on_ray(_run_job, todo, num_cpus=workers))
    else:
        for _ in map_in_order(_run_job, todo, workers=workers, desc=f"curate {dataset}", progress=progress):
            pass


def _manifest(
    dataset: str,
    source: dict,
    recipe: Recipe,
    limit: int | None,
    seed: int,
    fingerprint: str,
    shards: list[str],
    stats: list[dict],
    listed: list[dict],
    extra: dict,
) -> dict:
    """The table's manifest from the units' shard stats (``stats``) and the shards as listed (``listed``:
    their rows after ``--limit``)."""
    removed = {rule: sum(s["removed"].get(rule, 0) for s in stats) for rule in RULE_ORDER}
    shard_info = [
        {
            "file": f"{SHARD_DIR}/{s}",
            "unit": st["unit"],
            "rows": st["rows"],
            "sha256": st["sha256"],
            "bytes": st["bytes"],
        }
        for s, st in zip(shards, listed)
    ]
    skipped = [x for s in stats for x in s["skipped"]]
    return {
        "dataset": dataset,
        "toolkit_version": __version__,
        "source": source,
        "recipe": recipe.to_dict(),
        "limit": limit,
        "seed": seed,
        "inputs_sha256": fingerprint,
        "counts": {
            "views": sum(s["views"] for s in stats),
            "rows": sum(s["rows"] for s in listed),
            "removed_by_rule": removed,
            "skipped_records": len(skipped),
            "skipped_views": sum(s.get("skipped_views", 0) for s in stats),
            "removed_by_limit": sum(s["removed_by_limit"] for s in listed),
            "nonfinite_lidar_points": sum(s.get("nonfinite_lidar_points", 0) for s in stats),
        },
        "skipped": skipped,
        "shards": shard_info,
        **extra,
    }


def _finish(out: Path, manifest: dict, source: dict, extra: dict, t0: float, resumed: int) -> dict:
    """Write the index, then the manifest (the switch), then remove a ``--limit`` run's unit shards."""
    manifest = {**manifest, "source": source, **extra}
    # The index goes before the manifest: a kill between them leaves an unfinished table, whose
    # rerun writes both, never a finished table beside another table's index.
    index = write_object_index(out, _index_rows(out, manifest))
    commit_point("curate.index")
    atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True))
    commit_point("curate.manifest")
    full = out / FULL_DIR
    if full.is_dir():
        state = _table_state(out)
        owned = _owned_files(out, state)
        for name, digest in owned.items():
            if name.startswith(f"{FULL_DIR}/"):
                remove_owned_files(out, {name: digest})
                commit_point("curate.full_removed")
        with contextlib.suppress(OSError):
            full.rmdir()
    manifest["_seconds"] = time.perf_counter() - t0
    manifest["_resumed_shards"] = resumed
    manifest["_index"] = str(index)
    return manifest


def _index_rows(out: Path, manifest: dict) -> list[dict]:
    """The index columns of the shards ``manifest`` lists (read before the manifest is written)."""
    # Shard by shard with ParquetFile: pyarrow.dataset (and pq.read_table, built on it) imports pandas,
    # 0.25 s of every curate call.
    import pyarrow.parquet as pq

    columns = ["dataset", "object_id", "ann_token", "camera"]
    rows: list[dict] = []
    for s in manifest["shards"]:
        with pq.ParquetFile(out / s["file"]) as shard:
            rows += shard.read(columns=columns).to_pylist()
    return rows


def _commit_limit(
    out: Path, shards: list[str], stats: list[dict], limit: int, seed: int, fingerprint: str
) -> list[dict]:
    """Write the ``limit`` objects drawn with ``seed`` from all kept rows (the paper's 5000-object sample).

    The unit shards in ``_full/`` are never changed: each unit's sample goes to a new file,
    ``data/<shard>`` (its statistics first, ``_stats/<shard>.sample.json``, then the rename), so
    that a kill at any point leaves the unit shards whole and a rerun draws the same sample from
    them. A unit's sample that keeps every row is a byte copy of its shard. Returns the sample
    statistics, one per shard.
    """
    all_ids = sorted(i for s in stats for i in s["object_ids"])
    if limit >= len(all_ids):
        keep = set(all_ids)
    else:
        keep = set(np.random.default_rng(seed).choice(all_ids, size=limit, replace=False).tolist())
    listed = []
    for shard, st in zip(shards, stats):
        src = out / FULL_DIR / shard
        final = out / SHARD_DIR / shard
        tmp = out / SHARD_DIR / f".{shard}.tmp"
        table = pq.read_table(src)
        mask = [i in keep for i in table.column("object_id").to_pylist()]
        kept = table.filter(pa.array(mask, type=pa.bool_()))
        if kept.num_rows == table.num_rows:
            write_temporary(final, src.read_bytes())
        else:
            _write_parquet(kept, tmp, final)
        commit_point("curate.limit_tmp")
        sample = {
            "unit": st["unit"],
            "rows": kept.num_rows,
            "removed_by_limit": table.num_rows - kept.num_rows,
            "file": f"{SHARD_DIR}/{shard}",
            "inputs_sha256": fingerprint,
        }
        listed.append(
            _publish(
                tmp,
                final,
                out / STATS_DIR / f"{shard}{SAMPLE_STATS}",
                sample,
                "curate.limit_stats",
                "curate.limit_file",
            )
        )
    return listed
