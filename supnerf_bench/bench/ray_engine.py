"""``supbench run --engine ray``: the batches of a run as Ray tasks (the optional ``ray`` extra).

Each task evaluates one batch with :func:`supnerf_bench.bench.runner.evaluate_chunk`, the code
the local engine runs, and returns its result rows; the driver writes the parts in order, so
the results table is the local engine's. A worker process loads the checkpoint and the table
once and keeps them for the next batches of the same run.
"""

from __future__ import annotations

from collections.abc import Iterator

from supnerf_bench.curation.ray_engine import run_on_ray

_CONTEXTS: dict = {}


def _chunk_task(item: tuple) -> tuple[list, list]:
    from supnerf_bench.bench.runner import evaluate_chunk, prepare_run

    spec, chunk, render_ids = item
    if spec not in _CONTEXTS:
        _CONTEXTS.clear()  # one run per worker at a time
        _CONTEXTS[spec] = prepare_run(spec)
    return evaluate_chunk(_CONTEXTS[spec], chunk, render_ids)


def evaluate_chunks_on_ray(spec, chunks: list[list[int]], render_ids: frozenset[str],
                           workers: int | None = None) -> Iterator[tuple[list, list]]:
    """Yield ``evaluate_chunk``'s ``(rows, renders)`` for each batch of table rows, in order.

    ``workers``: CPUs of the local Ray instance started when none is running (ignored on a
    cluster named by ``RAY_ADDRESS``). With ``spec.device`` on CUDA every task takes one GPU.
    """
    items = [(spec, chunk, frozenset(render_ids)) for chunk in chunks]
    gpus = 1.0 if str(spec.device).startswith("cuda") else 0.0
    yield from run_on_ray(_chunk_task, items, num_cpus=workers, num_gpus_per_task=gpus)
