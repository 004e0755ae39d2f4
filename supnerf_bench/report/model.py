"""The report's types and constants: what ``supbench report`` reads (:class:`ReportConfig`) and what
its pages show (:class:`Report`: its :class:`Section` per dataset and split, their tables and
:class:`ReportFigure`), with the names of the files it owns (:data:`FILE_LIST`, :data:`TMP_PREFIX`).

The first of the report's parts, beside :mod:`.collect` (the result folders) and :mod:`.tables`: after it,
:mod:`.build` fills a :class:`Report` from result folders (:mod:`.runtime` its run-time table), then
:mod:`.publishing` writes the report folder, with :mod:`.pages` its README and index.html.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from supnerf_bench.report.collect import DatasetGroup, ResultFolder
from supnerf_bench.report.paper import PaperNumbers
from supnerf_bench.report.tables import Table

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
    """What ``supbench report`` reads and writes. Its options are declared in
    :class:`supnerf_bench.command_options.ReportOptions` (the command line, the API's keywords, ``--config``
    files, the docs' table), under the same names: ``api.report`` passes them on field by field, and a test
    checks that the two classes have the same fields (``plots``: this class only, for the tests' speed)."""

    results: list[Path] = field(default_factory=list)
    out: Path = Path("reports")
    format: tuple[str, ...] = FORMATS  # noqa: A003 (the option --format)
    paper_reference: bool = True
    runtime: Path | None = None  # a CSV of benchmarks/runtime.py (RUNTIME_COLUMNS); else from the results
    plots: bool = True
    detection_eval: list[Path] = field(default_factory=list)  # metrics files of `supbench evaluate-detections`
    claims: Path | None = None  # a folder of benchmarks/claims.py: write the Claims page instead (claims/page.py)
    exports: list[Path] = field(default_factory=list)  # mesh exports of the runs: linked from the per-object rows

    def __post_init__(self) -> None:
        # Lists as the stages read them, whether a list, a tuple (the declared options) or one path was given.
        self.results = list(self.results)
        self.detection_eval = list(self.detection_eval)
        self.exports = [Path(p) for p in self.exports]
        self.format = tuple(self.format)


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
