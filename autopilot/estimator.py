"""State estimation for the depth/pitch autopilot: [w, Q, theta, h] from the sensors.

With realistic sensors the heave velocity w is not measured: the vehicle has a
pressure sensor (depth) and a gyroscopic system (pitch, pitch rate) (thesis
section 2.1). ``KalmanEstimator`` recovers w, and the wave loads, from those and
the applied inputs with a discrete Kalman filter on the linear design model:

    [w, Q, theta]' = A x + B [dB, dS, M_e] + [a_w, a_q, 0]     (2.4)
    h'             = w - U theta                               (5.9), small angles
    a_w' = white,  a_q' = white                                random walks

a_w (ft/s^2) and a_q (rad/s^2) are the wave loads as accelerations, i.e. the
term R d of (2.4) (R_n d of (5.1)); carrying them as states (an extended-state
observer) gives the disturbance estimate directly, without differentiating a
sampled error as (5.4) does. The model is discretised exactly (ZOH for the
inputs, Van Loan for the process noise) at the loop's sample time.

Measurements arrive per channel and may be missing (dropout, a slower sensor):
each tick updates with the channels present only. A non-finite reading is
treated as missing and counted, so a bad sample never stops the control loop.

Depth-sensor fault detection (``DepthSensorMonitor``, a dedicated-observer residual in
the sense of (3.11): the depth predicted without the depth sensor against the depth
measured): the residual over a window of ``depth_monitor_window_s``

    r_k = (y_h,k - y_h,k-N) - sum over the window of (h_pred,j - h_hat,j-1)

is the measured change of depth minus the change the filter's model predicts from its
heave velocity and pitch, h' = w - U theta (5.9), one interval at a time. A bias
step b gives r = b for a window: over the threshold (3.19) for
``depth_monitor_samples`` depth readings in a row, the step is taken as a bias and
taken out of the readings from then on (the window restarts, so a later step, the
bias clearing, is found and taken out the same way). A stuck sensor gives r = minus
the predicted change, which the filter, following the reading, shrinks; so a reading
unchanged to the last bit over a window while the pitch moved is stuck: the depth
sensor is distrusted for good (until reset) and the filter runs on pitch, pitch rate
and the model (dead reckoning: w, h and a_w on the model, a_w at its 30 s mean).
Either way the output says so (``depth_trusted`` false). Only below
``depth_monitor_min_depth_ft``: at the surface the hull rides the free surface, which
the model does not know.

``PassThroughEstimator`` is the thesis's ideal case (chapters 4-5 assume the
full state measured): the state is taken from the measurement as it is.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, fields
from typing import Literal, NamedTuple

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from autopilot import vehicle
from autopilot.linear_model import LinearModel, all_finite, discretise
from autopilot.small_linalg import floats
from vehicles import Vehicle, load_vehicle

Array = NDArray[np.float64]

#: Indices of the disturbance states in the Kalman filter's state vector.
A_W, A_Q = 4, 5
#: The heave side of the filter's state: w, h, a_w.
_HEAVE_STATES = (vehicle.W, vehicle.H, A_W)
#: Vehicle states [w, Q, theta, h], filter states (plus a_w, a_q), inputs [dB, dS, M_e].
N_VEHICLE, N_STATES, N_INPUTS = 4, 6, 3


class Measurement(NamedTuple):
    """One tick of sensor readings; ``None`` (or NaN/inf) means not available (a named
    tuple: one is made every tick).

    depth_ft: from the pressure sensor (ft, positive down); pitch_rad and
    pitch_rate_rad_s: from the gyroscopic system; heave_velocity_ft_s: only in
    the ideal full-state case.
    """

    depth_ft: float | None = None
    pitch_rad: float | None = None
    pitch_rate_rad_s: float | None = None
    heave_velocity_ft_s: float | None = None

    def channels(self) -> tuple[float | None, ...]:
        """Readings in state order [w, Q, theta, h]."""
        return (self.heave_velocity_ft_s, self.pitch_rate_rad_s, self.pitch_rad, self.depth_ft)


@dataclass
class EstimatorOutput:
    """The estimate at the current tick.

    x_hat: [w ft/s, Q rad/s, theta rad, h ft]. disturbance_hat: [a_w ft/s^2,
    a_q rad/s^2], the wave load as accelerations (R d of (2.4)); zeros when
    the estimator does not estimate it. covariance_diag: variance of each
    estimated state (6 for the Kalman filter, [x_hat, disturbance_hat] order;
    4 zeros for the pass-through, which takes its input as exact).
    rejected_total: non-finite readings discarded since reset.
    """

    x_hat: Array
    disturbance_hat: Array
    covariance_diag: Array
    rejected_total: int
    #: False once the depth sensor was found biased (compensated) or stuck (distrusted).
    depth_trusted: bool = True


def _finite_readings(meas: Measurement) -> tuple[list[float | None], int]:
    """Readings with non-finite values replaced by None, and how many were replaced."""
    out: list[float | None] = []
    rejected = 0
    for value in meas.channels():
        if value is not None and not math.isfinite(value):
            value = None
            rejected += 1
        out.append(None if value is None else float(value))
    return out, rejected


def _check_state(x0: ArrayLike) -> Array:
    arr = np.asarray(x0, dtype=float)
    if arr.shape != (N_VEHICLE,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"x0 must be 4 finite values [w, Q, theta, h], got {x0}")
    return arr.copy()


def _check_input(u: ArrayLike, n: int) -> Array:
    arr = np.asarray(u, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"applied input must have shape ({n},) [dB, dS, M_e], got {arr.shape}")
    if not all_finite(arr):
        raise ValueError(f"applied input must be finite, got {arr}")
    return arr


def _zeros(n: int) -> Array:
    """A read-only n-vector of zeros (shared: what an estimator does not estimate)."""
    z = np.zeros(n)
    z.setflags(write=False)
    return z


class StateEstimator(ABC):
    """What the autopilot needs from any estimator: ``reset`` then ``update`` per tick."""

    @abstractmethod
    def reset(self, x0: ArrayLike) -> None:
        """Start from vehicle state ``x0`` = [w, Q, theta, h]."""

    @abstractmethod
    def update(self, meas: Measurement, u_applied: ArrayLike) -> EstimatorOutput:
        """One tick: this tick's readings and the input [dB rad, dS rad, M_e slug]
        applied over the interval that just ended. Returns the estimate now."""


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise model of the Kalman estimator; standard deviations in the state units.

    Measurement noise (one-sigma per sample): depth 0.02 ft (6 mm: a few times
    a 30-bar pressure sensor's 2 mm resolution, for wave pressure ripple),
    pitch 1.7e-3 rad (0.1 deg), pitch rate 1e-3 rad/s, heave velocity
    0.01 ft/s (used only when measured).

    Process noise as white-noise densities (per sqrt(s)), so the filter's
    behaviour does not depend on the sample time: ``heave_accel_noise`` and
    ``pitch_accel_noise`` are model error in w' (ft/s^2/sqrt(Hz)) and Q'
    (rad/s^2/sqrt(Hz)); ``heave_disturbance_rate`` (ft/s^3/sqrt(Hz)) and
    ``pitch_disturbance_rate`` (rad/s^3/sqrt(Hz)) drive the random walks of
    a_w and a_q: larger values follow faster wave loads at the cost of noise.
    The defaults were tuned on the truth plant at dt = 0.1 s with the noise
    above (measured, seeded): a_w follows a heave-force step to within 10 % in
    about 3 s (noise-free), its noise is ~0.006 ft/s^2 one-sigma (a fifth of
    the stern plane's heave authority); against a 0.5 rad/s wave force of
    0.031 ft/s^2 the heave-velocity error is ~0.018 ft/s RMS, set by the depth
    noise: a random walk lags a sinusoid, and a faster one amplifies the noise.
    ``initial_std``: one-sigma of the initial estimate for
    [w, Q, theta, h, a_w, a_q]. The design model and the forward speed U of (5.9) are
    the design vehicle's (``build_estimator``).
    ``kind`` selects the estimator ``build_estimator`` makes.
    """

    kind: Literal["kalman", "pass_through"] = "kalman"
    depth_noise_ft: float = 0.02
    pitch_noise_rad: float = 1.7e-3
    pitch_rate_noise_rad_s: float = 1e-3
    heave_velocity_noise_ft_s: float = 0.01
    heave_accel_noise: float = 1e-4
    pitch_accel_noise: float = 1e-5
    heave_disturbance_rate: float = 1e-2
    pitch_disturbance_rate: float = 1e-4
    initial_std: tuple[float, float, float, float, float, float] = (
        0.3,
        0.01,
        0.02,
        0.5,
        0.03,
        1e-3,
    )
    #: Depth-sensor monitor (module docstring): on/off, window s, threshold ft, the
    #: readings over it before the sensor is distrusted, and the depth below which it
    #: watches, ft. Off by default: on the chapter 5 dive at sea state 6 with realistic
    #: sensors (``tools.reproduce chapter5 --quick``) it found a step that was not
    #: there, and the dive was lost; measured without false alarms only on the hold.
    depth_monitor: bool = False
    depth_monitor_window_s: float = 2.0
    depth_monitor_threshold_ft: float = 0.45
    depth_monitor_samples: int = 5
    depth_monitor_min_depth_ft: float = 5.0
    depth_monitor_pitch_motion_deg: float = 0.1
    depth_monitor_load_s: float = 30.0

    def __post_init__(self) -> None:
        if self.kind not in ("kalman", "pass_through"):
            raise ValueError(f"kind must be 'kalman' or 'pass_through', got {self.kind!r}")
        if self.depth_monitor_samples < 1:
            raise ValueError(
                f"depth_monitor_samples must be >= 1, got {self.depth_monitor_samples!r}"
            )
        for f in fields(self):
            if f.name in ("kind", "depth_monitor", "depth_monitor_samples"):
                continue
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if f.name == "initial_std" and len(values) != N_STATES:
                raise ValueError(f"initial_std needs {N_STATES} values, got {len(values)}")
            for v in values:
                if not (math.isfinite(v) and v > 0.0):
                    raise ValueError(f"{f.name} must be positive and finite, got {value}")

    def measurement_std(self) -> Array:
        """Measurement one-sigma per vehicle state [w, Q, theta, h]."""
        return np.array(
            [
                self.heave_velocity_noise_ft_s,
                self.pitch_rate_noise_rad_s,
                self.pitch_noise_rad,
                self.depth_noise_ft,
            ]
        )

    def process_density(self) -> Array:
        """White-noise density per state [w, Q, theta, h, a_w, a_q] (zero for the kinematics)."""
        return np.array(
            [
                self.heave_accel_noise,
                self.pitch_accel_noise,
                0.0,
                0.0,
                self.heave_disturbance_rate,
                self.pitch_disturbance_rate,
            ]
        )


