"""``supbench inspect``: counts of an object table and a drawing of one object."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from supnerf_bench.curation.recipe import RULE_ORDER
from supnerf_bench.curation.table import read_manifest, read_object_table
from supnerf_bench.geometry import box_corners, project_points

_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))


class EmptyTableError(ValueError):
    """An object table with no rows: there is no object to draw, and ``run`` refuses it too."""


def removed_by_rule_text(manifest: dict) -> str:
    """``"category 110, truncation 2"``: the rules that removed views, with their counts (``"none"``)."""
    removed = manifest["counts"]["removed_by_rule"]
    # In the order the rules run (the manifest's JSON keys are sorted by name).
    names = [r for r in RULE_ORDER if r in removed] + sorted(set(removed) - set(RULE_ORDER))
    return ", ".join(f"{k} {removed[k]}" for k in names if removed[k]) or "none"


def why_empty(manifest: dict) -> str:
    """Why a curated table has no rows, from its manifest's counts (the rules that removed the views,
    the bad records skipped), so that an empty table never passes without a reason."""
    c = manifest["counts"]
    reasons = []
    removed = sum(c["removed_by_rule"].values())
    if removed:
        reasons.append(f"the rules removed all {removed} object views ({removed_by_rule_text(manifest)})")
    if c.get("skipped_records"):
        reasons.append(
            f"{c['skipped_records']} bad record(s) were skipped with their {c.get('skipped_views', 0)} view(s) "
            "(--on-error skip)"
        )
    if not reasons:
        reasons.append("the split's frames hold no annotated object view")
    return "; ".join(reasons)


def describe_table(folder: str | Path) -> str:
    """One line of counts: views, instances, instances seen twice or more, distances, removals per rule."""
    folder = Path(folder)
    m = read_manifest(folder)
    t = read_object_table(folder, ["instance_id", "distance", "camera"])
    inst = t.column("instance_id").to_pylist()
    counts: dict[str, int] = {}
    for i in inst:
        counts[i] = counts.get(i, 0) + 1
    dist = np.asarray(t.column("distance").to_pylist())
    # An empty table has no distances: a range of 0.0-0.0 m would read as objects at the camera.
    distance = (
        f"distance {dist.min():.1f}-{dist.max():.1f} m (median {np.median(dist):.1f})" if len(dist) else "no rows"
    )
    return (
        f"{folder}: {m['dataset']} split {m['source']['split']}, {t.num_rows} object views of "
        f"{len(counts)} instances ({sum(c >= 2 for c in counts.values())} seen in 2+ views); "
        f"{distance}; removed by rule: {removed_by_rule_text(m)}; {len(m['shards'])} shards"
    )


def inspect_table(
    folder: str | Path, object_id: str | None = None, png: str | Path | None = None, log: Callable[[str], None] = print
) -> Path | None:
    """``supbench inspect``: log the table's counts, then draw one object when ``object_id`` or ``png``
    is given (into ``png``, default ``object.png``); returns the drawing's path.

    Raises :class:`EmptyTableError` after the counts when the table has no rows, with or without a
    drawing asked for: such a table is a dead end for every later command, and the counts logged
    first say which rules emptied it.
    """
    log(describe_table(folder))
    if read_object_table(folder, ["object_id"]).num_rows == 0:
        raise EmptyTableError(f"{folder}: the object table has no rows: {why_empty(read_manifest(folder))}")
    if not (object_id or png):
        return None
    path = draw_object(folder, object_id, png or "object.png")
    log(f"drew {object_id or 'the first object'} -> {path}")
    return path


def draw_object(folder: str | Path, object_id: str | None, png: str | Path) -> Path:
    """Crop, occupancy mask (grey = unknown), projected box and lidar points, side by side."""
    t = read_object_table(folder)
    if t.num_rows == 0:
        raise EmptyTableError(f"{folder}: the object table has no rows: {why_empty(read_manifest(folder))}")
    ids = t.column("object_id").to_pylist()
    if object_id is None:
        k = 0
    elif object_id in ids:
        k = ids.index(object_id)
    else:
        raise KeyError(f"object {object_id!r} is not in {folder}")
    row = t.slice(k, 1).to_pylist()[0]
    rgb = cv2.imdecode(np.frombuffer(row["rgb_png"], np.uint8), cv2.IMREAD_COLOR)
    occ = cv2.imdecode(np.frombuffer(row["occ_png"], np.uint8), cv2.IMREAD_UNCHANGED)
    x0, y0 = row["crop_box"][0], row["crop_box"][1]
    K = np.array(row["K"]).reshape(3, 3)
    uv, _ = project_points(box_corners(row["wlh"], np.array(row["R_o2c"]).reshape(3, 3), row["T_o2c"]), K)
    uv = uv - [x0, y0]
    boxed = rgb.copy()
    for a, b in _EDGES:
        color = (0, 0, 255) if a < 4 and b < 4 else (0, 255, 0)
        cv2.line(boxed, tuple(int(v) for v in uv[a]), tuple(int(v) for v in uv[b]), color, 1)
    pts = np.asarray(row["lidar_uvz"], dtype=np.float32).reshape(-1, 3)
    for u, v, z in pts:
        cv2.circle(boxed, (int(u - x0), int(v - y0)), 1, (255, 255, 0), -1)
    occ_vis = np.stack([np.choose(occ, [0, 255, 128])] * 3, axis=-1).astype(np.uint8)
    out = np.concatenate([rgb, occ_vis, boxed], axis=1)
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(png), out)
    return png
