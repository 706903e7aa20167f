"""The robustness table (python -m tools.reproduce robustness) on a tiny subset."""

from __future__ import annotations

import pytest

from tools.reproduce import chapter5, robustness
from tools.reproduce.__main__ import CHAPTERS
from tools.reproduce.report import print_case_tables

#: Just past chapter 5's settling time, so the metrics have a window.
SHORT_S = chapter5.SETTLE_S + 20.0


@pytest.mark.untraced
def test_a_model_error_is_flown_against_the_nominal_model_and_tabled() -> None:
    assert "robustness" in CHAPTERS
    todo = robustness.cases(
        ["approach2", "pid"], [4], ["nominal", "plane effectiveness -25 %"], SHORT_S
    )
    rows = robustness.run(todo=todo, workers=1)
    assert [(r["controller"], r["model_error"]) for r in rows] == [
        ("approach2", "nominal"),
        ("pid", "nominal"),
        ("approach2", "plane effectiveness -25 %"),
        ("pid", "plane effectiveness -25 %"),
    ]
    # The nominal row is chapter 5's case itself; the error changes what was flown.
    same = chapter5.Case("approach2", 4, "thesis", robustness.SEED, SHORT_S)
    ch5, _ = chapter5.run_case(same)
    for m in robustness.METRICS:
        assert rows[0][m] == ch5[m]
    assert rows[2]["max_depth_error_ft"] != rows[0]["max_depth_error_ft"]
    assert rows[2]["model_error_table"] == {"plane_effectiveness": {"scale": 0.75, "offset": 0.0}}
    table = robustness.summary_rows(rows)
    assert [r["model_error"] for r in table] == ["nominal", "plane effectiveness -25 %"]
    cell = f"{rows[1]['max_depth_error_ft']:.3g} / {rows[1]['max_pitch_error_deg']:.3g} / "
    assert table[0]["pid"].startswith(cell)
    printed = print_case_tables(table)
    assert "## robustness, sea state 4" in printed
    assert "| model_error " in printed and "approach2" in printed


def test_a_dive_the_autopilot_gave_up_is_marked_abandoned() -> None:
    # Servo lag x2 at sea state 4: the self-tuning SMC's estimates wander, the
    # reconfiguration holds both planes and surfaces the boat; the reference follows,
    # so the depth error alone would read as near perfect.
    todo = robustness.cases(["self_tuning"], [4], ["nominal", "servo lag x2"], SHORT_S)
    nominal, lagged = robustness.run(todo=todo, workers=1)
    assert not nominal["dive_abandoned"] and nominal["submerged_after_settle"]
    assert lagged["dive_abandoned"] and not lagged["submerged_after_settle"]
    assert lagged["max_depth_error_ft"] < robustness.ABANDON_TOLERANCE_FT
    cell = robustness.summary_rows([lagged])[0]["self_tuning"]
    assert cell.endswith(" surfaced abandoned")
