"""The runner's printed summary (``python -m hil run`` ends with it)."""

from __future__ import annotations

import io

from hil.runner import print_summary


def test_the_summary_prints_the_metrics_in_order_floats_to_4_digits() -> None:
    summary = {
        "rms_depth_error_ft": 0.123456,
        "scenario": "ss6_dive",
        "ok": True,
        "ticks": 30000,
        "max_depth_error_ft": 1.23456789,
        "submerged_after_settle": False,
        "unlisted": 5.0,
        "exit_codes": {"autopilot": 0, "plant": 0},
    }
    out = io.StringIO()
    print_summary(summary, out)
    assert out.getvalue().splitlines() == [
        "                scenario: ss6_dive",
        "                      ok: True",
        "                   ticks: 30000",
        "      max_depth_error_ft: 1.235",
        "      rms_depth_error_ft: 0.1235",
        "  submerged_after_settle: False",
        "              exit_codes: {'autopilot': 0, 'plant': 0}",
    ]


def test_a_summary_without_exit_codes_says_none() -> None:
    out = io.StringIO()
    print_summary({}, out)
    assert out.getvalue() == "              exit_codes: None\n"
