"""``supbench report``: the paper's tables, plots and published numbers from ``supbench run`` folders.

:func:`write_report` loads the result folders, checks which are comparable, builds the tables and
figures into a hidden temporary folder inside ``out``, then moves them into place with the report's
entry page (``index.html``, else ``README.md``) last, so an interrupted report never looks complete.

A report owns only the files it wrote: ``out/.report-files.json`` lists them with their SHA-256.
The next report into ``out`` replaces a file of the same name only if it is listed there and
unchanged, and removes a listed file it no longer writes only if it is inside ``out``, a regular
file and unchanged (:func:`supnerf_bench.fileio.remove_owned_files`); anything else in ``out`` is
the user's. One report at a time writes into ``out`` (:func:`supnerf_bench.fileio.output_lock`).
"""

from __future__ import annotations

import csv
import json
import os
import platform
import shutil
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from supnerf_bench import __version__
from supnerf_bench.evaluation.summary import error_distribution
from supnerf_bench.models.registry import checkpoint_parameter_count  # noqa: F401 (counted where the runner counts)
from supnerf_bench.report.collect import (
    DATASET_LABELS,
    DATASET_ORDER,
    METHOD_LABELS,
    DatasetGroup,
    ReportError,
    ResultFolder,
    checkpoint_file,
    group_comparable,
    load_result_folder,
    unique_labels,
)
from supnerf_bench.report.objects import per_object_tables, to_frame, write_object_page
from supnerf_bench.report.paper import PaperNumbers, PaperRow, load_paper_numbers
from supnerf_bench.report.tables import (
    METRICS,
    PAPER_ITERATIONS,
    RuntimeEntry,
    Table,
    distribution_table,
    iteration_name,
    metric_table,
    runtime_table,
    shown_iterations,
    to_csv,
    to_latex,
    to_markdown,
)

FORMATS = ("md", "tex", "csv", "html")
RUNTIME_COLUMNS = (
    "method",
    "config",
    "device",
    "mode",
    "batch",
    "params_m",
    "ff_s",
    "ff20_s",
    "ff50_s",
    "peak_rss_mb",
    "peak_gpu_mb",
)
FILE_LIST = ".report-files.json"  # {name: sha256} of the files the last report wrote (module docstring)
TMP_PREFIX = ".report-tmp-"
OBJECT_COLUMNS = [
    "object_id",
    "distance",
    "mask_area",
    "visibility",
    "occlusion",
    "rgb_png",
    "crop_box",
    "K",
    "R_o2c",
    "T_o2c",
    "wlh",
]


@dataclass
class ReportConfig:
    """What ``supbench report`` reads and writes."""

    results: list[Path] = field(default_factory=list)
    out: Path = Path("reports")
    formats: tuple[str, ...] = FORMATS
    paper_reference: bool = True
    runtime: Path | None = None  # a CSV of benchmarks/runtime.py (RUNTIME_COLUMNS); else from the results
    plots: bool = True
    detection_eval: list[Path] = field(default_factory=list)  # metrics files of `supbench evaluate-detections`
    claims: Path | None = None  # a folder of benchmarks/claims.py: write the Claims page instead (claims/page.py)
    exports: list[Path] = field(default_factory=list)  # mesh exports of the runs: linked from the per-object rows


@dataclass
class ReportFigure:
    stem: str  # relative to the report folder, without suffix
    caption: str


@dataclass
class Section:
    """One dataset and split: its tables, figures and notes."""

    title: str
    tables: list[Table]
    figures: list[ReportFigure] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    object_pages: list[tuple[str, str]] = field(default_factory=list)  # (row label, page path in the report)


@dataclass
class Report:
    """Everything the pages show; built once, written by :mod:`supnerf_bench.report.pages`."""

    config: ReportConfig
    folders: list[ResultFolder]
    groups: list[DatasetGroup]
    sections: list[Section]
    runtime: Table
    warnings: list[str]
    paper: PaperNumbers | None
    objects: dict[str, pd.DataFrame | None]  # object tables by path (None: not readable here)
    per_object: list = field(default_factory=list)  # report.objects.PerObjectTable, one per result folder
    per_object_notes: list[str] = field(default_factory=list)

    @property
    def tables(self) -> list[Table]:
        return [t for s in self.sections for t in s.tables] + [self.runtime]


