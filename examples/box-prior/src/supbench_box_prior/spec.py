"""The method's entry in the zoo: the :class:`~supnerf_bench.protocols.registry.MethodSpec` that the entry
point ``box-prior`` of the group ``supnerf_bench.methods`` names (``pyproject.toml``)."""

from __future__ import annotations

from pathlib import Path

from supnerf_bench.protocols.registry import MethodSpec

from supbench_box_prior.checkpoint import DEFAULTS, METHOD
from supbench_box_prior.protocol import BoxPriorProtocol

#: The checkpoint ``supbench run --method box-prior`` uses without ``--checkpoint``: the defaults, no
#: fitted prior (``python -m supbench_box_prior write-checkpoint`` writes it again, equal in content).
DEFAULT_CHECKPOINT = Path(__file__).with_name("box-prior.pt")

CARD = {
    "name": "Box prior",
    "what": (
        "A geometric baseline without a network: each object's 3D box, of its known size, placed so that its "
        "projection has the height and centre of the target mask's 2D box; painted with the mask's mean colour."
    ),
    "assumptions": [
        "the box size wlh is known (as every method of the zoo is given it)",
        "the 2D mask box spans the whole object (untruncated; an occluded or cut mask places it too far)",
        "a level camera: the box stands upright with its z axis along the camera's -y",
        "without a start rotation (--init random) the car faces the camera along its ray",
        "nothing is optimised at test time: every recorded iteration repeats FF",
    ],
    "parameters": {"depth_scale": "height-to-depth prior multiplying the placed distance (fit_depth_scale)"},
    "defaults": DEFAULTS["defaults"],
    "paper": None,
}


def method_spec() -> MethodSpec:
    """The box-prior method: its one protocol, default checkpoint and model card."""
    return MethodSpec(
        name=METHOD,
        description="Box prior: a box of known size placed from its 2D mask box (depth from height); no network.",
        protocols=(BoxPriorProtocol(),),
        default_checkpoint=DEFAULT_CHECKPOINT,
        card=CARD,
    )
