"""The plant (2.4)-(2.5) with the depth kinematics (5.9) and the free surface."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from plant_sim.submarine import (
    THETA,
    H,
    Submarine,
    SubmarineParams,
    W,
    apply_free_surface,
    depth_rate,
    no_disturbance,
)
from vehicles import THESIS_SUBMARINE


def _run(sub: Submarine, x: np.ndarray, u: np.ndarray, dt: float, t_end: float) -> np.ndarray:
    for k in range(round(t_end / dt)):
        x = sub.step(x, u, no_disturbance, k * dt, dt)
    return x


def test_linear_part_matches_matrix_exponential() -> None:
    sub = Submarine(SubmarineParams(free_surface=False))
    x0 = np.array([0.1, 1e-3, 2e-3, 50.0])
    u = np.array([0.2, -0.1, 30.0])
    x = _run(sub, x0, u, 0.1, 20.0)
    # Exact solution of the 3-state LTI part with constant input.
    A, B = THESIS_SUBMARINE.A, THESIS_SUBMARINE.B
    M = np.zeros((4, 4))
    M[:3, :3] = A
    M[:3, 3] = B @ u
    z = expm(M * 20.0) @ np.append(x0[:3], 1.0)
    np.testing.assert_allclose(x[:3], z[:3], rtol=1e-7, atol=1e-10)


def test_bow_plane_down_makes_the_hull_sink() -> None:
    # Positive bow plane gives positive (downward) heave acceleration (B[0, 0] > 0).
    sub = Submarine()
    x = _run(sub, sub.initial_state(30.0), np.array([0.3, 0.0, 0.0]), 0.1, 30.0)
    assert x[W] > 0.0
    assert x[H] > 30.0


def test_depth_kinematics_cos_sin() -> None:
    assert depth_rate(1.0, 0.0, 8.43) == pytest.approx(1.0)
    theta = np.deg2rad(5.0)
    assert depth_rate(0.0, theta, 8.43) == pytest.approx(-8.43 * np.sin(theta))
    assert depth_rate(2.0, theta, 8.43) == pytest.approx(2.0 * np.cos(theta) - 8.43 * np.sin(theta))


def test_the_hull_cannot_rise_above_the_surface() -> None:
    sub = Submarine()

    # A strong upward pull (negative heave force) from 2 ft depth.
    def pull(_t: float, _x: np.ndarray) -> np.ndarray:
        return np.array([-40000.0, 0.0])

    x = sub.initial_state(2.0)
    depths = []
    for k in range(600):
        x = sub.step(x, np.zeros(3), pull, k * 0.1, 0.1)
        depths.append(x[H])
    assert min(depths) == 0.0
    assert sub.at_surface(x)
    # Held at the surface, the hull has no upward velocity left.
    assert depth_rate(x[W], x[THETA], sub.speed_ft_s) >= -1e-12


def test_without_free_surface_the_same_pull_lifts_the_hull_out() -> None:
    sub = Submarine(SubmarineParams(free_surface=False))

    def pull(_t: float, _x: np.ndarray) -> np.ndarray:
        return np.array([-40000.0, 0.0])

    x = sub.initial_state(2.0)
    for k in range(600):
        x = sub.step(x, np.zeros(3), pull, k * 0.1, 0.1)
    assert x[H] < 0.0


@settings(max_examples=200, deadline=None)
@given(
    w=st.floats(-5, 5),
    theta=st.floats(-0.3, 0.3),
    h=st.floats(-10, 10),
)
def test_free_surface_projection_is_idempotent_and_never_above(
    w: float, theta: float, h: float
) -> None:
    x = np.array([w, 0.0, theta, h])
    y = apply_free_surface(x, 8.43)
    assert y[H] >= 0.0
    np.testing.assert_array_equal(apply_free_surface(y, 8.43), y)
    if h >= 0.0:
        np.testing.assert_array_equal(y, x)


def test_deterministic() -> None:
    sub = Submarine()
    u = np.array([0.1, 0.05, 0.0])
    a = _run(sub, sub.initial_state(10.0), u, 0.1, 50.0)
    b = _run(sub, sub.initial_state(10.0), u, 0.1, 50.0)
    np.testing.assert_array_equal(a, b)


def test_step_size_convergence() -> None:
    sub = Submarine(SubmarineParams(free_surface=False))
    u = np.array([0.2, 0.1, 0.0])
    coarse = _run(sub, sub.initial_state(20.0), u, 0.2, 60.0)
    fine = _run(sub, sub.initial_state(20.0), u, 0.01, 60.0)
    np.testing.assert_allclose(coarse, fine, rtol=1e-6, atol=1e-8)


def _numpy_rk4_step(sub: Submarine, x: np.ndarray, u: np.ndarray, d: np.ndarray, dt: float):
    """An independent RK4 step of (2.5) + (5.9) with numpy products and a constant d."""

    def f(s: np.ndarray) -> np.ndarray:
        rates = THESIS_SUBMARINE.A @ s[:3] + THESIS_SUBMARINE.B @ u + THESIS_SUBMARINE.R @ d
        h_rate = s[W] * np.cos(s[THETA]) - sub.speed_ft_s * np.sin(s[THETA])
        return np.append(rates, h_rate)

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


@settings(max_examples=200, deadline=None)
@given(
    x=st.tuples(st.floats(-10, 10), st.floats(-0.1, 0.1), st.floats(-0.5, 0.5), st.floats(0, 300)),
    u=st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-500, 500)),
    d=st.tuples(st.floats(-1e5, 1e5), st.floats(-1e7, 1e7)),
    dt=st.floats(1e-3, 0.2),
)
def test_float_arithmetic_matches_numpy_products(
    x: tuple[float, ...], u: tuple[float, ...], d: tuple[float, ...], dt: float
) -> None:
    """The plain-float derivative and RK4 step against numpy's matrix products."""
    sub = Submarine(SubmarineParams(free_surface=False))
    xa, ua, da = np.array(x), np.array(u), np.array(d)
    A, B, R = THESIS_SUBMARINE.A, THESIS_SUBMARINE.B, THESIS_SUBMARINE.R
    expected = np.append(A @ xa[:3] + B @ ua + R @ da, depth_rate(xa[W], xa[THETA], sub.speed_ft_s))
    # Rounding of the sums: relative to the sum of the terms' magnitudes.
    magnitude = np.append(
        np.abs(A) @ np.abs(xa[:3]) + np.abs(B) @ np.abs(ua) + np.abs(R) @ np.abs(da),
        abs(xa[W]) + sub.speed_ft_s,
    )
    error = np.abs(sub.derivative(xa, ua, da) - expected)
    assert np.all(error <= 1e-14 * magnitude)

    got = sub.step(xa, ua, lambda _t, _x: da, 0.0, dt)
    want = _numpy_rk4_step(sub, xa, ua, da, dt)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15 * float(np.max(magnitude)))


