"""What the pages share: figures written deterministically, inline Markdown rendered as HTML, and the
one writer of a table's Markdown and HTML grid.

Used by the report (:mod:`supnerf_bench.report`) and the Claims page (:mod:`supnerf_bench.claims.page`);
below both, so either may import it.
"""

from __future__ import annotations

import html
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

from matplotlib.figure import Figure

STYLE = {
    "svg.hashsalt": "supbench-report",
    "font.size": 8,
    "axes.titlesize": 9,
    "figure.dpi": 100,
    "text.usetex": False,  # labels are the inputs' text, not TeX (a user's rc could turn it on)
}


def save_figure(fig: Figure, stem: Path) -> list[Path]:
    """``stem.png`` and ``stem.svg``, with no timestamp or version that would change between runs."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    png, svg = stem.with_suffix(".png"), stem.with_suffix(".svg")
    fig.savefig(png, metadata={"Software": None})
    fig.savefig(svg, metadata={"Date": None, "Creator": None})
    return [png, svg]


def inline_markdown(text: str) -> str:
    """HTML of one line of Markdown's inline marks (``code``, **bold**, *italic*), the rest escaped."""
    out = html.escape(text, quote=False)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    out = re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", out)
    return re.sub(r"(?<![*\w])\*([^*\s][^*]*)\*(?![*\w])", r"<i>\1</i>", out)


def markdown_table(
    header: Sequence[str], rows: Iterable[Sequence[str]], align: str | Sequence[str] = "---"
) -> list[str]:
    """The lines of a Markdown table: ``| h1 | h2 |``, the alignment row (``align``: one marker for every
    column, or one per column, e.g. ``":--"`` left, ``":-:"`` centred), then one line per row. Cells are
    written as given: the caller escapes ``|`` where a cell may hold one."""
    aligns = [align] * len(header) if isinstance(align, str) else list(align)
    return [
        "| " + " | ".join(header) + " |",
        "|" + "|".join(aligns) + "|",
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


def html_table(header: Sequence[str], rows: Iterable[Sequence[str]], row_sep: str = "") -> str:
    """``<table>`` with one header row and a body of ``rows``; header and cells are HTML already (the caller
    escapes them). ``row_sep`` goes before each body row (``"\\n"``: one row per line)."""
    head = "".join(f"<th>{h}</th>" for h in header)
    body = "".join(row_sep + "<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
