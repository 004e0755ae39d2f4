"""The Claims page: the paper's claims, each tested by one experiment on the embedded world, with a verdict.

``supbench report --claims DIR --out reports/claims`` reads ``DIR/claims_manifest.json`` (written by
``benchmarks/claims.py``: for each run its claim, condition and folder) and the results of those run
folders, and writes ``README.md`` and ``index.html``, ``tables/claim<k>.{md,csv}`` and
``plots/claim<k>*.{png,svg}``. Each claim's section comes from its module (``claims/claim<k>.py``);
every verdict comes from a rule of :mod:`supnerf_bench.claims.verdicts` and is shown on the page with
the number that decides it. Nothing is typed in by hand: a claim whose runs are missing is listed as
"not run".

The tables are pandas frames of any columns, so the page has its own small Markdown and HTML table
writer (the report's writers, :mod:`supnerf_bench.report.tables`, take the report's metric tables).
"""

from __future__ import annotations

import html
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import matplotlib
import pandas as pd
from matplotlib.figure import Figure

from supnerf_bench.claims.base import ClaimSection, Plot
from supnerf_bench.claims.registry import BY_ID, CLAIMS
from supnerf_bench.claims.runs import ClaimsError, ClaimsFolder, load_manifest
from supnerf_bench.claims.verdicts import NOT_RUN, VerdictConfig
from supnerf_bench.publish import STYLE, inline_markdown, markdown_table, save_figure
from supnerf_bench.publish import html_table as publish_html_table

__all__ = ["ClaimsError", "build_sections", "index_html", "load_manifest", "readme", "write_claims_report"]

CAVEAT = (
    "The models are the toolkit's small demo models (a few million parameters, trained for minutes on a "
    "CPU) and the data is the embedded synthetic world, not the paper's networks on real nuScenes, KITTI "
    "and Waymo: a verdict says whether the claim's *mechanism* shows here, with few objects, not whether "
    "the paper's numbers are right."
)
SUMMARY_HEAD = ["claim", "statement", "decisive number", "verdict", "runs", "minutes (1 thread)"]


def _fmt(v: object) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)


def md_table(t: pd.DataFrame) -> str:
    cols = [str(c).replace("|", "\\|") for c in t.columns]
    rows = [[_fmt(v).replace("|", "\\|") for v in r] for r in t.itertuples(index=False)]
    return "\n".join(markdown_table(cols, rows, [":--"] + [":-:"] * (len(cols) - 1)))


def html_table(t: pd.DataFrame) -> str:
    rows = [[inline_markdown(_fmt(v)) for v in r] for r in t.itertuples(index=False)]
    return publish_html_table([html.escape(str(c)) for c in t.columns], rows)


def build_sections(folder: str | Path, config: VerdictConfig | None = None) -> tuple[list[ClaimSection], dict]:
    """Every claim's section (a claim without a finished run: "not run"), and the manifest."""
    config = config or VerdictConfig()
    runs = ClaimsFolder.load(folder)
    sections = []
    for claim in CLAIMS:
        if runs.has(claim.id):
            s = claim.analyse(runs, config)
        else:
            s = ClaimSection(claim.id, "-").not_run("no run of this claim finished")
        claim.account(s, runs.manifest)
        sections.append(s)
    sections.sort(key=lambda s: int(s.claim))
    return sections, runs.manifest


def _summary_rows(sections: list[ClaimSection]) -> list[list[str]]:
    return [
        [
            s.claim,
            BY_ID[s.claim].title,
            s.verdict.decisive if s.verdict else "-",
            s.verdict.verdict if s.verdict else NOT_RUN,
            f"{s.runs}",
            f"{s.seconds / 60:.1f}",
        ]
        for s in sections
    ]


def _setup_text(manifest: dict) -> str:
    o = manifest.get("objects", {})
    runs = sum(float(e.get("seconds") or 0) for e in manifest.get("runs", {}).values())
    trains = sum(float(t.get("seconds") or 0) for t in manifest.get("trainings", {}).values())
    return (
        f"Compute: {len(manifest.get('runs', {}))} runs in {runs / 60:.1f} min and "
        f"{len(manifest.get('trainings', {}))} trainings in {trains / 60:.1f} min, one thread each, on "
        f"{manifest.get('machine', '?')} shared with other "
        "sessions (wall-clock seconds of each run, so a busy machine inflates them). "
        f"Setup: the mini synthetic world (seed 0); objects drawn once per claim with seed 0: {o.get('sweep')} "
        f"per condition in the sweeps of claims 1-2, {o.get('tto')} per run of FF + 50 iterations (claims 4-7), "
        f"{o.get('ff')} per FF-only run (claims 3, 4, 6, 7). Fast path for every run: "
        f"`--sampling box --precision float32 --batch-size 16` (exact for these checkpoints, trained with the "
        f"box support), one thread. Spread: medians with quartiles (q1, q3) over objects; means where the "
        f"paper reports means."
    )


def _md_section(s: ClaimSection) -> list[str]:
    claim = BY_ID[s.claim]
    lines = [f"## Claim {s.claim}: {claim.title}", ""]
    for where, quote in claim.quotes:
        lines += [f"> {quote}", ">", f"> -- {where}", ""]
    lines += [f"**Experiment.** {s.experiment}", ""]
    for name, t in s.tables.items():
        lines += [f"Table `{name}` ([csv](tables/{name}.csv)):", "", md_table(t), ""]
    for p in s.plots:
        lines += [f"![{p.caption}]({p.stem}.png)", "", f"*{p.caption}* ([SVG]({p.stem}.svg))", ""]
    for n in s.notes:
        lines += [n, ""]
    v = s.verdict
    lines += [f"**Verdict: {v.verdict}.** Decisive: {v.decisive}.", "", f"Rule: {v.rule}", ""]
    if v.reason:
        lines += [f"Reason: {v.reason}.", ""]
    lines += [f"Runs: {s.runs}, {s.seconds / 60:.1f} min of one thread.", ""]
    return lines


