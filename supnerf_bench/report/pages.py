"""The report's two entry pages: ``README.md`` (renders on a code host) and ``index.html`` (static:
no script, no server, relative links only, opens from disk). Both show the same things: tables,
figures, comparability warnings, the data manifests, run settings and versions."""

from __future__ import annotations

import html
from pathlib import Path
from typing import TYPE_CHECKING

import supnerf_bench.report.objects as objects
from supnerf_bench.publish import html_table, inline_markdown, markdown_table
from supnerf_bench.report.collect import ResultFolder, manifest_digest
from supnerf_bench.report.tables import Table, to_html, to_markdown

if TYPE_CHECKING:  # the pages are written from a Report; publishing imports this module, not the reverse
    from supnerf_bench.report.model import Report

INTRO = (
    "Written by `supbench report` from `supbench run` result folders. Tables are also in `tables/` "
    "(Markdown, LaTeX booktabs, CSV; `metrics_long.csv` holds every recorded iteration at full precision), "
    "figures in `plots/` (PNG and SVG)."
)
# The page column is 1200 px wide (less on a narrower window). A table must fit in it, not run out of
# the page behind a scrollbar: metric cells keep one line (a value is never split), but headers wrap
# between words (the spread table's ten headers on one line each are wider than the column) and the
# row labels wrap anywhere (a label that names its folder's path is one long word).
CSS = """body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1200px;color:#222}
table{border-collapse:collapse;margin:.5em 0 1em}th,td{padding:2px 8px;border-bottom:1px solid #ddd;
text-align:center;white-space:nowrap}td:first-child,th:first-child{text-align:left}
th{white-space:normal}td:first-child{white-space:normal;overflow-wrap:anywhere}
tbody.paper td{color:#555;font-style:italic}p.caption{font-size:90%;color:#444}
img{max-width:100%;border:1px solid #eee}.warn{color:#a40}code{font-size:90%}"""


def display_path(path: object) -> str:
    """A path as the report shows it: relative to the working directory when inside it (so that a
    committed report names no machine's home), else as given."""
    p = Path(str(path))
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve())) if p.is_absolute() else str(p)
    except ValueError:
        return str(p)


def _settings_rows(folders: list[ResultFolder]) -> list[list[str]]:
    head = [
        "results",
        "row",
        "method",
        "checkpoint",
        "sha256",
        "iters",
        "record",
        "init",
        "pose module",
        "refiner it.",
        "freeze pose",
        "seed",
        "limit",
        "device",
        "batch",
        "objects",
        "data",
    ]
    rows = [head]
    for f in folders:
        r = f.run
        rows.append(
            [
                str(f.path),
                f.label,
                f.method,
                display_path(r.get("checkpoint", "-")),
                str(r.get("checkpoint_sha256") or "-")[:12],
                str(r.get("iters", "-")),
                ",".join(str(k) for k in r.get("record", [])),
                str(r.get("init", "-")),
                str(r.get("pose_module", "-")),
                str(r.get("refiner_iterations", "-")),
                str(bool(r.get("freeze_pose"))),
                str(r.get("seed", "-")),
                str(r.get("limit", "-")),
                str(r.get("device", "-")),
                str(r.get("batch_size", "-")),
                str(f.results.object_id.nunique()),
                manifest_digest(r),
            ]
        )
    return rows


def _masks_text(source: dict) -> str:
    """Where a table's instance masks came from, in words."""
    masks = source.get("masks")
    if not masks:
        return "instance masks: not recorded"
    path = Path(str(masks))
    if source.get("synthetic") and path.name == "masks.jsonl" and str(path.parent) == str(source.get("dataroot")):
        return f"instance masks: the world's simulated masks (perturbed true masks, `{display_path(masks)}`)"
    arch = None
    try:
        import json

        manifest = json.loads(Path(f"{masks}.manifest.json").read_text())
        arch = manifest.get("arch") or (manifest.get("inputs") or {}).get("arch")
    except (OSError, ValueError, AttributeError):
        pass
    by = f", predicted by {arch} (`supbench masks`)" if arch else ""
    return f"instance masks: `{display_path(masks)}`{by}"


