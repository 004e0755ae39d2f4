"""The qualitative grid's objects: evenly spaced quantiles of FF RE, never a chosen few."""

from __future__ import annotations

import pandas as pd

from supnerf_bench.report.plots import grid_objects


def test_grid_takes_the_best_the_middle_and_the_worst():
    errors = pd.Series({"a": 5.0, "b": 1.0, "c": 100.0, "d": 3.0, "e": 50.0, "f": 2.0, "g": 7.0, "h": 9.0})
    # Sorted: b 1, f 2, d 3, a 5, g 7, h 9, e 50, c 100; positions 0, 3.5 -> 4 (half to even), 7.
    assert grid_objects(errors, n=3) == ["b", "g", "c"]
    assert grid_objects(errors, n=2) == ["b", "c"]


def test_grid_of_few_objects_shows_them_all_in_error_order():
    assert grid_objects(pd.Series({"z": 4.0, "y": 0.5, "x": 2.0}), n=6) == ["y", "x", "z"]


def test_grid_ties_are_ordered_by_id_and_missing_errors_come_last():
    errors = pd.Series({"x": 1.0, "a": 1.0, "m": float("inf")})
    assert grid_objects(errors, n=6) == ["a", "x", "m"]
