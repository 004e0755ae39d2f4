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
    "codenerf": "CodeNeRF: NeRF decoder alone (an auto-decoder: per-instance codes, their mean at test time).",
    "pnet": "PNet: encoder + SUP-NeRF's pose refiner trained alone (E + P); the start pose of the +PNet methods.",
    "autorf-pnet": "AutoRF (E + D) started from a separately trained pose network (the paper's AutoRF+PNet).",
    "codenerf-pnet": "CodeNeRF (D) started from a separately trained pose network (the paper's CodeNeRF+PNet).",
}

# Methods that run another method's network from another start: the network whose checkpoint they read
# (and whose demo checkpoint is theirs), and the start (--init) they default to.
NETWORK_OF = {"autorf-fcos": "autorf", "autorf-pnet": "autorf", "codenerf-pnet": "codenerf"}
START_OF = {"autorf-fcos": "detections", "autorf-pnet": "pose-network", "codenerf-pnet": "pose-network"}
# The pose network --init pose-network uses when --pose-network is not given.
DEMO_POSE_NETWORK = "pnet-demo.pt"


def network_of(method: str) -> str:
    """The method whose network (and checkpoint) ``method`` runs: itself, or the one it starts differently."""
    return NETWORK_OF.get(method, method)


# Methods from other packages: an entry point of this group names a callable returning a
# supnerf_bench.protocols.registry.MethodSpec (docs/adding-a-method.md).
ENTRY_POINT_GROUP = "supnerf_bench.methods"


def plugin_entry_points() -> dict[str, object]:
    """The installed packages' method entry points by name (nothing of them imported)."""
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def method_names() -> list[str]:
    """Every method ``supbench run --method`` accepts: the built-in ones, then the plugins', sorted."""
    return sorted(METHODS) + sorted(n for n in plugin_entry_points() if n not in METHODS)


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