def augmented_model(model: LinearModel, speed_ft_s: float) -> LinearModel:
    """Continuous model of the filter's state [w, Q, theta, h, a_w, a_q].

    ``model`` is the 3-state (2.4) (x = [w, Q, theta], u = [dB, dS, M_e]); the
    depth row is the small-angle (5.9), h' = w - U theta; a_w and a_q enter
    w' and Q' additively and are constant between noise kicks.
    """
    if model.n_states != 3:
        raise ValueError(f"design model must have the 3 states of (2.4), got {model.n_states}")
    A = np.zeros((N_STATES, N_STATES))
    A[:3, :3] = model.A
    A[vehicle.W, A_W] = 1.0
    A[vehicle.Q, A_Q] = 1.0
    A[vehicle.H, vehicle.W] = 1.0
    A[vehicle.H, vehicle.THETA] = -speed_ft_s
    B = np.zeros((N_STATES, model.n_inputs))
    B[:3] = model.B
    return LinearModel(A=A, B=B, C=np.eye(N_STATES)[:N_VEHICLE])


def discrete_process_noise(A: Array, density: Array, dt: float) -> Array:
    """Exact covariance of white noise (diag ``density``^2) integrated over ``dt`` (Van Loan)."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = np.diag(density**2)
    M[n:, n:] = A.T
    E = scipy.linalg.expm(M * dt)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    return 0.5 * (Qd + Qd.T)


class DepthSensorMonitor:
    """The depth sensor's residual against dead reckoning (module docstring), ft."""

    def __init__(self, config: EstimatorConfig, dt: float) -> None:
        self.config = config
        self.dt = dt
        self._size = max(1, round(config.depth_monitor_window_s / dt))
        self.reset()

    def reset(self) -> None:
        self._dead_reckoned = 0.0
        # (tick, value) of the readings over the last window, plus the one just before
        # it: the window is time (ticks), whatever the sensors' rates.
        self._history: deque[tuple[int, float]] = deque()
        self._pitch: deque[tuple[int, float]] = deque()
        self._last_reading: float | None = None
        self._changed_k = 0
        self._k = self._last_k = 0
        self._over = 0
        self.residual = 0.0
        #: Stuck: distrusted for good.
        self.faulty = False
        #: The bias taken out of the readings (ft) and the steps it was found in.
        self.bias_ft = 0.0
        self.steps = 0
        self.mean_heave_load = 0.0
        self._load_started = False

    def track_heave_load(self, a_w: float) -> None:
        """Follow the filter's heave load a_w (ft/s^2) with a low-pass of
        ``depth_monitor_load_s``: its mean beneath the wave band, kept for when the
        depth sensor is distrusted."""
        if not self._load_started:
            self.mean_heave_load, self._load_started = a_w, True
            return
        alpha = -math.expm1(-self.dt / self.config.depth_monitor_load_s)
        self.mean_heave_load += alpha * (a_w - self.mean_heave_load)

    def update(
        self,
        predicted_ft: float,
        depth_ft: float | None,
        depth_hat: float,
        pitch_rad: float | None = None,
    ) -> float | None:
        """One tick: the change of depth the filter's model predicted over the interval
        that just ended (ft), the depth and pitch readings (None: none this tick) and the
        filter's depth; the depth reading to use (ft): the reading less the steps found
        so far, or None (none, or the sensor is stuck)."""
        cfg = self.config
        self._dead_reckoned += predicted_ft
        self._k += 1
        if pitch_rad is not None:
            self._window(self._pitch, pitch_rad)
        if self.faulty or depth_ft is None:
            return None
        corrected = depth_ft - self.bias_ft
        if depth_hat < cfg.depth_monitor_min_depth_ft:
            self._history.clear()
            self._over = 0
            self._changed_k = self._k
            return corrected
        if self._k - self._last_k > self._size:  # a gap longer than the window: restart
            self._history.clear()
            self._changed_k = self._k
        self._last_k = self._k
        self._window(self._history, corrected - self._dead_reckoned)
        if depth_ft != self._last_reading:
            self._changed_k = self._k
        self._last_reading = depth_ft
        if self._k - self._history[0][0] < self._size:
            return corrected
        self.residual = self._history[-1][1] - self._history[0][1]
        self._over = self._over + 1 if abs(self.residual) > cfg.depth_monitor_threshold_ft else 0
        if self._frozen():
            self.faulty = True
            return None
        if self._over >= cfg.depth_monitor_samples:
            # A step the model does not explain: a bias, taken out from now on (the
            # window restarts, so a later step, the bias clearing, is found the same way).
            self.bias_ft += self.residual
            self.steps += 1
            self._history.clear()
            self._over = 0
            return depth_ft - self.bias_ft
        return corrected

    def _window(self, history: deque[tuple[int, float]], value: float) -> None:
        """Append ``value`` at this tick; keep the readings of the last window (ticks) and
        the latest one at or before its start, so that ``history[0]`` is a window ago."""
        history.append((self._k, value))
        while len(history) > 1 and self._k - history[1][0] >= self._size:
            history.popleft()

    def _frozen(self) -> bool:
        """A stuck reading the filter would follow: the filter explains a constant
        depth with its heave velocity, so r stays small. A depth reading unchanged to
        the last bit over a window while the pitch moved (by more than
        ``depth_monitor_pitch_motion_deg``) has not been measuring: sensor noise alone
        changes it, and a pitching boat changes depth (5.9)."""
        if self._k - self._changed_k < self._size or len(self._pitch) < 2:
            return False
        pitch = [v for _, v in self._pitch]
        spread = max(pitch) - min(pitch)
        return spread > math.radians(self.config.depth_monitor_pitch_motion_deg)


