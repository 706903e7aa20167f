"""Observers, FDI and the (4.25) extraction of thesis chapter 3 / section 4.3 / (5.2)-(5.4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.linalg import expm
from scipy.signal import place_poles, ss2tf

from autopilot.linear_model import LinearModel, is_observable
from autopilot.observers import (
    DedicatedObserverScheme,
    DisturbanceEstimatorConfig,
    LuenbergerObserver,
    ObserverDesignError,
    ObserverDisturbanceEstimator,
    ResidualEvaluator,
    ResidualEvaluatorConfig,
    UIODoesNotExist,
    UnknownInputObserver,
    design_uio,
    isolate_sensor_faults,
    place_observer_gain,
)
from hil.config import ConfigError, from_mapping

# Pneumatic servo (3.24) and the MIMO example (3.28)-(3.29).
SERVO_A = np.array([[0.0, 1.0], [-4.33, -3.13]])
SERVO_B = np.array([[0.0], [-4.33]])
SERVO_C = np.array([[0.0, 1.0]])
MIMO_A = np.array([[-2.0, 0.1], [2.0, 3.0]])
MIMO_B = np.diag([5.0, 1.0])
MIMO_A_FAULT = np.array([[6.0, 10.0], [20.0, 5.0]])


def zoh_step(A: np.ndarray, G: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(expm(A dt), int_0^dt expm(A s) ds G) from the augmented exponential (test-side)."""
    n, q = A.shape[0], G.shape[1]
    M = np.zeros((n + q, n + q))
    M[:n, :n], M[:n, n:] = A, G
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


def roots2(b: float, c: float) -> np.ndarray:
    """Roots of s^2 + b s + c by the quadratic formula."""
    disc = complex(b * b - 4 * c) ** 0.5
    return np.array([(-b + disc) / 2, (-b - disc) / 2])


def assert_same_set(a: np.ndarray, b: np.ndarray, tol: float) -> None:
    assert np.allclose(np.sort_complex(np.asarray(a, complex)), np.sort_complex(b), atol=tol)


# ----------------------------------------------------------------- thesis numbers


def test_servo_printed_gain_does_not_place_minus_14_and_100() -> None:
    Ke = np.array([[17.13], [50.7131]])
    # y = x2: A - Ke C = [[0, 1 - 17.13], [-4.33, -3.13 - 50.7131]], worked by hand.
    expected = roots2(3.13 + 50.7131, -(1 - 17.13) * -4.33)
    eig = np.linalg.eigvals(SERVO_A - Ke @ SERVO_C)
    assert_same_set(eig, expected, 1e-9)
    assert_same_set(eig, np.array([1.26732643, -55.11042643]), 1e-6)  # unstable observer
    # Reading y = x1 gives s^2 + (17.13 + 3.13) s + 17.13 * 3.13 + 4.33 + 50.7131: complex.
    eig1 = np.linalg.eigvals(SERVO_A - Ke @ np.array([[1.0, 0.0]]))
    assert_same_set(eig1, roots2(17.13 + 3.13, 17.13 * 3.13 + 4.33 + 50.7131), 1e-9)
    assert np.all(np.abs(eig1.imag) > 2.0)


def test_servo_gain_for_minus_14_and_100() -> None:
    L = place_observer_gain(SERVO_A, SERVO_C, [-14.0, -100.0])
    # s^2 + (3.13 + l2) s + 4.33 (1 - l1) = (s + 14)(s + 100)
    np.testing.assert_allclose(L.ravel(), [1 - 1400 / 4.33, 114 - 3.13], rtol=1e-9)
    assert is_observable(SERVO_A, SERVO_C)  # (3.25)


def test_servo_state_space_does_not_realise_3_23() -> None:
    num, den = ss2tf(SERVO_A, SERVO_B, SERVO_C, np.zeros((1, 1)))
    np.testing.assert_allclose(den, [1.0, 3.13, 4.33])
    # C (sI - A)^-1 B = -4.33 s / (s^2 + 3.13 s + 4.33), not 4.33 / (...) of (3.23).
    np.testing.assert_allclose(num.ravel(), [0.0, -4.33, 0.0], atol=1e-12)


def test_mimo_eigenvalues_3_30_and_3_31() -> None:
    assert_same_set(np.linalg.eigvals(MIMO_A), np.array([-2.0397, 3.0397]), 5e-5)
    assert_same_set(np.linalg.eigvals(MIMO_A_FAULT), np.array([19.6510, -8.6510]), 5e-5)


def test_mimo_printed_gains_3_32_unstable_4_39_stable() -> None:
    model = LinearModel(A=MIMO_A, B=MIMO_B)
    L_332 = np.array([[21.0, 32.1], [1692.0, 21.0]])
    L_439 = np.array([[21.0, -17.9], [1692.0, 21.0]])
    for L in (L_332, L_439):  # eigenvalues from trace and determinant of A - L
        M = MIMO_A - L
        assert_same_set(np.linalg.eigvals(M), roots2(-np.trace(M), np.linalg.det(M)), 1e-6)
    eig_332 = np.linalg.eigvals(MIMO_A - L_332)
    eig_439 = np.linalg.eigvals(MIMO_A - L_439)
    assert max(eig_332.real) > 200  # (3.32): 212.06 and -253.06, diverging observer
    assert np.allclose(eig_439.real, -20.5) and np.allclose(abs(eig_439.imag), 174.395, atol=1e-3)
    with pytest.raises(ObserverDesignError, match="non-negative real part"):
        ObserverDisturbanceEstimator(model, 1e-3, ResidualEvaluatorConfig(1.0), L=L_332)
    ObserverDisturbanceEstimator(model, 1e-3, ResidualEvaluatorConfig(1.0), L=L_439)


# ----------------------------------------------------------------- pole placement


def test_unobservable_pair_raises() -> None:
    with pytest.raises(ObserverDesignError, match="not observable"):
        place_observer_gain(np.diag([-1.0, -2.0]), [[1.0, 0.0]], [-5.0, -6.0])


def test_bad_poles_raise() -> None:
    with pytest.raises(ObserverDesignError, match="negative real part"):
        place_observer_gain(SERVO_A, SERVO_C, [14.0, 100.0])
    with pytest.raises(ObserverDesignError, match="need 2"):
        place_observer_gain(SERVO_A, SERVO_C, [-14.0])
    with pytest.raises(ObserverDesignError, match="conjugate"):
        place_observer_gain(MIMO_A, np.eye(2), [-1.0 + 1j, -3.0])


