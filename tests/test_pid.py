"""The cascaded PID depth autopilot (autopilot.pid) on the truth plant with plane lag."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import fsolve

from autopilot import vehicle
from autopilot.controller import Reference
from autopilot.pid import CascadedPid, PidConfig, steady_depth_rate_gains
from hil.config import ConfigError, from_mapping
from plant_sim.submarine import THETA, H, Submarine, SubmarineParams, W, no_disturbance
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


def test_allocation_gain_matches_the_plant_in_steady_state() -> None:
    # Hold a small stern plane on the (nonlinear-kinematics) plant until it settles and
    # compare the depth rate per pitch with K_theta derived from (2.4).
    k_theta, k_bow = steady_depth_rate_gains(
        vehicle.full_model(THESIS_SUBMARINE), THESIS_SUBMARINE.speed_ft_s
    )
    plant = Submarine(SubmarineParams(free_surface=False))
    x = plant.initial_state(100.0)
    for k in range(6000):
        x = plant.step(x, np.array([0.0, np.deg2rad(1.0), 0.0]), no_disturbance, k * DT, DT)
    rate = x[W] * np.cos(x[THETA]) - THESIS_SUBMARINE.speed_ft_s * np.sin(x[THETA])
    assert -rate / x[THETA] == pytest.approx(k_theta, rel=0.02)
    assert 3.0 < k_theta < THESIS_SUBMARINE.speed_ft_s
    assert 0.5 < k_bow < 1.0


def test_deeper_reference_pitches_bow_down_with_stern_plane_down() -> None:
    out = CascadedPid().step(np.array([0.0, 0.0, 0.0, 30.0]), hold_depth(32.0)(0.0))
    assert out.telemetry["theta_c_rad"] < 0.0
    # Positive stern plane gives negative pitch acceleration (B[Q, dS] < 0): bow down.
    assert out.u[vehicle.STERN] > 0.0
    assert THESIS_SUBMARINE.B[vehicle.Q, vehicle.STERN] * out.u[vehicle.STERN] < 0.0


def test_smooth_depth_step_converges_in_calm_water() -> None:
    run = simulate(
        CascadedPid(), smooth_depth_step(30.0, 5.0, 10.0, 120.0), 600.0, np.r_[0, 0, 0, 30.0]
    )
    depth = run.x[:, H]
    last = tail(run, 150.0)
    assert np.max(np.abs(run.h_d[last] - depth[last])) < 0.02
    # No sustained oscillation: depth and planes at rest over the last 150 s.
    assert np.ptp(depth[last]) < 0.02
    assert np.max(np.abs(run.u[last])) < np.deg2rad(0.2)
    assert depth.max() - 35.0 < 1.0
    assert np.max(np.abs(run.x[:, THETA])) <= np.deg2rad(5.0) + 1e-3


def test_without_depth_rate_feedback_the_depth_loop_oscillates() -> None:
    # Why Kd_h = 1: a plain PI outer loop at the same bandwidth is unstable with the lag.
    ctrl = CascadedPid(PidConfig(depth_rate_gain=0.0))
    run = simulate(ctrl, smooth_depth_step(30.0, 5.0, 10.0, 120.0), 600.0, np.r_[0, 0, 0, 30.0])
    assert np.ptp(run.x[tail(run, 150.0), H]) > 2.0


def test_constant_heave_load_is_rejected_by_the_integral() -> None:
    run = simulate(
        CascadedPid(), hold_depth(30.0), 700.0, np.r_[0, 0, 0, 30.0], heave_load(HALF_BOW_HEAVE_LBF)
    )
    last = tail(run, 100.0)
    assert np.max(np.abs(30.0 - run.x[last, H])) < 0.02
    # Equilibrium of (2.4) with h' = 0 in (5.9) (w = U tan theta), Q = 0 and the bow plane
    # at zero: the pitch and stern plane the integrals must have found.
    A, B, R = THESIS_SUBMARINE.A, THESIS_SUBMARINE.B, THESIS_SUBMARINE.R
    load = R[:2] @ np.array([HALF_BOW_HEAVE_LBF, 0.0])

    def residual(p: np.ndarray) -> np.ndarray:
        theta, stern = p
        w = THESIS_SUBMARINE.speed_ft_s * np.tan(theta)
        return A[:2, W] * w + A[:2, THETA] * theta + B[:2, vehicle.STERN] * stern + load

    theta, stern = fsolve(residual, np.zeros(2), xtol=1e-12)
    assert run.x[-1, THETA] == pytest.approx(theta, rel=2e-3)
    assert run.u[-1, vehicle.STERN] == pytest.approx(stern, rel=2e-3)
    assert abs(run.u[-1, vehicle.BOW]) < 1e-6


def test_anti_windup_bounds_the_overshoot_after_a_long_saturation() -> None:
    # A 30 ft set-point jump saturates the allocation (theta_c and bow plane) for ~35 s.
    overshoot = {}
    for anti_windup in (True, False):
        ctrl = CascadedPid(PidConfig(anti_windup=anti_windup))
        run = simulate(ctrl, hold_depth(60.0), 500.0, np.r_[0, 0, 0, 30.0])
        saturated = np.sum(np.abs(run.u[:, vehicle.BOW]) >= LIMIT - 1e-12) * DT
        assert saturated > 20.0
        overshoot[anti_windup] = run.x[:, H].max() - 60.0
    assert overshoot[True] < 7.5
    assert overshoot[False] > 2.0 * overshoot[True]


@settings(max_examples=60, deadline=None)
@given(
    x=VEHICLE_STATES,
    h_d=st.floats(0.0, 500.0),
    rate_d=st.floats(-3.0, 3.0),
    ticks=st.integers(1, 30),
)
def test_commands_stay_within_plane_limits(
    x: tuple[float, ...], h_d: float, rate_d: float, ticks: int
) -> None:
    ctrl = CascadedPid()
    ref = Reference(x_d=np.array([rate_d, 0.0, 0.0, h_d]), xdot_d=np.array([0.0, 0, 0, rate_d]))
    for _ in range(ticks):  # let the integrators build up first
        out = ctrl.step(np.array(x), ref)
        assert out.u.shape == (2,)
        assert np.all(np.abs(out.u) <= LIMIT)
        assert abs(out.telemetry["theta_c_rad"]) <= np.deg2rad(5.0) + 1e-15


def test_reset_forgets_the_integrals() -> None:
    ctrl = CascadedPid()
    x, ref = np.array([0.1, 0.0, 0.01, 30.0]), hold_depth(31.0)(0.0)
    first = ctrl.step(x, ref).u
    for _ in range(50):
        ctrl.step(x, ref)
    assert not np.allclose(ctrl.step(x, ref).u, first)
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.step(x, ref).u, first)


@pytest.mark.parametrize(
    "field,value",
    [
        ("dt", 0.0),
        ("theta_max_deg", -1.0),
        ("theta_max_deg", 60.0),
        ("pitch_damping", 0.0),
        ("bandwidth_ratio", 0.5),
        ("depth_rate_gain", -1.0),
        ("plane_limit_deg", 0.0),
    ],
)
def test_invalid_configuration_is_rejected(field: str, value: float) -> None:
    assert_field_rejected(PidConfig, field, value)


def test_pitch_loop_too_fast_for_the_planes_is_rejected() -> None:
    # A tiny pitch range asks for a pitch bandwidth the lagging planes cannot follow.
    with pytest.raises(ValueError, match="too fast"):
        CascadedPid(PidConfig(theta_max_deg=0.2))


def test_configuration_loads_from_a_toml_table() -> None:
    cfg = from_mapping(PidConfig, {"theta_max_deg": 4, "anti_windup": False})
    assert cfg == PidConfig(theta_max_deg=4.0, anti_windup=False)
    with pytest.raises(ConfigError, match="unknown"):
        from_mapping(PidConfig, {"theta_max": 4.0})


def test_bad_state_is_rejected() -> None:
    with pytest.raises(ValueError, match="state"):
        CascadedPid().step(np.zeros(3), hold_depth(30.0)(0.0))
    with pytest.raises(ValueError, match="state"):
        CascadedPid().step(np.array([0.0, np.nan, 0.0, 30.0]), hold_depth(30.0)(0.0))
