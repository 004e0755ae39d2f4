"""The paper's claims, tested on the embedded world (docs/claims.md).

One module per claim (``claim1.py`` ... ``claim8.py``), each a :class:`~supnerf_bench.claims.base.Claim`
holding its run plan (run by ``benchmarks/claims.py``) and its analysis; the verdict rules and their
thresholds in :mod:`~supnerf_bench.claims.verdicts`; the paper's words in ``quotes.yaml``; the page in
:mod:`~supnerf_bench.claims.page` (``supbench report --claims``). Import the submodules by their own paths.
"""