def test_single_output_repeated_pole_and_redundant_sensors() -> None:
    L = place_observer_gain(SERVO_A, SERVO_C, [-5.0, -5.0])
    np.testing.assert_allclose(L.ravel(), [1 - 25 / 4.33, 10 - 3.13], rtol=1e-9)
    C2 = np.array([[0.0, 1.0], [0.0, 2.0]])  # the same sensor twice: rank 1
    L2 = place_observer_gain(SERVO_A, C2, [-14.0, -100.0])
    np.testing.assert_allclose(np.poly(SERVO_A - L2 @ C2), np.poly([-14.0, -100.0]), rtol=1e-9)


# ----------------------------------------------------------------- Luenberger observer

poles2 = st.tuples(st.floats(-40.0, -0.5), st.floats(0.5, 30.0)).map(lambda p: (p[0], p[0] - p[1]))
vec2 = st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)).filter(lambda v: np.hypot(*v) > 0.1)


@settings(max_examples=30, deadline=None)
@given(poles=poles2, e0=vec2, seed=st.integers(0, 2**32 - 1))
def test_servo_error_obeys_designed_dynamics(poles, e0, seed) -> None:
    dt = 0.02
    model = LinearModel(A=SERVO_A, B=SERVO_B, C=SERVO_C)
    Phi, Gam = zoh_step(SERVO_A, SERVO_B, dt)
    rng = np.random.default_rng(seed)
    x = rng.normal(size=2)
    obs = LuenbergerObserver(model, place_observer_gain(SERVO_A, SERVO_C, poles), dt)
    obs.reset(x - np.array(e0))
    u = np.zeros(1)
    errs = []
    for _ in range(12):
        obs.update(SERVO_C @ x, u)
        errs.append(obs.error(x))
        u = rng.normal(size=1)  # any input: a matched model's error ignores it
        x = Phi @ x + Gam @ u
    # Cayley-Hamilton with the designed eigenvalues z = exp(p dt):
    z1, z2 = np.exp(np.array(poles) * dt)
    for k in range(len(errs) - 2):
        predicted = (z1 + z2) * errs[k + 1] - z1 * z2 * errs[k]
        assert np.allclose(errs[k + 2], predicted, atol=1e-9 * (1 + np.abs(x).max()))
    # so e_k = z1^k a + z2^k b: |e| shrinks by max |z| per sample once transients pass
    a = (errs[1] - z2 * errs[0]) / (z1 - z2)
    b = errs[0] - a
    k = len(errs) - 1
    assert np.linalg.norm(errs[k]) <= max(z1, z2) ** k * (np.linalg.norm(a) + np.linalg.norm(b))


@settings(max_examples=30, deadline=None)
@given(poles=poles2, e0=vec2, seed=st.integers(0, 2**32 - 1))
def test_full_state_error_is_the_sampled_continuous_error(poles, e0, seed) -> None:
    dt = 0.01
    model = LinearModel(A=MIMO_A, B=MIMO_B)
    L = place_observer_gain(MIMO_A, np.eye(2), poles)
    est = ObserverDisturbanceEstimator(model, dt, ResidualEvaluatorConfig(1.0), L=L)
    obs = est.observer
    Phi, Gam = zoh_step(MIMO_A, MIMO_B, dt)
    rng = np.random.default_rng(seed)
    x = rng.normal(size=2)
    obs.reset(x - np.array(e0))
    u = np.zeros(2)
    for k in range(20):
        obs.update(x, u)
        # (3.9) with f = 0, solved in continuous time: e(t) = expm((A - L C) t) e0.
        expected = expm((MIMO_A - L) * k * dt) @ np.array(e0)
        assert np.allclose(obs.error(x), expected, atol=1e-9 * (1 + np.abs(x).max()))
        last = obs.error(x)
        u = rng.normal(size=2)
        x = Phi @ x + Gam @ u
    # |e| shrinks at least as exp(p_max t), up to the eigenvector conditioning
    bound = np.linalg.cond(np.linalg.eig(MIMO_A - L)[1]) * math.exp(max(poles) * 19 * dt)
    assert np.linalg.norm(last) <= (bound + 1e-9) * np.hypot(*e0)


