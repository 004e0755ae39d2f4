"""From result folders to a :class:`~supnerf_bench.report.model.Report` (no files written but the
figures): the sections of each dataset and split (the main, spread, ablation and not-comparable tables
with their captions, claim 8's headline sentence), the paper's tables alone when there are no results,
the run-time table (:mod:`.runtime`), and the figures and per-object pages (:func:`_figures`).

After :mod:`.model` (the types), :mod:`.collect` (loading and checking the folders), :mod:`.paper` and
:mod:`.tables`; before :mod:`.publishing`, which calls :func:`build_report`, draws the figures into its
temporary folder and writes the pages (:mod:`.pages`) and the tables.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pandas as pd

from supnerf_bench.evaluation.summary import error_distribution
from supnerf_bench.report.collect import (
    DATASET_LABELS,
    DATASET_ORDER,
    DatasetGroup,
    ReportError,
    ResultFolder,
    group_comparable,
    load_result_folder,
    unique_labels,
)
from supnerf_bench.report.model import FORMATS, OBJECT_COLUMNS, Report, ReportConfig, ReportFigure, Section
from supnerf_bench.report.objects import per_object_tables, write_object_page
from supnerf_bench.report.paper import PaperNumbers, PaperRow, load_paper_numbers
from supnerf_bench.report.runtime import _runtime
from supnerf_bench.report.tables import (
    METRICS,
    PAPER_ITERATIONS,
    distribution_table,
    iteration_name,
    metric_table,
    shown_iterations,
)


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
    bad = [f for f in config.format if f not in FORMATS]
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