def readme(sections: list[ClaimSection], manifest: dict) -> str:
    lines = [
        "# The paper's claims, tested on the embedded synthetic world",
        "",
        "Written by `supbench report --claims` from the run folders of `benchmarks/claims.py` "
        "(docs/claims.md says how to rerun it). Each claim: the paper's words, the experiment, its table and "
        "plot, and a verdict from a rule written in `supnerf_bench/claims/verdicts.py`.",
        "",
        f"**Caveat.** {CAVEAT}",
        "",
        "## Verdicts",
        "",
        md_table(pd.DataFrame(_summary_rows(sections), columns=SUMMARY_HEAD)),
        "",
        _setup_text(manifest),
        "",
    ]
    for s in sections:
        lines += _md_section(s)
    return "\n".join(lines)


def _html_section(s: ClaimSection) -> list[str]:
    e, md, claim = html.escape, inline_markdown, BY_ID[s.claim]  # the prose is Markdown: rendered, never raw
    parts = [f"<h2>Claim {e(s.claim)}: {md(claim.title)}</h2>"]
    for where, quote in claim.quotes:
        parts.append(f"<blockquote>{md(quote)}<br>&mdash; {md(where)}</blockquote>")
    parts.append(f"<p><b>Experiment.</b> {md(s.experiment)}</p>")
    for name, t in s.tables.items():
        parts.append(f"<p>Table <code>{e(name)}</code> (<a href='tables/{e(name)}.csv'>csv</a>)</p>{html_table(t)}")
    for p in s.plots:
        parts.append(
            f"<figure><img src='{e(p.stem)}.svg' alt='{e(p.caption)}'><figcaption>{md(p.caption)}</figcaption></figure>"
        )
    for n in s.notes:
        parts.append(f"<p>{md(n)}</p>")
    v = s.verdict
    parts.append(f"<p class='v'>Verdict: {md(v.verdict)}. Decisive: {md(v.decisive)}.</p><p>Rule: {md(v.rule)}</p>")
    if v.reason:
        parts.append(f"<p>Reason: {md(v.reason)}.</p>")
    parts.append(f"<p>Runs: {s.runs}, {s.seconds / 60:.1f} min of one thread.</p>")
    return parts


def index_html(sections: list[ClaimSection], manifest: dict) -> str:
    md = inline_markdown
    css = (
        "body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222}table{border-collapse:"
        "collapse;margin:.5em 0 1em;font-size:85%}th,td{padding:2px 6px;border-bottom:1px solid #ddd}"
        "blockquote{color:#444;border-left:3px solid #ccc;margin-left:0;padding-left:1em}img{max-width:100%}"
        ".v{font-weight:bold}"
    )
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>Claims</title><style>{css}</style></head><body>",
        "<h1>The paper's claims, tested on the embedded synthetic world</h1>",
        f"<p><b>Caveat.</b> {md(CAVEAT)}</p><h2>Verdicts</h2>",
        html_table(pd.DataFrame(_summary_rows(sections), columns=SUMMARY_HEAD)),
        f"<p>{md(_setup_text(manifest))}</p>",
    ]
    for s in sections:
        parts += _html_section(s)
    parts.append("</body></html>")
    return "\n".join(parts)


def draw_plot(plot: Plot, out: Path) -> None:
    """``out/<stem>.{png,svg}``: the plot drawn on a fresh figure under the pages' style."""
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=plot.figsize)
        plot.draw(fig)
        fig.tight_layout()
        save_figure(fig, out / plot.stem)


def _write_files(sections: list[ClaimSection], manifest: dict, tmp: Path, formats: tuple[str, ...]) -> None:
    (tmp / "tables").mkdir(exist_ok=True)
    for s in sections:
        for p in s.plots:
            draw_plot(p, tmp)
        for name, t in s.tables.items():
            t.to_csv(tmp / "tables" / f"{name}.csv", index=False, float_format="%.4f")
            (tmp / "tables" / f"{name}.md").write_text(md_table(t) + "\n")
    (tmp / "README.md").write_text(readme(sections, manifest))
    if "html" in formats:
        (tmp / "index.html").write_text(index_html(sections, manifest))


def write_claims_report(
    folder: str | Path,
    out: str | Path,
    formats: tuple[str, ...] = ("md", "csv", "html"),
    log: Callable[[str], None] = print,
    config: VerdictConfig | None = None,
) -> dict:
    """Write the Claims page of the claims folder ``folder`` into ``out``; returns the verdicts."""
    folder, out = Path(folder), Path(out)
    tmp = out.parent / f".{out.name}.claims-tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        sections, manifest = build_sections(folder, config)
        _write_files(sections, manifest, tmp, formats)
        # Files are moved in one by one (the entry pages last): --out may hold other things, never removed.
        files = sorted(p.relative_to(tmp) for p in tmp.rglob("*") if p.is_file())
        for rel in sorted(files, key=lambda r: r.name in ("README.md", "index.html")):
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(tmp / rel), str(out / rel))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    verdicts = {s.claim: s.verdict.verdict for s in sections}
    log(f"claims page: {', '.join(f'{c}: {v}' for c, v in verdicts.items())} -> {out}/README.md")
    return {"out": str(out), "verdicts": verdicts}
