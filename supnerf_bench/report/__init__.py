"""The report stage (``supbench report``): the paper's tables, plots and published numbers.

:mod:`.collect` loads and checks result folders, :mod:`.paper` the published numbers
(``paper_numbers.yaml``), :mod:`.tables` builds and writes the tables, :mod:`.plots` the figures,
:mod:`.pages` the README and index.html, and :mod:`.api` ties them together (:func:`write_report`).
"""

from supnerf_bench.report.api import ReportConfig, write_report
from supnerf_bench.report.collect import ReportError

__all__ = ["ReportConfig", "ReportError", "write_report"]
