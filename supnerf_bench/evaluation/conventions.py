"""The conventions every table, page and export shares, each defined once.

* Iterations: ``k`` is the number of AdamW steps of test-time optimisation after FF (0 is FF), in
  every protocol; a row's ``reported_iteration`` may count otherwise (the release's loop index).
* Names: ``FF`` for 0, ``<k>it`` otherwise (:func:`iteration_label`, :func:`parse_iteration`).
* Flips: a rotation error above :data:`FLIP_DEG` (90 degrees) means the box faces the wrong way;
  :data:`FRONT_BACK_FLIP_DEG` (150) is the narrower front/back confusion the claims page counts.
"""

from __future__ import annotations

import re

FLIP_DEG = 90.0  # a rotation error above this: the box faces the wrong way (a front/back flip, or worse)
FRONT_BACK_FLIP_DEG = 150.0  # a rotation error at least this large: the car's front taken for its back


def iteration_label(k: int) -> str:
    """``FF`` for 0, else ``<k>it`` (as the report's tables name iterations)."""
    return "FF" if k == 0 else f"{k}it"


def parse_iteration(text: str | int) -> int:
    """The iteration number of ``FF`` (0), ``20``, ``20it``: the names :func:`iteration_label` prints.
    A ``ValueError`` names the text otherwise."""
    value = str(text).strip()
    if value.lower() == "ff":
        return 0
    match = re.fullmatch(r"(\d+)(it)?", value, flags=re.IGNORECASE)
    if not match:
        raise ValueError(f"--iteration {text!r}: FF, or a number of test-time iterations such as 20 or 50it")
    return int(match.group(1))
