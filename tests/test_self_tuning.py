"""Tests of the indirect self-tuning controller (chapter 5 comparison) and its RLS.

The closed-loop tests run the controller against the truth plant
plant_sim.submarine.Submarine, with the hydroplane servo (2.20)-(2.21) between
them: a first-order lag of T = 0.82 s integrated on sub-steps, and the
+-30 deg mechanical limit.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot import vehicle
from autopilot.controller import Reference
from autopilot.self_tuning import (
    N_OUTPUTS,
    N_PARAMS,
    RecursiveLeastSquares,
    SelfTuningConfig,
    SelfTuningController,
    StateVariableFilter,
)
from hil.config import ConfigError, from_mapping
from plant_sim.submarine import Submarine
from vehicles import THESIS_SUBMARINE

LIMIT = THESIS_SUBMARINE.plane_limit_rad
SERVO_T_S = 0.82
#: Heave force (lbf) giving 0.005 ft/s^2 of heave acceleration through R of (2.4),
#: about a fifth of what the bow plane can produce at full deflection.
MODERATE_HEAVE_LBF = 0.005 / THESIS_SUBMARINE.R[0, 0]


# ---------------------------------------------------------------- RLS alone


def test_rls_identifies_noise_free_regression_exactly() -> None:
    rng = np.random.default_rng(7)
    theta_true = rng.normal(size=(N_PARAMS, N_OUTPUTS))
    rls = RecursiveLeastSquares(N_PARAMS, N_OUTPUTS, forgetting=0.98, p0=1e6)
    for _ in range(200):
        phi = rng.normal(size=N_PARAMS)
        rls.update(phi, phi @ theta_true)
    np.testing.assert_allclose(rls.theta, theta_true, rtol=0, atol=1e-8)
    # The a priori error on fresh data is then zero too.
    phi = rng.normal(size=N_PARAMS)
    np.testing.assert_allclose(rls.update(phi, phi @ theta_true), 0.0, atol=1e-8)


def test_rls_tracks_a_parameter_step_with_memory_one_over_one_minus_lambda() -> None:
    # Unit-size regressor of random sign: the exponentially weighted LS estimate
    # after n samples of the new value keeps a fraction lambda^n of the old one
    # (1/e after 1 / (1 - lambda) = 50 samples for lambda = 0.98).
    lam = 0.98
    rng = np.random.default_rng(3)
    rls = RecursiveLeastSquares(1, forgetting=lam, p0=1.0)
    for _ in range(600):
        phi = rng.choice([-1.0, 1.0], size=1)
        rls.update(phi, 1.0 * phi)
    remaining = {}
    for n in range(1, 201):
        phi = rng.choice([-1.0, 1.0], size=1)
        rls.update(phi, 3.0 * phi)
        remaining[n] = (3.0 - rls.theta[0, 0]) / (3.0 - 1.0)
    for n in (10, 50, 150):
        assert remaining[n] == pytest.approx(lam**n, abs=1e-3)
    assert 0.3 < remaining[50] < 0.45


def test_rls_step_tracking_several_parameters() -> None:
    rng = np.random.default_rng(11)
    before, after = np.array([1.0, -2.0, 0.5]), np.array([1.5, -1.0, 0.0])
    rls = RecursiveLeastSquares(3, forgetting=0.98, p0=10.0)
    for _ in range(600):
        phi = rng.normal(size=3)
        rls.update(phi, phi @ before)
    errors = []
    for _ in range(200):
        phi = rng.normal(size=3)
        rls.update(phi, phi @ after)
        errors.append(np.linalg.norm(rls.theta[:, 0] - after) / np.linalg.norm(after - before))
    assert errors[9] > 0.6  # not dead-beat: old data still weigh after 10 samples
    assert 0.15 < errors[49] < 0.6  # about 1/e after the memory length
    assert errors[199] < 0.05


def test_rls_covariance_bounded_without_excitation_and_starvation_visible() -> None:
    n, p0, lam, cap = 4, 1.0, 0.98, 100.0
    # Only the first direction is excited.
    phi = np.array([1.0, 0.0, 0.0, 0.0])
    free = RecursiveLeastSquares(n, forgetting=lam, p0=p0)
    bounded = RecursiveLeastSquares(n, forgetting=lam, p0=p0, max_variance=cap)
    for _ in range(200):
        free.update(phi, np.array([2.0]))
    # Wind-up: the three unexcited variances grow as lambda^-k.
    assert free.trace == pytest.approx((n - 1) * p0 / lam**200, rel=1e-3)
    for _ in range(5000):
        bounded.update(phi, np.array([2.0]))
        assert np.max(np.linalg.eigvalsh(bounded.P)) <= cap * (1 + 1e-12)
    P = bounded.P
    assert np.all(np.isfinite(P))
    np.testing.assert_array_equal(P, P.T)
    assert np.min(np.linalg.eigvalsh(P)) > 0.0
    assert bounded.capped
    # The excited direction keeps its forgetting: for |phi| = 1 the update is
    # p <- p / (lambda + p), whose fixed point is p = 1 - lambda.
    assert P[0, 0] == pytest.approx(1.0 - lam, rel=1e-6)
    assert bounded.theta[0, 0] == pytest.approx(2.0, abs=1e-9)
    # The starved directions are plain to see in the condition number ...
    assert bounded.condition == pytest.approx(cap / (1.0 - lam), rel=1e-6)
    # ... and their gain is at the dead-beat limit: one sample in a starved
    # direction moves that parameter the fraction cap / (lambda + cap) of the way.
    bounded.update(np.array([0.0, 1.0, 0.0, 0.0]), np.array([5.0]))
    assert bounded.theta[1, 0] == pytest.approx(5.0 * cap / (lam + cap), rel=1e-9)
    assert bounded.theta[0, 0] == pytest.approx(2.0, abs=1e-9)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"forgetting": 0.0},
        {"forgetting": 1.2},
        {"p0": -1.0},
        {"p0": math.inf},
        {"p0": 2.0, "max_variance": 1.0},
        {"theta0": np.zeros((2, 1))},
    ],
)
def test_rls_rejects_bad_arguments(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        RecursiveLeastSquares(3, **kwargs)


def test_rls_rejects_non_finite_data() -> None:
    rls = RecursiveLeastSquares(2)
    with pytest.raises(ValueError, match="non-finite"):
        rls.update(np.array([1.0, np.nan]), np.array([0.0]))


# ---------------------------------------------------------------- state-variable filter


def test_state_variable_filter_derivative_of_a_ramp() -> None:
    tau, dt, slope = 1.0, 0.1, 0.3
    svf = StateVariableFilter(tau, dt)
    for k in range(300):
        t = k * dt
        filtered, deriv = svf.update(np.array([2.0 + slope * t]))
    # The filter lags a ramp by slope * tau; its derivative is the slope.
    assert deriv[0] == pytest.approx(slope, abs=1e-9)
    assert filtered[0] == pytest.approx(2.0 + slope * (t - tau), abs=1e-8)


def test_state_variable_filter_on_a_sinusoid_matches_the_analytic_response() -> None:
    tau, dt, omega = 1.0, 0.1, 1.0
    svf = StateVariableFilter(tau, dt)
    H = 1.0 / (1.0 + 1j * omega * tau)
    for k in range(400):
        t = k * dt
        filtered, deriv = svf.update(np.array([math.sin(omega * t)]))
    expected = np.imag(H * np.exp(1j * omega * t))
    expected_deriv = np.imag(1j * omega * H * np.exp(1j * omega * t))
    assert filtered[0] == pytest.approx(expected, abs=1e-3)
    assert deriv[0] == pytest.approx(expected_deriv, abs=1e-3)


# ---------------------------------------------------------------- closed loop on the truth plant


def smooth_dive(t: float, h0: float = 30.0, dh: float = 5.0, t0: float = 5.0, T: float = 40.0):
    """Cosine depth step h0 -> h0 + dh over [t0, t0 + T]; w_d = h_d', theta_d = 0 (5.11)."""
    tau = min(max((t - t0) / T, 0.0), 1.0)
    moving = 0.0 < tau < 1.0
    h_d = h0 + dh * (1.0 - math.cos(math.pi * tau)) / 2.0
    hdot_d = dh * math.pi / (2.0 * T) * math.sin(math.pi * tau) if moving else 0.0
    hddot_d = dh * math.pi**2 / (2.0 * T**2) * math.cos(math.pi * tau) if moving else 0.0
    return Reference(
        x_d=np.array([hdot_d, 0.0, 0.0, h_d]), xdot_d=np.array([hddot_d, 0.0, 0.0, hdot_d])
    )


