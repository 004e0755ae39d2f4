"""The authors' released SUP-NeRF / AutoRF-mix: networks, checkpoint reader, test-time pipeline.

* :mod:`.network` - the release's networks, module names matching its checkpoints.
* :mod:`.checkpoint` - :func:`load_release_checkpoint`, :func:`is_release_checkpoint`.
* :mod:`.pipeline` - the release's test-time protocol as functional steps and
  :func:`run_release_protocol` (batched; equal to one object at a time).
* :mod:`.rotations` - pytorch3d's axis-angle conversions, both behaviours.

Reference: ``../shared/release/FORMAT.md`` (checkpoint format and pipeline, with the release's
file:line citations) and the fixture of ``../shared/release/README.md``.
"""

from supnerf_bench.models.release.checkpoint import (
    ReleaseCheckpoint,
    ReleaseCheckpointError,
    detect_arch,
    is_release_checkpoint,
    load_release_checkpoint,
)
from supnerf_bench.models.release.network import (
    ReleaseModel,
    ReleaseModelConfig,
    ReleaseSupNeRF,
    build_release_model,
)
from supnerf_bench.models.release.pipeline import (
    ReleaseInputs,
    ReleaseProtocolConfig,
    ReleaseRun,
    iteration_after_steps,
    run_release_protocol,
)

__all__ = [
    "ReleaseCheckpoint",
    "ReleaseCheckpointError",
    "ReleaseInputs",
    "ReleaseModel",
    "ReleaseModelConfig",
    "ReleaseProtocolConfig",
    "ReleaseRun",
    "ReleaseSupNeRF",
    "build_release_model",
    "detect_arch",
    "is_release_checkpoint",
    "iteration_after_steps",
    "load_release_checkpoint",
    "run_release_protocol",
]