class KalmanEstimator(StateEstimator):
    """Discrete Kalman filter / extended-state observer on (2.4) + (5.9).

    Time-varying covariance, so each tick's update uses exactly the channels
    that arrived (a 6-state filter: a few small matrix products per tick).
    The first update after ``reset`` only corrects (no interval has elapsed).
    """

    def __init__(
        self,
        dt: float,
        config: EstimatorConfig | None = None,
        design: Vehicle | None = None,
        model: LinearModel | None = None,
    ) -> None:
        """On ``design``'s model (2.4) and speed (default: the default vehicle's);
        ``model`` replaces the vehicle's matrices when given."""
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"sample time must be positive and finite, got {dt}")
        self.dt = dt
        self.config = config or EstimatorConfig()
        design = design or load_vehicle(vehicle.DEFAULT_VEHICLE)
        self.model = augmented_model(model or vehicle.full_model(design), design.speed_ft_s)
        disc = discretise(self.model, dt)
        self._Ad = disc.Ad
        self._Bd = disc.Bd
        self._Qd = discrete_process_noise(self.model.A, self.config.process_density(), dt)
        self._r = tuple(float(v) for v in self.config.measurement_std() ** 2)
        self._P0 = np.diag(np.asarray(self.config.initial_std) ** 2)
        self.depth_monitor = (
            DepthSensorMonitor(self.config, dt) if self.config.depth_monitor else None
        )
        self.reset(np.zeros(N_VEHICLE))

    def reset(self, x0: ArrayLike) -> None:
        self._z = np.concatenate([_check_state(x0), np.zeros(N_STATES - N_VEHICLE)])
        self._P = self._P0.copy()
        self._started = False
        self.rejected_total = 0
        if self.depth_monitor is not None:
            self.depth_monitor.reset()

    def update(self, meas: Measurement, u_applied: ArrayLike) -> EstimatorOutput:
        u = _check_input(u_applied, self.model.n_inputs)
        readings, rejected = _finite_readings(meas)
        self.rejected_total += rejected
        z, P = self._z, self._P
        if self._started:
            h_before = z.item(vehicle.H)
            z = self._Ad @ z + self._Bd @ u
            P = self._Ad @ P @ self._Ad.T + self._Qd
            P = 0.5 * (P + P.T)  # the products round asymmetrically
            monitor = self.depth_monitor
            if monitor is not None:
                trusted_before = not monitor.faulty
                readings[vehicle.H] = monitor.update(
                    z.item(vehicle.H) - h_before,
                    readings[vehicle.H],
                    z.item(vehicle.H),
                    readings[vehicle.THETA],
                )
                if monitor.faulty:  # stuck: pitch, pitch rate and the model
                    if trusted_before:
                        # Without depth, a_w is not observable: keep its slow mean, not
                        # the wave load of the instant the sensor was distrusted.
                        z = z.copy()
                        z[A_W] = monitor.mean_heave_load
                else:
                    monitor.track_heave_load(z.item(A_W))
        self._started = True
        heave_blind = self.depth_monitor is not None and self.depth_monitor.faulty
        for i, y in enumerate(readings):
            if y is not None:
                z, P = self._correct(z, P, i, y, heave_blind)
        self._z, self._P = z, P
        return EstimatorOutput(
            x_hat=z[:N_VEHICLE].copy(),
            disturbance_hat=z[N_VEHICLE:].copy(),
            covariance_diag=P.diagonal().copy(),
            rejected_total=self.rejected_total,
            depth_trusted=self.depth_monitor is None
            or not (self.depth_monitor.faulty or self.depth_monitor.steps),
        )

    def _correct(
        self, z: Array, P: Array, i: int, y: float, heave_blind: bool = False
    ) -> tuple[Array, Array]:
        """Measurement update with reading ``y`` of state ``i`` (H = e_i^T, variance r_i).

        The channels' noises are independent (R diagonal), so correcting with one
        channel after the other is the batch update with every channel at once, in
        exact arithmetic, at a fraction of the cost (no matrix inverse). With
        p = P e_i and s = p_i + r_i the gain is p / s and P becomes P - p p^T / s
        (the Joseph form's value at this gain), written as P - g g^T with
        g = p / sqrt(s): exactly symmetric; with r_i > 0 it removes less than p_i from
        P_ii, so the variances stay positive.

        ``heave_blind`` (the depth sensor distrusted): the pitch channels correct the
        pitch states only; w, h and a_w run on the model (a_w held at its mean), since
        through the wave-driven cross-covariances the pitch readings would move them
        with nothing to hold them.
        """
        p = P[:, i].copy()
        s = p.item(i) + self._r[i]
        if heave_blind:
            # The gain with the heave entries removed, K = p_m / s, and the Joseph form
            # of P at that (not optimal) gain: P - (p_m p^T + p p_m^T) / s + p_m p_m^T / s.
            m = p.copy()
            m[list(_HEAVE_STATES)] = 0.0
            cross = m[:, None] * p
            return z + m * ((y - z.item(i)) / s), P - (cross + cross.T - m[:, None] * m) / s
        g = p * (1.0 / math.sqrt(s))
        return z + p * ((y - z.item(i)) / s), P - g[:, None] * g