def test_observer_input_checks() -> None:
    est = ObserverDisturbanceEstimator(
        LinearModel(A=MIMO_A, B=MIMO_B), 0.01, ResidualEvaluatorConfig(1.0), poles=[-5, -6]
    )
    with pytest.raises(ValueError, match="y must have 2"):
        est.update([1.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        est.update([np.nan, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="exactly one"):
        ObserverDisturbanceEstimator(LinearModel(A=MIMO_A, B=MIMO_B), 0.01, est.evaluator.config)


# ----------------------------------------------------------------- unknown-input observer

UIO_A = np.array([[-1.0, 1.0, 0.0], [0.0, -2.0, 1.0], [1.0, 0.0, -3.0]])
UIO_B = np.array([[1.0], [0.0], [1.0]])
UIO_E = np.array([[0.0], [1.0], [0.0]])
UIO_C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def test_uio_design_satisfies_3_14() -> None:
    d = design_uio(UIO_A, UIO_C, UIO_E, [-5.0, -6.0])
    n = 3
    np.testing.assert_allclose((d.H @ UIO_C - np.eye(n)) @ UIO_E, 0.0, atol=1e-12)
    np.testing.assert_allclose(d.T, np.eye(n) - d.H @ UIO_C, atol=1e-12)
    # every coefficient of (3.15) other than F e vanishes: T A - F T - K C = 0
    np.testing.assert_allclose(d.T @ UIO_A - d.F @ d.T - d.K @ UIO_C, 0.0, atol=1e-12)
    # x3 is unobservable through (C, A1); its mode -3 stays, the others are placed
    assert_same_set(np.linalg.eigvals(d.F), np.array([-5.0, -6.0, -3.0]), 1e-9)


def test_uio_existence_and_detectability_checks() -> None:
    with pytest.raises(UIODoesNotExist, match=r"rank\(CE\) = 0 != rank\(E\) = 1"):
        design_uio(UIO_A, [[1.0, 0.0, 0.0]], UIO_E, [-5.0, -6.0, -7.0])
    # y = x1, d on x1: A1 keeps x2's own dynamics a22, invisible in y.
    E = [[1.0], [0.0]]
    design_uio([[-1.0, 1.0], [0.5, -2.0]], [[1.0, 0.0]], E, [-4.0])
    with pytest.raises(UIODoesNotExist, match="not detectable"):
        design_uio([[-1.0, 1.0], [0.5, 2.0]], [[1.0, 0.0]], E, [-4.0])
    with pytest.raises(ObserverDesignError, match="2 observable mode"):
        design_uio(UIO_A, UIO_C, UIO_E, [-5.0])


def _simulate_uio(d_seq: np.ndarray, fault: np.ndarray, seed: int) -> tuple[float, float]:
    """Max |r| and max |y| over a run with unknown input d (along E) and a fault on x1."""
    dt = 0.05
    model = LinearModel(A=UIO_A, B=UIO_B, C=UIO_C, R=UIO_E)
    rng = np.random.default_rng(seed)
    x = rng.normal(size=3)
    uio = UnknownInputObserver(model, [-5.0, -6.0], dt, x0=x)
    Phi, Gam = zoh_step(UIO_A, np.hstack([UIO_B, UIO_E, np.eye(3)[:, :1]]), dt)
    u = np.zeros(1)
    r_max = y_max = 0.0
    for dk, fk in zip(d_seq, fault, strict=True):
        y = UIO_C @ x
        r_max = max(r_max, np.abs(uio.update(y, u)).max())
        y_max = max(y_max, np.abs(y).max())
        u = rng.normal(size=1)
        x = Phi @ x + Gam @ np.concatenate([u, [dk, fk]])
    return r_max, y_max


@settings(max_examples=25, deadline=None)
@given(
    d=st.lists(st.floats(-50.0, 50.0), min_size=20, max_size=80),
    seed=st.integers(0, 2**32 - 1),
)
def test_uio_residual_is_blind_to_unknown_input(d, seed) -> None:
    r_max, y_max = _simulate_uio(np.array(d), np.zeros(len(d)), seed)
    assert r_max <= 1e-9 * max(1.0, y_max)


def test_uio_residual_sees_a_fault_outside_E() -> None:
    n = 60
    d = np.random.default_rng(1).normal(scale=20.0, size=n)
    f = np.where(np.arange(n) >= 20, 1.0, 0.0)
    r_blind, _ = _simulate_uio(d, np.zeros(n), 2)
    r_fault, _ = _simulate_uio(d, f, 2)
    assert r_blind < 1e-10
    # continuous steady state of C e for e' = F e + T R_f f: about |C F^-1 T e1| ~ 0.2
    d_c = design_uio(UIO_A, UIO_C, UIO_E, [-5.0, -6.0])
    steady = np.abs(UIO_C @ np.linalg.solve(d_c.F, d_c.T @ np.eye(3)[:, 0])).max()
    assert 0.5 * steady < r_fault < 1.5 * steady


# ----------------------------------------------------------------- residual evaluation


def _run(ev: ResidualEvaluator, rs, dt: float = 0.1):
    return [ev.update(np.atleast_1d(r), k * dt) for k, r in enumerate(rs)]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 0.999), min_size=1, max_size=50))
def test_no_detection_below_threshold(levels) -> None:
    ev = ResidualEvaluator(ResidualEvaluatorConfig(thresholds=2.0, on_samples=1), 2)
    for k, lv in enumerate(levels):  # ||r||_2 = 2 lv < 2
        det = ev.update([2 * lv * 0.6, -2 * lv * 0.8], 0.1 * k)
        assert not det.fault and det.since is None and not det.events


@settings(max_examples=30, deadline=None)
@given(on=st.integers(1, 6), k0=st.integers(0, 10))
def test_detection_after_exactly_on_samples(on, k0) -> None:
    ev = ResidualEvaluator(ResidualEvaluatorConfig(thresholds=1.0, on_samples=on), 1)
    rs = [0.5] * k0 + [1.0] * 20
    dets = _run(ev, rs)
    first = next(k for k, d in enumerate(dets) if d.fault)
    assert first == k0 + on - 1
    assert dets[first].since == pytest.approx(0.1 * k0)
    assert [str(e) for e in dets[first].events] == ["detected", "isolated 0"]


def test_hysteresis_stops_chattering() -> None:
    rs = [1.05 if k % 2 else 0.95 for k in range(40)] + [0.5] * 10
    cfg = ResidualEvaluatorConfig(thresholds=1.0, off_samples=3, release_ratio=0.8)
    dets = _run(ResidualEvaluator(cfg, 1), rs)
    kinds = [e.kind for d in dets for e in d.events if e.component is None]
    assert kinds == ["detected", "cleared"]
    cleared = next(k for k, d in enumerate(dets) if d.events and not d.fault)
    assert cleared == 40 + 3 - 1  # 3 samples below 0.8
    # without hysteresis and persistence the same residual toggles the flag every sample
    bare = ResidualEvaluatorConfig(thresholds=1.0, release_ratio=1.0)
    dets = _run(ResidualEvaluator(bare, 1), rs)
    assert sum(1 for d in dets for e in d.events if e.component is None) >= 39


def test_isolation_names_the_component() -> None:
    cfg = ResidualEvaluatorConfig(thresholds=(0.1, 1.0, 0.5), on_samples=2)
    ev = ResidualEvaluator(cfg, 3)
    dets = _run(ev, [[0.05, 0.5, 0.2]] * 3 + [[0.05, 0.5, 0.7]] * 3)
    assert not dets[3].fault and dets[4].fault
    assert dets[4].isolated == (False, False, True)
    assert [str(e) for e in dets[4].events] == ["detected", "isolated 2"]
    assert dets[4].events[0].t == pytest.approx(0.4) and dets[4].since == pytest.approx(0.3)
    assert dets[4].level == pytest.approx(1.4)


def test_l2_and_inf_norms() -> None:
    r = [0.8, 0.8]  # ||r||_2 = 1.13, ||r||_inf = 0.8
    assert ResidualEvaluator(ResidualEvaluatorConfig(1.0, norm="l2"), 2).update(r, 0.0).fault
    assert not ResidualEvaluator(ResidualEvaluatorConfig(1.0, norm="inf"), 2).update(r, 0).fault


def test_low_pass_ignores_a_single_spike() -> None:
    cfg = ResidualEvaluatorConfig(thresholds=1.0, tau_lp=1.0)
    spike = [0.0] * 3 + [5.0] + [0.0] * 5  # 5 (1 - exp(-0.1)) = 0.48 < 1
    assert not any(d.fault for d in _run(ResidualEvaluator(cfg, 1), spike))
    assert any(d.fault for d in _run(ResidualEvaluator(cfg, 1), [0.0] * 3 + [5.0] * 5))


