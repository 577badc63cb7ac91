"""The terminal tables fit 100 columns without wrapping a cell, with every method's row."""

from __future__ import annotations

import io
import math

import pytest
from rich.console import Console

from ucmesl_cli.experiments.methods import METHODS
from ucmesl_cli.experiments.tables import table1, table2


def _render(table, width: int) -> list[str]:
    buf = io.StringIO()
    Console(file=buf, width=width, color_system=None).print(table)
    return [line.rstrip() for line in buf.getvalue().splitlines()]


def _stat(mean, spread):
    return {"mean": mean, "std": spread, "ci": [mean - spread, mean + spread], "n": 30}


def _results():
    # the widest numbers each column can show: TTFV of a whole paper mission, negative CIs
    return [{"method": m, "family": "rubble", "degradation": "low", "n": 30,
             "victims": _stat(2.41, 10.41), "ttfv": _stat(600.0, 123.4),
             "hazard": _stat(0.072, 0.119), "coverage": _stat(0.813, 0.064),
             "collisions": _stat(10.13, 10.35), "found_fraction": 1.0} for m in METHODS]


def _robustness():
    return [{"method": m, "family": "rubble", "degradation": lv, "n": 30, "delta": -0.123,
             "ci": [-0.456, 0.789], "difference": -1.25, "difference_ci": [-2.5, 12.0]}
            for lv in ("low", "medium", "high") for m in METHODS]


@pytest.mark.parametrize("make", [lambda: table1(_results(), "low", 600.0)[0],
                                  lambda: table2(_robustness())])
def test_fits_100_columns_without_wrapping(make):
    narrow, wide = _render(make(), 100), _render(make(), 300)
    assert max(len(line) for line in narrow) <= 100
    # a wrapped cell would add lines at 100 columns that 300 columns do not need
    table_lines = [ln for ln in narrow if "│" not in ln]
    assert len(narrow) == len(wide), "a cell wraps at 100 columns"
    assert table_lines


def test_table2_shows_delta_and_the_paired_difference():
    lines = _render(table2(_robustness()), 200)
    text = "\n".join(lines)
    assert "-0.123 [-0.456,0.789]" in text
    assert "-1.25 [-2.50,+12.00]" in text
    assert "UC-MESL (learned)" in text


def test_table2_undefined_delta_is_a_dash():
    rows = [{"method": "ppo", "family": "flood", "degradation": "high", "n": 3,
             "delta": math.nan, "ci": [math.nan, math.nan], "difference": -0.5,
             "difference_ci": [-1.0, 0.0]}]
    text = "\n".join(_render(table2(rows), 200))
    assert "– [–,–]" in text and "-0.50 [-1.00,+0.00]" in text


def test_compact_table1_fits_80_columns_one_line_per_method():
    lines = _render(table1(_results(), "low", 600.0, compact=True)[0], 80)
    assert max(len(line) for line in lines) <= 80
    rows = [ln for ln in lines if ln.count("±") and "mean ± std" not in ln]
    # every method's five numbers on one line (a long name may wrap, a number never)
    assert len(rows) == len(METHODS) and all(ln.count("±") == 5 for ln in rows), lines
    assert all(ln.rstrip().endswith("%") for ln in rows)
    assert not any("[" in ln for ln in rows)  # no CI cells
    assert "95% CIs left out" in " ".join(" ".join(lines).split())


def test_the_tables_console_widens_a_log_and_compacts_a_narrow_terminal(monkeypatch):
    from rich import console as rich_console

    from ucmesl_cli.cli.common import table_console

    monkeypatch.setenv("COLUMNS", "80")
    out, compact = table_console()  # pytest's capture: not a terminal
    assert out.width == 100 and compact is False
    monkeypatch.setattr(rich_console.Console, "is_terminal", property(lambda self: True))
    out, compact = table_console()
    assert out.width == 80 and compact is True
    monkeypatch.setenv("COLUMNS", "120")
    out, compact = table_console()
    assert out.width == 120 and compact is False
