"""``supbench report``: writing the report folder, the last of the report's parts.

:func:`write_report` builds the report (:mod:`.build`, from the types of :mod:`.model`), writes its
tables, figures and pages (:mod:`.pages`) into a hidden temporary folder inside ``out``, then moves them
into place with the report's entry page (``index.html``, else ``README.md``) last, so an interrupted
report never looks complete. With ``--claims`` it writes the Claims page instead (:mod:`supnerf_bench.claims.page`).

A report owns only the files it wrote: ``out/.report-files.json`` lists them with their SHA-256.
The next report into ``out`` replaces a file of the same name only if it is listed there and
unchanged, and removes a listed file it no longer writes only if it is inside ``out``, a regular
file and unchanged (:func:`supnerf_bench.fileio.remove_owned_files`); anything else in ``out`` is
the user's. One report at a time writes into ``out`` (:func:`supnerf_bench.fileio.output_lock`).
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from supnerf_bench import __version__
from supnerf_bench.report.build import _figures, build_report
from supnerf_bench.report.collect import ReportError, unique_labels
from supnerf_bench.report.model import FILE_LIST, TMP_PREFIX, Report, ReportConfig
from supnerf_bench.report.objects import to_frame
from supnerf_bench.report.tables import to_csv, to_latex, to_markdown


def refuse_out_in_report_inputs(config: ReportConfig) -> None:
    """``--out`` must not be, or lie inside, one of the report's inputs (it would write among them)."""
    from supnerf_bench.fileio import refuse_out_in_inputs

    inputs: list[tuple[str, Path | None]] = [("--results", Path(p)) for p in config.results]
    inputs += [("--runtime", config.runtime), ("--claims", config.claims)]
    inputs += [("--detection-eval", Path(p)) for p in config.detection_eval]
    inputs += [("--exports", Path(p)) for p in config.exports]
    for option, path in inputs:
        refuse_out_in_inputs(config.out, {option: path})


def write_report(config: ReportConfig, log: Callable[[str], None] = print) -> dict:
    """Write the report into ``config.out``; returns what was written."""
    from supnerf_bench.fileio import output_lock

    if config.claims is not None and config.results:
        raise ReportError("--claims writes the Claims page from a claims folder: give it without --results")
    refuse_out_in_report_inputs(config)
    if config.claims is not None:
        from supnerf_bench.claims.page import ClaimsError, load_manifest, write_claims_report

        try:
            load_manifest(Path(config.claims))  # a folder without one is refused before --out is made
        except ClaimsError as exc:
            raise ReportError(str(exc)) from None
        out = Path(config.out)
        _make_out(out)
        with output_lock(out, "report"):
            try:
                return write_claims_report(config.claims, config.out, config.format, log)
            except ClaimsError as exc:
                raise ReportError(str(exc)) from None
    t0 = time.perf_counter()
    report = build_report(config, log)
    out = Path(config.out)
    _make_out(out)
    with output_lock(out, "report"):  # one report at a time: the next one would take its temporary folder
        return _write_locked(config, report, out, t0, log)


def _make_out(out: Path) -> None:
    """Create the report folder; one line when ``out`` is a file or cannot be made."""
    from supnerf_bench.fileio import OutputError, check_out_folder

    check_out_folder(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out} [--out]: cannot write there ({exc.strerror or exc})") from None


def _render_warnings(report: Report, log: Callable[[str], None]) -> None:
    """One warning per result folder naming each render not shown (damaged or refused), and a note
    on the pages beside its run settings."""
    from supnerf_bench.report.renders import render_warning

    for f in report.folders:
        warning = render_warning(f)
        if warning is None:
            continue
        log(warning)
        names = sorted(os.path.relpath(p, f.path) for p in f.render_problems)
        more = f" and {len(names) - 5} more" if len(names) > 5 else ""
        f.notes.append(
            f"{len(names)} render(s) not shown, damaged or refused by the reading rule (a placeholder in their "
            f"place; the report's warning says why): {', '.join(names[:5])}{more}"
        )


def _write_locked(config: ReportConfig, report: Report, out: Path, t0: float, log: Callable[[str], None]) -> dict:
    """:func:`write_report` once ``out`` is locked: build into a temporary folder, then publish."""
    import supnerf_bench.report.pages as pages

    for stale in out.glob(TMP_PREFIX + "*"):
        shutil.rmtree(stale, ignore_errors=True)  # left by an interrupted report
    tmp = out / f"{TMP_PREFIX}{os.getpid()}"
    tmp.mkdir()
    try:
        if config.plots:
            _figures(report, tmp)
            _render_warnings(report, log)
        (tmp / "tables").mkdir()
        for t in report.tables:
            if "md" in config.format:
                (tmp / "tables" / f"{t.name}.md").write_text(to_markdown(t))
            if "tex" in config.format:
                (tmp / "tables" / f"{t.name}.tex").write_text(to_latex(t))
            if "csv" in config.format:
                (tmp / "tables" / f"{t.name}.csv").write_text(to_csv(t))
        if "csv" in config.format:
            long_metrics(report).to_csv(tmp / "tables" / "metrics_long.csv", index=False, float_format="%.6f")
            for t in report.per_object:
                to_frame(t).to_csv(tmp / "tables" / f"{t.name}.csv", index=False, float_format="%.6f")
        (tmp / "README.md").write_text(pages.readme(report, versions()))
        entry = ["README.md"]
        if "html" in config.format:
            (tmp / "index.html").write_text(pages.index_html(report, versions()))
            entry.append("index.html")
        files = sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file())
        left = _publish(tmp, out, files, entry)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if left:
        log(
            f"note: {len(left)} file(s) listed in {out / FILE_LIST} by the previous report were left in place "
            f"(changed since, not inside {out}, or listed without a checksum by an older toolkit), e.g. {left[0]}"
        )
    seconds = time.perf_counter() - t0
    log(
        f"report of {len(report.folders)} result folder(s), {len(report.tables)} tables, "
        f"{sum(len(s.figures) for s in report.sections)} figures -> {out}/{entry[-1]} ({seconds:.1f} s)"
    )
    return {
        "out": str(out),
        "files": files,
        "warnings": report.warnings,
        "tables": [t.name for t in report.tables],
        "seconds": seconds,
    }


