"""Per-object seeds: an object's random draws are the same whichever batch it is in.

One function for both protocols; each keeps the algorithm it always had (``scheme``), so the
random starts of run folders written before stay what they were and those folders still resume.
"""

from __future__ import annotations

import hashlib

import numpy as np

SEED_SCHEMES = ("toolkit", "release")


def object_seed(seed: int, object_id: str, scheme: str = "toolkit") -> int:
    """A generator seed for the object ``object_id`` of a run seeded ``seed``.

    ``toolkit``: numpy's ``SeedSequence`` of the seed and the id's bytes (a 32-bit state word);
    ``release``: the first 4 bytes of SHA-256 of ``"seed:object_id"``, little-endian, as a
    non-negative 31-bit integer (what ``torch.Generator.manual_seed`` of the release protocol takes).
    """
    if scheme == "toolkit":
        return int(np.random.SeedSequence([seed, *object_id.encode()]).generate_state(1)[0])
    if scheme == "release":
        return int.from_bytes(hashlib.sha256(f"{seed}:{object_id}".encode()).digest()[:4], "little") & 0x7FFFFFFF
    raise ValueError(f"seed scheme {scheme!r}: one of {', '.join(SEED_SCHEMES)}")