def closed_loop(
    ctrl: SelfTuningController,
    plant: Submarine,
    disturbance: Callable[[float, np.ndarray], np.ndarray],
    t_end: float = 150.0,
    substeps: int = 5,
) -> dict[str, np.ndarray]:
    """Run the loop; returns per-tick depth error (ft), pitch (rad), commands (rad), telemetry."""
    x = plant.initial_state(depth_ft=30.0)
    planes = np.zeros(2)
    h = ctrl.dt / substeps
    a = math.exp(-h / SERVO_T_S)
    t = 0.0
    rows, commands, telemetry = [], [], []
    for _ in range(round(t_end / ctrl.dt)):
        ref = smooth_dive(t)
        out = ctrl.step(x, ref)
        command = np.clip(out.u, -LIMIT, LIMIT)
        for _ in range(substeps):
            planes = a * planes + (1.0 - a) * command
            x = plant.step(x, np.array([*planes, 0.0]), disturbance, t, h)
            t += h
        rows.append((x[vehicle.H] - smooth_dive(t).x_d[vehicle.H], x[vehicle.THETA]))
        commands.append(out.u)
        telemetry.append(out.telemetry)
    arr = np.array(rows)
    return {
        "depth_error": arr[:, 0],
        "pitch": arr[:, 1],
        "u": np.array(commands),
        "fault": np.array([tm["fault"] for tm in telemetry]),
        "fallback": np.array([tm["b_fallback"] for tm in telemetry]),
        "drift": np.array([max(tm["param_drift_w"], tm["param_drift_q"]) for tm in telemetry]),
    }


