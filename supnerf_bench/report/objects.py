"""The report's per-object tables: each object's RE, TE and PSNR at FF and the last iteration, linked
to its mesh and turntable where an export of the same run is given (``supbench report --exports DIR``).

An export folder (``supbench export --format mesh``) names its run by the SHA-256 of the run's
``run.json``; it is paired with the ``--results`` folder whose ``run.json`` has that checksum, so a
mesh is never linked to the row of another run. Links are relative to the report folder (the pages
open from disk). A page shows at most :data:`MAX_ROWS` objects per run, exported ones first; the
CSV ``tables/objects_<run>.csv`` holds them all.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from supnerf_bench.publish import markdown_table
from supnerf_bench.report.collect import ReportError, ResultFolder, file_name_part
from supnerf_bench.report.renders import PLACEHOLDER, read_render
from supnerf_bench.report.tables import iteration_name

MAX_ROWS = 20
LINKED_FILES = (("mesh", "mesh.glb"), ("ply", "mesh.ply"), ("turntable", "turntable.gif"), ("strip", "turntable.png"))


@dataclass
class ObjectRow:
    """One object of one run: ``metrics[k] = (RE deg, TE m, PSNR dB)`` per shown iteration, and links."""

    object_id: str
    metrics: dict[int, tuple[float, float, float]]
    links: dict[str, str] = field(default_factory=dict)  # name -> path relative to the report folder


@dataclass
class PerObjectTable:
    """The per-object table of one result folder."""

    name: str  # file stem of its CSV
    title: str
    iterations: tuple[int, ...]
    rows: list[ObjectRow]
    export: str | None = None  # the export folder linked, as given
    iteration_of_export: int | None = None


@dataclass(frozen=True)
class ExportFolder:
    """A mesh export folder: its path, the run.json checksum it was made from, and its index."""

    path: Path
    run_json_sha256: str
    index: dict


def read_export(path: str | Path) -> ExportFolder:
    """The ``export.json`` of a ``supbench export --format mesh`` folder; a bad one names the file."""
    path = Path(path)
    index_path = path / "export.json"
    if not index_path.is_file():
        raise ReportError(f"--exports {path}: no export.json (not a finished `supbench export --format mesh` folder)")
    try:
        index = json.loads(index_path.read_text())
        if isinstance(index, dict) and index.get("complete") is False:
            raise ReportError(
                f"{index_path}: an unfinished export (stopped while it wrote): rerun the same `supbench export "
                "--format mesh` command to finish it"
            )
        sha = index["inputs"]["run_json_sha256"]
        if index.get("format") != "mesh" or not isinstance(sha, str) or not isinstance(index.get("files"), dict):
            raise KeyError("format")
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
        raise ReportError(f"{index_path}: not the index of a mesh export (format, inputs.run_json_sha256, files)")
    return ExportFolder(path, sha, index)


def _finite(v: float) -> bool:
    return v is not None and math.isfinite(v)


def per_object_tables(
    folders: list[ResultFolder], exports: list[str | Path], report_out: str | Path
) -> tuple[list[PerObjectTable], list[str]]:
    """One table per result folder, and notes (e.g. an exported file that is missing).

    Each export must belong to one of ``folders`` (by ``run.json``'s SHA-256): else a ``ReportError``.
    """
    report_out = Path(report_out)
    # The checksum of the run.json bytes the report read (under the reading rule), not of a second read.
    by_sha = {f.run_json_sha256: f for f in folders if f.run_json_sha256}
    linked: dict[int, ExportFolder] = {}
    for given in exports:
        ex = read_export(given)
        folder = by_sha.get(ex.run_json_sha256)
        if folder is None:
            raise ReportError(
                f"--exports {given}: exported from the run {ex.index.get('run')} (run.json SHA-256 "
                f"{ex.run_json_sha256[:12]}...), which is none of the --results folders (or it changed since)"
            )
        if id(folder) in linked:
            raise ReportError(f"--exports {given}: a second export of {folder.path} (give one per run)")
        linked[id(folder)] = ex
    notes: list[str] = []
    tables = []
    for n, f in enumerate(folders):
        its = f.iterations
        shown = tuple(sorted({its[0], its[-1]})) if its else ()
        res = f.results[f.results.iteration.isin(shown)]
        ex = linked.get(id(f))
        exported = {o["object_id"]: o["folder"] for o in ex.index.get("objects", [])} if ex else {}
        rows = []
        for oid, g in res.groupby("object_id", sort=True):
            metrics = {
                int(r.iteration): (float(r.rot_error_deg), float(r.trans_error_m), float(r.psnr))
                for r in g.itertuples()
            }
            row = ObjectRow(str(oid), metrics)
            if oid in exported:
                for label, name in LINKED_FILES:
                    rel = f"{exported[oid]}/{name}"
                    target = ex.path / rel
                    if rel not in ex.index["files"]:
                        continue
                    if target.is_file():
                        row.links[label] = os.path.relpath(target, report_out)
                    else:
                        notes.append(f"{ex.path}: {rel} is listed in export.json but missing: not linked")
            rows.append(row)
        rows.sort(key=lambda r: (not r.links, r.object_id))  # exported objects first
        tables.append(
            PerObjectTable(
                f"objects_{n}_{file_name_part(f.method)}",
                f"{f.label} [{f.path}]: per object",
                shown,
                rows,
                str(ex.path) if ex else None,
                ex.index["inputs"].get("iteration") if ex else None,
            )
        )
    return tables, notes


def _cell(v: float, decimals: int) -> str:
    return f"{v:.{decimals}f}" if _finite(v) else "-"


def _header(t: PerObjectTable) -> list[str]:
    cols = ["object"]
    for k in t.iterations:
        name = iteration_name(k)
        cols += [f"RE° {name}", f"TE m {name}", f"PSNR {name}"]
    return cols + ["mesh / turntable"]


def _values(t: PerObjectTable, r: ObjectRow) -> list[str]:
    cells = []
    for k in t.iterations:
        m = r.metrics.get(k)
        cells += [_cell(m[0], 1), _cell(m[1], 2), _cell(m[2], 2)] if m else ["-", "-", "-"]
    return cells


def _caption(t: PerObjectTable, hidden: int) -> str:
    text = (
        "RE: rotation error (degrees), TE: translation error (metres), PSNR (dB), at FF and the last recorded "
        "iteration."
    )
    if t.export:
        text += (
            f" Meshes and turntables: the export {t.export} at {iteration_name(t.iteration_of_export or 0)} "
            "(docs/meshes.md); exported objects first."
        )
    if hidden:
        text += f" {hidden} more objects in tables/{t.name}.csv."
    return text


def to_markdown(tables: list[PerObjectTable]) -> str:
    """The tables as Markdown (one ``###`` heading each), at most :data:`MAX_ROWS` rows each."""
    out = []
    for t in tables:
        rows = [
            [f"`{r.object_id}`", *_values(t, r), ", ".join(f"[{k}]({p})" for k, p in r.links.items()) or "-"]
            for r in t.rows[:MAX_ROWS]
        ]
        out += [f"### {t.title}", "", *markdown_table(_header(t), rows)]
        out += ["", _caption(t, max(0, len(t.rows) - MAX_ROWS)), ""]
    return "\n".join(out)


def to_html(tables: list[PerObjectTable]) -> str:
    """The tables as HTML (``<h3>`` each); turntable strips shown inline where linked."""
    import html

    e = html.escape
    out = []
    for t in tables:
        out += [f"<h3>{e(t.title)}</h3>", "<table><thead><tr>"]
        out += [f"<th>{e(h)}</th>" for h in _header(t)] + ["</tr></thead><tbody>"]
        for r in t.rows[:MAX_ROWS]:
            links = " ".join(f'<a href="{e(p)}">{e(k)}</a>' for k, p in r.links.items()) or "-"
            if "strip" in r.links:
                links += f'<br><img src="{e(r.links["strip"])}" alt="turntable of {e(r.object_id)}" height="48">'
            cells = "".join(f"<td>{e(c)}</td>" for c in _values(t, r))
            out.append(f"<tr><td><code>{e(r.object_id)}</code></td>{cells}<td>{links}</td></tr>")
        out += ["</tbody></table>", f'<p class="caption">{e(_caption(t, max(0, len(t.rows) - MAX_ROWS)))}</p>']
    return "\n".join(out)


def to_frame(t: PerObjectTable) -> pd.DataFrame:
    """Every row of ``t`` (full precision) for its CSV."""
    records = []
    for r in t.rows:
        rec: dict[str, object] = {"object_id": r.object_id}
        for k in t.iterations:
            m = r.metrics.get(k, (float("nan"),) * 3)
            name = iteration_name(k)
            rec.update({f"rot_error_deg_{name}": m[0], f"trans_error_m_{name}": m[1], f"psnr_{name}": m[2]})
        rec.update({f"link_{k}": r.links.get(k, "") for k, _ in LINKED_FILES})
        records.append(rec)
    return pd.DataFrame(records)


# --- the per-object page: every object with its crop, renders and metrics -----------------------

# Five stops of matplotlib's viridis, the colour map of the depth renders (bench.runner.save_render).
VIRIDIS_STOPS = ("#440154", "#3b528b", "#21918c", "#5ec962", "#fde725")


def object_order(results: pd.DataFrame) -> list[str]:
    """The objects of a run, worst first: by RE at the last recorded iteration, descending (an object
    without a finite RE there comes first: it failed), ties by id."""
    last = int(results.iteration.max())
    at_last = results[results.iteration == last].set_index("object_id").rot_error_deg.astype(float)
    key = {str(o): float(at_last.get(o, math.nan)) for o in results.object_id.unique()}
    return sorted(key, key=lambda o: (-(key[o] if _finite(key[o]) else math.inf), o))


def start_cell(folder: ResultFolder, unmatched: bool) -> str:
    """The per-object page's start column: the run's ``--init``, marked where the object's detection is missing."""
    if unmatched:
        return '<span style="color:#a40">no detection: random start</span>'
    return str(folder.run.get("init") or "-")


def write_object_page(out: Path, page: str, folder: ResultFolder, objects: pd.DataFrame, title: str) -> str:
    """Write ``out/page`` (HTML) and its images in ``out/<page stem>/``: every evaluated object of
    ``folder``, worst first (:func:`object_order`), with its whole id, distance, mask area, input crop,
    the renders (RGB | depth) at FF and the last iteration where the run kept them, and RE / TE / PSNR
    at every recorded iteration. ``objects``: the run's object table (``object_id``, ``distance``,
    ``mask_area``, ``rgb_png``). Returns ``page``."""
    import html

    e = html.escape
    stem = Path(page).with_suffix("")
    (out / stem).mkdir(parents=True, exist_ok=True)
    its = folder.iterations
    shown = tuple(sorted({its[0], its[-1]}))
    res = folder.results.set_index(["object_id", "iteration"])
    table = objects.set_index("object_id")
    gradient = ",".join(VIRIDIS_STOPS)
    head = ["#", "object", "start", "distance (m)", "mask area (px)", "input crop"]
    unmatched = folder.unmatched
    head += [f"render at {iteration_name(k)}" for k in shown]
    head += [f"{m} {iteration_name(k)}" for k in its for m in ("RE°", "TE m", "PSNR")]
    rows = []
    for rank, oid in enumerate(object_order(folder.results), start=1):
        safe = oid.replace("/", "_")
        rec = table.loc[oid].to_dict() if oid in table.index else {}
        cells = [str(rank), f"<code>{e(oid)}</code>", start_cell(folder, oid in unmatched)]
        area = rec.get("mask_area")
        area_text = f"{int(area)}" if isinstance(area, (int, float)) and math.isfinite(area) else "-"
        cells += [_cell(float(rec.get("distance", math.nan)), 1), area_text]
        if rec.get("rgb_png"):
            (out / stem / f"{safe}_crop.png").write_bytes(rec["rgb_png"])
            cells.append(f'<img src="{e(f"{stem.name}/{safe}_crop.png")}" alt="crop" height="64">')
        else:
            cells.append("-")
        for k in shown:
            # Read under the reading rule and checked whole: the page holds the bytes read, never a
            # copy of what a link points to; a damaged or refused render gets a placeholder.
            data, why = read_render(folder, oid, k)
            name = f"{safe}_it{k:03d}.png"
            if data is not None:
                (out / stem / name).write_bytes(data)
                cells.append(f'<img src="{e(f"{stem.name}/{name}")}" alt="render" height="64">')
            elif why is not None:
                cells.append(f'<span style="color:#a40">{e(PLACEHOLDER)}: {e(why)}</span>')
            else:
                cells.append("-")
        for k in its:
            r = res.loc[(oid, k)] if (oid, k) in res.index else None
            if r is None:
                cells += ["-"] * 3
            else:
                cells += [_cell(float(r.rot_error_deg), 1), _cell(float(r.trans_error_m), 2), _cell(float(r.psnr), 2)]
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    css = (
        "body{font-family:system-ui,sans-serif;margin:1.5em}table{border-collapse:collapse;font-size:80%}"
        "th,td{padding:2px 5px;border-bottom:1px solid #ddd;text-align:right}td:nth-child(2){text-align:left}"
        f".scale{{display:inline-block;width:160px;height:10px;background:linear-gradient(to right,{gradient})}}"
    )
    doc = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title><style>{css}</style></head><body>",
        f"<h1>{e(title)}</h1>",
        f"<p>{len(rows)} objects of <code>{e(str(folder.path))}</code>, worst first (RE at "
        f"{e(iteration_name(its[-1]))}). RE: rotation error (degrees), TE: translation error (metres), PSNR (dB). "
        "Renders: RGB | depth, the depth coloured near <span class='scale'></span> far over each render's 2nd to "
        "98th percentile; a dash where the run kept no render of that object."
        + (
            f" <b>{len(unmatched)} object(s) had no matched detection</b> (start: <span style='color:#a40'>"
            "no detection</span>): they started from their random pose.</p>"
            if unmatched
            else "</p>"
        ),
        "<table><thead><tr>" + "".join(f"<th>{e(h)}</th>" for h in head) + "</tr></thead><tbody>",
        *rows,
        "</tbody></table></body></html>",
    ]
    (out / page).write_text("\n".join(doc))
    return page