class PassThroughEstimator(StateEstimator):
    """The ideal full-state case: x_hat is the measurement.

    A missing or non-finite channel holds its last good value (counted in
    ``rejected_total`` when non-finite), so the loop keeps running.
    """

    _NO_DISTURBANCE = _zeros(N_STATES - N_VEHICLE)
    _NO_COVARIANCE = _zeros(N_VEHICLE)

    def __init__(self) -> None:
        self.reset(np.zeros(N_VEHICLE))

    def reset(self, x0: ArrayLike) -> None:
        self._x = _check_state(x0).tolist()
        self.rejected_total = 0

    def update(self, meas: Measurement, u_applied: ArrayLike) -> EstimatorOutput:
        floats(u_applied, N_INPUTS, "applied input [dB, dS, M_e]")
        readings, rejected = _finite_readings(meas)
        self.rejected_total += rejected
        x = self._x
        for i, value in enumerate(readings):
            if value is not None:
                x[i] = value
        return EstimatorOutput(
            x_hat=np.array(x),
            disturbance_hat=self._NO_DISTURBANCE,
            covariance_diag=self._NO_COVARIANCE,
            rejected_total=self.rejected_total,
        )


def build_estimator(config: EstimatorConfig, dt: float, design: Vehicle) -> StateEstimator:
    """The estimator ``config.kind`` names, at sample time ``dt`` (s), on the design
    vehicle ``design``."""
    if config.kind == "pass_through":
        return PassThroughEstimator()
    return KalmanEstimator(dt, config, design)
