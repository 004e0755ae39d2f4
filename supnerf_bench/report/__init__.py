"""The report stage (``supbench report``): the paper's tables, plots and published numbers.

:mod:`.collect` loads and checks result folders, :mod:`.paper` the published numbers
(``paper_numbers.yaml``), :mod:`.tables` builds and writes the tables, :mod:`.plots` the figures.
:mod:`.model` holds the report's types, :mod:`.build` makes a :class:`~.model.Report` of the folders
(:mod:`.runtime` its run-time table), :mod:`.pages` writes the README and index.html, and
:mod:`.publishing` writes the report folder (:func:`write_report`).
"""

from supnerf_bench.report.collect import ReportError
from supnerf_bench.report.model import ReportConfig
from supnerf_bench.report.publishing import write_report

__all__ = ["ReportConfig", "ReportError", "write_report"]
