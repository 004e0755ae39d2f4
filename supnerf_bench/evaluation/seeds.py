"""Per-object seeds: an object's random draws are the same whichever batch it is in.

One function, two algorithms (``scheme``), each kept bit for bit because the random starts of the
protocols that use them must not move: ``seed-sequence`` (the toolkit protocol's random starts and
perturbations) and ``sha256`` (the release protocol's generators).
"""

from __future__ import annotations

import hashlib

import numpy as np

SEED_SCHEMES = ("seed-sequence", "sha256")


def object_seed(seed: int, object_id: str, scheme: str = "seed-sequence") -> int:
    """A generator seed for the object ``object_id`` of a run seeded ``seed``.

    ``seed-sequence``: numpy's ``SeedSequence`` of the seed and the id's bytes (a 32-bit state word);
    ``sha256``: the first 4 bytes of SHA-256 of ``"seed:object_id"``, little-endian, as a
    non-negative 31-bit integer (what ``torch.Generator.manual_seed`` takes).
    """
    if scheme == "seed-sequence":
        return int(np.random.SeedSequence([seed, *object_id.encode()]).generate_state(1)[0])
    if scheme == "sha256":
        return int.from_bytes(hashlib.sha256(f"{seed}:{object_id}".encode()).digest()[:4], "little") & 0x7FFFFFFF
    raise ValueError(f"seed scheme {scheme!r}: one of {', '.join(SEED_SCHEMES)}")
