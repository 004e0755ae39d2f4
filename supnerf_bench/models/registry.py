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
