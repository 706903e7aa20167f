"""The chapter 5 reproduction: cases, rows and the thesis's qualitative findings."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tools.reproduce import chapter5
from tools.reproduce.chapter5 import Case, cases, run_case, summary_rows

REQUIRED = (
    "case",
    "controller",
    "sea_state",
    "sensors",
    "wave_model",
    "seed",
    "max_depth_error_ft",
    "rms_depth_error_ft",
    "max_pitch_error_deg",
    "plane_saturation_pct",
    "plane_tv_deg_per_min",
    "hf_power_ratio",
    "submerged_after_settle",
)


def test_quick_set_covers_every_controller_both_settings_sea_states_1_and_6() -> None:
    todo = cases(quick=True)
    assert {c.sea_state for c in todo} == {1, 6}
    assert {c.setting for c in todo} == {"thesis", "realistic"}
    assert len({c.controller for c in todo}) == 6
    assert {c.seed for c in todo} == {1}
    assert {c.duration_s for c in todo} == {chapter5.QUICK_DURATION_S}
    assert len(todo) == len(set(todo)) == 2 * 2 * 6
    full = cases(quick=False)  # campaigns/thesis_ch5.toml
    assert len(full) == len(set(full)) == 6 * 6 * 2 * 20
    assert {c.duration_s for c in full} == {chapter5.DURATION_S}


@pytest.mark.untraced
def test_approach2_meets_the_thesis_at_sea_state_1() -> None:
    row, _ = run_case(Case("approach2", 1, "thesis", 1, duration_s=300.0))
    for key in REQUIRED:
        assert key in row, key
    assert row["case"] == "submarine" and row["sensors"] == "ideal"
    assert row["wave_model"] == "affine"
    assert row["max_depth_error_ft"] < 0.025  # the thesis's number
    assert row["submerged_after_settle"] is True
    assert row["thesis_max_depth_error_ft"] == 0.025


@pytest.mark.untraced
def test_standard_smc_cannot_leave_the_surface_at_sea_state_6() -> None:
    row, _ = run_case(Case("standard_smc", 6, "thesis", 1, duration_s=300.0))
    assert row["submerged_after_settle"] is False
    assert row["max_depth_error_ft"] > 25.0
    assert "cannot leave the surface" in row["thesis_reported"]


def test_summary_takes_the_worst_seed() -> None:
    rows = [
        {"setting": "thesis", "sea_state": 6, "controller": "approach2", "seed": s,
         "max_depth_error_ft": m, "rms_depth_error_ft": 0.1, "mean_depth_offset_ft": 0.0,
         "max_pitch_error_deg": p, "submerged_after_settle": True, "plane_saturation_pct": 1.0,
         "plane_rate_rms_deg_s": 1.0, "plane_tv_deg_per_min": 1.0, "hf_power_ratio": 0.0,
         "thesis_reported": ""}
        for s, m, p in ((1, 0.5, 0.2), (2, 1.5, 0.4))
    ]  # fmt: skip
    (s,) = summary_rows(rows)
    assert s["max_depth_error_ft"] == 1.5 and s["max_pitch_error_deg"] == 0.4
    assert s["seeds"] == 2


@pytest.mark.untraced
def test_cli_writes_json_rows(tmp_path: Path) -> None:
    # chapter3 is the cheapest chapter: the CLI and the JSON shape are shared.
    out = tmp_path / "rows.json"
    subprocess.run(
        [sys.executable, "-m", "tools.reproduce", "chapter3", "--json", str(out)],
        check=True,
        capture_output=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    rows = json.loads(out.read_text())
    assert isinstance(rows, list) and rows
    assert all("case" in r and "controller" in r for r in rows)
    assert all(not (isinstance(v, float) and math.isnan(v)) for r in rows for v in r.values())


def test_figures_say_when_a_curve_leaves_the_plotted_range() -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    from tools.reproduce.report import mark_off_range, new_figure

    fig, ax = new_figure()
    axis = ax[0][0]
    axis.set_ylim(-3, 3)
    t = np.arange(0.0, 100.0, 0.5)
    inside = np.sin(t)
    assert mark_off_range(axis, t, inside, "calm", "k") is None
    wild = np.where(t >= 60.0, -11.5, np.where(t >= 20.0, 12.4, 0.0))
    note = mark_off_range(axis, t, wild, "self_tuning pitch", "g")
    assert note == "self_tuning pitch > 3 from 20 s (to 12.4), < -3 from 60 s (to -11.5)"
    # A marker on each edge it crosses, at the time it first does.
    markers = [line.get_xydata()[0].tolist() for line in axis.get_lines()]
    assert [m for m in markers if m[0] in (20.0, 60.0)] == [[20.0, 3.0], [60.0, -3.0]]
    plt.close(fig)