def _caption(iterations: tuple[int, ...], paper_rows: list[PaperRow], cross: bool, marked: bool = True) -> str:
    layout = "|".join(iteration_name(k) for k in iterations)
    text = (
        f"Cells: {layout} (FF = feed-forward, Nit = after N test-time iterations; - = not recorded). "
        "↑: higher is better, ↓: lower is better."
    )
    if marked:
        text += " Bold: the best measured value of each column and iteration."
    if cross:
        text += " Models trained on nuScenes (cross-dataset test)."
    if paper_rows:
        labels = sorted({r.table for r in paper_rows})
        text += (
            " Rows labelled paper: the published numbers on the real dataset ("
            + ", ".join(labels)
            + "), never marked best."
        )
    return text


def _metrics(folders: list[ResultFolder], paper_rows: list[PaperRow]) -> tuple:
    """The four monocular metrics, plus PSNR-C and DE-C where the data has multi-view instances."""
    if folders:
        cross = any(len(f.cross_view) for f in folders)
    else:
        cross = any("psnr_c" in r.values for r in paper_rows)
    return tuple(m for m in METRICS if cross or not m.cross_view)


def headline_sentence(spreads: list[tuple[str, dict]], paper_main: list[PaperRow]) -> str:
    """The paper's headline checked on one dataset's rows (claim 8's rule): SUP-NeRF's FF pose against
    AutoRF+FCOS3D's, on the same objects, RE and TE, mean and median; "" unless both rows are there.
    ``spreads``: (method, :func:`error_distribution`) per measured row; ``paper_main``: the dataset's
    published rows, whose FF means are quoted beside it."""
    from supnerf_bench.claims.verdicts import verdict_headline

    sup = [d.get(0) for m, d in spreads if m == "supnerf"]
    fcos = [d.get(0) for m, d in spreads if m == "autorf-fcos"]
    if len(sup) != 1 or len(fcos) != 1 or not sup[0] or not fcos[0]:
        return ""
    a, b = sup[0], fcos[0]
    v = verdict_headline(a, b)
    flips = (
        f"; RE > 90 deg on {round(a['flipped'] * a['objects'])} vs {round(b['flipped'] * b['objects'])} "
        f"of {a['objects']} objects"
    )
    published = {r.method: [r.values.get(k, {}).get(0) for k in ("rot_error_deg", "trans_error_m")] for r in paper_main}
    ps, pf = published.get("supnerf"), published.get("autorf-fcos")
    quoted = ""
    if ps and pf and None not in ps + pf:
        quoted = f" (its means on this dataset: {ps[0]:.2f} vs {pf[0]:.2f} deg, {ps[1]:.2f} vs {pf[1]:.2f} m)"
    return (
        f" The paper's headline is SUP-NeRF's FF pose below AutoRF+FCOS3D's, in RE and TE{quoted}. Here, "
        f"SUP-NeRF FF vs AutoRF+FCOS3D FF: {v.decisive}{flips}. "
        f"Below on all four: {'yes' if v.verdict == 'reproduced' else 'no'}" + (f" ({v.reason})." if v.reason else ".")
    )