def test_evaluator_config_checks_and_toml() -> None:
    cfg = from_mapping(ResidualEvaluatorConfig, {"thresholds": [0.1, 2], "on_samples": 3})
    assert cfg.thresholds == (0.1, 2.0) and cfg.on_samples == 3
    assert from_mapping(ResidualEvaluatorConfig, {"thresholds": 0.5}).thresholds == 0.5
    with pytest.raises(ConfigError, match="release_ratio"):
        from_mapping(ResidualEvaluatorConfig, {"thresholds": 1, "release_ratio": 1.5})
    with pytest.raises(ConfigError, match="positive"):
        from_mapping(ResidualEvaluatorConfig, {"thresholds": [0.1, -1.0]})
    with pytest.raises(ValueError, match="3 per-component thresholds for a residual of 2"):
        ResidualEvaluator(ResidualEvaluatorConfig((1.0, 1.0, 1.0)), 2)
    ev = ResidualEvaluator(ResidualEvaluatorConfig(1.0), 1)
    ev.update([0.0], 1.0)
    with pytest.raises(ValueError, match="time must increase"):
        ev.update([0.0], 1.0)
    est = from_mapping(
        DisturbanceEstimatorConfig,
        {"poles": [-20, -30], "tau_f": 0.05, "evaluator": {"thresholds": [0.1, 0.1]}},
    )
    obs = ObserverDisturbanceEstimator.from_config(LinearModel(A=MIMO_A, B=MIMO_B), 0.01, est)
    assert_same_set(np.linalg.eigvals(MIMO_A - obs.observer.L), np.array([-20.0, -30.0]), 1e-9)


def test_detection_delay_of_a_step_fault() -> None:
    a, b, pole, dt, f, phi, on = -1.0, 1.0, -5.0, 0.01, 2.0, 0.1, 3
    model = LinearModel(A=[[a]], B=[[b]])
    cfg = ResidualEvaluatorConfig(thresholds=phi, on_samples=on)
    est = ObserverDisturbanceEstimator(model, dt, cfg, L=[[a - pole]])
    k_f = 50
    x, det_time, since = 0.0, None, None
    for k in range(200):
        est.update([x], [0.0])
        if est.detection.fault and det_time is None:
            det_time, since = k * dt, est.detection.since
        fk = f if k >= k_f else 0.0  # the fault is on over (t_k, t_k+1] from t_f = k_f dt
        x = solve_ivp(lambda t, s, fk=fk: a * s + fk, (0, dt), [x], rtol=1e-11, atol=1e-13).y[0, -1]
    # Sampled error after j samples of fault: e_j = Gd f (1 - z^j) / (1 - z), z = exp(pole dt).
    z, Gd = math.exp(pole * dt), (math.exp(a * dt) - 1) / a
    j = math.ceil(math.log(1 - phi * (1 - z) / (Gd * f)) / math.log(z))
    assert since == pytest.approx((k_f + j) * dt)
    assert det_time - k_f * dt == pytest.approx((j + on - 1) * dt)
    # continuous-time crossing of e(t) = f/5 (1 - exp(-5 t)) is within a sample of it
    assert abs(j * dt - math.log(1 - phi * -pole / f) / pole) <= dt


# ----------------------------------------------------------------- extraction (4.25)


def _closed_loop_run(rf, tau_f: float, dt: float, t_end: float, noise: float = 0.0, seed=0):
    """MIMO (3.28) under a stabilising state feedback with R f(t) added; returns t, Rf_hat, Rf."""
    model = LinearModel(A=MIMO_A, B=MIMO_B)
    K = place_poles(MIMO_A, MIMO_B, [-1.0, -2.0]).gain_matrix
    cfg = ResidualEvaluatorConfig(thresholds=1e3)
    est = ObserverDisturbanceEstimator(model, dt, cfg, poles=[-20.0, -30.0], tau_f=tau_f)
    rng = np.random.default_rng(seed)
    x, u = np.array([0.5, -0.2]), np.zeros(2)
    ts, est_rf, true_rf = [], [], []
    for k in range(round(t_end / dt)):
        t = k * dt
        y = x + noise * rng.normal(size=2)
        est_rf.append(est.update(y, u).Rf)
        ts.append(t)
        true_rf.append(rf(t))
        u = -K @ y
        sol = solve_ivp(
            lambda s, xx, u=u, t=t: MIMO_A @ xx + MIMO_B @ u + rf(t + s),
            (0, dt),
            x,
            rtol=1e-11,
            atol=1e-13,
        )
        x = sol.y[:, -1]
    return np.array(ts), np.array(est_rf), np.array(true_rf)


@pytest.mark.parametrize("tau_f", [0.0, 0.05, 0.2])
def test_constant_fault_is_recovered(tau_f) -> None:
    dt, R0 = 0.01, np.array([0.7, -1.5])
    t, est, _ = _closed_loop_run(lambda _t: R0, tau_f, dt, 2.5)
    # first-order filter from rest: error |R0| exp(-(t - dt)/tau_f)
    settled = t >= 2 * dt + 8 * tau_f
    tol = 1e-7 + np.linalg.norm(R0) * (math.exp(-8) if tau_f else 0.0)
    assert np.all(np.linalg.norm(est[settled] - R0, axis=1) <= tol)
    if tau_f:  # and it really is filtered: early on it has not reached R0
        assert np.linalg.norm(est[t == 3 * dt] - R0) > 0.5 * np.linalg.norm(R0)


@pytest.mark.parametrize("tau_f", [0.0, 0.05, 0.2])
def test_slowly_varying_fault_is_recovered_with_a_lag(tau_f) -> None:
    dt, w, R0 = 0.01, 1.0, np.array([1.0, -2.0])
    t, est, true = _closed_loop_run(lambda s: R0 * math.sin(w * s), tau_f, dt, 6.0)
    late = t >= 1.5 + 5 * tau_f
    err = np.abs(est[late] - true[late]).max(axis=0)
    # sampling averages over the last interval (delay dt/2), the filter lags by ~tau_f:
    # |1 - exp(-i w dt/2) / (1 + i w tau_f)| <= w (tau_f + dt/2)
    assert np.all(err <= np.abs(R0) * w * (tau_f + dt / 2) * 1.05)
    assert np.all(err >= np.abs(R0) * w * (tau_f + dt / 2) * 0.7)


