"""Run work items as Ray tasks (the optional ``ray`` extra), beside the process pools of :mod:`.parallel`.

Curation maps its work units over it (``supbench curate --engine ray``), the run stage its chunks
of objects (``supbench run --engine ray``, GPU tasks where asked). Connects to the cluster named by
``RAY_ADDRESS`` when set, else starts a local Ray instance. Each task writes its own shard exactly
as a local worker would, so the output is the same whichever engine ran it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import Any

# Set once this process has connected to Ray. Ray's shutdown leaves its gRPC threads running
# (the GCS client, event engines, the lifeguard), and the process can crash when they race
# with the C++ static destructors at exit: the command line then ends its process without
# running them (see supnerf_bench.cli.main).
RAY_CONNECTED = False


def run_on_ray(
    fn: Callable[[Any], Any], items: list[Any], num_cpus: int | None = None, num_gpus_per_task: float = 0.0
) -> Iterator[Any]:
    """Yield ``fn(item)`` for each item, in input order, computed by Ray tasks (GPU tasks if asked)."""
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("--engine ray needs Ray: pip install 'supnerf-bench[ray]'") from exc
    global RAY_CONNECTED
    RAY_CONNECTED = True
    started = False
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        ray.init(address=address, num_cpus=None if address else num_cpus, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_gpus=num_gpus_per_task)(fn) if num_gpus_per_task else ray.remote(fn)
        refs = [remote.remote(item) for item in items]
        for ref in refs:
            try:
                yield ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                # The task's own exception (a bad record: CurationError), as the local engine
                # raises it, not Ray's wrapper with the remote traceback in its message.
                cause = getattr(exc, "cause", None)
                if isinstance(cause, Exception):
                    raise cause from None
                raise
    finally:
        if started:
            ray.shutdown()