def calm(_t: float, _x: np.ndarray) -> np.ndarray:
    return np.zeros(2)


def test_calm_water_depth_step_converges() -> None:
    ctrl = SelfTuningController()
    run = closed_loop(ctrl, Submarine(), calm)
    last_30s = slice(-300, None)
    assert np.max(np.abs(run["depth_error"])) < 0.5
    assert np.max(np.abs(run["depth_error"][last_30s])) < 0.01
    assert np.max(np.abs(np.rad2deg(run["pitch"]))) < 0.5
    assert np.all(np.abs(run["u"]) <= LIMIT)
    # The plant is the nominal one: the estimate stays there, no fault, no fallback.
    assert np.max(run["drift"]) < 0.2
    assert not run["fault"].any()
    assert not run["fallback"].any()


def test_identifies_a_stern_plane_loss_and_flags_it() -> None:
    B = np.array(THESIS_SUBMARINE.B)
    B[:, vehicle.STERN] *= 0.5  # the stern plane has lost half its effectiveness
    ctrl = SelfTuningController()
    run = closed_loop(ctrl, Submarine(B=B), calm)
    np.testing.assert_allclose(ctrl.estimate().B[:, 1], B[:2, vehicle.STERN], rtol=0.1)
    np.testing.assert_allclose(ctrl.estimate().B[:, 0], B[:2, vehicle.BOW], rtol=0.1)
    assert run["fault"][-1] == 1.0
    assert np.max(np.abs(run["depth_error"][-300:])) < 0.01


