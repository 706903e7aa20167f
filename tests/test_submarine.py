"""The plant (2.4)-(2.5) with the depth kinematics (5.9) and the free surface."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from autopilot import vehicle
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
    A, B = vehicle.A_THESIS, vehicle.B_THESIS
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
    assert depth_rate(x[W], x[THETA], sub.params.speed_ft_s) >= -1e-12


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
