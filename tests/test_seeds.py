"""The per-object seeds of both protocols: one function, each protocol's algorithm kept bit for bit."""

from __future__ import annotations

import pytest

from supnerf_bench.evaluation.seeds import object_seed


@pytest.mark.parametrize(
    "seed, object_id, scheme, expected",
    [
        # Values of the two functions this one replaced (bench/tto.py and bench/release_protocol.py): a change
        # here would give every old run folder other random starts, and their resumed runs other results.
        (0, "scene-0103/CAM_FRONT/abc", "seed-sequence", 2891357723),
        (7, "x", "seed-sequence", 2233767162),
        (0, "scene-0103/CAM_FRONT/abc", "sha256", 1731339126),
        (7, "x", "sha256", 1796579548),
    ],
)
def test_each_protocol_keeps_its_seeds(seed, object_id, scheme, expected):
    assert object_seed(seed, object_id, scheme) == expected


def test_seeds_differ_by_object_and_scheme_and_an_unknown_scheme_is_refused():
    assert object_seed(0, "a") != object_seed(0, "b")
    assert object_seed(0, "a", "seed-sequence") != object_seed(0, "a", "sha256")
    with pytest.raises(ValueError, match="seed scheme 'x'"):
        object_seed(0, "a", "x")
