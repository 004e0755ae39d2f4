"""The process settings of supnerf_bench.parallel: a worker's are its own, a caller's come back."""

from __future__ import annotations

import torch
from threadpoolctl import threadpool_info

from supnerf_bench.parallel import single_threaded


def _blas_threads() -> set[int]:
    return {lib["num_threads"] for lib in threadpool_info() if lib.get("user_api") == "blas"}


def test_single_threaded_restores_the_callers_thread_counts():
    before_torch, before_blas = torch.get_num_threads(), _blas_threads()
    torch.set_num_threads(2)
    try:
        with single_threaded():
            assert torch.get_num_threads() == 1
            assert _blas_threads() <= {1}
        assert torch.get_num_threads() == 2
        assert _blas_threads() == before_blas
    finally:
        torch.set_num_threads(before_torch)


def test_the_world_generator_leaves_the_callers_threads(tmp_path, monkeypatch):
    """synth.generate used to set one thread for the rest of the process (a later run of the
    release protocol then used one core)."""
    from supnerf_bench.synth import generate as gen
    from supnerf_bench.synth import pred_det3d

    seen = []

    def writer(*_args, **_kwargs) -> dict:
        seen.append(torch.get_num_threads())
        return {}

    monkeypatch.setattr(gen, "_writers", lambda: {"nuscenes": writer})
    monkeypatch.setattr(pred_det3d, "write_world_pred_det3d", lambda *_a: 0)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        gen.generate_world(tmp_path / "w", datasets=("nuscenes",), progress=False)
        assert seen == [1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(threads)
