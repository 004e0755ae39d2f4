"""What the pages share: figures written deterministically and inline Markdown rendered as HTML.

Used by the report (:mod:`supnerf_bench.report`) and the Claims page (:mod:`supnerf_bench.claims.page`);
below both, so either may import it.
"""

from __future__ import annotations

import html
import re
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
