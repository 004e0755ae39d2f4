"""The claims package (supnerf_bench/claims/): the verdict rules' thresholds as one config, the rules on
hand-made numbers where test_report_claims.py does not reach, the quotes as package data, the plans."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from supnerf_bench.claims.base import claim_texts
from supnerf_bench.claims.registry import BY_ID, CLAIMS, priority
from supnerf_bench.claims.verdicts import (
    NOT_REPRODUCED,
    NOT_RUN,
    PARTLY,
    REPRODUCED,
    VerdictConfig,
    verdict_basin,
    verdict_depth,
    verdict_ff_vs_autorf,
    verdict_frames,
    verdict_freeze,
    verdict_invariance,
    verdict_shortcut,
)


def test_thresholds_round_trip_through_a_dict_and_json():
    c = VerdictConfig()
    assert VerdictConfig.from_dict(c.to_dict()) == c
    assert VerdictConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    changed = dataclasses.replace(c, floor_min_deg=5.0, frames_partly_share=0.4)
    assert VerdictConfig.from_dict(changed.to_dict()) == changed != c
    assert VerdictConfig.from_dict({"shortcut_min_gain": 0.2}).shortcut_min_gain == 0.2  # the rest: defaults
    with pytest.raises(ValueError, match="unknown verdict thresholds: basin"):
        VerdictConfig.from_dict({"basin": 1.0})
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.floor_min_deg = 1.0  # type: ignore[misc]


def test_the_defaults_are_the_page_s_rules():
    assert "a median of 3.5 deg (half the paper's 7)" in verdict_basin(0.4, 0.02, 7.5).rule
    assert "within 2 deg and the median TE within 10%" in verdict_invariance(0.5, 0.03, 8.0, 0.9).rule
    assert ">= 75% of the matched conditions: reproduced; >= 50%: partly" in verdict_frames(6, 7).rule


@pytest.mark.parametrize(
    "field, value, call, before, after",
    [
        ("floor_min_deg", 8.0, lambda c: verdict_basin(0.4, 0.02, 7.5, c), REPRODUCED, PARTLY),
        ("basin_min_removed", 0.5, lambda c: verdict_basin(0.4, 0.02, 7.5, c), REPRODUCED, PARTLY),
        ("depth_absolute_max_removed", 0.05, lambda c: verdict_depth(0.1, 0.5, c), REPRODUCED, PARTLY),
        ("frames_reproduced_share", 0.9, lambda c: verdict_frames(6, 7, c), REPRODUCED, PARTLY),
        ("flat_re_deg", 0.1, lambda c: verdict_invariance(0.5, 0.03, 8.0, 0.9, c), REPRODUCED, PARTLY),
        ("shortcut_min_gain", 0.5, lambda c: verdict_shortcut((10.12, 7.01), (9.22, 7.07), c), REPRODUCED, PARTLY),
        (
            "freeze_max_removed",
            0.01,
            lambda c: verdict_freeze({"nuscenes": (0.05, 0.0)}, c),
            REPRODUCED,
            NOT_REPRODUCED,
        ),  # noqa: E501
    ],
)
def test_changing_one_threshold_changes_that_verdict(field, value, call, before, after):
    default = VerdictConfig()
    assert call(default).verdict == before
    v = call(dataclasses.replace(default, **{field: value}))
    assert v.verdict == after
    assert v.rule != call(default).rule  # the rule prints the threshold it applies


def test_rules_print_the_thresholds_they_apply():
    c = dataclasses.replace(VerdictConfig(), floor_min_deg=4.0, basin_small_max_deg=30.0, flat_te_fraction=0.2)
    rule = verdict_basin(0.4, 0.02, 7.5, c).rule
    assert "a median of 4 deg." in rule and "starts of 5-30 deg" in rule and "half the paper's" not in rule
    assert "the median TE within 20%" in verdict_invariance(0.5, 0.03, 8.0, 0.9, c).rule


def test_verdicts_on_hand_made_numbers_not_covered_elsewhere():
    assert verdict_depth(0.1, math.nan).verdict == NOT_RUN
    v = verdict_basin(0.05, 0.0, 7.5)
    assert v.verdict == PARTLY and v.reason == "refinement does not help within 25 deg"
    # The ROI code not flat but at least twice as flat in TE as pixel corners: partly.
    v = verdict_invariance(3.0, 0.2, 3.0, 0.5)
    assert v.verdict == PARTLY and "though flatter" in v.reason
    ok, bad = (7.0, 88.0, 0.7, 6.0), (90.0, 88.0, 7.0, 6.0)
    assert verdict_ff_vs_autorf({"nuscenes": bad, "kitti": bad, "waymo": bad}).verdict == NOT_REPRODUCED
    v = verdict_ff_vs_autorf({"nuscenes": ok, "kitti": ok})  # a dataset not run: never all three
    assert v.verdict == PARTLY and v.reason == "not better on every dataset (some not run)"
    assert verdict_freeze({}).verdict == REPRODUCED  # vacuous: no dataset ran (the page shows "not run" first)


def test_every_claim_has_its_words_from_the_package_data():
    texts = claim_texts()
    assert sorted(texts) == [c.id for c in CLAIMS] == [str(k) for k in range(1, 9)]
    for c in CLAIMS:
        assert c.title and c.quotes and all(where and text for where, text in c.quotes)
    assert "initial rotation error to be below 25 degrees" in BY_ID["1"].quotes[0][1]


def test_run_order_priorities():
    runs = [
        {"claim": "1", "condition": {"axis": "random"}},
        {"claim": "1", "condition": {"axis": "vertical"}},
        {"claim": "2", "condition": {}},
        {"claim": "4", "condition": {}},
        {"claim": "7", "condition": {}},
        {"claim": "8", "condition": {}},
    ]
    assert [priority(r) for r in runs] == [3, 0, 2, 4, 1, 0]
