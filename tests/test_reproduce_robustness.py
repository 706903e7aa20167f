"""The robustness table (python -m tools.reproduce robustness) on a tiny subset."""

from __future__ import annotations

from tools.reproduce import chapter5, robustness
from tools.reproduce.__main__ import CHAPTERS
from tools.reproduce.report import print_case_tables

#: Just past chapter 5's settling time, so the metrics have a window.
SHORT_S = chapter5.SETTLE_S + 20.0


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
