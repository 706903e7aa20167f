"""The chapter-5 results against their regression bounds (tests/data/result_bounds.toml).

Every controller, sea states 1-6, thesis and realistic settings: a change that makes
any of them materially worse (max or RMS depth error, max pitch error, plane
saturation beyond the margin of tests/result_bounds.py, or no longer leaving the
surface) fails. The default suite runs seed 1 over 400 s, one test per sea state (12
cases each, in parallel over the cores); the full table (three seeds over 600 s, the
docs' numbers) is the slow test (``make test-full``). The docs' table is checked
against the data file.
"""

from __future__ import annotations

import math

import pytest

from tests import result_bounds as rb
from tools.reproduce import chapter5

BOUNDS = rb.load()


def _check(table: str, rows: list[dict], sea_state: int | None = None) -> None:
    bounds = {k: e for k, e in BOUNDS[table].items() if sea_state in (None, k[1])}
    assert {rb.key(r) for r in rows} == set(bounds)
    problems = [p for r in rows for p in rb.violations(bounds[rb.key(r)], r)]
    assert not problems, "\n".join(problems)


def test_every_controller_sea_state_and_setting_has_bounds_by_the_margin_rule() -> None:
    every = {(s, ss, c) for s in chapter5.SETTINGS for ss in rb.SEA_STATES for c in rb.CONTROLLERS}
    for table in ("suite", "full"):
        assert set(BOUNDS[table]) == every, table
        for entry in BOUNDS[table].values():
            for m in rb.METRICS:
                value, bound = entry["source"][m], entry["bound"][m]
                assert math.isfinite(value) and value >= 0.0
                # Written by the rule, never loosened by hand.
                assert bound == pytest.approx(max(1.25 * value, value + rb.FLOOR[m]), rel=1e-12)


def test_the_suite_cases_are_the_quick_run_at_sea_states_1_and_6() -> None:
    quick = set(chapter5.cases(quick=True))
    assert quick == set(rb.suite_cases((1, 6)))
    assert quick < set(rb.suite_cases())


@pytest.mark.parametrize("sea_state", rb.SEA_STATES)
def test_seed_1_stays_within_its_bounds(sea_state: int) -> None:
    _check("suite", rb.run_cases(rb.suite_cases((sea_state,))), sea_state)


@pytest.mark.slow
def test_the_full_table_stays_within_its_bounds() -> None:
    _check("full", chapter5.summary_rows(chapter5.run()))


def test_the_documented_table_is_the_bounds_source_and_within_the_bounds() -> None:
    documented = {rb.key(r): r for r in rb.documented_rows()}
    full = BOUNDS["full"]
    assert set(documented) == set(full)
    for k, entry in full.items():
        row = documented[k]
        assert row["submerged_after_settle"] == entry["submerged_after_settle"], k
        for m in rb.METRICS:
            # The reproduction prints 4 significant digits: half a unit of the 4th.
            assert row[m] == pytest.approx(entry["source"][m], rel=5e-4, abs=0.0), (k, m)
            assert row[m] <= entry["bound"][m], (k, m)