def _group_sections(group: DatasetGroup, paper: PaperNumbers | None) -> Section:
    title = group.title + (": cross-dataset (trained on nuScenes)" if group.cross_dataset else "")
    section = Section(title, [])
    base = [f for f in group.comparable if not f.ablations]
    ablated = [f for f in group.comparable if f.ablations]
    paper_main = paper.main_rows(group.dataset) if paper else []
    its = shown_iterations([f.iterations for f in group.comparable])
    metrics = _metrics(group.comparable, paper_main)
    labels = unique_labels(group.comparable)
    if base or paper_main:
        section.tables.append(
            metric_table(
                f"main_{group.name}",
                f"{group.title}: monocular reconstruction and pose estimation",
                [(labels[id(f)], f.summary()) for f in base],
                paper_main,
                its,
                metrics,
                caption=_caption(its, paper_main, group.cross_dataset) + _release_caption(base),
            )
        )
    if base:
        spreads = [(f.method, error_distribution(f.results)) for f in base]
        section.tables.append(
            distribution_table(
                f"spread_{group.name}",
                f"{group.title}: how the pose errors spread over the objects",
                [(labels[id(f)], d) for f, (_, d) in zip(base, spreads)],
                its,
                caption="RE is bimodal where a method confuses an object's front and back, so a mean alone "
                "can hide a method that is right on most objects: per method and iteration, the mean beside the "
                "median, the quartiles (Q1-Q3) and the objects whose RE exceeds 90 degrees. Measured rows only "
                "(the paper publishes means)." + headline_sentence(spreads, paper_main),
            )
        )
    if ablated:
        methods = {f.method for f in ablated}
        kinds = {k for f in ablated for k in f.ablations}
        if "framework" in kinds:  # the paper's framework table compares with SUP-NeRF (E+D+P), trained jointly
            methods.add("supnerf")
        rows = [f for f in base if f.method in methods] + ablated
        paper_rows = (
            [r for r in paper_main if r.method in methods] + paper.ablation_rows(group.dataset, kinds) if paper else []
        )
        section.tables.append(
            metric_table(
                f"ablation_{group.name}",
                f"{group.title}: ablations ({', '.join(sorted(kinds))})",
                [(labels[id(f)], f.summary()) for f in rows],
                paper_rows,
                its,
                metrics,
                caption=_caption(its, paper_rows, group.cross_dataset)
                + " Labels: w/o SC = no cross-task shortcut, PF = pose frozen during test-time optimisation, "
                "K = refiner iterations, MLP pose / Corners+PnP = pose module, CodeNeRF / AutoRF+PNet = the object "
                "NeRF framework ablation (the decoder alone / AutoRF, started from a separately trained pose network).",
            )
        )
    if group.incomparable:
        fs = [f for f, _ in group.incomparable]
        odd_its = shown_iterations([f.iterations for f in fs])
        notes = [
            f"{f.path}: not comparable with the table above: {'; '.join(reasons)}." for f, reasons in group.incomparable
        ]
        section.tables.append(
            metric_table(
                f"incomparable_{group.name}",
                f"{group.title}: results not comparable with the table above",
                [(f"{f.label} [{f.path}]", f.summary()) for f in fs],
                [],
                odd_its,
                _metrics(fs, []),
                mark_best=False,
                caption=_caption(odd_its, [], group.cross_dataset, marked=False)
                + " Each row was evaluated on other data, objects or iterations: nothing here is ranked.",
                notes=notes,
            )
        )
    return section


def _release_caption(folders: list[ResultFolder]) -> str:
    """The sentence under a table that holds release-protocol rows: which conventions they use."""
    if not any(f.reports_paper_convention for f in folders):
        return ""
    return (
        " Rows marked [release protocol]: the authors' checkpoints run as their code runs them, in the paper's "
        "conventions (PSNR of the channel-summed squared error, DE of ray distance against lidar z-depth, "
        "iterations by the release's loop index: SUP-NeRF FF = index 3, 50it = 46 AdamW steps after FF), so they "
        "compare with the paper rows; other rows use the toolkit's definitions (SPEC 6)."
    )


def _paper_only_sections(paper: PaperNumbers) -> list[Section]:
    """With no results at all: the published tables alone."""
    sections = []
    for dataset in DATASET_ORDER:
        rows = paper.main_rows(dataset)
        if not rows:
            continue
        label = DATASET_LABELS[dataset]
        cross = dataset != "nuscenes"
        title = f"{label} val (paper)" + (": cross-dataset (trained on nuScenes)" if cross else "")
        tables = [
            metric_table(
                f"main_{dataset}_paper",
                f"{label} val: monocular reconstruction and pose estimation (paper)",
                [],
                rows,
                PAPER_ITERATIONS,
                _metrics([], rows),
                caption=_caption(PAPER_ITERATIONS, rows, cross),
            )
        ]
        abl = [r for r in paper.ablation_rows(dataset, {"freeze_pose", "shortcut", "pose_module", "init", "framework"})]
        if abl:
            tables.append(
                metric_table(
                    f"ablation_{dataset}_paper",
                    f"{label} val: ablations (paper)",
                    [],
                    abl,
                    PAPER_ITERATIONS,
                    _metrics([], abl),
                    caption=_caption(PAPER_ITERATIONS, abl, cross),
                )
            )
        sections.append(Section(title, tables))
    return sections


