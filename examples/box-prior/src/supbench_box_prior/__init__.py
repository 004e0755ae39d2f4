"""supbench-box-prior: an example method plugin for supnerf-bench (``supbench run --method box-prior``).

The package registers :func:`supbench_box_prior.spec.method_spec` under the entry point group
``supnerf_bench.methods`` (its ``pyproject.toml``); ``docs/adding-a-method.md`` of supnerf-bench walks
through it. Modules: :mod:`~supbench_box_prior.geometry` (the method itself, NumPy),
:mod:`~supbench_box_prior.checkpoint` (its file), :mod:`~supbench_box_prior.protocol` (how the run drives
it), :mod:`~supbench_box_prior.spec` (its zoo entry).
"""

from __future__ import annotations

__version__ = "0.1.0"