def setup_lines(report: Report) -> list[str]:
    """What was evaluated, in Markdown list items: the data (synthetic or real), the masks, each row's
    model (checkpoint, parameters) and start (detections), and what the paper rows are."""
    from supnerf_bench.report.collect import DATASET_LABELS, data_source, world_detections

    lines: list[str] = []
    seen: set[str] = set()
    synthetic = False
    for f in report.folders:
        data = display_path(f.run.get("data"))
        if data in seen:
            continue
        seen.add(data)
        source = data_source(f.run) or {}
        label = DATASET_LABELS.get(f.dataset, f.dataset)
        if source.get("synthetic"):
            synthetic = True
            version = f"{source['version']}: " if source.get("version") else ""  # KITTI and Waymo have none
            where = (
                f"curated from the toolkit's **synthetic world** ({version}rendered scenes in "
                f"{label}'s format), **not real {label} data**"
            )
        else:
            where = f"curated from `{display_path(source.get('dataroot', '?'))}`" if source else "source not recorded"
        lines.append(f"{label} {f.split}: object table `{data}`, {where}; {_masks_text(source)}.")
    for f in report.folders:
        params = (f.run.get("model") or {}).get("parameters")
        size = f", {params / 1e6:.2f} M parameters" if isinstance(params, (int, float)) and params else ""
        start = f"initial pose {f.run.get('init', '?')}"
        if f.run.get("detections"):
            start += f" from `{display_path(f.run['detections'])}`"
            # Called simulated FCOS3D only where it is the world's own file; any other file is named only.
            if world_detections(f.run):
                start += " (the world's simulated FCOS3D detections: true boxes with noise)"
        line = f"{f.label}: checkpoint `{display_path(f.run.get('checkpoint'))}`{size}; {start}."
        if line not in lines:  # one line per method, not per dataset, where they agree
            lines.append(line)
    if synthetic and report.config.paper_reference:
        lines.append(
            "Rows labelled *paper* are the published numbers on the **real** datasets. Measured rows on the "
            "synthetic world are no reproduction of them: they show what the toolkit measures with small demo "
            "models trained on that world."
        )
    return lines


def _manifest_rows(report: Report) -> list[list[str]]:
    rows = [["dataset", "split", "object table", "shards", "rows", "fingerprint", "results"]]
    seen: dict[tuple[str, str], list[str]] = {}
    info: dict[tuple[str, str], list[str]] = {}
    for f in report.folders:
        key = (display_path(f.run["data"]), manifest_digest(f.run))
        shards = [e for e in f.run.get("data_manifest") or [] if isinstance(e, dict)]
        info.setdefault(
            key,
            [
                f.dataset,
                f.split,
                key[0],
                str(len(shards)),
                str(sum(int(e.get("rows", 0)) for e in shards)),
                key[1],
            ],
        )
        seen.setdefault(key, []).append(str(f.path))
    for key, values in info.items():
        rows.append(values + [", ".join(seen[key])])
    return rows


def _versions_rows(report: Report) -> list[list[str]]:
    rows = [["results", "supnerf-bench", "torch", "python"]]
    for f in report.folders:
        rows.append(
            [
                str(f.path),
                str(f.run.get("toolkit_version", "-")),
                str(f.run.get("torch", "-")),
                str(f.run.get("python", "-")),
            ]
        )
    return rows


def _md_grid(rows: list[list[str]]) -> str:
    esc = [[c.replace("|", "\\|") for c in r] for r in rows]
    return "\n".join(markdown_table(esc[0], esc[1:])) + "\n"


def _html_grid(rows: list[list[str]]) -> str:
    esc = [[html.escape(c) for c in r] for r in rows]
    return html_table(esc[0], esc[1:], row_sep="\n") + "\n"


def _table_links(table: Table, formats: tuple[str, ...]) -> list[tuple[str, str]]:
    return [(ext, f"tables/{table.name}.{ext}") for ext in ("md", "tex", "csv") if ext in formats]