def previous_listing(out: Path) -> dict[str, str | None]:
    """``{name: sha256}`` of the files the previous report in ``out`` wrote (``None``: a listing of an
    older toolkit, names only); ``{}`` without a readable listing."""
    path = out / FILE_LIST
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return {}
    if isinstance(data, dict):
        return {str(k): v if isinstance(v, str) else None for k, v in data.items()}
    if isinstance(data, list):
        return {str(k): None for k in data}
    return {}


def check_replaceable(out: Path, files: list[str], previous: dict[str, str | None]) -> None:
    """Refuse to replace a file of ``out`` that the previous report did not write, or that changed since.

    A name the listing records without a checksum (a listing of an older toolkit) counts as the
    report's: its names were the report's own, and only its removal needs the checksum.
    """
    from supnerf_bench.fileio import OutputError, owns_file

    for name in files:
        dst = out / name
        if not dst.exists() and not dst.is_symlink():
            continue
        if not owns_file(out, name, previous):
            why = (
                "is not listed in " + FILE_LIST + " as a file an earlier report wrote here"
                if name not in previous
                else "changed since the last report wrote it"
            )
            raise OutputError(
                f"{dst} [--out]: {why}, and the report would replace it: move it away, or choose another --out"
            )


def _publish(tmp: Path, out: Path, files: list[str], entry: list[str]) -> list[str]:
    """Move the new files into ``out``: entry pages removed first and put back last, stale files removed.

    Only files the previous report wrote and nobody changed since are replaced or removed (module
    docstring); returns the listed names left in place. The listing is written last, with the
    SHA-256 of every file written.
    """
    from supnerf_bench.fileio import atomic_write_text, remove_owned_files, sha256_file

    previous = previous_listing(out)
    check_replaceable(out, files, previous)  # before anything in out changes
    for name in entry:
        if (out / name).is_file():
            (out / name).unlink()  # the report's own (checked above): put back last
    left = remove_owned_files(out, {k: v for k, v in previous.items() if k not in files}, keep=set(files))
    written = {}
    for name in [f for f in files if f not in entry] + entry:
        dst = out / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        written[name] = sha256_file(tmp / name)
        os.replace(tmp / name, dst)
    atomic_write_text(out / FILE_LIST, json.dumps({k: written[k] for k in sorted(written)}, indent=1) + "\n")
    return left


def long_metrics(report: Report) -> pd.DataFrame:
    """Every recorded iteration of every folder (full precision), and the paper's rows, one line each."""
    rows = []
    for g in report.groups:
        labels = unique_labels(g.comparable)
        for f in g.comparable + [x for x, _ in g.incomparable]:
            for k, m in sorted(f.summary().items()):
                rows.append(
                    {
                        "source": "measured",
                        "dataset": f.dataset,
                        "split": f.split,
                        "label": labels.get(id(f), f.label),
                        "method": f.method,
                        "results": str(f.path),
                        "comparable": any(f is c for c in g.comparable),
                        "iteration": k,
                        **m,
                    }
                )
    if report.paper:
        for r in report.paper.rows:
            if r.dataset is None:
                continue
            for k in sorted({k for v in r.values.values() for k in v}):
                rows.append(
                    {
                        "source": "paper",
                        "dataset": r.dataset,
                        "split": "val",
                        "label": r.display_label,
                        "method": r.method or "",
                        "results": r.table,
                        "comparable": "",
                        "iteration": k,
                        **{m: v[k] for m, v in r.values.items() if k in v},
                    }
                )
    cols = [
        "source",
        "dataset",
        "split",
        "label",
        "method",
        "results",
        "comparable",
        "iteration",
        "objects",
        "psnr",
        "depth_error",
        "rot_error_deg",
        "trans_error_m",
        "psnr_c",
        "depth_error_c",
        "pairs",
        "seconds",
    ]
    return pd.DataFrame(rows, columns=cols)


def versions() -> dict[str, str]:
    """Versions of what wrote the report (the runs' own are in their run.json)."""
    import matplotlib
    import numpy
    import pyarrow

    return {
        "supnerf-bench": __version__,
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "pandas": pd.__version__,
        "pyarrow": pyarrow.__version__,
        "matplotlib": matplotlib.__version__,
    }