def test_filter_attenuates_sensor_noise() -> None:
    dt, sigma, tau_f = 0.01, 1e-3, 0.1
    _, raw, _ = _closed_loop_run(lambda _t: np.zeros(2), 0.0, dt, 4.0, sigma, seed=3)
    _, filt, _ = _closed_loop_run(lambda _t: np.zeros(2), tau_f, dt, 4.0, sigma, seed=3)
    std_raw = raw[100:].std(axis=0)
    std_filt = filt[100:].std(axis=0)
    # raw: a backward difference of white noise, std ~ sqrt(2) sigma / dt
    assert np.all(np.abs(std_raw / (math.sqrt(2) * sigma / dt) - 1) < 0.15)
    # low-pass of differenced white noise, y_k = a y_(k-1) + (1 - a)(n_k - n_(k-1)):
    # variance 2 (1 - a)^2 / (1 + a) sigma^2, so the std falls by (1 - a) / sqrt(1 + a)
    a = math.exp(-dt / tau_f)
    assert np.all(np.abs(std_filt / std_raw / ((1 - a) / math.sqrt(1 + a)) - 1) < 0.15)


def test_extraction_does_not_depend_on_the_observer_gain() -> None:
    model = LinearModel(A=MIMO_A, B=MIMO_B)
    cfg = ResidualEvaluatorConfig(1.0)
    ests = [ObserverDisturbanceEstimator(model, 0.01, cfg, poles=p) for p in ([-5, -8], [-40, -90])]
    rng = np.random.default_rng(4)
    for _ in range(50):
        y, u = rng.normal(size=2), rng.normal(size=2)
        a, b = (e.update(y, u) for e in ests)
        np.testing.assert_allclose(a.Rf, b.Rf, rtol=1e-9, atol=1e-9)
    assert not np.allclose(a.residual, b.residual)
    with pytest.raises(ValueError, match="C = I"):
        ObserverDisturbanceEstimator(
            LinearModel(A=SERVO_A, B=SERVO_B, C=SERVO_C), 0.01, cfg, poles=[-14, -100]
        )


def test_system_fault_3_29_detected_extracted_and_cleared() -> None:
    """The thesis's MIMO scenario: fault (3.29) on from 1.25 s to 1.75 s."""
    dt = 1e-3
    model = LinearModel(A=MIMO_A, B=MIMO_B)
    K = place_poles(MIMO_A, MIMO_B, [-1.0, -2.0]).gain_matrix
    cfg = ResidualEvaluatorConfig(thresholds=0.01, on_samples=3, off_samples=20)
    est = ObserverDisturbanceEstimator(model, dt, cfg, L=[[21.0, -17.9], [1692.0, 21.0]])
    nominal, fault = zoh_step(MIMO_A, MIMO_B, dt), zoh_step(MIMO_A_FAULT, MIMO_B, dt)
    x, u = np.array([1.0, 1.0]), np.zeros(2)
    events, worst = [], 0.0
    for k in range(3000):
        t = k * dt
        faulty = 1.25 <= t < 1.75
        out = est.update(x, u)
        events += [(str(e), e.t) for e in est.detection.events if e.component is None]
        if 1.3 <= t < 1.75:  # R f = (A_fault - A) x, delayed by half a sample
            x_mid = x - 0.5 * dt * ((MIMO_A_FAULT @ x) + MIMO_B @ u)
            true = (MIMO_A_FAULT - MIMO_A) @ x_mid
            worst = max(worst, np.linalg.norm(out.Rf - true) / np.linalg.norm(true))
        u = np.array([math.sin(t), 0.0]) - K @ x
        Phi, Gam = fault if faulty else nominal
        x = Phi @ x + Gam @ u
    assert worst < 1e-3
    assert [e for e, _ in events] == ["detected", "cleared"]
    # the unstable faulty plant (3.31) leaves x ~ 7000: its residual takes long to fade
    assert 1.25 < events[0][1] < 1.26 and 1.75 < events[1][1] < 3.0


# ----------------------------------------------------------------- dedicated observer scheme

DOS_A = np.array([[-1.0, 1.0, 0.0], [0.0, -2.0, 1.0], [1.0, 0.0, -3.0]])
DOS_B = np.eye(3)[:, :1]


def _dos_run(sensor_bias: int | None, system_fault: bool) -> list:
    dt = 0.01
    model = LinearModel(A=DOS_A, B=DOS_B)
    for i in range(3):
        assert is_observable(DOS_A, np.eye(3)[i : i + 1])
    cfg = ResidualEvaluatorConfig(thresholds=(0.02,) * 3, on_samples=3, off_samples=5)
    dos = DedicatedObserverScheme(model, [-4.0, -5.0, -6.0], dt, cfg)
    nominal = zoh_step(DOS_A, DOS_B, dt)
    faulty = zoh_step(1.2 * DOS_A, DOS_B, dt)  # every parameter 20 % off, cf. section 3.4.1.3
    x, u, out = np.zeros(3), np.ones(1), []  # a step input from t = 0
    for k in range(600):
        y = x.copy()
        if sensor_bias is not None and k >= 300:
            y[sensor_bias] += 0.2
        out.append(dos.update(y, u))
        Phi, Gam = faulty if system_fault and k >= 300 else nominal
        x = Phi @ x + Gam @ u
    return out


@pytest.mark.parametrize("sensor", [0, 1, 2])
def test_dos_isolates_a_faulty_sensor(sensor) -> None:
    out = _dos_run(sensor, False)
    assert all(not r.faulty_sensors and not r.system_fault for r in out[:300])
    assert all(r.faulty_sensors == (sensor,) and not r.system_fault for r in out[303:])
    healthy = [i for i in range(3) if i != sensor]
    np.testing.assert_allclose(out[-1].residuals[healthy, sensor], 0.2, rtol=1e-9)


def test_dos_reports_a_system_fault() -> None:
    out = _dos_run(None, True)
    assert not any(r.system_fault or r.faulty_sensors for r in out[:300])
    # once the transient has passed (1 s) the pattern fits no single sensor
    assert all(r.system_fault and r.faulty_sensors == () for r in out[400:])


