"""Reproduction of the thesis's chapter 3 and 4 case studies: the printed-number checks, the
fault detection on the servo and the MIMO example, and what the controllers achieve."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tools.reproduce import chapter3, chapter4
from tools.reproduce.report import Row

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ch3_rows() -> list[Row]:
    return chapter3.run(figures=None, quick=False)


@pytest.fixture(scope="module")
def ch4_rows() -> list[Row]:
    return chapter4.run(figures=None, quick=False)


def check(rows: list[Row], case: str, name: str) -> Row:
    (row,) = [r for r in rows if r["case"] == case and r.get("check", "").startswith(name)]
    return row


def result(rows: list[Row], case: str, controller: str) -> Row:
    (row,) = [
        r
        for r in rows
        if r["case"] == case and "check" not in r and r["controller"].startswith(controller)
    ]
    return row


def roots2(b: float, c: float) -> np.ndarray:
    """Roots of s^2 + b s + c, sorted as numpy sorts complex numbers."""
    disc = complex(b * b - 4 * c) ** 0.5
    return np.sort_complex(np.array([(-b + disc) / 2, (-b - disc) / 2]))


def computed_eig(row: Row) -> np.ndarray:
    return np.array(row["computed_re"]) + 1j * np.array(row["computed_im"])


# ----------------------------------------------------------------- printed numbers


def test_servo_printed_gain_does_not_place_the_poles_and_the_computed_one_does(
    ch3_rows: list[Row],
) -> None:
    # y = x2: A - Ke C = [[0, 1 - 17.13], [-4.33, -3.13 - 50.7131]], worked by hand.
    row = check(ch3_rows, "pneumatic_servo", "eig(A - Ke C), printed Ke, y = x2")
    np.testing.assert_allclose(computed_eig(row), roots2(53.8431, -4.33 * 16.13), atol=1e-9)
    assert not row["agrees"] and row["computed_re"][-1] > 1.26  # an unstable observer
    # y = x1: s^2 + (17.13 + 3.13) s + 17.13 * 3.13 + 4.33 + 50.7131.
    row = check(ch3_rows, "pneumatic_servo", "eig(A - Ke C), printed Ke, y = x1")
    np.testing.assert_allclose(computed_eig(row), roots2(20.26, 17.13 * 3.13 + 55.0431), atol=1e-9)
    assert not row["agrees"]
    # (s + 14)(s + 100) = s^2 + (3.13 + l2) s + 4.33 (1 - l1) for y = x2.
    row = check(ch3_rows, "pneumatic_servo", "(3.27)")
    np.testing.assert_allclose(row["computed"], [1 - 1400 / 4.33, 114 - 3.13], rtol=1e-9)
    assert not row["agrees"]
    assert check(ch3_rows, "pneumatic_servo", "eig(A - L C), placed L")["agrees"]


def test_servo_model_reduction_and_realisation(ch3_rows: list[Row]) -> None:
    assert check(ch3_rows, "pneumatic_servo", "(3.22): dominant poles")["agrees"]
    numerator = check(ch3_rows, "pneumatic_servo", "(3.22): numerator")
    assert numerator["computed"] == pytest.approx(4.33, abs=0.01) and not numerator["agrees"]
    realise = check(ch3_rows, "pneumatic_servo", "(3.24) realises")
    assert not realise["agrees"] and realise["computed"].startswith("(-4.33 s)")
    assert check(ch3_rows, "pneumatic_servo", "(3.25)")["computed"] == 2


@pytest.mark.untraced
def test_mimo_eigenvalues_and_printed_gains(ch3_rows: list[Row], ch4_rows: list[Row]) -> None:
    for name, printed in (("(3.30)", (-2.0397, 3.0397)), ("(3.31)", (-8.6510, 19.6510))):
        row = check(ch3_rows, "mimo", name)
        assert row["agrees"]
        np.testing.assert_allclose(row["computed_re"], printed, atol=1e-4)
    # (3.32): A - L = [[-23, -32], [-1690, -18]]; (4.39): [[-23, 18], [-1690, -18]].
    row = check(ch3_rows, "mimo", "eig(A - L), L of (3.32)")
    np.testing.assert_allclose(computed_eig(row), roots2(41, 414 - 32 * 1690), atol=1e-9)
    assert not row["agrees"] and row["note"] == "unstable"
    row = check(ch3_rows, "mimo", "eig(A - L), L of (4.39)")
    np.testing.assert_allclose(computed_eig(row), roots2(41, 414 + 18 * 1690), atol=1e-9)
    assert row["agrees"] and abs(row["computed_im"][1]) == pytest.approx(174.4, abs=0.05)
    assert not check(ch4_rows, "mimo", "L of (4.39) equals")["agrees"]
    last = check(ch4_rows, "mimo", "(4.39) last line")
    assert not last["agrees"] and last["computed"] == [[-23.0, 18.0], [-1690.0, -18.0]]


# ----------------------------------------------------------------- chapter 3 detection


def test_servo_fault_is_detected_and_cleared(ch3_rows: list[Row]) -> None:
    row = result(ch3_rows, "pneumatic_servo", "-")
    assert 0.0 < row["detection_delay_s"] < 0.2
    assert 0.0 < row["clear_delay_s"] < 1.0
    assert row["false_alarms"] == 0
    assert row["flagged_in_fault_pct"] > 90.0
    assert row["max_level_nominal_V"] < row["threshold_V"]
    assert row["max_residual_fault_V"] > 5 * row["threshold_V"]


def test_mimo_fault_is_detected_isolated_and_cleared(ch3_rows: list[Row]) -> None:
    row = result(ch3_rows, "mimo", "-")
    assert row["detection_delay_s"] <= 0.01
    assert row["isolated"] == "x1, x2"  # (3.29) changes both rows of A
    assert max(row["isolation_delay_1_s"], row["isolation_delay_2_s"]) <= 0.01
    assert 0.0 < row["clear_delay_s"] < 1.0
    assert row["false_alarms"] == 0
    for i in (1, 2):
        assert row[f"max_residual_nominal_{i}"] < row[f"threshold_{i}"]
        assert row[f"max_residual_fault_{i}"] > 1e4 * row[f"threshold_{i}"]


# ----------------------------------------------------------------- chapter 4 servo


def test_servo_nominal_gain_already_copes_with_the_10_percent_fault(ch4_rows: list[Row]) -> None:
    need = check(ch4_rows, "pneumatic_servo", "(4.14)")
    assert need["computed"] < chapter4.K_NOM_PRINTED / 10 and not need["agrees"]
    k6 = result(ch4_rows, "pneumatic_servo", "standard, k = 6")
    k20 = result(ch4_rows, "pneumatic_servo", "standard, k = 20")
    switched = result(ch4_rows, "pneumatic_servo", "switched gain")
    # k = 6 keeps sliding through the fault: its error is no larger there than outside.
    assert k6["max_tracking_error_fault_V"] < 1.1 * k6["max_tracking_error_nominal_V"] < 2e-3
    # The discrete-time chattering band grows with k: k = 20 tracks worse everywhere ...
    for part in ("fault", "nominal"):
        assert k20[f"max_tracking_error_{part}_V"] > 2.5 * k6[f"max_tracking_error_{part}_V"]
    # ... so switching to k = 20 on detection does not lower the fault-window error.
    assert switched["max_tracking_error_fault_V"] > k6["max_tracking_error_fault_V"]
    # What the switching does buy: k = 6 chattering outside the fault, k = 20 inside.
    assert switched["tv_u_nominal_V_per_s"] < 0.5 * k20["tv_u_nominal_V_per_s"]
    assert switched["tv_u_fault_V_per_s"] == pytest.approx(k20["tv_u_fault_V_per_s"], rel=0.1)
    assert 0.0 < switched["detection_delay_s"] < 0.2 and switched["false_alarms"] == 0


# ----------------------------------------------------------------- chapter 4 MIMO


def test_mimo_ranking_in_the_fault_window(ch4_rows: list[Row]) -> None:
    std = result(ch4_rows, "mimo", "standard")
    a1 = result(ch4_rows, "mimo", "approach 1")
    a2 = result(ch4_rows, "mimo", "approach 2")
    for key in ("max_tracking_error_fault", "rms_tracking_error_fault"):
        assert std[key] > 100 * a1[key] and std[key] > 100 * a2[key]
    assert a2["max_tracking_error_fault"] <= a1["max_tracking_error_fault"]
    assert std["max_abs_u"] > 50 * a2["max_abs_u"]  # "out of realistic values" (Fig 4.11)
    # Identical nominal behaviour (k_nom = eta): the fault window is where they differ.
    assert a1["max_tracking_error_before_fault"] == pytest.approx(
        std["max_tracking_error_before_fault"], rel=1e-9
    )
    assert a2["max_tracking_error_before_fault"] == pytest.approx(
        std["max_tracking_error_before_fault"], rel=1e-9
    )
    for row in (std, a1, a2):
        assert row["detection_delay_s"] <= 0.01 and row["false_alarms"] == 0


def test_approach_2_beats_approach_1_only_with_a_timely_estimate(ch4_rows: list[Row]) -> None:
    lag = [r for r in ch4_rows if r["case"] == "mimo_estimate_lag"]

    def pair(tau_ms: float, samples: int) -> tuple[Row, Row]:
        a1, a2 = (r for r in lag if r["tau_f_ms"] == tau_ms and r["persistence_samples"] == samples)
        return a1, a2

    a1, a2 = pair(0.0, 1)  # the thesis's literal (4.25) and (3.19): no filter, no persistence
    assert a2["max_tracking_error_fault"] < 0.5 * a1["max_tracking_error_fault"]
    assert a2["rms_tracking_error_fault"] < 0.3 * a1["rms_tracking_error_fault"]
    a1, a2 = pair(chapter4.TAU_F * 1e3, chapter3.MIMO_EVALUATOR.on_samples)  # the main setting
    assert a2["rms_tracking_error_fault"] == pytest.approx(a1["rms_tracking_error_fault"], rel=0.15)
    main = result(ch4_rows, "mimo", "approach 2")
    assert a2["rms_tracking_error_fault"] == main["rms_tracking_error_fault"]


# ----------------------------------------------------------------- rows and command line


def test_rows_carry_the_required_keys_with_finite_values(
    ch3_rows: list[Row], ch4_rows: list[Row]
) -> None:
    rows = ch3_rows + ch4_rows
    assert {r["case"] for r in rows} == {"pneumatic_servo", "mimo", "mimo_estimate_lag"}
    for r in rows:
        assert isinstance(r["case"], str) and isinstance(r["controller"], str)
        if "check" in r:
            assert {"printed", "computed", "agrees"} <= r.keys()
            continue
        numbers = [v for v in r.values() if isinstance(v, int | float)]
        assert numbers and all(math.isfinite(v) for v in numbers), r


@pytest.mark.untraced
def test_quick_leaves_out_only_the_lag_study(ch4_rows: list[Row]) -> None:
    quick = chapter4.run(figures=None, quick=True)
    assert [r for r in ch4_rows if r["case"] != "mimo_estimate_lag"] == quick


def test_command_line_writes_json_rows_and_figures(tmp_path: Path) -> None:
    out, fig = tmp_path / "r.json", tmp_path / "fig"
    cmd = [sys.executable, "-m", "tools.reproduce", "chapter3", "chapter4"]
    cmd += ["--json", str(out), "--figures", str(fig)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "## mimo" in proc.stdout and "## pneumatic_servo" in proc.stdout
    rows = json.loads(out.read_text())
    assert isinstance(rows, list) and len(rows) > 20
    assert all("case" in r and "controller" in r for r in rows)
    names = {p.name for p in fig.glob("*.png")}
    assert {"fig3_6_servo_residual.png", "fig3_7_mimo_residuals.png"} <= names
    assert len(names) == 6


# ----------------------------------------------------------------- building blocks


def test_scenario_rejects_bad_input() -> None:
    good = chapter3.servo_scenario()
    with pytest.raises(ValueError, match="fault window"):
        chapter3.Scenario(good.nominal, good.faulty, (3.0, 2.0), 6.0, (0.0, 0.0))
    with pytest.raises(ValueError, match="x0 must have 2"):
        chapter3.Scenario(good.nominal, good.faulty, None, 6.0, (0.0,))
    with pytest.raises(ValueError, match="same dimensions"):
        chapter3.Scenario(good.nominal, chapter3.mimo_model(), None, 6.0, (0.0, 0.0))
    with pytest.raises(ValueError, match="coefficient scale"):
        chapter3.servo_model(-1.0)


def test_simulation_is_the_exact_sampled_plant() -> None:
    """Noise-free, a constant input: the trace matches the step response (3.23) at 1 ms."""
    sc = chapter3.Scenario(
        chapter3.servo_model(), chapter3.servo_model(), None, 3.0, (0.0, 0.0), noise_std=0.0
    )
    trace = chapter3.simulate(sc, chapter3.open_loop(lambda _t: 1.0))
    # Unit step of 4.33 / (s^2 + 3.13 s + 4.33): poles -1.565 +- 1.371i, by hand.
    a, w = 3.13 / 2, math.sqrt(4.33 - (3.13 / 2) ** 2)
    t = trace.t
    step = 1 - np.exp(-a * t) * (np.cos(w * t) + a / w * np.sin(w * t))
    np.testing.assert_allclose(trace.x[:, 0], step, atol=1e-12)
    assert np.array_equal(trace.x, trace.y)
