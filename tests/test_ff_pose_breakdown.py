"""``benchmarks/ff_pose.py --by``: FF RE per bin of a view property, on errors whose answer is known."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "ff_pose.py"


def _ff_pose():
    spec = importlib.util.spec_from_file_location("ff_pose", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_breakdown_by_crop_side_bins_medians_and_flips():
    ff = _ff_pose()
    # Three small crops (50-59 px) with RE 2, 4, 170 and two large ones (250 px) with RE 1, 3.
    rows = [{"crop_box": [0, 0, side, side]} for side in (50, 55, 59, 250, 250)]
    errors = {"FF RE": torch.tensor([2.0, 4.0, 170.0, 1.0, 3.0])}
    lines = ff.breakdown(errors, rows, "crop_side")
    assert lines[1] == "    0-60: 3 views, median 4.0, flips 33 %"
    assert lines[2] == "    >= 200: 2 views, median 2.0, flips 0 %"
    assert len(lines) == 3


def test_breakdown_says_when_the_table_lacks_the_property():
    ff = _ff_pose()
    lines = ff.breakdown({"FF RE": torch.tensor([5.0])}, [{"occlusion": None}], "occlusion")
    assert lines[-1] == "    (not recorded by this table)"
    focal = ff.view_property([{"K": [721.5, 0, 600, 0, 721.5, 180, 0, 0, 1]}], "focal")
    assert focal.tolist() == [721.5]
