"""The report's tables, one model for all, and their Markdown, LaTeX, CSV and HTML writers.

Format decisions (the same in every writer):

* A metric cell joins one value per shown iteration with ``|``, as the paper does: ``FF|20it|50it``
  (feed-forward, after 20 and after 50 test-time iterations). A value that was not recorded or
  not published is ``-``.
* Fixed decimals per metric as the paper prints them: PSNR and PSNR-C 1, DE, RE, TE and DE-C 2;
  parameters (M) and seconds 3.
* Best per column *and iteration* among the measured rows of one table: the highest PSNR, the
  lowest error, parameter count and time; compared on the printed (rounded) value, so equal
  printed values are all marked. Nothing is marked when fewer than two measured rows have a value
  there. Markdown ``**x**``, LaTeX ``\\textbf{x}``, HTML ``<b>``; CSV keeps the plain cells and
  names the best ones in a last ``best`` column (``PSNR@FF;DE (m)@50it``).
* Rows labelled ``paper`` (``SUP-NeRF (paper)``) come after the measured rows (LaTeX: below a
  ``\\midrule``), are the published numbers on the real datasets, and are never marked best.
"""

from __future__ import annotations

import csv
import html
import io
import math
import re
from dataclasses import dataclass, field

from supnerf_bench.evaluation.conventions import iteration_label
from supnerf_bench.publish import markdown_table
from supnerf_bench.report.paper import PaperRow

Summary = dict[int, dict[str, float]]


@dataclass(frozen=True)
class Metric:
    key: str  # the summary key
    name: str
    unit: str
    decimals: int
    higher_is_better: bool
    cross_view: bool = False

    @property
    def title(self) -> str:
        return f"{self.name} ({self.unit})" if self.unit else self.name


METRICS = (
    Metric("psnr", "PSNR", "", 1, True),
    Metric("depth_error", "DE", "m", 2, False),
    Metric("rot_error_deg", "RE", "deg", 2, False),
    Metric("trans_error_m", "TE", "m", 2, False),
    Metric("psnr_c", "PSNR-C", "", 1, True, cross_view=True),
    Metric("depth_error_c", "DE-C", "m", 2, False, cross_view=True),
)
PAPER_ITERATIONS = (0, 20, 50)


@dataclass
class Column:
    title: str  # plain text, e.g. "DE (m)"
    better: str | None = None  # "higher", "lower" or None (not ranked: text)
    parts: tuple[str, ...] = ()  # names of a cell's parts, e.g. ("FF", "20it", "50it"); () for one value


@dataclass
class Row:
    label: str
    cells: list[list[tuple[str, bool]]]  # per column, its parts as (text, is_best)
    source: str = "measured"  # "measured" or "paper"


@dataclass
class Table:
    name: str  # file stem, e.g. "main_nuscenes_val"
    title: str
    caption: str
    columns: list[Column]
    rows: list[Row]
    notes: list[str] = field(default_factory=list)

    @property
    def measured(self) -> list[Row]:
        return [r for r in self.rows if r.source == "measured"]

    @property
    def paper(self) -> list[Row]:
        return [r for r in self.rows if r.source == "paper"]


def iteration_name(k: int) -> str:
    """``FF`` or ``<k>it``: the one naming of :mod:`supnerf_bench.evaluation.conventions`."""
    return iteration_label(k)


def shown_iterations(recorded: list[tuple[int, ...]]) -> tuple[int, ...]:
    """The paper's FF, 20, 50 when every run recorded them, else every iteration any run recorded."""
    union = sorted({k for its in recorded for k in its})
    if not union or all(set(PAPER_ITERATIONS) <= set(its) for its in recorded):
        return PAPER_ITERATIONS
    return tuple(union)


def format_value(v: float | None, decimals: int) -> str:
    if v is None or not math.isfinite(v):
        return "-"
    text = f"{v:.{decimals}f}"
    return text[1:] if re.fullmatch(r"-0\.?0*", text) else text  # no "-0.00"


def _mark_best(rows: list[Row], columns: list[Column], numbers: list[list[list[float | None]]]) -> None:
    """Flag the best measured value of each column part (see the module docstring)."""
    for c, col in enumerate(columns):
        if col.better is None:
            continue
        for p in range(max(1, len(col.parts))):
            vals = [
                (i, float(cells[c][p]))
                for i, cells in enumerate(numbers)
                if rows[i].source == "measured" and cells[c][p] is not None and math.isfinite(cells[c][p])
            ]
            if len(vals) < 2:
                continue
            best = max(v for _, v in vals) if col.better == "higher" else min(v for _, v in vals)
            for i, v in vals:
                if v == best:
                    text, _ = rows[i].cells[c][p]
                    rows[i].cells[c][p] = (text, True)


def _rounded(v: float | None, decimals: int) -> float | None:
    return None if v is None or not math.isfinite(v) else round(float(v), decimals)


