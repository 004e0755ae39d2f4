"""The run's progress bar (objects, with an ETA, moving inside a batch) and its batch sizes."""

from __future__ import annotations

import pytest

from supnerf_bench.protocols.registry import protocol_named
from supnerf_bench.run.config import RunConfig
from supnerf_bench.run.driver import ObjectProgress, batch_size_for
from supnerf_bench.run.engines import evaluate_batch

from .release_support import release_checkpoint


@pytest.mark.parametrize(
    ("protocol", "workers", "device", "todo", "expected"),
    [
        ("toolkit", None, "cpu", 30, 8),  # --batch-size as given
        ("toolkit", 2, "cpu", 3, 2),  # every worker gets a batch: ceil(3 / 2)
        ("toolkit", 2, "cpu", 30, 8),
        ("release", 1, "cpu", 30, 8),  # one process: the batch as given
        ("release", 2, "cpu", 30, 1),  # worker processes on a CPU: one object each
        ("release", 2, "cuda", 30, 8),  # on a GPU the gain is in the batch
    ],
)
def test_batch_size_for(protocol, workers, device, todo, expected):
    cfg = RunConfig.from_flat(method="supnerf", workers=workers, device=device, batch_size=8)
    assert batch_size_for(protocol_named(protocol), cfg, todo) == expected


def test_object_progress_moves_inside_a_batch_and_ends_at_the_total():
    bar = ObjectProgress(5, "run", enabled=False)
    chunks = [[0, 1, 2, 3], [4]]
    advance = bar.within_batch(chunks)
    seen = []
    for share in (0.25, 0.5, 0.5, 1.0):  # a repeated share adds nothing
        advance(0, share)
        seen.append(bar.done)
    assert seen == [1.0, 2.0, 2.0, 4.0]
    bar.batch_done(4)
    assert bar.done == 4.0
    bar.batch_done(1)  # a batch whose engine reported nothing: all of it when its results arrive
    assert bar.done == 5.0 == bar.finished
    bar.close()


@pytest.mark.parametrize("protocol", ["toolkit", "release"])
def test_each_protocol_reports_its_batch_advancing(protocol, nuscenes_table, tiny_ckpt):
    from supnerf_bench.fileio import read_checkpoint

    ckpt = tiny_ckpt if protocol == "toolkit" else release_checkpoint("autorfmix")
    method = "supnerf" if protocol == "toolkit" else "autorf"
    cfg = RunConfig.from_flat(method=method, data=str(nuscenes_table), checkpoint=str(ckpt), iters=3, record=(0, 3))
    predictor = protocol_named(protocol).load(cfg, read_checkpoint(ckpt))
    shares: list[float] = []
    rows, _ = evaluate_batch(predictor, protocol, [0, 1], frozenset(), shares.append)
    assert len(rows) == 4
    assert shares == sorted(shares) and shares[-1] == pytest.approx(1.0) and 0 <= shares[0] < 1
    if protocol == "release":  # once per loop iteration of the release's loop (3 steps: indices 0..3)
        assert len(shares) == predictor.pcfg.num_iters
    else:  # at each recorded iteration
        assert shares == [0.0, 1.0]
