"""Integrators and filters under varying inputs, against closed forms worked out here.

A constant input cannot tell a trapezoid from a rectangle rule, a filter from its
absence, or a gain of alpha from one of 1 - alpha; a ramp and a sine can:

* the sliding surface's integral sigma (autopilot.smc.SlidingSurface, trapezoidal
  rule): exact for a ramp, and for a sine within the trapezoid's error bound;
* the reduced-model controller's wave filter (autopilot.depth_control): the exact
  discretisation of 1 / (tau s + 1) with the input held over each interval, so its
  ramp response and its sine gain and phase are known in closed form;
* the depth guidance (autopilot.guidance.DepthTargetFilter) with several sub-steps
  per tick: the reference's rate and acceleration are the derivatives of its depth.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot import vehicle
from autopilot.controller import Reference
from autopilot.depth_control import ReducedModelController
from autopilot.guidance import DepthFilterConfig, DepthTargetFilter
from autopilot.smc import SlidingSurface
from tests.stand_in_law import RecordingInner
from vehicles import THESIS_SUBMARINE

DT = 0.1


# -- the sliding surface's integral -----------------------------------------------------------
@given(slope=st.floats(-5.0, 5.0), offset=st.floats(-2.0, 2.0), n=st.integers(2, 200))
def test_surface_integral_of_a_ramp_is_exact(slope: float, offset: float, n: int) -> None:
    S = np.array([[1.0, 2.0], [0.0, -1.0]])
    lam = np.array([0.3, 2.0])
    surf = SlidingSurface(S, lam, dt=DT)
    direction = np.array([1.0, 0.5])
    for k in range(n):
        t = k * DT
        s = surf.advance((offset + slope * t) * direction)
    t = (n - 1) * DT
    # Integral of (offset + slope t) from 0 to t, exact for the trapezoid on a line.
    sigma = (offset * t + 0.5 * slope * t * t) * (S @ direction)
    np.testing.assert_allclose(surf.sigma, sigma, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(s, (offset + slope * t) * (S @ direction) + lam * sigma, atol=1e-9)


def test_surface_integral_of_a_sine_is_within_the_trapezoid_error() -> None:
    omega, n = 0.7, 400
    surf = SlidingSurface(np.eye(1), np.array([1.0]), dt=DT)
    sigmas = []
    for k in range(n):
        surf.advance(np.array([math.sin(omega * k * DT)]))
        sigmas.append(surf.sigma[0])
    t = np.arange(n) * DT
    exact = (1.0 - np.cos(omega * t)) / omega
    # Trapezoid error over [0, t]: <= t dt^2 max|f''| / 12 = t dt^2 omega^2 / 12.
    bound = t * DT**2 * omega**2 / 12.0 + 1e-12
    assert np.all(np.abs(np.array(sigmas) - exact) <= bound)
    # A rectangle rule's error reaches dt/2 |f| = 0.05 here, 40 times the trapezoid's.
    assert np.max(np.abs(np.array(sigmas) - exact)) < 0.1 * DT / 2


# -- the wave filter --------------------------------------------------------------------------
def _filtered(tau: float, states: list[np.ndarray]) -> np.ndarray:
    inner = RecordingInner(DT)
    ctrl = ReducedModelController(
        inner,  # type: ignore[arg-type]
        measured_integral=True,
        speed_ft_s=THESIS_SUBMARINE.speed_ft_s,
        wave_filter_s=tau,
    )
    rest = Reference(x_d=np.zeros(4), xdot_d=np.zeros(4))
    for x in states:
        ctrl.step(x, rest)
    # Columns: w, Q, theta, depth error (= filtered h).
    rows = [[*c["x"], c["known"][0], c["integral"][0][0]] for c in inner.calls]  # type: ignore[index,misc]
    return np.array(rows)


def test_the_wave_filter_lags_a_ramp_by_its_time_constant() -> None:
    tau, slope, n = 8.0, 0.05, 1200
    states = [np.array([0.0, 0.0, 0.0, slope * k * DT]) for k in range(n)]
    h = _filtered(tau, states)[:, 3]
    # y_k = a y_(k-1) + (1 - a) x_k, a = exp(-dt / tau), y_0 = x_0 = 0, x_k = c k dt:
    # y_k = c (k dt - dt a (1 - a^k) / (1 - a)); its lag tends to dt a / (1 - a) ~ tau - dt/2.
    a = math.exp(-DT / tau)
    k = np.arange(n)
    expected = slope * (k * DT - DT * a * (1.0 - a**k) / (1.0 - a))
    np.testing.assert_allclose(h, expected, rtol=1e-9, atol=1e-12)
    lag = DT * a / (1.0 - a)
    assert lag == pytest.approx(tau - DT / 2, rel=1e-3)


@settings(max_examples=20, deadline=None)
@given(tau=st.floats(0.5, 20.0), omega=st.floats(0.05, 3.0))
def test_the_wave_filter_gain_and_phase_on_a_sine(tau: float, omega: float) -> None:
    n = int(12 * tau / DT) + int(40 / (omega * DT)) + 10
    t = np.arange(n) * DT
    w_in = np.sin(omega * t)
    states = [np.array([w, 0.5 * w, 0.1 * w, 0.0]) for w in w_in]
    seen = _filtered(tau, states)
    # H(z) = (1 - a) / (1 - a z^-1) at z = exp(i omega dt): the steady state is
    # |H| sin(omega t + arg H); the transient decays as a^k (12 tau: below 1e-5).
    a = math.exp(-DT / tau)
    H = (1.0 - a) / (1.0 - a * cmath.exp(-1j * omega * DT))
    steady = abs(H) * np.sin(omega * t + cmath.phase(H))
    late = t > 12 * tau
    np.testing.assert_allclose(seen[late, 0], steady[late], atol=2e-5)
    np.testing.assert_allclose(seen[late, 1], 0.5 * steady[late], atol=2e-5)
    np.testing.assert_allclose(seen[late, 2], 0.1 * steady[late], atol=2e-5)


def test_without_a_wave_filter_the_state_passes_unchanged() -> None:
    states = [np.array([math.sin(k), math.cos(k), 0.01 * k, 3.0 + k]) for k in range(20)]
    seen = _filtered(0.0, states)
    # x_prev + 1 (x - x_prev): x to the last bit or two.
    np.testing.assert_allclose(seen[:, :3], np.array(states)[:, :3], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(seen[:, 3], np.array(states)[:, vehicle.H], rtol=1e-15)


# -- the guidance's derivatives ---------------------------------------------------------------
@pytest.mark.parametrize(("dt", "substep"), [(0.5, 0.1), (0.3, 0.07), (0.1, 0.1)])
def test_the_guidance_rate_and_acceleration_are_the_derivatives_of_its_depth(
    dt: float, substep: float
) -> None:
    f = DepthTargetFilter(DepthFilterConfig(max_substep_s=substep))
    fine = DepthTargetFilter(DepthFilterConfig(max_substep_s=substep))
    f.set_target(20.0)
    fine.set_target(20.0)
    n_sub = math.ceil(dt / substep - 1e-9)
    h, v = [0.0], [0.0]
    for _ in range(round(220.0 / dt)):
        ref = f.step(dt)
        # The same motion sub-step by sub-step: each sub-step has a constant
        # acceleration, so its rate is linear and its depth a parabola in time.
        for _ in range(n_sub):
            r0 = fine.reference()
            r1 = fine.step(dt / n_sub)
            a = r1.xdot_d[0]
            assert r1.x_d[0] - r0.x_d[0] == pytest.approx(a * dt / n_sub, abs=1e-12)
            parabola = r0.x_d[3] + r0.x_d[0] * dt / n_sub + 0.5 * a * (dt / n_sub) ** 2
            assert r1.x_d[3] == pytest.approx(parabola, abs=1e-12)
            # The reference's own derivative fields: h' = w_d (5.11), and w_d' = h''.
            assert r1.xdot_d[3] == r1.x_d[0]
        np.testing.assert_allclose(ref.x_d, r1.x_d, atol=1e-12)
        np.testing.assert_allclose(ref.xdot_d, r1.xdot_d, atol=1e-12)
        h.append(ref.x_d[3])
        v.append(ref.x_d[0])
    # Over the whole run the depth is the integral of the rate (within the
    # trapezoid's error on piecewise-linear rates: exact at sub-step knots).
    if n_sub == 1:
        np.testing.assert_allclose(np.diff(h), 0.5 * (np.array(v[1:]) + v[:-1]) * dt, atol=1e-12)
    assert h[-1] == pytest.approx(20.0, abs=1e-3)
    assert max(v) == pytest.approx(0.25)