def test_isolation_rule_and_dos_checks() -> None:
    F, T = False, True
    assert isolate_sensor_faults([[F, T, F], [T, F, T], [F, T, F]]) == (1,)
    assert isolate_sensor_faults([[F, T], [T, F]]) == (0, 1)  # two sensors: ambiguous
    assert isolate_sensor_faults([[T, T, F], [T, T, F], [F, F, F]]) == ()
    with pytest.raises(ObserverDesignError, match="output 1"):
        DedicatedObserverScheme(
            LinearModel(A=np.array([[-1.0, 1.0], [0.0, -2.0]]), B=np.ones((2, 1))),
            [-5.0, -6.0],
            0.01,
            ResidualEvaluatorConfig(1.0),
        )


# ----------------------------------------------------------------- design checks and timing


def test_uio_design_checks_name_the_condition() -> None:
    with pytest.raises(UIODoesNotExist, match=r"condition \(i\) after \(3\.17\)"):
        design_uio(UIO_A, [[1.0, 0.0, 0.0]], UIO_E, [-5.0, -6.0, -7.0])
    with pytest.raises(ObserverDesignError, match=r"E must be 3 x q with q >= 1, got \(2, 1\)"):
        design_uio(UIO_A, UIO_C, [[0.0], [1.0]], [-5.0, -6.0])
    # the unobservable mode, to 6 decimals, and the step it fails
    with pytest.raises(UIODoesNotExist, match=r"modes \[2\.\] are not stable \(step \(iii\)"):
        design_uio([[-1.0, 1.0], [0.5, 2.0000004]], [[1.0, 0.0]], [[1.0], [0.0]], [-4.0])
    # stable means Re < 0 for a continuous design and |z| < 1 for a discrete one
    for pole in (0.0, 0.5):
        with pytest.raises(ObserverDesignError, match="UIO poles must be stable"):
            design_uio(UIO_A, UIO_C, UIO_E, [-5.0, pole])
    Ad = 0.1 * UIO_A  # a z-plane A whose fixed mode, -0.3, is inside the unit circle
    for z in (1.0, 1.5):
        with pytest.raises(ObserverDesignError, match="UIO poles must be stable"):
            design_uio(Ad, UIO_C, UIO_E, [0.5, z], discrete=True)
    d = design_uio(Ad, UIO_C, UIO_E, [0.5, 0.6], discrete=True)
    assert_same_set(np.linalg.eigvals(d.F), np.array([0.5, 0.6, -0.3]), 1e-9)


def test_uio_design_matrices_and_the_full_spectrum_rule() -> None:
    # n poles for a pair with a fixed mode (-3, x3 unobservable through (C, A1)): the one
    # nearest -3 (here -3.2, not the largest, -1) is dropped, the others placed.
    d = design_uio(UIO_A, UIO_C, UIO_E, [-5.0, -3.2, -1.0])
    assert_same_set(np.linalg.eigvals(d.F), np.array([-5.0, -1.0, -3.0]), 1e-9)
    np.testing.assert_allclose(d.A1, d.T @ UIO_A, atol=1e-12)  # (ii)
    np.testing.assert_allclose(d.F, d.A1 - d.K1 @ UIO_C, atol=1e-12)  # (iv)
    np.testing.assert_allclose(d.K, d.K1 + d.F @ d.H, atol=1e-12)
    # T = I - e2 e2^T keeps rows 1 and 3 of A: C A1 sees x3 through a13 = 1, so (C, A1) is
    # observable though C alone does not see x3; every pole is placed.
    A = np.array([[-1.0, 0.0, 1.0], [0.0, -2.0, 1.0], [1.0, 1.0, -3.0]])
    d = design_uio(A, UIO_C, UIO_E, [-5.0, -6.0, -7.0])
    assert_same_set(np.linalg.eigvals(d.F), np.array([-5.0, -6.0, -7.0]), 1e-6)
    # two unknown inputs, three outputs: rank(CE) = rank(E) = 2
    E2 = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    d = design_uio(UIO_A, np.eye(3), E2, [-5.0, -6.0, -7.0])
    np.testing.assert_allclose((d.H - E2 @ np.linalg.pinv(E2)) @ np.eye(3), 0.0, atol=1e-12)


def test_uio_with_a_known_input_and_its_start() -> None:
    F = np.array([[0.5], [0.0], [-1.0]])
    model = LinearModel(A=UIO_A, B=UIO_B, C=UIO_C, F=F, R=UIO_E)
    dt = 0.05
    uio = UnknownInputObserver(model, [-5.0, -6.0], dt)
    np.testing.assert_array_equal(uio.x_hat, np.zeros(3))  # x0 defaults to zero
    Phi, Gam = zoh_step(UIO_A, np.hstack([UIO_B, F, UIO_E]), dt)
    rng = np.random.default_rng(5)
    x = rng.normal(size=3)
    # the first update starts the estimate at x0 = 0: r_0 = y_0 - C 0
    np.testing.assert_allclose(uio.update(UIO_C @ x, [0.0], [0.0]), UIO_C @ x, rtol=1e-12)
    uio.reset(x)
    np.testing.assert_array_equal(uio.x_hat, x)
    u, w = np.zeros(1), np.zeros(1)
    for _ in range(30):  # matched model: blind to d, and the known input w is accounted for
        r = uio.update(UIO_C @ x, u, w)
        assert np.abs(r).max() <= 1e-9 * (1 + np.abs(x).max())
        u, w, d = rng.normal(size=1), rng.normal(size=1), rng.normal(scale=10.0, size=1)
        x = Phi @ x + Gam @ np.concatenate([u, w, d])
    for args, match in (
        (([1.0], [0.0], [0.0]), "y must have 2"),
        (([1.0, 0.0], [0.0, 0.0], [0.0]), "u_prev must have 1"),
        (([1.0, 0.0], [0.0], None), "w_prev is required"),
    ):
        with pytest.raises(ValueError, match=match):
            uio.update(*args)
    with pytest.raises(ValueError, match="x0 must have 3"):
        uio.reset([0.0])
    with pytest.raises(ObserverDesignError, match=r"model\.R \(E of \(3\.12\)\) has no columns"):
        UnknownInputObserver(LinearModel(A=UIO_A, B=UIO_B, C=UIO_C), [-5.0, -6.0], dt)


