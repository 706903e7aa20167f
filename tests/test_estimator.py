"""State estimator on the truth plant: heave velocity, dropouts, bad samples, disturbances."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot import vehicle
from autopilot.estimator import (
    DepthSensorMonitor,
    EstimatorConfig,
    EstimatorOutput,
    KalmanEstimator,
    Measurement,
    PassThroughEstimator,
    augmented_model,
    build_estimator,
    discrete_process_noise,
)
from autopilot.linear_model import is_observable
from hil.config import ConfigError, from_mapping
from plant_sim.submarine import Submarine
from vehicles import THESIS_SUBMARINE, load_vehicle

DT = 0.1
#: Sensor noise of the simulated sensors (the estimator's default noise model).
DEPTH_SD, PITCH_SD, RATE_SD = 0.02, 1.7e-3, 1e-3


@dataclass
class Run:
    x: np.ndarray  # true [w, Q, theta, h] at each tick
    x_hat: np.ndarray
    d: np.ndarray  # true wave load as accelerations [a_w, a_q] (R d of (2.4))
    d_hat: np.ndarray
    var: np.ndarray
    depth_meas: np.ndarray
    pitch_meas: np.ndarray
    rejected: int


def no_planes(_t: float) -> np.ndarray:
    return np.zeros(3)


def swinging_planes(t: float) -> np.ndarray:
    """Slow plane motion, as a control loop would make: w up to ~0.3 ft/s."""
    return np.array(
        [0.15 * math.sin(2 * math.pi * t / 120.0), -0.05 * math.sin(2 * math.pi * t / 90.0), 0.0]
    )


def noisy(x: np.ndarray, rng: np.random.Generator) -> Measurement:
    return Measurement(
        depth_ft=x[3] + DEPTH_SD * rng.standard_normal(),
        pitch_rad=x[2] + PITCH_SD * rng.standard_normal(),
        pitch_rate_rad_s=x[1] + RATE_SD * rng.standard_normal(),
    )


def simulate(
    est: KalmanEstimator | PassThroughEstimator,
    seconds: float,
    wave: Callable[[float, np.ndarray], np.ndarray],
    planes: Callable[[float], np.ndarray] = no_planes,
    sensors: Callable[[int, np.ndarray, np.random.Generator], Measurement] | None = None,
    depth0: float = 200.0,
    x0_hat: np.ndarray | None = None,
    seed: int = 7,
) -> Run:
    rng = np.random.default_rng(seed)
    plant = Submarine()
    x = plant.initial_state(depth0)
    est.reset(x if x0_hat is None else x0_hat)
    u_prev = np.zeros(3)
    rows: dict[str, list] = {k: [] for k in ("x", "xh", "d", "dh", "var", "hm", "pm")}
    rejected = 0
    for k in range(round(seconds / DT)):
        t = k * DT
        meas = sensors(k, x, rng) if sensors else noisy(x, rng)
        out = est.update(meas, u_prev)
        rejected = out.rejected_total
        rows["x"].append(x)
        rows["xh"].append(out.x_hat)
        rows["d"].append(THESIS_SUBMARINE.R[:2] @ wave(t, x))
        rows["dh"].append(out.disturbance_hat)
        rows["var"].append(out.covariance_diag)
        rows["hm"].append(np.nan if meas.depth_ft is None else meas.depth_ft)
        rows["pm"].append(np.nan if meas.pitch_rad is None else meas.pitch_rad)
        u_prev = planes(t)
        x = plant.step(x, u_prev, wave, t, DT)
    a = {k: np.array(v) for k, v in rows.items()}
    return Run(a["x"], a["xh"], a["d"], a["dh"], a["var"], a["hm"], a["pm"], rejected)


def sine_heave(amplitude_lbf: float = 10_000.0, omega: float = 0.5):
    """Heave force at a sea-state-6-like period (12.6 s); 10 klbf is 0.031 ft/s^2."""
    return lambda t, _x: np.array([amplitude_lbf * math.sin(omega * t), 0.0])


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


SETTLE = int(60.0 / DT)  # samples left out while the initial error decays


def test_augmented_model_is_the_plant_for_small_angles() -> None:
    m = augmented_model(vehicle.full_model(THESIS_SUBMARINE), THESIS_SUBMARINE.speed_ft_s)
    plant = Submarine()
    rng = np.random.default_rng(3)
    R2 = THESIS_SUBMARINE.R[:2]
    for _ in range(20):
        x = rng.normal(size=4) * [0.3, 1e-3, 1e-3, 10.0]
        u = rng.normal(size=3) * [0.3, 0.3, 50.0]
        d = rng.normal(size=2) * [1e4, 1e6]
        z = np.concatenate([x, R2 @ d])
        dz = m.A @ z + m.B @ u
        dx = plant.derivative(x, u, d)
        np.testing.assert_allclose(dz[:3], dx[:3], rtol=1e-12, atol=1e-15)
        # Small-angle (5.9): cos and sin replaced by their first Taylor terms.
        w, theta = x[0], x[2]
        bound = abs(w) * theta**2 / 2 + THESIS_SUBMARINE.speed_ft_s * abs(theta) ** 3 / 6
        assert abs(dz[3] - dx[3]) <= bound * (1 + 1e-6) + 1e-15
        np.testing.assert_allclose(dz[4:], 0.0)


def test_depth_is_what_makes_the_state_observable() -> None:
    A = augmented_model(vehicle.full_model(THESIS_SUBMARINE), THESIS_SUBMARINE.speed_ft_s).A
    rows = np.eye(6)
    assert is_observable(A, rows[[1, 2, 3]])  # pitch rate, pitch, depth
    assert not is_observable(A, rows[[1, 2]])  # no depth: h cannot be known


def test_process_noise_matches_numerical_integral() -> None:
    A = augmented_model(vehicle.full_model(THESIS_SUBMARINE), THESIS_SUBMARINE.speed_ft_s).A
    q = EstimatorConfig().process_density()
    dt = 0.5
    Qc = np.diag(q**2)

    def integrand(s: float) -> np.ndarray:
        E = scipy.linalg.expm(A * s)
        return E @ Qc @ E.T

    expected, _ = scipy.integrate.quad_vec(integrand, 0.0, dt, epsabs=1e-16, epsrel=1e-10)
    np.testing.assert_allclose(discrete_process_noise(A, q, dt), expected, rtol=1e-7, atol=1e-18)


def test_heave_velocity_from_depth_and_pitch_under_waves() -> None:
    run = simulate(KalmanEstimator(DT), 400.0, sine_heave(), planes=swinging_planes)
    w, w_hat = run.x[SETTLE:, 0], run.x_hat[SETTLE:, 0]
    amplitude = np.max(np.abs(w))
    assert amplitude > 0.2  # the scenario really moves the boat
    assert rms(w_hat - w) < 0.1 * amplitude  # measured: 0.018 ft/s against 0.29 ft/s


def test_wave_only_heave_velocity_beats_differentiating_depth() -> None:
    run = simulate(KalmanEstimator(DT), 400.0, sine_heave())
    w, w_hat = run.x[SETTLE:, 0], run.x_hat[SETTLE:, 0]
    # w = h' + U theta from (5.9), with h' by finite differences of the sensor.
    w_fd = np.diff(run.depth_meas) / DT + THESIS_SUBMARINE.speed_ft_s * run.pitch_meas[1:]
    fd_error = rms(w_fd[SETTLE - 1 :] - w)
    error = rms(w_hat - w)
    assert error < 0.1 * fd_error  # measured: 0.018 against 0.28 ft/s
    assert error < 0.35 * np.max(np.abs(w))  # w is only ~0.065 ft/s here


def test_initial_error_decays() -> None:
    wrong = np.array([0.3, 0.0, 0.0, 201.0])  # true start: at rest at 200 ft
    run = simulate(KalmanEstimator(DT), 120.0, sine_heave(), x0_hat=wrong)
    err = np.abs(run.x_hat[:, 0] - run.x[:, 0])
    assert err[0] == pytest.approx(0.3)
    assert np.max(err[int(40 / DT) :]) < 0.06
    assert abs(run.x_hat[-1, 3] - run.x[-1, 3]) < 0.05


def test_measured_heave_velocity_is_used_when_given() -> None:
    def full(_k: int, x: np.ndarray, rng: np.random.Generator) -> Measurement:
        m = noisy(x, rng)
        return Measurement(
            m.depth_ft, m.pitch_rad, m.pitch_rate_rad_s, x[0] + 0.01 * rng.standard_normal()
        )

    with_w = simulate(KalmanEstimator(DT), 300.0, sine_heave(), sensors=full)
    without = simulate(KalmanEstimator(DT), 300.0, sine_heave())
    err_with = rms(with_w.x_hat[SETTLE:, 0] - with_w.x[SETTLE:, 0])
    err_without = rms(without.x_hat[SETTLE:, 0] - without.x[SETTLE:, 0])
    assert err_with < 0.01
    assert err_with < 0.5 * err_without


def test_depth_dropouts_and_slow_depth_sensor_are_survived() -> None:
    outage = (int(150 / DT), int(170 / DT))  # 20 s without any depth reading

    def slow_and_dropping(k: int, x: np.ndarray, rng: np.random.Generator) -> Measurement:
        m = noisy(x, rng)
        depth_now = k % 5 == 0 and not outage[0] <= k < outage[1]  # 2 Hz depth sensor
        return Measurement(m.depth_ft if depth_now else None, m.pitch_rad, m.pitch_rate_rad_s)

    run = simulate(KalmanEstimator(DT), 300.0, sine_heave(), sensors=slow_and_dropping)
    assert np.all(np.isfinite(run.x_hat)) and np.all(np.isfinite(run.var))
    var_h = run.var[outage[0] : outage[1], 3]
    assert np.all(np.diff(var_h) > 0.0)  # uncertainty grows while blind ...
    after = slice(outage[1] + int(20 / DT), None)
    assert np.max(run.var[after, 3]) < 0.1 * var_h[-1]  # ... and shrinks when back
    h_err = run.x_hat[:, 3] - run.x[:, 3]
    w_err = run.x_hat[:, 0] - run.x[:, 0]
    # Blind, w drifts with the unknown wave load (measured: 5.7 ft of depth error
    # by the end of the outage), but the filter knows it: within 3 sigma.
    sigma_h = np.sqrt(run.var[:, 3])
    blind = slice(*outage)
    assert np.all(np.abs(h_err[blind]) < 3.0 * sigma_h[blind])
    assert np.mean(np.abs(h_err[SETTLE:]) < 3.0 * sigma_h[SETTLE:]) > 0.97
    # Recovered 5 s after the depth sensor is back.
    assert np.max(np.abs(h_err[outage[1] + int(5 / DT) :])) < 0.1
    # A 2 Hz depth sensor is enough (measured 0.031 ft/s RMS, 0.018 at 10 Hz), and
    # the heave-velocity estimate is as good after the outage as before it.
    before = rms(w_err[SETTLE : outage[0]])
    assert before < 0.04
    assert rms(w_err[after]) < 1.2 * before


def test_non_finite_readings_are_treated_as_missing_and_counted() -> None:
    bad_ticks = set(range(100, 3000, 37))

    def with_garbage(k: int, x: np.ndarray, rng: np.random.Generator, bad: float) -> Measurement:
        m = noisy(x, rng)
        if k not in bad_ticks:
            return m
        return Measurement(bad, m.pitch_rad, bad, m.heave_velocity_ft_s)

    nan_run = simulate(
        KalmanEstimator(DT),
        300.0,
        sine_heave(),
        sensors=lambda k, x, rng: with_garbage(k, x, rng, math.nan),
    )
    inf_run = simulate(
        KalmanEstimator(DT),
        300.0,
        sine_heave(),
        sensors=lambda k, x, rng: with_garbage(k, x, rng, math.inf),
    )
    none_run = simulate(
        KalmanEstimator(DT),
        300.0,
        sine_heave(),
        sensors=lambda k, x, rng: with_garbage(k, x, rng, None),  # type: ignore[arg-type]
    )
    assert np.all(np.isfinite(nan_run.x_hat))
    np.testing.assert_array_equal(nan_run.x_hat, none_run.x_hat)
    np.testing.assert_array_equal(inf_run.x_hat, none_run.x_hat)
    assert nan_run.rejected == 2 * len(bad_ticks)
    assert none_run.rejected == 0


def test_disturbance_estimate_follows_a_heave_force_step() -> None:
    # The size of sea state 6's mean suction, ~-0.034 ft/s^2 of heave.
    step_lbf, t_step = -11_100.0, 50.0

    def step(t: float, _x: np.ndarray) -> np.ndarray:
        return np.array([step_lbf if t >= t_step else 0.0, 0.0])

    truth = THESIS_SUBMARINE.R[0, 0] * step_lbf
    k0 = int(t_step / DT)
    exact = simulate(
        KalmanEstimator(DT),
        150.0,
        step,
        sensors=lambda _k, x, _r: Measurement(x[3], x[2], x[1]),
        depth0=300.0,
    )
    rel = np.abs(exact.d_hat[:, 0] - truth) / abs(truth)
    assert rel[k0 - 1] > 0.9  # nothing before the step
    assert np.all(rel[k0 + int(5.0 / DT) :] < 0.1)  # within 10 % in 5 s (measured 2.8 s)

    noisy_run = simulate(KalmanEstimator(DT), 150.0, step, depth0=300.0)
    trailing = np.convolve(noisy_run.d_hat[:, 0], np.ones(40) / 40, mode="full")[: len(rel)]
    rel_mean = np.abs(trailing - truth) / abs(truth)
    # With sensor noise: the trailing 4 s mean is within 20 % from 10 s after the step.
    assert np.all(rel_mean[k0 + int(10.0 / DT) :] < 0.2)
    assert np.all(noisy_run.x[:, 3] > 0.0)  # the boat stayed under water throughout


def test_disturbance_estimate_follows_a_pitch_moment_step() -> None:
    step_lbf_ft, t_step = 2.0e5, 50.0  # ~1e-4 rad/s^2, a tenth of the stern plane's authority

    def step(t: float, _x: np.ndarray) -> np.ndarray:
        return np.array([0.0, step_lbf_ft if t >= t_step else 0.0])

    truth = THESIS_SUBMARINE.R[1, 1] * step_lbf_ft
    run = simulate(
        KalmanEstimator(DT),
        120.0,
        step,
        sensors=lambda _k, x, _r: Measurement(x[3], x[2], x[1]),
    )
    k0 = int(t_step / DT)
    rel = np.abs(run.d_hat[:, 1] - truth) / abs(truth)
    assert np.all(rel[k0 + int(10.0 / DT) :] < 0.1)


def test_pass_through_takes_the_measurement_and_holds_gaps() -> None:
    est = PassThroughEstimator()
    est.reset(np.array([0.0, 0.0, 0.0, 10.0]))
    out = est.update(Measurement(12.0, 0.01, 0.002, 0.3), np.zeros(3))
    np.testing.assert_array_equal(out.x_hat, [0.3, 0.002, 0.01, 12.0])
    out = est.update(Measurement(math.nan, 0.02, None, 0.31), np.zeros(3))
    np.testing.assert_array_equal(out.x_hat, [0.31, 0.002, 0.02, 12.0])
    assert out.rejected_total == 1
    np.testing.assert_array_equal(out.disturbance_hat, [0.0, 0.0])


def test_build_estimator_switches_by_configuration() -> None:
    assert isinstance(
        build_estimator(
            from_mapping(EstimatorConfig, {"kind": "pass_through"}), DT, THESIS_SUBMARINE
        ),
        PassThroughEstimator,
    )
    kalman = build_estimator(
        from_mapping(EstimatorConfig, {"depth_noise_ft": 0.05}), DT, THESIS_SUBMARINE
    )
    assert isinstance(kalman, KalmanEstimator)
    assert kalman.config.depth_noise_ft == 0.05
    with pytest.raises(ConfigError, match="kind"):
        from_mapping(EstimatorConfig, {"kind": "magic"})


def test_bad_configuration_and_inputs_raise() -> None:
    with pytest.raises(ValueError, match="depth_noise_ft"):
        EstimatorConfig(depth_noise_ft=0.0)
    with pytest.raises(ValueError, match="initial_std"):
        EstimatorConfig(initial_std=(1.0, 1.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="sample time"):
        KalmanEstimator(0.0)
    est = KalmanEstimator(DT)
    with pytest.raises(ValueError, match="shape"):
        est.update(Measurement(1.0), np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        est.update(Measurement(1.0), np.array([math.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="x0"):
        est.reset(np.array([0.0, 0.0, math.inf, 0.0]))


def test_first_update_after_reset_only_corrects() -> None:
    est = KalmanEstimator(DT)
    est.reset(np.array([0.0, 0.0, 0.0, 50.0]))
    # A large input on the first call would move a predicted state; it must not.
    out = est.update(Measurement(50.0, 0.0, 0.0), np.array([0.5, -0.5, 100.0]))
    np.testing.assert_allclose(out.x_hat, [0.0, 0.0, 0.0, 50.0], atol=1e-12)
    out = est.update(Measurement(), np.array([0.5, -0.5, 100.0]))  # nothing measured
    assert out.x_hat[0] > 0.0  # bow plane down, stern plane up, tank heavy: w' > 0


class ReferenceKalman:
    """A batch Kalman filter built from the thesis's equations, not the estimator's objects.

    State [w, Q, theta, h, a_w, a_q]: (2.4) with the disturbances a_w, a_q added to
    w' and Q' (random walks), depth h' = w - U theta (5.9). Discretised with a
    zero-order hold (one matrix exponential of [[A, B], [0, 0]] dt); the process
    noise by quadrature of e^(A s) Qc e^(A^T s) over the interval; every present
    channel corrected at once in Joseph form.
    """

    def __init__(self, dt: float, cfg: EstimatorConfig) -> None:
        A = np.zeros((6, 6))
        A[:3, :3] = THESIS_SUBMARINE.A
        A[0, 4] = A[1, 5] = 1.0
        A[3, 0], A[3, 2] = 1.0, -THESIS_SUBMARINE.speed_ft_s
        B = np.zeros((6, 3))
        B[:3] = THESIS_SUBMARINE.B
        M = np.zeros((9, 9))
        M[:6, :6], M[:6, 6:] = A, B
        E = scipy.linalg.expm(M * dt)
        self.Ad, self.Bd = E[:6, :6], E[:6, 6:]
        density = np.array(
            [
                cfg.heave_accel_noise,
                cfg.pitch_accel_noise,
                0.0,
                0.0,
                cfg.heave_disturbance_rate,
                cfg.pitch_disturbance_rate,
            ]
        )
        Qc = np.diag(density**2)
        self.Qd, _ = scipy.integrate.quad_vec(
            lambda s: scipy.linalg.expm(A * s) @ Qc @ scipy.linalg.expm(A.T * s), 0.0, dt
        )
        sd = [
            cfg.heave_velocity_noise_ft_s,
            cfg.pitch_rate_noise_rad_s,
            cfg.pitch_noise_rad,
            cfg.depth_noise_ft,
        ]
        self.R = np.diag(np.square(sd))
        self.z = np.zeros(6)
        self.P = np.diag(np.square(cfg.initial_std))
        self.started = False

    def update(self, readings: list[float | None], u: np.ndarray) -> None:
        if self.started:
            self.z = self.Ad @ self.z + self.Bd @ u
            self.P = self.Ad @ self.P @ self.Ad.T + self.Qd
        self.started = True
        rows = [i for i, v in enumerate(readings) if v is not None]
        if rows:
            H = np.eye(6)[rows]
            R = self.R[np.ix_(rows, rows)]
            K = self.P @ H.T @ np.linalg.inv(H @ self.P @ H.T + R)
            self.z = self.z + K @ (np.array([readings[i] for i in rows]) - H @ self.z)
            IKH = np.eye(6) - K @ H
            self.P = IKH @ self.P @ IKH.T + K @ R @ K.T


def _channels(m: Measurement) -> list[float | None]:
    """A measurement's readings in state order [w, Q, theta, h]."""
    return [m.heave_velocity_ft_s, m.pitch_rate_rad_s, m.pitch_rad, m.depth_ft]


