"""Unit tests of autopilot.depth_control: single steps, configuration and construction.

No closed loop here (those are tests/test_depth_control.py's, ~10 s each): the
reduced-model wrapper is driven one tick at a time around a recording stand-in for
the sliding-mode law, and every expected value is worked out in the test from the
thesis's equations: the depth kinematics (5.9) h' = w cos(theta) - U sin(theta), the
wave filter 1 / (tau s + 1) held over a tick (gain 1 - exp(-dt / tau)), Table 2.2's
band tops with the Pierson-Moskowitz peak (2.8) (4 B / 5)^(1/4), B = 3.11 / H_s^2,
met in head seas at w_e = w + w^2 U / g. This file is the module's mutation
selection (docs/testing.md "Mutation testing").
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.controller import Reference
from autopilot.depth_control import (
    CONTROLLER_KINDS,
    DepthControlConfig,
    ReducedModelController,
    SubmarineSMCConfig,
    build_depth_controller,
    pitch_compensated_reference,
)
from autopilot.lqi import LqiController
from autopilot.pid import CascadedPid
from autopilot.self_tuning import SelfTuningController
from autopilot.smc import Approach1SMC, Approach2SMC, StandardSMC
from tests.stand_in_law import RecordingInner
from vehicles import THESIS_SUBMARINE

#: g in ft/s^2, written out rather than taken from the code under test.
G_FT = 9.80665 / 0.3048
U = THESIS_SUBMARINE.speed_ft_s
#: Table 2.2's upper band edges (m), sea state 5 corrected to 4 m, 6 read as 6 m.
HS_TOP_M = {1: 0.1, 2: 0.5, 3: 1.25, 4: 2.5, 5: 4.0, 6: 6.0}
#: The tuning the wrapper's defaults and SubmarineSMCConfig's share (c in 1/s, deg).
DEGRADED_GAIN, DEGRADED_LIMIT_DEG = 0.09, 5.0


def peak_encounter_period(sea_state: int, speed: float) -> float:
    """2 pi / w_e (s) of the spectral peak (2.8) at the top of the band, head seas."""
    w = (0.8 * 3.11 / HS_TOP_M[sea_state] ** 2) ** 0.25
    return 2.0 * math.pi / (w + w * w * speed / G_FT)


def heave_for_depth_rate(h_dot: float, theta: float, speed: float) -> float:
    """w that gives the depth rate h_dot at pitch theta: (5.9) solved for w."""
    return (h_dot + speed * math.sin(theta)) / math.cos(theta)


def wrapper(
    inner: RecordingInner, measured: bool = True, **kwargs: float
) -> ReducedModelController:
    return ReducedModelController(inner, measured, U, **kwargs)  # type: ignore[arg-type]


#: A state and a reference with every entry distinct and non-zero, so that a swapped
#: index or a dropped term shows: x = [w, Q, theta, h], x_d and xdot_d likewise.
X = [0.3, 2.0e-3, 0.04, 31.0]
REF = Reference(
    x_d=np.array([0.25, 1.0e-3, 0.01, 30.0]), xdot_d=np.array([0.02, 3.0e-4, 5.0e-4, 0.2])
)


# --- one tick of the wrapper ----------------------------------------------------------


def test_measured_integral_tick_feeds_the_depth_and_pitch_errors() -> None:
    inner = RecordingInner()
    out = wrapper(inner).step(np.array(X), REF)
    (call,) = inner.calls
    w, q, theta, _ = X
    assert call["x"] == [w, q]
    assert call["known"] == [theta]
    # The heave reference is (5.9) solved at the measured pitch for the depth rate h_d'.
    w_d = heave_for_depth_rate(0.2, theta, U)
    assert call["x_d"] == [pytest.approx(w_d, rel=1e-12), 1.0e-3]
    x_dot = call["xdot_d"]
    assert isinstance(x_dot, list) and x_dot[1] == 3.0e-4
    sigma, sigma_rate = call["integral"]  # type: ignore[misc]
    assert sigma == [pytest.approx(1.0), pytest.approx(0.03)]
    depth_rate = w * math.cos(theta) - U * math.sin(theta)  # (5.9)
    assert sigma_rate == [pytest.approx(depth_rate - 0.2, rel=1e-12), pytest.approx(1.0e-3)]
    np.testing.assert_array_equal(out.u, [0.01, -0.02])
    assert out.telemetry == {
        "s_0": 0.5,
        "depth_err_ft": pytest.approx(1.0),
        "pitch_err_rad": pytest.approx(0.03),
    }


def test_internal_integral_tick_passes_the_reference_heave_unchanged() -> None:
    inner = RecordingInner()
    out = wrapper(inner, measured=False).step(np.array(X), REF)
    (call,) = inner.calls
    assert call["x"] == [0.3, 2.0e-3]
    assert call["known"] == [0.04]
    assert call["x_d"] == [0.25, 1.0e-3]
    assert call["xdot_d"] == [0.02, 3.0e-4]
    assert call["integral"] is None
    assert out.telemetry["depth_err_ft"] == pytest.approx(1.0)
    assert out.telemetry["pitch_err_rad"] == pytest.approx(0.03)
    assert "pitch_ref_rad" not in out.telemetry


@pytest.mark.parametrize("bad", [[0.0, 0.0, 0.0], [0.0] * 5])
def test_a_state_that_is_not_four_entries_is_refused(bad: list[float]) -> None:
    with pytest.raises(ValueError, match=r"state x must be \[w, Q, theta, h\]"):
        wrapper(RecordingInner()).step(np.array(bad), REF)


def test_a_column_state_is_flattened() -> None:
    inner = RecordingInner()
    wrapper(inner, measured=False).step(np.array(X).reshape(4, 1), REF)
    assert inner.calls[0]["x"] == [0.3, 2.0e-3]


@pytest.mark.parametrize(("tau", "dt"), [(0.4, 0.1), (3.0, 0.02)])
def test_the_wave_filter_starts_on_the_first_state_then_moves_by_one_minus_exp(
    tau: float, dt: float
) -> None:
    inner = RecordingInner(dt)
    ctrl = wrapper(inner, measured=False, wave_filter_s=tau)
    x0, x1 = np.array(X), np.array([-0.1, 4.0e-3, -0.02, 35.0])
    ctrl.step(x0, REF)
    out = ctrl.step(x1, REF)
    gain = 1.0 - math.exp(-dt / tau)  # 1 / (tau s + 1), x1 held over the tick
    y = x0 + gain * (x1 - x0)
    assert inner.calls[0]["x"] == [0.3, 2.0e-3] and inner.calls[0]["known"] == [0.04]
    np.testing.assert_allclose(inner.calls[1]["x"], y[:2], rtol=1e-12)  # type: ignore[arg-type]
    np.testing.assert_allclose(inner.calls[1]["known"], y[2:3], rtol=1e-12)  # type: ignore[arg-type]
    assert out.telemetry["depth_err_ft"] == pytest.approx(y[3] - 30.0, rel=1e-12)
    assert out.telemetry["pitch_err_rad"] == pytest.approx(y[2] - 0.01, rel=1e-12)
    # A reset forgets the filtered state: the next tick starts on its own state again.
    ctrl.reset()
    assert inner.resets == 2  # construction and this reset
    ctrl.step(x1, REF)
    assert inner.calls[2]["x"] == [-0.1, 4.0e-3]


@pytest.mark.parametrize("kwargs", [{}, {"wave_filter_s": 0.0}])
def test_without_a_wave_filter_each_tick_sees_its_own_state(kwargs: dict[str, float]) -> None:
    inner = RecordingInner()
    ctrl = wrapper(inner, measured=False, **kwargs)
    ctrl.step(np.array(X), REF)
    ctrl.step(np.array([-0.1, 4.0e-3, -0.02, 35.0]), REF)
    # p + 1 (v - p): v to rounding.
    assert inner.calls[1]["x"] == [pytest.approx(-0.1, rel=1e-12), pytest.approx(4.0e-3)]
    assert inner.calls[1]["known"] == [pytest.approx(-0.02, rel=1e-12)]


def test_holding_and_effectiveness_go_to_the_law() -> None:
    inner = RecordingInner()
    ctrl = wrapper(inner)
    ctrl.hold_inputs({0: 0.2})
    ctrl.set_effectiveness([1.0, 0.5])
    ctrl.set_effectiveness(None)
    assert inner.held_asked == [{0: 0.2}]
    assert inner.effectiveness == [[1.0, 0.5], None]
    assert ctrl.dt == inner.dt


def test_one_plane_left_steepens_only_the_pitch_surface_and_gives_it_back() -> None:
    inner = RecordingInner()
    ctrl = wrapper(inner, degraded_pitch_lambda=0.4)
    assert inner.slopes_asked == [None]  # built: the configured slopes
    ctrl.hold_inputs({0: 0.2})
    ctrl.hold_inputs({0: 0.25})  # still one plane held: no change
    assert inner.slopes_asked == [None, [0.05, 0.4]]  # the heave surface's 0.05 kept
    ctrl.hold_inputs({})
    assert inner.slopes_asked == [None, [0.05, 0.4], None]
    ctrl.reset()
    assert inner.slopes_asked[-1] is None
    kept = RecordingInner()
    wrapper(kept).hold_inputs({1: 0.0})  # no degraded slope given: the surface stays
    assert kept.slopes_asked == [None]


@pytest.mark.parametrize("lam", [0.0, -0.1, math.inf, math.nan])
def test_a_degraded_pitch_slope_must_be_positive_and_finite(lam: float) -> None:
    with pytest.raises(ValueError, match="degraded_pitch_lambda must be positive, got"):
        SubmarineSMCConfig(degraded_pitch_lambda=lam)


# --- one plane left: the depth through the pitch -----------------------------------------


def degraded_pitch(h_err: float, h_dot_d: float, gain: float, limit_rad: float) -> float:
    """theta_d = (c h_tilde - h_d') / U within +-limit (the docstring's law, from (5.9))."""
    return min(max((gain * h_err - h_dot_d) / U, -limit_rad), limit_rad)


@pytest.mark.parametrize(
    ("depth", "gain", "limit_deg"),
    [(31.0, 0.09, 5.0), (30.5, 0.2, 3.0), (80.0, 0.09, 5.0), (-20.0, 0.09, 5.0)],
)
def test_one_plane_left_steers_the_depth_through_the_pitch(
    depth: float, gain: float, limit_deg: float
) -> None:
    inner = RecordingInner(held={0: 0.1})
    ctrl = wrapper(
        inner, degraded_depth_gain=gain, degraded_pitch_limit_rad=math.radians(limit_deg)
    )
    x = np.array([0.3, 2.0e-3, 0.04, depth])
    out = ctrl.step(x, REF)
    theta_d = degraded_pitch(depth - 30.0, 0.2, gain, math.radians(limit_deg))
    (call,) = inner.calls
    assert call["x_d"][1] == 0.0  # type: ignore[index]  # Q_d = 0: theta_d' not fed forward
    assert call["xdot_d"][1] == 0.0  # type: ignore[index]
    sigma, sigma_rate = call["integral"]  # type: ignore[misc]
    assert sigma[1] == pytest.approx(0.04 - theta_d, rel=1e-12)
    assert sigma_rate[1] == pytest.approx(2.0e-3)
    assert out.telemetry["pitch_ref_rad"] == pytest.approx(theta_d, rel=1e-12)
    assert out.telemetry["pitch_err_rad"] == pytest.approx(0.04 - theta_d, rel=1e-12)
    # The caller's reference is left as it was.
    np.testing.assert_array_equal(REF.x_d, [0.25, 1.0e-3, 0.01, 30.0])


def test_the_pitch_limit_binds_both_ways() -> None:
    for depth, sign in ((200.0, 1.0), (-200.0, -1.0)):
        inner = RecordingInner(held={1: 0.0})
        out = wrapper(inner).step(np.array([0.0, 0.0, 0.0, depth]), REF)
        assert out.telemetry["pitch_ref_rad"] == pytest.approx(sign * math.radians(5.0))


def test_degraded_defaults_are_the_configs() -> None:
    # c = 0.09 1/s and 5 deg: the wrapper's defaults and SubmarineSMCConfig's agree.
    cfg = SubmarineSMCConfig()
    assert (cfg.degraded_depth_gain, cfg.degraded_pitch_limit_deg) == (
        DEGRADED_GAIN,
        DEGRADED_LIMIT_DEG,
    )
    inner = RecordingInner(held={0: 0.0})
    out = wrapper(inner).step(np.array([0.0, 0.0, 0.0, 31.0]), REF)
    expected = degraded_pitch(1.0, 0.2, DEGRADED_GAIN, math.radians(DEGRADED_LIMIT_DEG))
    assert out.telemetry["pitch_ref_rad"] == pytest.approx(expected, rel=1e-12)


def test_one_plane_left_with_the_internal_integral_zeroes_the_pitch_rate_reference() -> None:
    inner = RecordingInner(held={1: 0.0})
    ctrl = wrapper(inner, measured=False)
    ctrl.step(np.array(X), REF)
    (call,) = inner.calls
    assert call["x_d"] == [0.25, 0.0]
    assert call["xdot_d"] == [0.02, 0.0]


# --- (5.9) solved for the heave velocity ------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    theta=st.floats(-0.4, 0.4),
    q=st.floats(-0.05, 0.05),
    h_dot=st.floats(-2.0, 2.0),
    h_ddot=st.floats(-0.5, 0.5),
    speed=st.floats(1.0, 15.0),
)
def test_pitch_compensated_reference_and_its_derivative(
    theta: float, q: float, h_dot: float, h_ddot: float, speed: float
) -> None:
    x = np.array([0.1, q, theta, 30.0])
    ref = Reference(
        x_d=np.array([0.0, 7.0e-4, 0.0, 31.0]), xdot_d=np.array([h_ddot, -2.0e-4, 0.0, h_dot])
    )
    r = pitch_compensated_reference(x, ref, speed)
    w_d = r.x_d[0]
    # (5.9) at the measured pitch gives back the desired depth rate.
    assert w_d * math.cos(theta) - speed * math.sin(theta) == pytest.approx(h_dot, abs=1e-12)
    # w_d' along theta(t) = theta + q t, h_d'(t) = h_dot + h_ddot t, by central differences.
    eps = 1e-4
    ahead = heave_for_depth_rate(h_dot + h_ddot * eps, theta + q * eps, speed)
    behind = heave_for_depth_rate(h_dot - h_ddot * eps, theta - q * eps, speed)
    assert r.xdot_d[0] == pytest.approx((ahead - behind) / (2 * eps), rel=1e-6, abs=1e-9)
    # The pitch-rate channel's reference passes through.
    assert (r.x_d[1], r.xdot_d[1]) == (7.0e-4, -2.0e-4)
    assert r.x_d.shape == r.xdot_d.shape == (2,)


# --- configuration --------------------------------------------------------------------


@pytest.mark.parametrize("gain", [0.0, -0.1, math.nan, math.inf])
def test_a_degraded_depth_gain_must_be_positive_and_finite(gain: float) -> None:
    with pytest.raises(ValueError, match="degraded_depth_gain must be positive, got"):
        SubmarineSMCConfig(degraded_depth_gain=gain)


@pytest.mark.parametrize("limit", [0.0, -1.0, 30.0 + 1e-9, math.nan])
def test_the_degraded_pitch_limit_must_lie_in_zero_to_thirty_degrees(limit: float) -> None:
    with pytest.raises(ValueError, match=r"degraded_pitch_limit_deg must be in \(0, 30\] deg, got"):
        SubmarineSMCConfig(degraded_pitch_limit_deg=limit)


def test_the_edges_of_the_degraded_tuning_are_accepted() -> None:
    cfg = SubmarineSMCConfig(degraded_depth_gain=1e-9, degraded_pitch_limit_deg=30.0)
    assert cfg.degraded_pitch_limit_deg == 30.0
    assert SubmarineSMCConfig(degraded_pitch_limit_deg=1e-9).degraded_pitch_limit_deg == 1e-9


def test_the_smc_config_carries_the_tuning() -> None:
    cfg = SubmarineSMCConfig(
        lambda_diag=(0.2, 0.3),
        phi=(0.5, 0.6),
        k_nom=(0.7, 0.8),
        eta=(0.9, 1.1),
        switching="tanh",
        reconfigure="always",
        allocation_weights=(2.0, 5.0),
    )
    smc = cfg.smc()
    assert smc.lambda_diag == (0.2, 0.3)
    assert smc.phi == (0.5, 0.6)
    assert smc.k_nom == (0.7, 0.8)
    assert smc.eta == (0.9, 1.1)
    assert smc.switching == "tanh"
    assert smc.reconfigure == "always"  # SMCConfig's own default is "on_detection"
    assert smc.allocation_weights == (2.0, 5.0)
    assert SubmarineSMCConfig(allocation_weights=None).smc().allocation_weights is None


@pytest.mark.parametrize("sea_state", [1, 3, 6])
@pytest.mark.parametrize("speed", [U, 4.0])
def test_filter_time_constants_are_periods_of_the_peak_encounter(
    sea_state: int, speed: float
) -> None:
    period = peak_encounter_period(sea_state, speed)
    cfg = SubmarineSMCConfig(
        wave_filter_periods=0.3, extraction_filter_periods=1.7, min_tau_f_s=0.01
    )
    wave, tau_f = cfg.filter_time_constants(sea_state, speed)
    assert wave == pytest.approx(0.3 * period, rel=1e-12)
    assert tau_f == pytest.approx(1.7 * period, rel=1e-12)
    # The extraction filter never drops below its floor.
    floor = SubmarineSMCConfig(extraction_filter_periods=1.7, min_tau_f_s=50.0)
    assert floor.filter_time_constants(sea_state, speed)[1] == 50.0


def test_calm_water_has_no_wave_filter_and_the_floor_for_the_extraction() -> None:
    assert SubmarineSMCConfig(min_tau_f_s=0.7).filter_time_constants(0, U) == (0.0, 0.7)


def test_the_default_filters_at_sea_state_6_are_8_and_30_s() -> None:
    # The class docstring's numbers: 0.75 and 2.8 periods of ~10.8 s.
    period = peak_encounter_period(6, U)
    assert period == pytest.approx(10.8, abs=0.05)
    wave, tau_f = SubmarineSMCConfig().filter_time_constants(6, U)
    assert wave == pytest.approx(0.75 * period, rel=1e-12)
    assert tau_f == pytest.approx(2.8 * period, rel=1e-12)


def test_the_observer_is_built_from_the_tuning() -> None:
    from autopilot import vehicle

    model = vehicle.reduced_model(THESIS_SUBMARINE)
    cfg = SubmarineSMCConfig(
        observer_poles=(-0.7, -2.0),
        residual_thresholds=(1.0e-3, 2.0e-5),
        on_samples=4,
        off_samples=9,
    )
    est = cfg.observer(model, 0.05, 12.0)
    assert est.dt == 0.05
    assert est.extractor.tau_f == 12.0
    evaluator = est.evaluator.config
    assert evaluator.thresholds == (1.0e-3, 2.0e-5)
    assert (evaluator.on_samples, evaluator.off_samples) == (4, 9)
    poles = np.sort(np.linalg.eigvals(model.A - est.observer.L @ model.C).real)
    np.testing.assert_allclose(poles, [-2.0, -0.7], rtol=1e-9)


def test_an_unknown_controller_kind_is_refused() -> None:
    with pytest.raises(ValueError, match=r"controller kind must be one of \("):
        DepthControlConfig(kind="fuzzy")  # type: ignore[arg-type]
    for kind in CONTROLLER_KINDS:
        assert DepthControlConfig(kind=kind).kind == kind


# --- construction -------------------------------------------------------------------------

#: A design vehicle unlike the thesis's: slower, with 20 deg planes.
DESIGN = dataclasses.replace(
    THESIS_SUBMARINE,
    speed_ft_s=5.0,
    planes=dataclasses.replace(THESIS_SUBMARINE.planes, limit_deg=20.0),
)

SMC_CLASSES = {"standard_smc": StandardSMC, "approach1": Approach1SMC, "approach2": Approach2SMC}


@pytest.mark.parametrize("kind", sorted(SMC_CLASSES))
@pytest.mark.parametrize("integral", ["measured", "internal"])
def test_a_sliding_mode_kind_is_wrapped_on_the_design_vehicle(kind: str, integral: str) -> None:
    smc = SubmarineSMCConfig(
        integral=integral,  # type: ignore[arg-type]
        degraded_depth_gain=0.15,
        degraded_pitch_limit_deg=4.0,
        extraction_filter_periods=3.0,
        min_tau_f_s=0.01,
    )
    config = DepthControlConfig(kind=kind, smc=smc)  # type: ignore[arg-type]
    ctrl = build_depth_controller(config, 0.05, DESIGN, 4)
    assert isinstance(ctrl, ReducedModelController)
    inner = ctrl.inner
    assert type(inner) is SMC_CLASSES[kind]
    assert ctrl.measured_integral is (integral == "measured")
    assert ctrl.speed == 5.0
    assert ctrl.dt == inner.dt == 0.05
    assert ctrl.degraded_depth_gain == 0.15
    assert ctrl.degraded_pitch_limit == pytest.approx(math.radians(4.0), rel=1e-15)
    period = peak_encounter_period(4, 5.0)
    assert ctrl.wave_filter_s == pytest.approx(0.75 * period, rel=1e-12)
    # (5.1) of the design vehicle: its [w, Q] rows and columns.
    np.testing.assert_array_equal(inner.model.A, DESIGN.A[:2, :2])
    np.testing.assert_array_equal(inner.model.B, DESIGN.B[:2, :2])
    assert inner.limits is not None
    np.testing.assert_allclose(inner.limits.upper, [math.radians(20.0)] * 2, rtol=1e-15)
    np.testing.assert_allclose(inner.limits.lower, [-math.radians(20.0)] * 2, rtol=1e-15)
    assert inner.config == smc.smc()
    if kind != "standard_smc":
        assert inner.observer.dt == 0.05  # type: ignore[attr-defined]
        assert inner.observer.extractor.tau_f == pytest.approx(3.0 * period, rel=1e-12)  # type: ignore[attr-defined]


def test_the_wave_filter_is_off_unless_a_sea_state_is_given() -> None:
    ctrl = build_depth_controller(DepthControlConfig(kind="standard_smc"), 0.1, THESIS_SUBMARINE)
    assert isinstance(ctrl, ReducedModelController)
    assert ctrl.wave_filter_s == 0.0


@pytest.mark.parametrize(
    ("kind", "cls"),
    [("pid", CascadedPid), ("lqi", LqiController), ("self_tuning", SelfTuningController)],
)
def test_the_other_kinds_run_at_the_sample_time_on_the_design_vehicle(kind: str, cls: type) -> None:
    config = DepthControlConfig(kind=kind)  # type: ignore[arg-type]
    ctrl = build_depth_controller(config, 0.04, DESIGN, 6)
    assert type(ctrl) is cls
    assert ctrl.dt == 0.04
    own = getattr(config, kind)
    assert ctrl.config == dataclasses.replace(own, dt=0.04)  # type: ignore[attr-defined]
    # The design vehicle's 20 deg planes, not the thesis submarine's 30.
    np.testing.assert_allclose(ctrl.limits.upper, [math.radians(20.0)] * 2, rtol=1e-15)  # type: ignore[attr-defined]
    if kind != "lqi":
        assert ctrl.speed == 5.0  # type: ignore[attr-defined]