def test_estimator_with_a_known_input_reports_the_verdict_it_computed() -> None:
    # One state: x' = a x + b u + f w. Matched: no residual whatever u and w.
    a, b, f, dt, phi = -1.0, 2.0, 0.5, 0.1, 0.01
    model = LinearModel(A=[[a]], B=[[b]], F=[[f]])
    est = ObserverDisturbanceEstimator(model, dt, ResidualEvaluatorConfig(phi), poles=[-4.0])
    ad, gd = math.exp(a * dt), (math.exp(a * dt) - 1.0) / a  # ZOH of the scalar plant
    x, u, w = 1.0, 0.3, -0.8
    assert est.update([x], [0.0], [0.0]).residual == [0.0]  # starts at the measurement
    x_next = ad * x + gd * (b * u + f * w)
    out = est.update([x_next], [u], [w])
    assert abs(out.residual[0]) < 1e-12 and not out.detected and out.isolated == (False,)
    # a reading 0.05 off the prediction: r = 0.05, level = |r| / phi = 5
    x_pred = ad * x_next + gd * (b * u + f * w)
    out = est.update([x_pred + 0.05], [u], [w])
    assert out.residual[0] == pytest.approx(0.05, rel=1e-9)
    assert out.detected and out.isolated == (True,)
    assert out.level == pytest.approx(5.0, rel=1e-9)
    with pytest.raises(ValueError, match="u_prev must have 1"):
        est.update([0.0], [0.0, 0.0], [0.0])
    with pytest.raises(ValueError, match="known_prev is required"):
        est.update([0.0], [0.0])


def test_extraction_is_the_sampled_model_inversion() -> None:
    # With C = I, rho_k = Gd^-1 (e_k - Phi_e e_(k-1)) with Phi_e = expm((A - L) dt) and
    # Gd = int_0^dt expm(A s) ds (tau_f = 0); zeros on the first update.
    dt = 0.01
    model = LinearModel(A=MIMO_A, B=MIMO_B)
    est = ObserverDisturbanceEstimator(model, dt, ResidualEvaluatorConfig(1.0), poles=[-5, -6])
    L = est.observer.L
    Phi_e = expm((MIMO_A - L) * dt)
    _, Gd = zoh_step(MIMO_A, np.eye(2), dt)
    e0, e1 = np.array([0.2, -0.1]), np.array([0.5, 0.3])
    np.testing.assert_array_equal(est.extractor.update(e0), [0.0, 0.0])
    np.testing.assert_allclose(
        est.extractor.update(e1), np.linalg.solve(Gd, e1 - Phi_e @ e0), rtol=1e-9
    )
    with pytest.raises(ValueError, match="e must have 2"):
        est.extractor.update([0.0])
    cfg = DisturbanceEstimatorConfig(poles=(-5.0, -6.0), evaluator=ResidualEvaluatorConfig(1.0))
    assert ObserverDisturbanceEstimator.from_config(model, dt, cfg).extractor.tau_f == 0.0
    cfg = DisturbanceEstimatorConfig((-5.0, -6.0), ResidualEvaluatorConfig(1.0), tau_f=0.3)
    assert ObserverDisturbanceEstimator.from_config(model, dt, cfg).extractor.tau_f == 0.3


def test_low_pass_of_the_residual_is_exact_for_the_elapsed_time() -> None:
    tau, dt = 2.0, 0.5
    ev = ResidualEvaluator(ResidualEvaluatorConfig(thresholds=10.0, tau_lp=tau), 1)
    assert ev.update([4.0], 0.0).level == 0.0  # the filter starts at rest
    alpha = math.exp(-dt / tau)
    lv = (1 - alpha) * 4.0
    assert ev.update([4.0], dt).level == pytest.approx(lv / 10.0, rel=1e-12)
    lv = alpha * lv + (1 - alpha) * 1.0
    assert ev.update([-1.0], 2 * dt).level == pytest.approx(lv / 10.0, rel=1e-12)
    with pytest.raises(ValueError, match="residual must have 1"):
        ev.update([0.0, 0.0], 3 * dt)


def test_latch_counts_from_the_sample_that_changed_it() -> None:
    cfg = ResidualEvaluatorConfig(thresholds=1.0, on_samples=3, off_samples=2, release_ratio=0.5)
    # on at the third of three over, off at the second of two under, on again three after
    dets = _run(ResidualEvaluator(cfg, 1), [2.0] * 3 + [0.0] * 2 + [2.0] * 3)
    assert [d.fault for d in dets] == [False, False, True, True, False, False, False, True]
    assert dets[7].since == pytest.approx(0.5)  # the first sample of the new exceedance
    # a level exactly at the release ratio does not count towards clearing
    dets = _run(ResidualEvaluator(cfg, 1), [2.0] * 3 + [0.5] * 4)
    assert all(d.fault for d in dets[2:])
    one = ResidualEvaluatorConfig(thresholds=1.0, off_samples=3, release_ratio=0.5)
    dets = _run(ResidualEvaluator(one, 1), [2.0] + [0.1] * 4)
    assert [d.fault for d in dets] == [True, True, True, False, False]


def test_dos_times_its_detections_and_passes_the_known_input() -> None:
    dt = 0.01
    F = np.array([[0.0], [1.0], [0.5]])
    model = LinearModel(A=DOS_A, B=DOS_B, F=F)
    cfg = ResidualEvaluatorConfig(thresholds=(0.02,) * 3, on_samples=2)
    dos = DedicatedObserverScheme(model, [-4.0, -5.0, -6.0], dt, cfg)
    Phi, Gam = zoh_step(DOS_A, np.hstack([DOS_B, F]), dt)
    x, u, w = np.zeros(3), np.ones(1), np.ones(1)
    for k in range(60):
        y = x.copy()
        if k >= 40:
            y[0] += 0.2
        out = dos.update(y, u, w)
        if k < 40:  # matched, with the known input: nothing flagged
            assert not any(d.fault for d in out.detections) and out.faulty_sensors == ()
        x = Phi @ x + Gam @ np.concatenate([u, w])
    assert len(out.detections) == 3
    # the bias appears at t = 40 dt; two samples over it the flag is up since then
    assert out.detections[1].since == pytest.approx(40 * dt)
    dos.reset()
    out = dos.update(np.zeros(3), u, w)
    assert out.detections[0].level == 0.0
    with pytest.raises(ValueError, match="y must have 3"):
        dos.update([0.0], u, w)
    with pytest.raises(ValueError, match="needs at least two outputs"):
        DedicatedObserverScheme(LinearModel(A=[[-1.0]], B=[[1.0]]), [-5.0], dt, cfg)


def test_isolation_rule_rejects_a_non_square_pattern() -> None:
    with pytest.raises(ValueError, match=r"flags must be m x m with m >= 2, got \(2, 3\)"):
        isolate_sensor_faults([[False, True, False], [True, False, True]])


