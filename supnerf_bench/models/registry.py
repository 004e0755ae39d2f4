"""The model zoo's names: the methods and where their cards and demo checkpoints lie.

Kept free of torch so that the command line lists the methods without loading it; the
configurations themselves are built by :mod:`supnerf_bench.models.methods`.
"""

from __future__ import annotations

from pathlib import Path

# Model cards (models/<method>.yaml) and the demo checkpoints, at the repository's top level.
CARD_DIR = Path(__file__).resolve().parents[2] / "models"

METHODS = {
    "autorf": "AutoRF: encoder + NeRF decoder; random initial pose, refined by NeRF gradients only.",
    "autorf-fcos": "AutoRF with its initial pose from a monocular 3D detector (FCOS3D-format JSON).",
    "supnerf": "SUP-NeRF: encoder + iterative pose refiner + NeRF decoder, trained jointly.",
}

# How samples pass through the decoder (RenderConfig.sampling): here, so that `supbench run` lists them
# without loading torch.
SAMPLING_MODES = ("sphere", "packed", "box")

# State-dict entries that are buffers, not parameters (BatchNorm's statistics), and the per-instance
# training codes, which test time does not use.
_BUFFER_SUFFIXES = (".running_mean", ".running_var", ".num_batches_tracked")
_TRAINING_ONLY = ("shape_embedding.", "texture_embedding.")


def checkpoint_parameter_count(state: dict) -> int:
    """Parameters a model uses at test time, counted from its ``state_dict``: buffers and the
    per-instance training codes left out. Equal to counting the built model's ``named_parameters``
    (``tests/test_report.py`` checks it on the demo checkpoints), without building the model."""
    return sum(
        int(v.numel())
        for k, v in state.items()
        if not k.startswith(_TRAINING_ONLY) and not k.endswith(_BUFFER_SUFFIXES)
    )
