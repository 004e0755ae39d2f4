"""The report's spread table: medians, quartiles and the flip share beside the means (known answers)."""

from __future__ import annotations

import pandas as pd
import pytest

from supnerf_bench.evaluation.summary import error_distribution
from supnerf_bench.report.tables import distribution_table, to_markdown


def _results() -> pd.DataFrame:
    # Three objects nearly right and one flipped (RE 100 deg) at FF; all right after 50 iterations.
    return pd.DataFrame(
        {
            "iteration": [0, 0, 0, 0, 50, 50, 50, 50],
            "rot_error_deg": [1.0, 2.0, 3.0, 100.0, 1.0, 1.0, 2.0, 2.0],
            "trans_error_m": [0.1, 0.2, 0.3, 4.0, 0.1, 0.1, 0.1, 0.1],
        }
    )


def test_error_distribution_known_answers():
    d = error_distribution(_results())
    ff = d[0]
    assert ff["objects"] == 4
    assert ff["re_mean"] == pytest.approx(26.5) and ff["re_median"] == pytest.approx(2.5)
    # Linear interpolation: Q1 at position 0.75 between 1 and 2, Q3 at 2.25 between 3 and 100.
    assert ff["re_q1"] == pytest.approx(1.75) and ff["re_q3"] == pytest.approx(27.25)
    assert ff["flipped"] == pytest.approx(0.25)
    assert ff["te_median"] == pytest.approx(0.25) and ff["te_mean"] == pytest.approx(1.15)
    assert d[50]["flipped"] == 0.0 and d[50]["re_median"] == pytest.approx(1.5)


def test_an_re_of_exactly_90_degrees_is_not_a_flip():
    d = error_distribution(pd.DataFrame({"iteration": [0, 0], "rot_error_deg": [90.0, 90.01], "trans_error_m": [0, 0]}))
    assert d[0]["flipped"] == pytest.approx(0.5)


def test_spread_table_rows_per_method_and_iteration():
    t = distribution_table("spread_x", "x", [("SUP-NeRF", error_distribution(_results()))], (0, 20, 50))
    assert [r.label for r in t.rows] == ["SUP-NeRF", "SUP-NeRF"]  # 20it not recorded: no row
    md = to_markdown(t)
    assert "| SUP-NeRF | FF | 4 | 26.50 | 2.50 | 1.75-27.25 | 1 of 4 (25%) | 1.15 | 0.25 |" in md
    assert "| SUP-NeRF | 50it | 4 | 1.50 | 1.50 |" in md
    assert "**" not in md  # spreads are never ranked