@pytest.mark.untraced
@settings(max_examples=40, deadline=None)
@given(
    readings=st.lists(st.one_of(st.none(), st.floats(-5.0, 5.0)), min_size=4, max_size=4),
    ticks=st.integers(1, 30),
    seed=st.integers(0, 2**31 - 1),
)
def test_sequential_correction_is_the_batch_joseph_update(
    readings: list[float | None], ticks: int, seed: int
) -> None:
    """The filter predicts with (2.4)+(5.9) and corrects one channel after the other; an
    independent batch Kalman filter (``ReferenceKalman``) fed the same measurements and
    inputs, with varying inputs and dropped channels, agrees at every tick."""
    cfg = EstimatorConfig()
    est, ref = KalmanEstimator(DT, cfg), ReferenceKalman(DT, cfg)
    rng = np.random.default_rng(seed)
    steps = [(noisy(rng.normal(0, 0.3, 4), rng), rng.normal(0, 0.1, 3)) for _ in range(ticks)]
    last = Measurement(
        heave_velocity_ft_s=readings[0],
        pitch_rate_rad_s=readings[1],
        pitch_rad=readings[2],
        depth_ft=readings[3],
    )
    for meas, u in [*steps, (last, rng.normal(0, 0.1, 3))]:
        out = est.update(meas, u)
        ref.update(_channels(meas), u)
        np.testing.assert_allclose(out.x_hat, ref.z[:4], rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(out.disturbance_hat, ref.z[4:], rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(out.covariance_diag, np.diag(ref.P), rtol=1e-6, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(ref.P) > 0) and np.all(out.covariance_diag > 0)


# --------------------------------------------------------------------------- depth monitor


def _monitor(samples: int = 4, threshold_ft: float = 0.5) -> DepthSensorMonitor:
    """dt 0.5 s over a 2 s window: 4 intervals, 5 readings (module docstring)."""
    cfg = EstimatorConfig(
        depth_monitor=True,
        depth_monitor_window_s=2.0,
        depth_monitor_samples=samples,
        depth_monitor_threshold_ft=threshold_ft,
    )
    return DepthSensorMonitor(cfg, 0.5)


def test_depth_monitor_takes_out_a_bias_step_and_its_clearing() -> None:
    mon = _monitor()
    assert mon.residual == 0.0 and mon.bias_ft == 0.0
    # The boat sinks 0.25 ft per tick as the model predicts; the reading gains a 1 ft bias
    # over ticks 6-13. r_k = (y_k - y_(k-4)) - (predicted change) is 1 ft while the
    # window holds the step: four ticks (6-9), the fourth of them the detection.
    # After it the window restarts; the clearing at tick 14 is found at tick 17.
    bias_after = {9: 1.0, 17: 0.0}  # the bias taken out from each detection on
    taken = 0.0
    for k in range(1, 21):
        pitch = 0.01 * (k % 2)  # a pitching boat: the reading is not stuck
        reading = 20.0 + 0.25 * k + (1.0 if 6 <= k <= 13 else 0.0)
        taken = bias_after.get(k, taken)
        # depth_hat at the monitor's minimum depth: it watches there
        assert mon.update(0.25, reading, 5.0, pitch) == pytest.approx(reading - taken)
        if k == 6:
            assert mon.residual == pytest.approx(1.0) and mon.steps == 0
        if k == 9:
            assert (mon.bias_ft, mon.steps) == (pytest.approx(1.0), 1)
    assert (mon.bias_ft, mon.steps, mon.faulty) == (pytest.approx(0.0), 2, False)


def test_depth_monitor_threshold_is_exceeded_not_reached() -> None:
    mon = _monitor(threshold_ft=1.0)
    for k in range(1, 12):  # a 1 ft step on a 1 ft threshold: never a bias
        assert mon.update(0.25, 20.0 + 0.25 * k + (1.0 if k >= 6 else 0.0), 30.0) is not None
        if k >= 10:  # the window of 5 readings no longer holds the step's first side
            assert mon.residual == pytest.approx(0.0)
    assert mon.steps == 0


@pytest.mark.parametrize("shallow_first", [False, True])
def test_depth_monitor_counts_from_its_first_full_window(shallow_first: bool) -> None:
    """A step in the first window: two readings over the threshold make a bias, counted
    from the fifth reading below the minimum depth (the shallow one is not watched)."""
    mon = _monitor(samples=2)
    if shallow_first:
        assert mon.update(0.0, 3.0, 3.0) == 3.0  # above 5 ft: passed through, not watched
    steps = []
    for i in range(1, 8):  # deep readings, the 4th and later biased by 1 ft
        mon.update(0.0, 30.0 + (1.0 if i >= 4 else 0.0), 30.0, 0.01 * (i % 2))
        steps.append(mon.steps)
    # windows of 5 readings: r = 1 at readings 5 and 6, the bias found at the 6th
    assert steps == [0, 0, 0, 0, 0, 1, 1]


@pytest.mark.parametrize(("gap", "restarts"), [(3, False), (4, True)])
def test_depth_monitor_restarts_after_a_gap_longer_than_its_window(
    gap: int, restarts: bool
) -> None:
    mon = _monitor()
    k = 0
    for k in range(1, 7):
        mon.update(0.25, 20.0 + 0.25 * k, 30.0, 0.01 * (k % 2))
    for k in range(7, 7 + gap):  # no depth: dead reckoning goes on
        assert mon.update(0.25, None, 30.0, 0.01 * (k % 2)) is None
    k += 1
    mon.update(0.25, 21.0 + 0.25 * k, 30.0)  # a 1 ft step on the first reading back
    # within the window the step shows at once; after a longer gap the window restarts
    assert mon.residual == pytest.approx(0.0 if restarts else 1.0)


def _stuck_run(pitches: list[float], readings: list[float]) -> list[bool]:
    mon = _monitor()
    out = []
    for pitch, reading in zip(pitches, readings, strict=True):
        mon.update(0.0, reading, 30.0, pitch)
        out.append(mon.faulty)
    return out


def test_depth_monitor_finds_a_stuck_sensor_by_the_pitch_it_missed() -> None:
    r = math.radians(EstimatorConfig().depth_monitor_pitch_motion_deg)
    stuck = [30.0, 30.1] + [30.2] * 8  # unchanged from the 3rd reading on
    # pitching by 2x the motion threshold: stuck once 4 readings repeat the 3rd (the 7th)
    assert _stuck_run([2 * r * (k % 2) for k in range(10)], stuck).index(True) == 6
    # a steady pitch (even far from level), or one moving by exactly the threshold: not
    assert not any(_stuck_run([0.05] * 10, stuck))
    assert not any(_stuck_run([r * (k % 2) for k in range(10)], stuck))
    # the pitch moved once: seen while it is among the last 5 readings (a spike at the 4th
    # is, at the 7th; one at the 2nd is not)
    spike = [0.0] * 10
    spike[3] = 2 * r
    assert _stuck_run(spike, stuck).index(True) == 6
    spike = [0.0] * 10
    spike[1] = 2 * r
    assert not any(_stuck_run(spike, stuck))


def test_depth_monitor_keeps_the_slow_mean_of_the_heave_load() -> None:
    mon = _monitor()
    mon.track_heave_load(0.3)  # the first value is taken as it is
    assert mon.mean_heave_load == 0.3
    alpha = 1.0 - math.exp(-0.5 / EstimatorConfig().depth_monitor_load_s)  # exact low-pass
    mon.track_heave_load(0.5)
    assert mon.mean_heave_load == pytest.approx(0.3 + alpha * 0.2, rel=1e-12)


def test_pass_through_counts_every_bad_sample_and_checks_the_input() -> None:
    est = PassThroughEstimator()
    est.update(Measurement(depth_ft=math.nan), np.zeros(3))
    out = est.update(Measurement(pitch_rad=math.inf), np.zeros(3))
    assert out.rejected_total == 2
    np.testing.assert_array_equal(out.covariance_diag, np.zeros(4))
    with pytest.raises(ValueError, match=r"applied input \[dB, dS, M_e\] must have 3"):
        est.update(Measurement(), np.zeros(2))


def test_build_estimator_designs_on_the_given_vehicle() -> None:
    auv = load_vehicle("nps_auv2")
    est = build_estimator(EstimatorConfig(), 0.1, auv)
    expected = augmented_model(vehicle.full_model(auv), auv.speed_ft_s)
    np.testing.assert_array_equal(est.model.A, expected.A)  # type: ignore[attr-defined]


def test_heave_blind_correction_is_the_joseph_form_at_its_gain() -> None:
    """Depth distrusted: a pitch reading corrects with the gain K = p_m / s, p_m = P e_i
    without its heave entries (w, h, a_w), and P becomes the Joseph form at that gain,
    (I - K e_i^T) P (I - K e_i^T)^T + K r_i K^T (worked here with full matrices)."""
    est = KalmanEstimator(DT, EstimatorConfig(depth_monitor=True))
    rng = np.random.default_rng(8)
    G = rng.normal(size=(6, 6))
    P = G @ G.T + 6.0 * np.eye(6)
    z = rng.normal(size=6)
    i, y = vehicle.THETA, 0.3
    r = EstimatorConfig().pitch_noise_rad ** 2
    K = P[:, i] / (P[i, i] + r)
    K[[vehicle.W, vehicle.H, 4]] = 0.0  # 4: a_w
    J = np.eye(6) - np.outer(K, np.eye(6)[i])
    z_new, P_new = est._correct(z, P, i, y, heave_blind=True)
    np.testing.assert_allclose(z_new, z + K * (y - z[i]), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(P_new, J @ P @ J.T + r * np.outer(K, K), rtol=1e-10, atol=1e-12)
    for j in (vehicle.W, vehicle.H, 4):  # the heave side runs on the model
        assert z_new[j] == z[j]


def test_kalman_sample_time_is_checked_and_kept() -> None:
    for dt in (0.0, -0.1, math.inf, math.nan):
        with pytest.raises(ValueError, match="sample time must be positive and finite"):
            KalmanEstimator(dt)
    assert KalmanEstimator(0.25).dt == 0.25


def _stuck_depth_run(config: EstimatorConfig, n: int) -> list[EstimatorOutput]:
    """The Kalman filter at 30 ft with its depth reading stuck there while the pitch
    swings by +-0.01 rad (period 4 s, rate readings to match), planes still."""
    est = KalmanEstimator(DT, config)
    est.reset([0.0, 0.0, 0.0, 30.0])
    out = []
    for k in range(n):
        phase = 2.0 * math.pi * k * DT / 4.0
        meas = Measurement(
            depth_ft=30.0,
            pitch_rad=0.01 * math.sin(phase),
            pitch_rate_rad_s=0.01 * 2.0 * math.pi / 4.0 * math.cos(phase),
        )
        out.append(est.update(meas, np.zeros(3)))
    return out


def test_a_distrusted_depth_sensor_leaves_the_heave_load_at_its_slow_mean() -> None:
    """Once the monitor distrusts the stuck sensor, a_w is its low-pass mean (time
    constant depth_monitor_load_s) of the filter's a_w up to then, and stays there: a_w
    is a random walk in the model and the pitch readings no longer correct it."""
    out = _stuck_depth_run(EstimatorConfig(depth_monitor=True), 80)
    trusted = [o.depth_trusted for o in out]
    assert False in trusted
    k_fault = trusted.index(False)
    assert all(trusted[:k_fault]) and not any(trusted[k_fault:])
    a_w = [float(o.disturbance_hat[0]) for o in out]
    # The update at tick k >= 1 tracks its prediction of a_w, which is a_w of tick k - 1;
    # the first value is taken as it is, then the exact low-pass over dt.
    alpha = 1.0 - math.exp(-DT / EstimatorConfig().depth_monitor_load_s)
    mean = a_w[0]
    for k in range(2, k_fault):
        mean += alpha * (a_w[k - 1] - mean)
    assert a_w[k_fault] == pytest.approx(mean, rel=1e-12, abs=1e-15)
    assert abs(a_w[k_fault - 1] - mean) > 1e3 * abs(a_w[k_fault] - mean)
    assert all(v == a_w[k_fault] for v in a_w[k_fault:])


def test_without_the_monitor_a_stuck_depth_sensor_stays_trusted() -> None:
    assert KalmanEstimator(DT).depth_monitor is None
    assert all(o.depth_trusted for o in _stuck_depth_run(EstimatorConfig(), 80))


def test_the_filter_measures_the_four_vehicle_states_and_needs_the_3_state_model() -> None:
    m = augmented_model(vehicle.full_model(THESIS_SUBMARINE), THESIS_SUBMARINE.speed_ft_s)
    # Sensors read [w, Q, theta, h]; a_w and a_q are only estimated.
    np.testing.assert_array_equal(m.C, np.eye(6)[:4])
    with pytest.raises(
        ValueError, match=r"^design model must have the 3 states of \(2.4\), got 2$"
    ):
        augmented_model(vehicle.reduced_model(THESIS_SUBMARINE), THESIS_SUBMARINE.speed_ft_s)


def test_configuration_messages_and_the_monitor_sample_count_edge() -> None:
    with pytest.raises(ValueError, match=r"^kind must be 'kalman' or 'pass_through', got 'ekf'$"):
        EstimatorConfig(kind="ekf")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^depth_monitor_samples must be >= 1, got 0$"):
        EstimatorConfig(depth_monitor_samples=0)
    assert EstimatorConfig(depth_monitor_samples=1).depth_monitor_samples == 1


@pytest.mark.parametrize("away", ["gap", "shallow"])
def test_a_reading_stuck_across_a_gap_or_a_shallow_spell_is_counted_from_its_return(
    away: str,
) -> None:
    """The stuck check restarts like the window: after a gap longer than the window (5
    ticks here, window 4) or readings above the minimum depth (2 ticks: shorter than the
    window, so no gap), a reading unchanged since before is stuck a full window after its
    return, at the 5th reading back, once the pitch moves."""
    mon = _monitor()
    r = math.radians(EstimatorConfig().depth_monitor_pitch_motion_deg)
    for _ in range(3):  # stuck at 30 ft, but level: not yet seen
        mon.update(0.0, 30.0, 30.0, 0.0)
    for _ in range(5 if away == "gap" else 2):
        if away == "gap":
            mon.update(0.0, None, 30.0, 0.0)
        else:
            mon.update(0.0, 30.0, 3.0, 0.0)  # the filter's depth above 5 ft: not watched
    faulty = []
    for i in range(8):  # back, the same reading, pitching by twice the motion threshold
        mon.update(0.0, 30.0, 30.0, 2.0 * r * (i % 2))
        faulty.append(mon.faulty)
    assert faulty.index(True) == 4


def test_two_pitch_readings_a_window_apart_show_the_motion() -> None:
    mon = _monitor()
    r = math.radians(EstimatorConfig().depth_monitor_pitch_motion_deg)
    pitch = {1: 0.0, 5: 2.0 * r}  # the attitude sensor heard twice only
    faulty = []
    for k in range(1, 8):
        mon.update(0.0, 30.0, 30.0, pitch.get(k))
        faulty.append(mon.faulty)
    assert faulty.index(True) == 4  # the 5th tick: a window of unchanged readings


def test_a_window_of_one_interval_compares_consecutive_readings() -> None:
    cfg = EstimatorConfig(
        depth_monitor=True,
        depth_monitor_window_s=0.5,
        depth_monitor_samples=1,
        depth_monitor_threshold_ft=0.5,
    )
    mon = DepthSensorMonitor(cfg, 0.5)  # window = dt: two readings
    mon.update(0.0, 30.0, 30.0, 0.0)
    assert mon.update(0.0, 31.0, 30.0, 0.01) == pytest.approx(30.0)  # the 1 ft step found
    assert (mon.steps, mon.bias_ft) == (1, pytest.approx(1.0))