def _parameter_count(run: dict, cache: dict) -> float | None:
    """Millions of parameters used at test time: from ``run.json``'s model card (runs since the card), else
    from the run's toolkit checkpoint; None without one."""
    card = run.get("model")
    if isinstance(card, dict) and "parameters" in card:
        return None if card["parameters"] is None else card["parameters"] / 1e6
    ckpt = checkpoint_file(run)
    if ckpt is None:
        return None
    if ckpt not in cache:
        from supnerf_bench.fileio import CheckpointError, safe_torch_load

        try:
            data = safe_torch_load(ckpt)
            # Only the toolkit's checkpoints carry the whole model under "model" with its config.
            ok = isinstance(data, dict) and "config_sections" in data and isinstance(data.get("model"), dict)
            cache[ckpt] = checkpoint_parameter_count(data["model"]) / 1e6 if ok else None
        except (CheckpointError, OSError, AttributeError, TypeError, ValueError):  # the cell stays blank
            cache[ckpt] = None
    return cache[ckpt]


def _float(v: str) -> float | None:
    return float(v) if v not in (None, "") else None


def read_runtime_csv(path: Path) -> list[RuntimeEntry]:
    """Rows of the run-time CSV written by ``benchmarks/runtime.py`` (columns :data:`RUNTIME_COLUMNS`)."""
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in RUNTIME_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise ReportError(f"{path}: missing run-time columns {missing} (expected {','.join(RUNTIME_COLUMNS)})")
            entries = []
            for n, r in enumerate(reader, start=2):
                mode = r["mode"] or "-"
                try:
                    entries.append(
                        RuntimeEntry(
                            label=f"{METHOD_LABELS.get(r['method'], r['method'])} ({r['config']}, {mode})",
                            params_m=_float(r["params_m"]),
                            ff_s=_float(r["ff_s"]),
                            ff20_s=_float(r["ff20_s"]),
                            ff50_s=_float(r["ff50_s"]),
                            device=r["device"],
                            batch=r["batch"] or "-",
                            peak_rss_mb=_float(r["peak_rss_mb"]),
                            peak_gpu_mb=_float(r["peak_gpu_mb"]),
                        )
                    )
                except ValueError as exc:
                    raise ReportError(f"{path}: line {n}: {exc}") from exc
            return entries
    except OSError as exc:
        raise ReportError(f"{path}: cannot read the run-time CSV ({exc})") from exc


def _runtime(config: ReportConfig, folders: list[ResultFolder], paper: PaperNumbers | None) -> Table:
    notes = []
    if config.runtime is not None:
        entries = read_runtime_csv(Path(config.runtime))
        notes.append(f"Measured rows: {config.runtime} (benchmarks/runtime.py).")
        memory = True
    else:
        cache: dict = {}
        several = len({(f.dataset, f.split) for f in folders}) > 1
        base = {id(f): f.label + (f" [{f.dataset} {f.split}]" if several else "") for f in folders}
        counts = Counter(base.values())
        entries = []
        for f in folders:
            s = f.summary()
            label = base[id(f)] if counts[base[id(f)]] == 1 else f"{base[id(f)]} [{f.path}]"
            entries.append(
                RuntimeEntry(
                    label,
                    _parameter_count(f.run, cache),
                    s.get(0, {}).get("seconds"),
                    s.get(20, {}).get("seconds"),
                    s.get(50, {}).get("seconds"),
                    str(f.run.get("device", "-")),
                    str(f.run.get("batch_size", "-")),
                )
            )
        if folders:
            notes.append(
                "Measured rows: the results' own timings, seconds per object up to that iteration (a "
                "batch's wall time over its objects); parameters from the checkpoint, without the "
                "per-instance training codes (blank: checkpoint not found here). Pass --runtime FILE "
                "(benchmarks/runtime.py) for timings taken under controlled conditions."
            )
        memory = False
    if paper:
        for r in paper.runtime_rows():
            v = {k: r.values.get(k, {}).get(0) for k in ("params_m", "ff_s", "ff20_s", "ff50_s")}
            entries.append(
                RuntimeEntry(
                    r.display_label,
                    v["params_m"],
                    v["ff_s"],
                    v["ff20_s"],
                    v["ff50_s"],
                    paper.device,
                    "-",
                    source="paper",
                )
            )
        notes.append("Paper rows: tab:run:time:ext, one NVIDIA A5000, seconds per object.")
    caption = (
        "Parameters (millions) and seconds per object for the feed-forward pass (FF) and FF plus 20 and "
        "50 test-time iterations. Bold: the best measured value (times only ranked when every measured "
        "row ran on the same device)."
    )
    return runtime_table(entries, caption=caption, notes=notes, with_memory=memory)