def readme(report: Report, versions: dict[str, str]) -> str:
    """``README.md`` of the report folder."""
    out = ["# Benchmark report", "", INTRO, ""]
    if report.config.paper_reference:
        out += [
            "Rows labelled *paper* are the numbers published in the SUP-NeRF paper (ECCV 2024) on the real "
            "datasets, from the toolkit's data file `supnerf_bench/report/paper_numbers.yaml`; they stand beside "
            "the measured rows for reference and are never ranked with them.",
            "",
        ]
    if report.folders:
        out += ["## What was evaluated", ""] + [f"- {line}" for line in setup_lines(report)] + [""]
    out += ["## Comparability", ""]
    if report.warnings:
        out += [f"- **{w}**" for w in report.warnings]
    elif report.folders:
        out.append(
            "- All result folders of each dataset and split share the data manifest, the evaluated objects "
            "and the recorded iterations."
        )
    else:
        out.append("- No result folders given: the paper's numbers alone.")
    out.append("")
    for section in report.sections:
        out += [f"## {section.title}", ""]
        for t in section.tables:
            out.append(to_markdown(t, heading="###"))
            links = _table_links(t, report.config.format)
            if links:
                out += ["Files: " + ", ".join(f"[{ext}]({path})" for ext, path in links), ""]
        for fig in section.figures:
            out += [f"![{fig.caption}]({fig.stem}.png)", "", f"*{fig.caption}* ([SVG]({fig.stem}.svg))", ""]
        out += [f"- {n}" for n in section.notes] + ([""] if section.notes else [])
        if section.object_pages:
            pages = ", ".join(f"[{label}]({page})" for label, page in section.object_pages)
            out += [f"Every object, worst first, with its crop, renders and metrics: {pages}.", ""]
    if report.per_object:
        out += ["## Per object", "", objects.to_markdown(report.per_object)]
        out += [f"- {n}" for n in report.per_object_notes] + ([""] if report.per_object_notes else [])
    out += [to_markdown(report.runtime, heading="##")]
    if report.folders:
        out += [
            "## Data",
            "",
            "The object tables evaluated (fingerprint: SHA-256 over the shard checksums of the "
            "table's manifest.json, first 12 hex digits).",
            "",
            _md_grid(_manifest_rows(report)),
            "## Run settings",
            "",
            "From each folder's run.json.",
            "",
            _md_grid(_settings_rows(report.folders)),
        ]
        notes = [f"- {f.path}: {n}" for f in report.folders for n in f.notes]
        out += notes + ([""] if notes else [])
    out += ["## Versions", ""]
    if report.folders:
        out += [_md_grid(_versions_rows(report))]
    out += ["Report written with " + ", ".join(f"{k} {v}" for k, v in versions.items()) + ".", ""]
    return "\n".join(out)


def index_html(report: Report, versions: dict[str, str]) -> str:
    """``index.html``: the same content as the README, as a static page."""
    e = html.escape
    body = ["<h1>Benchmark report</h1>", f"<p>{e(INTRO.replace('`', ''))}</p>"]
    if report.config.paper_reference:
        body.append(
            "<p>Rows labelled <i>paper</i> are the published numbers of the SUP-NeRF paper on the real "
            "datasets; they are never ranked with the measured rows.</p>"
        )
    if report.folders:
        body.append("<h2>What was evaluated</h2><ul>")
        body += [f"<li>{inline_markdown(line)}</li>" for line in setup_lines(report)]
        body.append("</ul>")
    body.append("<h2>Comparability</h2><ul>")
    if report.warnings:
        body += [f'<li class="warn">{e(w)}</li>' for w in report.warnings]
    elif report.folders:
        body.append("<li>All result folders of each dataset and split are comparable.</li>")
    else:
        body.append("<li>No result folders given: the paper's numbers alone.</li>")
    body.append("</ul>")
    for section in report.sections:
        body.append(f"<h2>{e(section.title)}</h2>")
        for t in section.tables:
            body.append(to_html(t))
            links = _table_links(t, report.config.format)
            if links:
                body.append("<p>Files: " + ", ".join(f'<a href="{e(p)}">{e(x)}</a>' for x, p in links) + "</p>")
        for fig in section.figures:
            body.append(
                f'<figure><img src="{e(fig.stem)}.png" alt="{e(fig.caption)}"><figcaption>{e(fig.caption)} '
                f'(<a href="{e(fig.stem)}.svg">SVG</a>)</figcaption></figure>'
            )
        if section.notes:
            body.append("<ul>" + "".join(f"<li>{e(n)}</li>" for n in section.notes) + "</ul>")
        if section.object_pages:
            pages = ", ".join(f'<a href="{e(page)}">{e(label)}</a>' for label, page in section.object_pages)
            body.append(f"<p>Every object, worst first, with its crop, renders and metrics: {pages}.</p>")
    if report.per_object:
        body += ["<h2>Per object</h2>", objects.to_html(report.per_object)]
        if report.per_object_notes:
            body.append("<ul>" + "".join(f"<li>{e(n)}</li>" for n in report.per_object_notes) + "</ul>")
    body.append(to_html(report.runtime).replace("<h3>", "<h2>").replace("</h3>", "</h2>"))
    if report.folders:
        body += [
            "<h2>Data</h2>",
            _html_grid(_manifest_rows(report)),
            "<h2>Run settings</h2>",
            _html_grid(_settings_rows(report.folders)),
        ]
        notes = [f"{f.path}: {n}" for f in report.folders for n in f.notes]
        if notes:
            body.append("<ul>" + "".join(f"<li>{e(n)}</li>" for n in notes) + "</ul>")
        body += ["<h2>Versions</h2>", _html_grid(_versions_rows(report))]
    body.append("<p>Report written with " + e(", ".join(f"{k} {v}" for k, v in versions.items())) + ".</p>")
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n<title>supbench report</title>\n'
        f"<style>\n{CSS}\n</style>\n</head>\n<body>\n" + "\n".join(body) + "\n</body>\n</html>\n"
    )