def test_stage_states_reach_the_disturbance_at_the_stage_times() -> None:
    sub = Submarine(SubmarineParams(free_surface=False))
    seen: list[tuple[float, np.ndarray]] = []

    def record(t: float, x: np.ndarray) -> np.ndarray:
        seen.append((t, x.copy()))
        return np.zeros(2)

    x0 = np.array([0.5, 0.01, 0.02, 20.0])
    sub.step(x0, np.zeros(3), record, 3.0, 0.1)
    assert [t for t, _ in seen] == [3.0, 3.05, 3.05, 3.1]
    np.testing.assert_array_equal(seen[0][1], x0)
    k1 = sub.derivative(x0, np.zeros(3), np.zeros(2))
    np.testing.assert_allclose(seen[1][1], x0 + 0.05 * k1, rtol=1e-15)


def test_matrices_of_the_wrong_shape_are_refused() -> None:
    with pytest.raises(ValueError, match=r"R of \(2.4\) must have shape \(3, 2\)"):
        Submarine(R=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="must be finite"):
        Submarine(A=np.full((3, 3), np.nan))


# -- overridden matrices, RK4's stage depths, the surface offset, error texts ----------
# (mutation testing, docs/testing.md: each pins a behaviour the tests above leave open)


def test_derivative_is_a_x_plus_b_u_plus_r_d_for_any_matrices() -> None:
    # (2.5) with full matrices (the thesis's third row, theta' = Q, hides most terms)
    rng = np.random.default_rng(7)
    A, B, R = rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    sub = Submarine(A=A, B=B, R=R)
    assert np.array_equal(sub.B, B)
    x, u, d = np.array([0.3, -0.02, 0.05, 40.0]), rng.normal(size=3), rng.normal(size=2)
    expected_h = x[W] * np.cos(x[THETA]) - THESIS_SUBMARINE.speed_ft_s * np.sin(x[THETA])
    expected = np.concatenate([A @ x[:3] + B @ u + R @ d, [expected_h]])
    np.testing.assert_allclose(sub.derivative(x, u, d), expected, rtol=1e-12)