def _load_objects(data: str, cache: dict[str, pd.DataFrame | None]) -> pd.DataFrame | None:
    if data not in cache:
        from supnerf_bench.curation.table import read_object_table

        try:
            cache[data] = read_object_table(data, OBJECT_COLUMNS).to_pandas()
        except Exception:  # a missing or unreadable table only drops its figures
            cache[data] = None
    return cache[data]


def _figures(report: Report, tmp: Path) -> None:
    """Metric curves, data histograms and qualitative grids into ``tmp/plots``; notes where skipped."""
    import supnerf_bench.report.plots as plots

    paper = report.paper
    used: set[str] = set()  # page and grid names given so far: each result folder gets its own
    for group, section in zip(report.groups, report.sections):
        fs = group.comparable
        paper_rows = paper.main_rows(group.dataset) if paper else []
        metrics = _metrics(fs, paper_rows)
        labels = unique_labels(fs)
        stem = f"plots/metrics_{group.name}"
        plots.metric_curves(
            tmp / stem, group.title, [(labels[id(f)], f.method, f.summary()) for f in fs], paper_rows, metrics
        )
        section.figures.append(
            ReportFigure(
                stem,
                f"{group.title}: each metric against test-time iteration" + (" (dashed: paper)" if paper_rows else ""),
            )
        )
        tables = [
            (f, _load_objects(str(f.run["data"]), report.objects)) for f in fs + [x for x, _ in group.incomparable]
        ]
        with_table = [(f, t) for f, t in tables if t is not None]
        for f, t in tables:
            if t is None:
                section.notes.append(
                    f"{f.path}: object table {f.run['data']} not readable here: no histogram or "
                    "qualitative grid from it."
                )
        if with_table:
            f0, t0 = with_table[0]
            ids = set().union(*(set(f.results.object_id) for f in fs)) if fs else set(f0.results.object_id)
            stem = f"plots/data_{group.name}"
            plots.data_histograms(tmp / stem, group.title, t0[t0.object_id.isin(ids)])
            section.figures.append(
                ReportFigure(stem, f"{group.title}: distance and visibility/occlusion of the evaluated objects")
            )
        for f, t in with_table:
            slug = _page_slug(labels.get(id(f), f.label + " " + f.path.name), f, group.name, used)
            label = labels.get(id(f), f.label)
            if any(shown == label for shown, _ in section.object_pages):  # two links of one name: say which
                label = f"{label} [{f.path}]"
            page = write_object_page(
                tmp, f"objects/{slug}_{group.name}.html", f, t, f"{label}, {group.title}: every object"
            )
            section.object_pages.append((label, page))
            stem = f"plots/qualitative_{slug}_{group.name}"
            if plots.qualitative_grid(tmp / stem, f, t) is None:
                section.notes.append(f"{f.path}: no renders at FF and the last iteration: no qualitative grid.")
            else:
                section.figures.append(ReportFigure(stem, f"{labels.get(id(f), f.label)}: qualitative results"))