def test_tracks_under_a_moderate_sinusoidal_heave_disturbance() -> None:
    def heave(t: float, _x: np.ndarray) -> np.ndarray:
        return np.array([MODERATE_HEAVE_LBF * math.sin(0.6 * t), 0.0])

    ctrl = SelfTuningController()
    run = closed_loop(ctrl, Submarine(), heave)
    assert np.max(np.abs(run["depth_error"])) < 0.6
    assert np.max(np.abs(run["depth_error"][-500:])) < 0.05
    assert np.max(np.abs(np.rad2deg(run["pitch"][-500:]))) < 0.1
    assert np.all(np.abs(run["u"]) <= LIMIT)
    # The thesis's failure mode in miniature: the plant is nominal, yet with
    # the wave load in the regression and little excitation the estimates
    # wander far from it (and the parameter-based fault flag goes off).
    assert run["drift"][-1] > 1.0
    assert run["fault"][-1] == 1.0


# ---------------------------------------------------------------- limits, reset, configuration

state = st.tuples(
    st.floats(-5.0, 5.0), st.floats(-0.2, 0.2), st.floats(-0.6, 0.6), st.floats(0.0, 300.0)
)
reference = st.tuples(
    st.floats(-1.0, 1.0), st.floats(-0.05, 0.05), st.floats(-0.3, 0.3), st.floats(0.0, 300.0)
)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(state, reference, st.floats(-0.1, 0.1)), min_size=1, max_size=80))
def test_commands_within_plane_limits_for_random_states(steps: list) -> None:
    ctrl = SelfTuningController()
    for x, x_d, rate in steps:
        out = ctrl.step(np.array(x), Reference(x_d=np.array(x_d), xdot_d=np.full(4, rate)))
        assert out.u.shape == (2,)
        assert np.all(np.abs(out.u) <= LIMIT)
        assert all(math.isfinite(v) for v in out.telemetry.values())


def test_reset_restores_the_initial_behaviour() -> None:
    rng = np.random.default_rng(5)
    xs = rng.uniform([-0.5, -0.01, -0.05, 20.0], [0.5, 0.01, 0.05, 40.0], size=(80, 4))
    ref = Reference.hold(np.array([0.0, 0.0, 0.0, 30.0]))
    ctrl = SelfTuningController()
    first = [ctrl.step(x, ref).u for x in xs]
    ctrl.reset()
    second = [ctrl.step(x, ref).u for x in xs]
    np.testing.assert_array_equal(np.array(first), np.array(second))
    assert not np.allclose(first[0], first[-1])


def test_configuration_loads_from_a_table() -> None:
    cfg = from_mapping(SelfTuningConfig, {"forgetting": 0.95, "surface_slopes": [0.1, 0.3]})
    assert cfg.forgetting == 0.95
    assert cfg.surface_slopes == (0.1, 0.3)
    assert SelfTuningController(cfg).rls.forgetting == 0.95


@pytest.mark.parametrize(
    ("table", "word"),
    [
        ({"forgetting": 1.5}, "forgetting"),
        ({"p0": 0.0}, "p0"),
        ({"surface_slopes": [0.2]}, "surface_slopes"),
        ({"corrective_gain": [0.01, -1.0]}, "corrective_gain"),
        ({"dt": 0.0}, "dt"),
        ({"min_input_gain_ratio": 1.5}, "min_input_gain_ratio"),
        ({"fault_persistence": 0}, "fault_persistence"),
        ({"forgeting": 0.98}, "unknown"),
    ],
)
def test_invalid_configuration_is_a_clear_error(table: dict, word: str) -> None:
    with pytest.raises(ConfigError, match=word):
        from_mapping(SelfTuningConfig, table)


def test_bad_state_is_rejected() -> None:
    ctrl = SelfTuningController()
    ref = Reference.hold(np.zeros(4))
    with pytest.raises(ValueError, match="state"):
        ctrl.step(np.zeros(3), ref)
    with pytest.raises(ValueError, match="state"):
        ctrl.step(np.array([0.0, np.nan, 0.0, 10.0]), ref)