def test_rk4_stages_see_the_depth_a_depth_dependent_load_feels() -> None:
    # w' = k h (a load proportional to depth), h' = w at theta = 0: the linear system
    # z' = M z on z = (w, h), for which one RK4 step is the degree-4 Taylor polynomial
    # of exp(M dt), sum_n (M dt)^n / n!.
    k, dt = -0.3, 0.5
    A, B = np.zeros((3, 3)), np.zeros((3, 3))
    R = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    sub = Submarine(SubmarineParams(free_surface=False), A=A, B=B, R=R)
    M = np.array([[0.0, k], [1.0, 0.0]])
    z0 = np.array([0.4, 20.0])
    taylor = sum(np.linalg.matrix_power(M * dt, n) / math.factorial(n) for n in range(5))
    x = sub.step(
        np.array([z0[0], 0.0, 0.0, z0[1]]), np.zeros(3), lambda _t, s: (k * s[H], 0.0), 0.0, dt
    )
    np.testing.assert_allclose([x[W], x[H]], taylor @ z0, rtol=1e-12)


def test_free_surface_holds_the_hull_at_a_surface_depth_below_zero() -> None:
    # surface at 2 ft: rising at 4 ft/s from 2.5 ft crosses it within 0.5 s, not 0 ft
    sub = Submarine(SubmarineParams(surface_depth_ft=2.0), A=np.zeros((3, 3)))
    x = sub.step(np.array([-4.0, 0.0, 0.0, 2.5]), np.zeros(3), no_disturbance, 0.0, 0.5)
    assert x[H] == 2.0 and x[W] == 0.0
    assert sub.at_surface(x)


def test_a_downward_velocity_above_the_surface_is_kept() -> None:
    # h' = 0.5 ft/s (down) at theta = 0: only the height is clipped
    y = apply_free_surface(np.array([0.5, 0.0, 0.0, -0.1]), THESIS_SUBMARINE.speed_ft_s)
    assert y.tolist() == [0.5, 0.0, 0.0, 0.0]


def test_at_surface_within_its_tolerance_and_never_without_a_surface() -> None:
    sub = Submarine()
    assert sub.at_surface(Submarine.initial_state(depth_ft=1e-9))
    assert not sub.at_surface(Submarine.initial_state(depth_ft=0.5))
    assert not Submarine(SubmarineParams(free_surface=False)).at_surface(Submarine.initial_state())


def test_initial_state_defaults_to_rest_at_the_surface() -> None:
    assert Submarine.initial_state().tolist() == [0.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize("name", ["A", "B"])
def test_a_bad_matrix_is_named(name: str) -> None:
    with pytest.raises(ValueError, match=f"^{name} of \\(2.4\\) must have shape"):
        Submarine(**{name: np.zeros((2, 3))})