def _page_slug(base: str, folder: ResultFolder, group: str, used: set[str]) -> str:
    """The name of ``folder``'s per-object page and grid, ``<slug>_<group>``: the slug of ``base`` (its row
    label), unless another folder has that name already (two folders of one basename, ``runs/2/supnerf`` and
    ``runs/4/supnerf``, would overwrite each other's page): then the slug of its label and whole path, and
    a counter if even that is taken (paths that differ only in punctuation)."""
    slug = _slug(base) or "run"
    if f"{slug}_{group}" in used:
        slug = _slug(f"{folder.label} {folder.path}") or "run"
    first, n = slug, 2
    while f"{slug}_{group}" in used:
        slug, n = f"{first}-{n}", n + 1
    used.add(f"{slug}_{group}")
    return slug


def _slug(text: str) -> str:
    out = "".join(ch.lower() if ch.isalnum() else "-" for ch in text)
    while "--" in out:
        out = out.replace("--", "-")
    return out.strip("-")


def build_report(config: ReportConfig, log: Callable[[str], None] = print) -> Report:
    """Load, check and tabulate (no files written)."""
    bad = [f for f in config.formats if f not in FORMATS]
    if bad:
        raise ReportError(f"unknown format(s) {bad}: choose from {','.join(FORMATS)}")
    folders = [load_result_folder(p) for p in unique_folders(config.results, log)]
    if not folders and not config.paper_reference and not config.detection_eval:
        raise ReportError(
            "nothing to report: give --results DIR ... (or --paper-reference on for the paper's tables alone)"
        )
    if not folders:
        log("no --results given: the report holds the paper's published numbers only")
    paper = load_paper_numbers() if config.paper_reference else None
    groups = group_comparable(folders)
    warnings = [
        f"warning: {f.path} is not comparable with the other {g.title} results: {'; '.join(r)}"
        for g in groups
        for f, r in g.incomparable
    ]
    for w in warnings:
        log(w)
    sections = [_group_sections(g, paper) for g in groups] if folders else _paper_only_sections(paper) if paper else []
    if config.detection_eval:
        from supnerf_bench.report.detections import detection_tables

        # After the dataset sections: _figures pairs those with report.groups by position.
        sections.append(Section("As detections (nuScenes detection metrics)", detection_tables(config.detection_eval)))
    report = Report(config, folders, groups, sections, _runtime(config, folders, paper), warnings, paper, {})
    if config.exports and not folders:
        raise ReportError("--exports: give the --results folders the exports were made from")
    if folders:
        report.per_object, report.per_object_notes = per_object_tables(folders, config.exports, config.out)
    return report


def unique_folders(results: list, log: Callable[[str], None] = print) -> list[Path]:
    """``results`` with each folder once: a folder given twice (or by two paths, a link) is listed once,
    at its first place, with a note. Two rows of one folder would compare a run with itself."""
    seen: dict[Path, Path] = {}
    unique = []
    for given in results:
        path = Path(given)
        key = path.resolve()
        if key in seen:
            log(f"note: --results {path} is the folder {seen[key]} given before: reported once")
            continue
        seen[key] = path
        unique.append(path)
    return unique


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
                return write_claims_report(config.claims, config.out, config.formats, log)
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
    from supnerf_bench.fileio import OutputError

    if out.exists() and not out.is_dir():
        raise OutputError(f"{out} [--out]: is a file, not a folder")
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
            if "md" in config.formats:
                (tmp / "tables" / f"{t.name}.md").write_text(to_markdown(t))
            if "tex" in config.formats:
                (tmp / "tables" / f"{t.name}.tex").write_text(to_latex(t))
            if "csv" in config.formats:
                (tmp / "tables" / f"{t.name}.csv").write_text(to_csv(t))
        if "csv" in config.formats:
            long_metrics(report).to_csv(tmp / "tables" / "metrics_long.csv", index=False, float_format="%.6f")
            for t in report.per_object:
                to_frame(t).to_csv(tmp / "tables" / f"{t.name}.csv", index=False, float_format="%.6f")
        (tmp / "README.md").write_text(pages.readme(report, versions()))
        entry = ["README.md"]
        if "html" in config.formats:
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
