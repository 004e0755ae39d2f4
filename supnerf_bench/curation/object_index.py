"""Object lists in the authors' index format: ``{"all_valid_samples": [[a, b], ...]}``.

The release ships the paper's object sets as such files (``data/NuScenes/nusc.<version>.<split>.
vehicle.car.json``: pairs of sample_annotation token and camera channel; ``data/KITTI/kitti.val.
Car.json``: pairs of frame id and the object's line number in its ``label_2`` file). ``supbench
curate`` writes the same format beside its table (``objects_index.json``) so that the authors'
scripts can run on our selection, and ``supbench run --objects FILE`` restricts a table to one.

Waymo: the release's Waymo lists number frames of the authors' own conversion of Waymo to the
KITTI layout, which the v2 Parquet files do not carry; for Waymo the pairs are the toolkit's
``(image key segment/timestamp/camera, laser object id)``, readable by ``--objects`` only.
"""

from __future__ import annotations

import json
from pathlib import Path

INDEX_FILE = "objects_index.json"
INDEX_KEY = "all_valid_samples"


class ObjectIndexError(ValueError):
    """An index file that cannot be read; the message names the file and the entry."""


def index_pair(row: dict) -> tuple[str, str]:
    """The authors' key of an object-table row (see the module docstring)."""
    dataset = row["dataset"]
    if dataset == "nuscenes":
        return str(row["ann_token"]), str(row["camera"])
    if dataset == "kitti":
        frame, _, line = str(row["object_id"]).rpartition("_")
        return frame, line
    image, _, oid = str(row["object_id"]).rpartition("/")
    return image, oid


def write_object_index(folder: str | Path, rows: list[dict]) -> Path:
    """``folder/objects_index.json`` listing ``rows`` (sorted, so reruns write the same bytes)."""
    from supnerf_bench.fileio import atomic_write_text

    pairs = sorted({index_pair(r) for r in rows})
    return atomic_write_text(Path(folder) / INDEX_FILE, json.dumps({INDEX_KEY: [list(p) for p in pairs]}, indent=1))


def read_object_index(path: str | Path) -> list[tuple[str, str]]:
    """The ``(a, b)`` pairs of an index file, checked entry by entry."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ObjectIndexError(f"--objects {path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ObjectIndexError(f"{path}: not valid JSON ({exc})") from None
    entries = data.get(INDEX_KEY) if isinstance(data, dict) else None
    if not isinstance(entries, list):
        raise ObjectIndexError(f"{path}: no {INDEX_KEY!r} list: not an object index of the authors' format")
    pairs = []
    for i, e in enumerate(entries):
        if not (isinstance(e, list) and len(e) == 2 and all(isinstance(x, (str, int)) for x in e)):
            raise ObjectIndexError(f"{path} [{INDEX_KEY}[{i}]]: expected a pair [id, camera or index], got {e!r}")
        pairs.append((str(e[0]), str(e[1])))
    return pairs


def select_rows(rows: list[dict], pairs: list[tuple[str, str]]) -> tuple[list[int], list[tuple[str, str]]]:
    """Indices of the ``rows`` an index lists (in table order), and the index's pairs no row matches."""
    wanted = set(pairs)
    keep = [i for i, r in enumerate(rows) if index_pair(r) in wanted]
    found = {index_pair(rows[i]) for i in keep}
    return keep, [p for p in pairs if p not in found]
