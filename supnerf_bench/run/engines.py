"""Where a run's batches are computed: in this process, in spawned worker processes, or as Ray tasks.

Every engine runs :func:`evaluate_batch` on the same batches (decide each object's start, predict,
score with the one evaluator), and the driver writes the parts, so the results table is the same
whichever engine computed it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from functools import partial
from typing import Any

from supnerf_bench.evaluation.evaluator import Render, score_batch
from supnerf_bench.evaluation.rows import ResultRow
from supnerf_bench.evaluation.starts import decide_starts
from supnerf_bench.protocols.base import Predictor, Progress

BatchResult = tuple[list[ResultRow], list[Render]]


def evaluate_batch(
    predictor: Predictor,
    protocol: str,
    indices: list[int],
    render_ids: frozenset[str],
    progress: Progress | None = None,
    match_radius: float = 2.0,
    match_rule: str = "centre",
) -> BatchResult:
    """Result rows and renders of the table rows ``indices`` as one batch: starts (per object, detections
    matched within ``match_radius`` metres), prediction, scores."""
    rows = [predictor.table.rows[i] for i in indices]
    starts = decide_starts(rows, predictor.init, predictor.detections, match_radius, match_rule)
    estimates = predictor.predict(indices, starts, progress)
    return score_batch(rows, estimates, predictor.method, protocol, render_ids)


# A worker process or a Ray worker (prepared there, once) keeps the loaded predictor for the next
# batches of the same run: keyed by the configuration and the checkpoint's content, so a checkpoint
# retrained at the same path between two runs is loaded again (one run per worker at a time).
_WORKER_RUNS: dict = {}


def evaluate_batch_task(item: tuple) -> BatchResult:
    """One batch in a worker: ``item = (protocol name, RunConfig, checkpoint SHA-256, indices, render ids)``.

    The worker reads the checkpoint itself and refuses one whose SHA-256 is not the one the run
    fingerprinted (a file replaced after the run started would otherwise be evaluated under the old hash).
    """
    from supnerf_bench.fileio import read_checkpoint
    from supnerf_bench.protocols.base import checkpoint_path
    from supnerf_bench.protocols.registry import protocol_named

    name, cfg, sha256, indices, render_ids = item
    key = (cfg, sha256)
    if key not in _WORKER_RUNS:
        _WORKER_RUNS.clear()
        c = cfg.common
        checkpoint = read_checkpoint(checkpoint_path(c.checkpoint), trust=c.trust_checkpoint)
        if checkpoint.sha256 != sha256:
            raise ValueError(
                f"{checkpoint.path}: changed since this run started (its SHA-256 is no longer {sha256[:12]}...): "
                "rerun when it no longer changes"
            )
        _WORKER_RUNS[key] = protocol_named(name, c.method).load(cfg, checkpoint)
    c = cfg.common
    return evaluate_batch(
        _WORKER_RUNS[key], name, indices, render_ids, match_radius=c.match_radius, match_rule=c.match_rule
    )


def evaluate_batches(
    predictor: Predictor,
    protocol: str,
    cfg: Any,
    checkpoint_sha256: str,
    batches: list[list[int]],
    render_ids: frozenset[str],
    progress: Callable[[int, float], None] | None = None,
) -> Iterator[BatchResult]:
    """Result rows and renders of each batch, in order, whichever engine computes them.

    ``progress(i, share)``: the share of batch ``i`` done, as it advances where the batch runs in this
    process (other engines report nothing before a batch's results arrive). ``engine="ray"`` runs each
    batch as a Ray task (``workers``: CPUs of a local Ray instance started when none is running; one GPU
    per task on CUDA); the local engine with ``workers`` N > 1 runs them in N processes of one thread
    each (on a CPU, where the gain is in the cores, not in the batch); else in this process.
    """
    c = cfg.common
    items = [(protocol, cfg, checkpoint_sha256, indices, frozenset(render_ids)) for indices in batches]
    if c.engine == "ray":
        from supnerf_bench.ray_engine import run_on_ray

        gpus = 1.0 if str(c.device).startswith("cuda") else 0.0
        return run_on_ray(evaluate_batch_task, items, num_cpus=c.workers, num_gpus_per_task=gpus)
    if (c.workers or 1) > 1 and len(batches) > 1 and c.device == "cpu":
        from supnerf_bench.parallel import map_in_order, tune_torch_worker_process

        # Fresh interpreters, not forks of this one (whose OpenMP threads a fork would deadlock on):
        # each worker loads the run once, from the same files, for all its batches.
        return map_in_order(
            evaluate_batch_task,
            items,
            workers=min(c.workers or 1, len(batches)),
            progress=False,
            start_method="spawn",
            initializer=tune_torch_worker_process,
        )
    return (
        evaluate_batch(
            predictor,
            protocol,
            indices,
            render_ids,
            None if progress is None else partial(progress, i),
            match_radius=c.match_radius,
            match_rule=c.match_rule,
        )
        for i, indices in enumerate(batches)
    )