# ----------------------------------------------------------------- what the designs reject


def test_place_observer_gain_rejects_bad_shapes_and_poles() -> None:
    shape = r"A must be n x n and C m x n, got \(2, 3\) and \(1, 2\)"
    with pytest.raises(ObserverDesignError, match=shape):
        place_observer_gain(np.zeros((2, 3)), [[1.0, 0.0]], [-1.0, -2.0])
    with pytest.raises(ObserverDesignError, match="A must be n x n and C m x n"):
        place_observer_gain(SERVO_A, [[1.0, 0.0, 0.0]], [-1.0, -2.0])
    thesis = r"\(eigenvalues of A - L C; the thesis's '14 and 100' mean -14 and -100\)$"
    for poles in ([-5.0, 0.0], [-5.0, 0.5]):  # on the axis or right of it, below 1
        with pytest.raises(ObserverDesignError, match=thesis):
            place_observer_gain(SERVO_A, SERVO_C, poles)
    with pytest.raises(ObserverDesignError, match="observer poles must be finite"):
        place_observer_gain(SERVO_A, SERVO_C, [-5.0, -np.inf])


def test_discrete_gain_rejects_an_error_that_would_not_decay() -> None:
    model = LinearModel(A=[[0.0]], B=[[1.0]])
    for gain in (0.0, -0.123456):  # A - L C = 0, then 0.123456, rounded to 4 decimals
        with pytest.raises(
            ObserverDesignError,
            match=r"eigenvalues \[0\.(1235)?\] with non-negative real part: "
            r"the observer error would not decay$",
        ):
            LuenbergerObserver(model, [[gain]], 0.1)
    with pytest.raises(ObserverDesignError, match=r"observer gain must be 1 x 1, got \(1, 2\)"):
        LuenbergerObserver(model, [[1.0, 2.0]], 0.1)
    for dt in (0.0, -0.1, np.inf, np.nan):
        with pytest.raises(ValueError, match="sample time dt must be a positive number"):
            LuenbergerObserver(model, [[2.0]], dt)


def test_luenberger_with_a_known_input_and_its_argument_checks() -> None:
    F = np.array([[0.5], [-1.0]])
    model = LinearModel(A=MIMO_A, B=MIMO_B, F=F)
    dt = 0.01
    Phi, Gam = zoh_step(MIMO_A, np.hstack([MIMO_B, F]), dt)
    rng = np.random.default_rng(2)
    x = rng.normal(size=2)
    obs = LuenbergerObserver(model, place_observer_gain(MIMO_A, np.eye(2), [-5, -6]), dt, x0=x)
    np.testing.assert_array_equal(obs.x_hat, x)  # x0 given at construction
    u, w = np.zeros(2), np.zeros(1)
    for _ in range(20):  # started on the state, matched, w accounted for: no error
        obs.update(x, u, w)
        assert np.abs(obs.error(x)).max() <= 1e-9 * (1 + np.abs(x).max())
        u, w = rng.normal(size=2), rng.normal(size=1)
        x = Phi @ x + Gam @ np.concatenate([u, w])
    for args, match in (
        (([1.0], [0.0, 0.0], [0.0]), "y must have 2"),
        (([1.0, 0.0], [0.0], [0.0]), "u_prev must have 2"),
        (([1.0, 0.0], [0.0, 0.0], None), "w_prev is required"),
    ):
        with pytest.raises(ValueError, match=match):
            obs.update(*args)
    with pytest.raises(ValueError, match="x must have 2"):
        obs.error([0.0])
    with pytest.raises(ValueError, match="x0 must have 2"):
        obs.reset([0.0])


def test_extraction_rejects_what_it_cannot_invert() -> None:
    cfg = ResidualEvaluatorConfig(1.0)
    with pytest.raises(ValueError, match=r"^the extraction \(4\.25\) assumes C = I \(full"):
        ObserverDisturbanceEstimator(
            LinearModel(A=MIMO_A, B=MIMO_B, C=2.0 * np.eye(2)), 0.01, cfg, poles=[-5, -6]
        )
    with pytest.raises(ValueError, match="tau_f must be >= 0 s, got -1"):
        ObserverDisturbanceEstimator(
            LinearModel(A=MIMO_A, B=MIMO_B), 0.01, cfg, poles=[-5, -6], tau_f=-1
        )
    with pytest.raises(ValueError, match=r"^give exactly one of L \(observer gain\) or poles$"):
        ObserverDisturbanceEstimator(
            LinearModel(A=MIMO_A, B=MIMO_B), 0.01, cfg, L=np.eye(2), poles=[-1, -2]
        )
    est = ObserverDisturbanceEstimator(LinearModel(A=MIMO_A, B=MIMO_B), 0.01, cfg, poles=[-5, -6])
    assert est.detection is None  # nothing evaluated yet


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"thresholds": ((1.0, 2.0), (3.0, 4.0))}, "thresholds must be positive numbers"),
        ({"thresholds": ()}, "thresholds must be positive numbers"),
        ({"thresholds": (1.0, 0.0)}, "thresholds must be positive numbers"),
        ({"thresholds": 1.0, "norm": "max"}, "norm must be 'l2' or 'inf', got 'max'"),
        ({"thresholds": 1.0, "on_samples": 0}, "on_samples and off_samples must be >= 1, got 0, 1"),
        ({"thresholds": 1.0, "off_samples": 0}, "on_samples and off_samples must be >= 1"),
        ({"thresholds": 1.0, "release_ratio": 0.0}, r"release_ratio must be in \(0, 1\]"),
        ({"thresholds": 1.0, "tau_lp": -0.5}, "tau_lp must be >= 0 s, got -0.5"),
    ],
)
def test_evaluator_config_rejects(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ResidualEvaluatorConfig(**kwargs)


def test_evaluator_config_normalises_thresholds_and_times_component_events() -> None:
    assert ResidualEvaluatorConfig([0.1, 2]).thresholds == (0.1, 2.0)  # type: ignore[arg-type]
    assert type(ResidualEvaluatorConfig(1).thresholds) is float
    ev = ResidualEvaluator(ResidualEvaluatorConfig(thresholds=(1.0,)), 1)
    ev.update([2.0], 0.0)
    events = ev.update([0.0], 0.5).events
    assert [(str(e), e.t) for e in events] == [("cleared", 0.5), ("cleared 0", 0.5)]