def metric_table(
    name: str,
    title: str,
    measured: list[tuple[str, Summary]],
    paper_rows: list[PaperRow],
    iterations: tuple[int, ...],
    metrics: tuple[Metric, ...],
    mark_best: bool = True,
    caption: str = "",
    notes: list[str] | None = None,
) -> Table:
    """A methods x metrics table whose cells hold one value per iteration in ``iterations``."""
    parts = tuple(iteration_name(k) for k in iterations)
    columns = [Column(m.title, "higher" if m.higher_is_better else "lower", parts) for m in metrics]
    rows: list[Row] = []
    numbers: list[list[list[float | None]]] = []
    sources = [(label, summary, "measured") for label, summary in measured]
    sources += [
        (r.display_label, {k: {m: v[k] for m, v in r.values.items() if k in v} for k in iterations}, "paper")
        for r in paper_rows
    ]
    for label, summary, source in sources:
        cells, nums = [], []
        for m in metrics:
            vals = [_rounded(summary.get(k, {}).get(m.key), m.decimals) for k in iterations]
            cells.append([(format_value(v, m.decimals), False) for v in vals])
            nums.append(vals)
        rows.append(Row(label, cells, source))
        numbers.append(nums)
    if mark_best:
        _mark_best(rows, columns, numbers)
    return Table(name, title, caption, columns, rows, list(notes or []))


@dataclass
class RuntimeEntry:
    """One row of the run-time table: seconds per object and parameters (millions)."""

    label: str
    params_m: float | None
    ff_s: float | None
    ff20_s: float | None
    ff50_s: float | None
    device: str
    batch: str = "-"
    peak_rss_mb: float | None = None
    peak_gpu_mb: float | None = None
    source: str = "measured"


def runtime_table(
    entries: list[RuntimeEntry], caption: str = "", notes: list[str] | None = None, with_memory: bool = False
) -> Table:
    """Method | Params (M) | FF (s) | FF+20it (s) | FF+50it (s) | Device | Batch [| peak memory].

    Parameter counts are ranked whenever two measured rows have one; seconds and memory only when
    every measured row ran on the same device (a CPU next to a GPU has no "best").
    """
    devices = {e.device for e in entries if e.source == "measured"}
    same_device = len(devices) == 1
    numeric = [
        ("Params (M)", "params_m", 3, True),
        ("FF (s)", "ff_s", 3, same_device),
        ("FF+20it (s)", "ff20_s", 3, same_device),
        ("FF+50it (s)", "ff50_s", 3, same_device),
    ]
    memory = [
        ("Peak RSS (MB)", "peak_rss_mb", 0, same_device),
        ("Peak GPU (MB)", "peak_gpu_mb", 0, same_device),
    ]
    columns = [Column(t, "lower" if ranked else None) for t, _, _, ranked in numeric]
    columns += [Column("Device"), Column("Batch")]
    if with_memory:
        columns += [Column(t, "lower" if ranked else None) for t, _, _, ranked in memory]
    rows, numbers = [], []
    for e in entries:
        cells, nums = [], []
        for _, key, dec, _ in numeric + (memory if with_memory else []):
            v = _rounded(getattr(e, key), dec)
            cells.append([(format_value(v, dec), False)])
            nums.append([v])
        # Device and batch are text: insert them after the four numeric columns.
        cells[4:4] = [[(e.device or "-", False)], [(e.batch, False)]]
        nums[4:4] = [[None], [None]]
        rows.append(Row(e.label, cells, e.source))
        numbers.append(nums)
    _mark_best(rows, columns, numbers)
    return Table("runtime", "Run time", caption, columns, rows, list(notes or []))


def distribution_table(
    name: str,
    title: str,
    measured: list[tuple[str, dict[int, dict[str, float]]]],
    iterations: tuple[int, ...],
    caption: str = "",
) -> Table:
    """One row per method and iteration: RE and TE mean, median and quartiles, and the flip share.

    ``measured``: ``(label, error distribution)`` pairs (``bench.summary.error_distribution``).
    Nothing is ranked: these rows describe spreads, the metric table ranks the means.
    """
    columns = [
        Column("Iteration"),
        Column("Objects"),
        Column("RE mean (deg)"),
        Column("RE median (deg)"),
        Column("RE Q1-Q3 (deg)"),
        Column("Flipped (RE > 90 deg)"),
        Column("TE mean (m)"),
        Column("TE median (m)"),
        Column("TE Q1-Q3 (m)"),
    ]
    rows = []
    for label, dist in measured:
        for k in iterations:
            d = dist.get(k)
            if d is None:
                continue
            texts = [
                iteration_name(k),
                str(d["objects"]) + (f" (+{d['failed']} failed)" if d.get("failed") else ""),
                format_value(d["re_mean"], 2),
                format_value(d["re_median"], 2),
                f"{format_value(d['re_q1'], 2)}-{format_value(d['re_q3'], 2)}",
                f"{round(d['flipped'] * d['objects'])} of {d['objects']} ({100 * d['flipped']:.0f}%)",
                format_value(d["te_mean"], 2),
                format_value(d["te_median"], 2),
                f"{format_value(d['te_q1'], 2)}-{format_value(d['te_q3'], 2)}",
            ]
            rows.append(Row(label, [[(t, False)] for t in texts]))
    return Table(name, title, caption, columns, rows)


