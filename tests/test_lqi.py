"""The LQI baseline (autopilot.lqi) on the truth plant with plane lag."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot import vehicle
from autopilot.controller import Reference
from autopilot.lqi import LqiConfig, LqiController, bryson_weights, depth_pitch_model, lqi_gain
from hil.config import ConfigError, from_mapping
from plant_sim.submarine import THETA, H, W
from tests.closed_loop import (
    DT,
    HALF_BOW_HEAVE_LBF,
    LIMIT,
    VEHICLE_STATES,
    heave_load,
    hold_depth,
    simulate,
    smooth_depth_step,
    tail,
)
from tests.config_checks import assert_field_rejected
from vehicles import THESIS_SUBMARINE

START = np.array([0.0, 0.0, 0.0, 30.0])


def test_discrete_gain_agrees_with_the_continuous_lqr() -> None:
    # At dt = 0.1 s (closed-loop poles below 0.6 rad/s) the sampled design is close to
    # the continuous LQR with the same weights; a wrong augmentation would not be.
    cfg = LqiConfig()
    m = depth_pitch_model(vehicle.full_model(THESIS_SUBMARINE), THESIS_SUBMARINE.speed_ft_s)
    Ac = np.zeros((6, 6))
    Ac[:4, :4] = m.A
    Ac[4, H] = Ac[5, THETA] = 1.0
    Bc = np.vstack([m.B, np.zeros((2, 2))])
    Kc, _, _ = control.lqr(Ac, Bc, *bryson_weights(cfg, THESIS_SUBMARINE.planes.limit_deg))
    Kd = lqi_gain(cfg, vehicle.full_model(THESIS_SUBMARINE), THESIS_SUBMARINE.speed_ft_s, 30.0)
    np.testing.assert_allclose(Kd, Kc, rtol=0.1, atol=1e-3 * np.abs(Kc).max())


def test_feed_forward_makes_the_design_model_follow_the_reference() -> None:
    ctrl = LqiController()
    x_d = np.array([0.2, 0.0, 0.0, 40.0])
    xdot_d = np.array([0.004, 0.0, 0.0, 0.2])
    u_ff = ctrl.feed_forward(x_d, xdot_d)
    xdot = vehicle.full_model(THESIS_SUBMARINE).derivative(x_d[:3], np.append(u_ff, 0.0))
    np.testing.assert_allclose(xdot[:2], xdot_d[:2], atol=1e-12)


def test_smooth_depth_step_converges_in_calm_water() -> None:
    run = simulate(LqiController(), smooth_depth_step(30.0, 5.0, 10.0, 120.0), 400.0, START)
    last = tail(run, 150.0)
    assert np.max(np.abs(run.h_d - run.x[:, H])) < 0.05
    assert np.max(np.abs(run.h_d[last] - run.x[last, H])) < 0.005
    assert np.ptp(run.x[last, H]) < 0.005
    assert np.max(np.abs(run.u[last])) < np.deg2rad(0.1)
    # The pitch stays inside its Bryson maximum all the way: a pure-heave dive.
    assert np.max(np.abs(run.x[:, THETA])) < np.deg2rad(0.2)


def test_constant_heave_load_is_rejected_by_the_integrals() -> None:
    run = simulate(LqiController(), hold_depth(30.0), 400.0, START, heave_load(HALF_BOW_HEAVE_LBF))
    last = tail(run, 100.0)
    assert np.max(np.abs(30.0 - run.x[last, H])) < 0.005
    assert np.max(np.abs(run.x[last, THETA])) < np.deg2rad(0.01)
    # At w = Q = theta = 0 the planes must cancel the load alone: B_n u = -R_n d (5.1).
    planes = np.linalg.solve(
        THESIS_SUBMARINE.B[:2, :2], -THESIS_SUBMARINE.R[:2] @ np.array([HALF_BOW_HEAVE_LBF, 0.0])
    )
    np.testing.assert_allclose(run.u[-1], planes, rtol=1e-3)
    assert abs(run.x[-1, W]) < 1e-3


def test_anti_windup_bounds_the_overshoot_after_a_long_saturation() -> None:
    # A 30 ft set-point jump: a pure-heave dive saturates both planes for well over a minute.
    overshoot = {}
    for anti_windup in (True, False):
        ctrl = LqiController(LqiConfig(anti_windup=anti_windup))
        run = simulate(ctrl, hold_depth(60.0), 300.0, START)
        saturated = np.sum(np.abs(run.u) >= LIMIT - 1e-12, axis=0) * DT
        assert np.all(saturated > 60.0)
        overshoot[anti_windup] = run.x[:, H].max() - 60.0
    assert overshoot[True] < 3.0
    assert overshoot[False] > 3.0 * overshoot[True]


@settings(max_examples=60, deadline=None)
@given(
    x=VEHICLE_STATES,
    h_d=st.floats(0.0, 500.0),
    rate_d=st.floats(-3.0, 3.0),
    acc_d=st.floats(-0.1, 0.1),
    ticks=st.integers(1, 30),
)
def test_commands_stay_within_plane_limits(
    x: tuple[float, ...], h_d: float, rate_d: float, acc_d: float, ticks: int
) -> None:
    ctrl = LqiController()
    ref = Reference(x_d=np.array([rate_d, 0.0, 0.0, h_d]), xdot_d=np.array([acc_d, 0, 0, rate_d]))
    for _ in range(ticks):
        out = ctrl.step(np.array(x), ref)
        assert out.u.shape == (2,)
        assert np.all(np.abs(out.u) <= LIMIT)
        assert np.all(np.isfinite(list(out.telemetry.values())))


def test_reset_forgets_the_integrals() -> None:
    ctrl = LqiController()
    x, ref = np.array([0.0, 0.0, 0.0, 30.0]), hold_depth(30.1)(0.0)
    first = ctrl.step(x, ref).u
    for _ in range(50):
        ctrl.step(x, ref)
    # 52 forward-Euler steps of the error h - h_d = -0.1 ft, none of them saturated.
    assert ctrl.step(x, ref).telemetry["depth_integral_ft_s"] == pytest.approx(-0.1 * 5.2)
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.step(x, ref).u, first)


@pytest.mark.parametrize(
    "field,value",
    [
        ("dt", -0.1),
        ("max_depth_error_ft", 0.0),
        ("max_pitch_error_deg", -0.2),
        ("max_heave_rate_error_ft_s", 0.0),
        ("max_pitch_rate_error_deg_s", 0.0),
        ("integral_time_s", 0.0),
        ("plane_limit_deg", 120.0),
    ],
)
def test_invalid_configuration_is_rejected(field: str, value: float) -> None:
    assert_field_rejected(LqiConfig, field, value)


def test_configuration_loads_from_a_toml_table() -> None:
    cfg = from_mapping(LqiConfig, {"max_depth_error_ft": 1, "integral_time_s": 30.0})
    assert cfg == LqiConfig(max_depth_error_ft=1.0, integral_time_s=30.0)
    with pytest.raises(ConfigError, match="expected a number"):
        from_mapping(LqiConfig, {"max_depth_error_ft": "0.5"})


def test_model_without_both_planes_is_rejected() -> None:
    one_plane = vehicle.full_model(THESIS_SUBMARINE).with_B(THESIS_SUBMARINE.B[:, :1])
    with pytest.raises(ValueError, match="dB, dS"):
        LqiController(model=one_plane)
    no_bow = vehicle.full_model(THESIS_SUBMARINE).with_B(
        THESIS_SUBMARINE.B * np.array([0.0, 1.0, 1.0])
    )
    with pytest.raises(ValueError, match="singular"):
        LqiController(model=no_bow)
