"""The chapter-5 results against their regression bounds (tests/data/result_bounds.toml).

Every controller, sea states 1-6, thesis and realistic settings: a change that makes
any of them materially worse (max or RMS depth error, max pitch error, plane
saturation beyond the margin of tests/result_bounds.py, or no longer leaving the
surface) fails. The default suite runs seed 1 over 400 s, one test per sea state (12
cases each, in parallel over the cores); the full table (20 seeds over 600 s, the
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


def _row(**metrics: float) -> dict:
    base = {m: 1.0 for m in rb.METRICS}
    return {"controller": "pid", "submerged_after_settle": True, **base, **metrics}


def test_a_case_the_nudges_move_is_chaotic_and_bounded_by_its_worst_run() -> None:
    nominal = _row()
    # Within 1 % (and the floors): the nominal run is the source.
    steady = rb.ensemble_row(nominal, [_row(max_depth_error_ft=1.009), _row()])
    assert steady == nominal and "chaotic" not in steady
    # 0 % saturation moved by the floor (0.1 %) is not chaos; by more it is.
    assert "chaotic" not in rb.ensemble_row(
        _row(plane_saturation_pct=0.0), [_row(plane_saturation_pct=0.1)]
    )
    moved = rb.ensemble_row(
        nominal,
        [_row(rms_depth_error_ft=1.5), _row(max_pitch_error_deg=0.5, plane_saturation_pct=2.0)],
    )
    assert moved["chaotic"] is True
    assert [moved[m] for m in rb.METRICS] == [1.0, 1.5, 1.0, 2.0]  # the worst of each
    surfaced = {**_row(), "submerged_after_settle": False}
    assert rb.ensemble_row(nominal, [surfaced])["submerged_after_settle"] is False


def test_a_chaotic_full_row_is_bounded_by_its_seeds_nudged_summaries(monkeypatch) -> None:
    """Only the chosen cells are flown, each of their seeds nudged by every k, and each
    k's runs are summarised as the table is before the worst is taken."""
    chosen = ("realistic", 4, "lqi")
    flown: list[tuple[chapter5.Case, int]] = []

    def fake_runs(todo, nudges):
        rows = []
        for case in todo:
            for k in nudges:
                flown.append((case, k))
                metrics = {m: 1.0 for m in rb.METRICS} | {
                    "mean_depth_offset_ft": 0.0,
                    "plane_rate_rms_deg_s": 0.0,
                    "plane_tv_deg_per_min": 0.0,
                    "hf_power_ratio": 0.0,
                    "submerged_after_settle": True,
                    # Run k = 3 of seed 7 saturates: the mean over the 20 seeds moves.
                    "plane_saturation_pct": 201.0 if (k, case.seed) == (3, 7) else 1.0,
                }
                rows.append(chapter5.case_row(case, metrics))
        return rows

    monkeypatch.setattr(rb, "run_cases", fake_runs)
    nominal = [{**e, **e["source"]} for e in BOUNDS["full"].values()]
    out = rb.full_ensemble_rows(nominal, [chosen])
    assert {(c.setting, c.sea_state, c.controller) for c, _ in flown} == {chosen}
    assert sorted(k for c, k in flown if c.seed == 1) == list(range(1, rb.FULL_ENSEMBLE + 1))
    assert len(flown) == 20 * rb.FULL_ENSEMBLE
    by_key = {rb.key(r): r for r in out}
    assert by_key[chosen]["chaotic"] is True
    assert by_key[chosen]["plane_saturation_pct"] == pytest.approx(11.0)  # (19 + 201) / 20
    # The nominal row's larger errors stay the worst.
    nominal_row = BOUNDS["full"][chosen]["source"]
    assert by_key[chosen]["max_depth_error_ft"] == nominal_row["max_depth_error_ft"] > 1.0
    assert [r for r in out if rb.key(r) != chosen] == [r for r in nominal if rb.key(r) != chosen]


@pytest.mark.parametrize("table", ["suite", "full"])
def test_chaos_is_the_baselines_exception(table: str) -> None:
    """Few cases are chaotic, and only the baselines' (self-tuning, LQI): were the
    thesis's controllers among them, their bounds would hold a family of runs, not the
    run, and a regeneration that marks them must be looked at. The full table's chaotic
    rows are among the suite's (only those are flown nudged)."""
    chaotic = {k for k, e in BOUNDS[table].items() if e.get("chaotic")}
    assert chaotic and len(chaotic) < len(BOUNDS[table]) / 4
    assert {c for _, _, c in chaotic} <= {"self_tuning", "lqi"}
    assert chaotic <= {k for k, e in BOUNDS["suite"].items() if e.get("chaotic")}


@pytest.mark.parametrize("sea_state", rb.SEA_STATES)
def test_seed_1_stays_within_its_bounds(sea_state: int) -> None:
    _check("suite", rb.run_cases(rb.suite_cases((sea_state,))), sea_state)


@pytest.mark.slow
def test_the_full_table_stays_within_its_bounds() -> None:
    _check("full", chapter5.summary_rows(chapter5.run()))


def test_the_documented_table_is_the_bounds_source_and_within_the_bounds() -> None:
    """The docs' table is the full table's source, or for a chaotic row one of the runs
    whose worst is the source (the docs print 4 significant digits: half a unit of the
    4th)."""
    documented = {rb.key(r): r for r in rb.documented_rows()}
    full = BOUNDS["full"]
    assert set(documented) == set(full)
    for k, entry in full.items():
        row = documented[k]
        chaotic = entry.get("chaotic", False)
        assert row["submerged_after_settle"] == entry["submerged_after_settle"] or chaotic, k
        for m in rb.METRICS:
            source = entry["source"][m]
            if chaotic:
                assert row[m] <= source * (1 + 5e-4), (k, m)
            else:
                assert row[m] == pytest.approx(source, rel=5e-4, abs=0.0), (k, m)
            assert row[m] <= entry["bound"][m], (k, m)