# --- writers -----------------------------------------------------------------------------------


def _arrow(col: Column, up: str, down: str) -> str:
    return {"higher": up, "lower": down}.get(col.better or "", "")


def to_markdown(table: Table, heading: str = "###") -> str:
    """A Markdown section: heading, caption, the table (``|`` inside cells escaped), notes."""

    def cell(parts: list[tuple[str, bool]]) -> str:
        return "\\|".join(f"**{t}**" if best else t for t, best in parts)

    head = ["Method"] + [f"{c.title} {_arrow(c, '↑', '↓')}".rstrip() for c in table.columns]
    lines = [f"{heading} {table.title}", ""]
    if table.caption:
        lines += [table.caption, ""]
    rows = [[r.label.replace("|", "\\|")] + [cell(c) for c in r.cells] for r in table.rows]
    lines += markdown_table(head, rows, [":--"] + [":-:"] * len(table.columns))
    if table.notes:
        lines.append("")
        lines += [f"- {n}" for n in table.notes]
    return "\n".join(lines) + "\n"


_TEX_ESCAPES = {
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "\\": r"\textbackslash{}",
}


def tex_escape(text: str) -> str:
    return "".join(_TEX_ESCAPES.get(ch, ch) for ch in text)


def to_latex(table: Table) -> str:
    """A booktabs tabular in the paper's layout (a two-line header: metric, then FF$|$20it$|$50it).

    ``|`` is written ``$|$`` so that it prints as a bar under any font encoding. Needs
    ``\\usepackage{booktabs}``.
    """

    def cell(parts: list[tuple[str, bool]]) -> str:
        return "$|$".join(rf"\textbf{{{tex_escape(t)}}}" if best else tex_escape(t) for t, best in parts)

    n = len(table.columns)
    up, down = r"($\uparrow$)", r"($\downarrow$)"
    head = ["Method"] + [f"{tex_escape(c.title)} {_arrow(c, up, down)}".rstrip() for c in table.columns]
    lines = [
        f"% {table.title} (written by supbench report; needs \\usepackage{{booktabs}})",
        rf"\begin{{tabular}}{{l{'c' * n}}}",
        r"\toprule",
        " & ".join(head) + r" \\",
    ]
    if any(c.parts for c in table.columns):
        lines.append(rf"\cmidrule(lr){{2-{n + 1}}}")
        lines.append(" & ".join([""] + ["$|$".join(c.parts) for c in table.columns]) + r" \\")
    lines.append(r"\midrule")
    measured, paper = table.measured, table.paper
    for r in measured:
        lines.append(" & ".join([tex_escape(r.label)] + [cell(c) for c in r.cells]) + r" \\")
    if measured and paper:
        lines.append(r"\midrule")
    for r in paper:
        lines.append(" & ".join([tex_escape(r.label)] + [cell(c) for c in r.cells]) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def to_csv(table: Table) -> str:
    """One line per row: method, source, the cells as printed (parts joined by ``|``), best cells."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["method", "source"] + [c.title for c in table.columns] + ["best"])
    for r in table.rows:
        best = [
            f"{col.title}@{col.parts[p]}" if col.parts else col.title
            for col, parts in zip(table.columns, r.cells)
            for p, (_, b) in enumerate(parts)
            if b
        ]
        w.writerow([r.label, r.source] + ["|".join(t for t, _ in c) for c in r.cells] + [";".join(best)])
    return buf.getvalue()


def to_html(table: Table) -> str:
    """An HTML ``<table>`` (a ``<section>`` with caption and notes); paper rows in their own tbody."""
    esc = html.escape

    def cell(parts: list[tuple[str, bool]]) -> str:
        return "|".join(f"<b>{esc(t)}</b>" if best else esc(t) for t, best in parts)

    head = "".join(f"<th>{esc(c.title)} {_arrow(c, '↑', '↓')}</th>" for c in table.columns)
    out = [f'<section id="{esc(table.name)}">', f"<h3>{esc(table.title)}</h3>"]
    if table.caption:
        out.append(f'<p class="caption">{esc(table.caption)}</p>')
    out.append("<table>")
    out.append(f"<thead><tr><th>Method</th>{head}</tr>")
    if any(c.parts for c in table.columns):
        out.append("<tr><th></th>" + "".join(f"<th>{esc('|'.join(c.parts))}</th>" for c in table.columns) + "</tr>")
    out.append("</thead>")
    for source in ("measured", "paper"):
        rows = [r for r in table.rows if r.source == source]
        if rows:
            out.append(f'<tbody class="{source}">')
            out += [
                f"<tr><td>{esc(r.label)}</td>" + "".join(f"<td>{cell(c)}</td>" for c in r.cells) + "</tr>" for r in rows
            ]
            out.append("</tbody>")
    out.append("</table>")
    if table.notes:
        out.append("<ul>" + "".join(f"<li>{esc(n)}</li>" for n in table.notes) + "</ul>")
    out.append("</section>")
    return "\n".join(out) + "\n"
