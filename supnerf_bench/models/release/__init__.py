"""The authors' released SUP-NeRF / AutoRF-mix: networks, checkpoint reader, test-time pipeline.

* :mod:`.network` - the release's networks, module names matching its checkpoints.
* :mod:`.checkpoint` - :func:`load_release_checkpoint`, :func:`is_release_checkpoint`.
* :mod:`.config` - :class:`ReleaseProtocolConfig` (the test-time settings) and the iteration
  indexing (:func:`iteration_after_steps`).
* :mod:`.preprocess` - ROIs, masked crops, encoder inputs, render targets, lidar pixels
  (:class:`ReleaseInputs` -> :class:`~.preprocess.PreparedObjects`).
* :mod:`.refiner` - encoder codes, the random start pose, SUP-NeRF's pose refiner.
* :mod:`.rendering` - rays, sample depths, volume rendering, the loss.
* :mod:`.pipeline` - the optimisation loop :func:`run_release_protocol` (batched; equal to one
  object at a time), returning a :class:`ReleaseRun` (poses, codes, renders; the metrics are
  computed from it in :mod:`supnerf_bench.protocols.release`).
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
from supnerf_bench.models.release.config import ReleaseProtocolConfig, iteration_after_steps
from supnerf_bench.models.release.network import (
    ReleaseModel,
    ReleaseModelConfig,
    ReleaseSupNeRF,
    build_release_model,
)
from supnerf_bench.models.release.pipeline import ReleaseRun, run_release_protocol
from supnerf_bench.models.release.preprocess import ReleaseInputs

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
