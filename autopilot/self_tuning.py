"""Indirect adaptive (self-tuning) depth/pitch controller: chapter 5's comparison.

The thesis (section 5.1, after Fig 5.2) compares its reconfiguring sliding-mode
controllers with an indirect self-tuning controller: the coefficients of the
reduced model (5.1) are estimated online by recursive least squares (RLS) with
forgetting factor 0.98, and the controller is recomputed from the estimates
every tick (certainty equivalence). "Fault detection is not required but
performed by using parameter estimation algorithm".

What the thesis reports, and what this module is expected to reproduce: the
scheme is satisfactory at sea state 1, but fails at sea state 6 because "the
parameters of the system dynamics change rapidly and inputs of recursive least
square (RLS) estimation with forgetting factor are not persistently [exciting]
enough". Nothing here hides that: the covariance safeguard (a cap on P's
eigenvalues) keeps the numbers finite but leaves the gain in starved directions
at its dead-beat limit, and the estimate's condition is reported in telemetry.

Estimation (continuous time, state-variable filter). Every signal of (5.1)
extended with a constant bias c,

    x_n' = A_n x_n + B_n delta + F theta + c,     x_n = [w, Q], delta = [dB, dS]

is passed through the same first-order filter 1/(tau s + 1). A linear relation
between signals survives a common linear filter, and the filtered state's
derivative is exact, x_f' = (x_n - x_f) / tau, so the regression

    (x_n - x_f) / tau = [A_n B_n F c] [x_f, delta_f, theta_f, 1]

gives the continuous-time coefficients directly, in the thesis's units, with no
numerical differentiation of measured signals and no discrete-to-continuous
conversion (a matrix logarithm of a poorly estimated discrete model can be
complex). The filter is discretised first-order-hold (exact for piecewise-linear
signals, scipy's cont2discrete), so sampling errors are second order in dt.

``delta`` is the plane deflection the controller believes is applied: its own
clipped command passed through the hydroplane filter (2.20)-(2.21),
delta[k+1] = 0.885 delta[k] + 0.115 delta_c[k] at dt = 0.1 s, i.e. a first-order
lag of T = 0.82 s (exact ZOH, since the command is held). Regressing on the
command itself would bias B_n by the ignored lag.

The bias c absorbs slowly varying disturbances (the mean suction load, the
part of a wave slower than the RLS memory) and any trim offset.

Control (certainty equivalence on the sliding law (5.5)-(5.8)). With
x~ = x_n - x_n,d and the sliding surface (4.26) s = x~ + Lambda z,

    u = B^-1 [x_n,d' - A x_n - F theta - c - Lambda z' - K sat(s / Phi)]

with A, B, F, c the current estimates (B the nominal B_n when the estimate is
ill-conditioned). The thesis's integral z = int x~ dt is replaced by the
measured errors z = [h - h_d, theta - theta_d]: int Q~ dt = theta~ exactly, and
int w~ dt = h~ at zero pitch by (5.9)-(5.11), so the surface closes the loop on
depth itself (the thesis's int w~ lets the depth error drift, Fig 5.4). z' is
computed from the measured state with (5.9). In the boundary layer the error
dynamics are s' = -(K / Phi) s and, on s = 0, h~' = -lambda_h h~ - U theta~,
theta~' = -lambda_theta theta~.

Units: ft, slug, lbf, rad, s throughout (thesis convention).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot import vehicle
from autopilot.controller import Controller, ControlOutput, InputLimits, Reference
from autopilot.linear_model import LinearModel
from vehicles import Vehicle, load_vehicle

Array = NDArray[np.float64]

#: Regressor layout phi = [w, Q, dB, dS, theta, 1] (column index of each).
REGRESSORS = ("w", "q", "db", "ds", "theta", "bias")
N_PARAMS = len(REGRESSORS)
#: Outputs of the regression: [w' (ft/s^2), Q' (rad/s^2)].
N_OUTPUTS = 2


def _validate_rls(forgetting: float, p0: float, max_variance: float) -> None:
    if not 0.0 < forgetting <= 1.0:
        raise ValueError(f"forgetting factor must be in (0, 1], got {forgetting}")
    if not p0 > 0.0 or not math.isfinite(p0):
        raise ValueError(f"initial covariance p0 must be positive and finite, got {p0}")
    if not max_variance >= p0:
        raise ValueError(f"max_variance ({max_variance}) must be at least p0 ({p0})")


class RecursiveLeastSquares:
    """Exponentially weighted RLS, covariance form, shared regressor for all outputs.

    Model y = Theta^T phi + e with Theta (n_params x n_outputs); the cost
    sum_k lambda^(N-k) |y_k - Theta^T phi_k|^2 (memory about 1 / (1 - lambda)
    samples, 50 for the thesis's lambda = 0.98). Per update:

        e = y - Theta^T phi                 (a priori error)
        g = P phi / (lambda + phi^T P phi)
        Theta <- Theta + g e^T
        P <- (P - g phi^T P) / lambda       then symmetrised

    Safeguard: with poor excitation P grows as lambda^-k in the unexcited
    directions (estimator wind-up). Eigenvalues of P above ``max_variance`` are
    clipped to it (bounded-covariance RLS): only the starved directions are
    touched, the excited ones keep their lambda-forgetting (scaling the whole
    of P down to a trace bound would instead shrink them, i.e. switch the
    forgetting off where there is data). With ``max_variance`` >> 1 for
    unit-size regressors the clipped directions are still at dead-beat gain,
    p / (lambda + p), so the loss of excitation is not hidden; ``condition``
    shows it and ``capped`` says whether the last update clipped.
    """

    def __init__(
        self,
        n_params: int,
        n_outputs: int = 1,
        forgetting: float = 0.98,
        p0: float = 1.0,
        max_variance: float = math.inf,
        theta0: Array | None = None,
    ) -> None:
        if n_params < 1 or n_outputs < 1:
            raise ValueError(f"need n_params, n_outputs >= 1, got {n_params}, {n_outputs}")
        _validate_rls(forgetting, p0, max_variance)
        self.n_params = n_params
        self.n_outputs = n_outputs
        self.forgetting = forgetting
        self.p0 = p0
        self.max_variance = max_variance
        if theta0 is None:
            self._theta0 = np.zeros((n_params, n_outputs))
        else:
            self._theta0 = np.array(theta0, dtype=float)
            if self._theta0.shape != (n_params, n_outputs):
                raise ValueError(
                    f"theta0 must be ({n_params}, {n_outputs}), got {self._theta0.shape}"
                )
        self.reset()

    def reset(self) -> None:
        self._theta = self._theta0.copy()
        self._P = self.p0 * np.eye(self.n_params)
        self.capped = False

    @property
    def theta(self) -> Array:
        """Current estimate, (n_params x n_outputs)."""
        return self._theta.copy()

    @property
    def P(self) -> Array:
        return self._P.copy()

    @property
    def trace(self) -> float:
        return float(np.trace(self._P))

    @property
    def condition(self) -> float:
        """cond(P): variance of the least excited direction over that of the best excited."""
        return float(np.linalg.cond(self._P))

    def update(self, phi: Array, y: Array) -> Array:
        """One RLS step with regressor ``phi`` and measurement ``y``; returns the a priori error."""
        phi = np.asarray(phi, dtype=float).reshape(self.n_params)
        y = np.asarray(y, dtype=float).reshape(self.n_outputs)
        if not (np.all(np.isfinite(phi)) and np.all(np.isfinite(y))):
            raise ValueError(f"non-finite RLS data: phi={phi}, y={y}")
        lam = self.forgetting
        e = y - phi @ self._theta
        Pphi = self._P @ phi
        g = Pphi / (lam + phi @ Pphi)
        self._theta = self._theta + np.outer(g, e)
        P = (self._P - np.outer(g, Pphi)) / lam
        P = 0.5 * (P + P.T)
        # trace >= largest eigenvalue: the decomposition is only needed past the bound.
        self.capped = False
        if np.trace(P) > self.max_variance:
            eig, V = np.linalg.eigh(P)
            self.capped = bool(eig[-1] > self.max_variance)
            if self.capped:
                P = (V * np.minimum(eig, self.max_variance)) @ V.T
                P = 0.5 * (P + P.T)
        self._P = P
        return e


class StateVariableFilter:
    """First-order filter 1/(tau s + 1) on a vector of signals, and the filtered derivative.

    FOH-discretised (exact for piecewise-linear inputs). Starts in steady state
    on the first sample after ``reset`` (filtered = signal, derivative = 0).
    """

    def __init__(self, time_constant: float, dt: float) -> None:
        if not time_constant > 0.0 or not dt > 0.0:
            raise ValueError(
                f"filter time constant and dt must be positive, got {time_constant}, {dt}"
            )
        self.time_constant = time_constant
        from scipy.signal import cont2discrete  # here: see linear_model.discretise

        ad, bd, cd, dd, _ = cont2discrete(
            (
                np.array([[-1.0 / time_constant]]),
                np.array([[1.0 / time_constant]]),
                np.eye(1),
                np.zeros((1, 1)),
            ),
            dt,
            method="foh",
        )
        self._ad, self._bd, self._cd, self._dd = (float(m[0, 0]) for m in (ad, bd, cd, dd))
        self.reset()

    def reset(self) -> None:
        self._z: Array | None = None

    def update(self, signal: Array) -> tuple[Array, Array]:
        """Feed the current sample; returns (filtered, d/dt filtered) at this sample."""
        s = np.asarray(signal, dtype=float)
        if self._z is None:
            self._z = self._bd / (1.0 - self._ad) * s
        filtered = self._cd * self._z + self._dd * s
        self._z = self._ad * self._z + self._bd * s
        return filtered, (s - filtered) / self.time_constant


@dataclass(frozen=True)
class EstimatedModel:
    """The reduced model (5.1) with bias: x_n' = A x_n + B delta + F theta + bias."""

    A: Array
    B: Array
    F: Array
    bias: Array

    @staticmethod
    def from_theta(theta: Array) -> EstimatedModel:
        """From an RLS estimate laid out as REGRESSORS x [w', Q']."""
        T = np.asarray(theta, dtype=float).T
        return EstimatedModel(A=T[:, 0:2], B=T[:, 2:4], F=T[:, 4], bias=T[:, 5])

    @staticmethod
    def from_linear_model(model: LinearModel) -> EstimatedModel:
        """From a reduced model (5.1): 2 states, 2 plane inputs, theta as the one known input."""
        if (model.n_states, model.n_inputs, model.n_known) != (2, 2, 1):
            raise ValueError(
                "need a reduced model (5.1) with 2 states, 2 inputs and 1 known input, got "
                f"{model.n_states}, {model.n_inputs}, {model.n_known}"
            )
        return EstimatedModel(
            A=np.array(model.A), B=np.array(model.B), F=np.array(model.F[:, 0]), bias=np.zeros(2)
        )

    def to_theta(self) -> Array:
        return np.column_stack([self.A, self.B, self.F, self.bias]).T


def input_gain_check(B_hat: Array, B_nominal: Array) -> float:
    """Signed smallest singular value of N = B_nominal^-1 B_hat (1 for the nominal B).

    N is dimensionless and independent of the output units. Its smallest
    singular value bounds how much larger B_hat^-1 can make a command than the
    nominal inverse would (1 / sigma_min); the sign is that of det(N), negative
    when the estimate has flipped the input directions.
    """
    N = np.linalg.solve(B_nominal, B_hat)
    sv = np.linalg.svd(N, compute_uv=False)
    return float(np.sign(np.linalg.det(N)) * sv[-1])


@dataclass(frozen=True)
class SelfTuningConfig:
    """Configuration of the self-tuning controller (units in the names)."""

    dt: float = 0.1
    #: RLS forgetting factor per tick: the thesis's 0.98 (memory 50 ticks = 5 s at 0.1 s).
    forgetting: float = 0.98
    #: Initial covariance (times identity) in scaled regressor coordinates.
    p0: float = 0.1
    #: Bound on P's eigenvalues (scaled coordinates): a starved direction's gain
    #: for a unit regressor saturates at 100 / (0.98 + 100), i.e. dead-beat.
    max_variance: float = 100.0
    #: Typical size of each regressor [w ft/s, Q rad/s, dB rad, dS rad, theta rad, 1]:
    #: the RLS works on phi / scale so that P is not dominated by unit choices.
    regressor_scale: tuple[float, float, float, float, float, float] = (
        0.3,
        3.0e-3,
        0.2,
        0.2,
        0.03,
        1.0,
    )
    #: State-variable filter time constant (s).
    filter_time_constant_s: float = 1.0
    #: Hydroplane lag (2.20)-(2.21): -0.1 / ln(0.885) s. Zero: planes follow the command.
    actuator_time_constant_s: float = 0.82
    #: Lambda = diag(lambda_h, lambda_theta) of the surface (4.26), 1/s.
    surface_slopes: tuple[float, float] = (0.2, 0.2)
    #: Corrective gain K [ft/s^2, rad/s^2]: the reaching acceleration outside the layer.
    corrective_gain: tuple[float, float] = (0.01, 2.0e-4)
    #: Boundary-layer widths Phi [ft/s, rad/s] of sat(s / Phi).
    boundary_layer: tuple[float, float] = (0.03, 6.7e-4)
    #: Use the nominal B_n when input_gain_check(B_hat, B_n) falls below this.
    min_input_gain_ratio: float = 0.2
    #: Fault flag: relative parameter drift from nominal above which ...
    fault_drift_threshold: float = 0.25
    #: ... for this many consecutive ticks.
    fault_persistence: int = 10

    def __post_init__(self) -> None:
        positive = {
            "dt": self.dt,
            "filter_time_constant_s": self.filter_time_constant_s,
            "fault_drift_threshold": self.fault_drift_threshold,
        }
        for name, v in positive.items():
            if not v > 0.0:
                raise ValueError(f"{name} must be positive, got {v}")
        if self.actuator_time_constant_s < 0.0:
            raise ValueError(
                f"actuator_time_constant_s must be >= 0, got {self.actuator_time_constant_s}"
            )
        _validate_rls(self.forgetting, self.p0, self.max_variance)
        vectors = {
            "regressor_scale": (self.regressor_scale, N_PARAMS),
            "surface_slopes": (self.surface_slopes, 2),
            "corrective_gain": (self.corrective_gain, 2),
            "boundary_layer": (self.boundary_layer, 2),
        }
        for name, (vec, n) in vectors.items():
            if len(vec) != n or not all(v > 0.0 and math.isfinite(v) for v in vec):
                raise ValueError(f"{name} must be {n} positive finite numbers, got {vec}")
        if not 0.0 < self.min_input_gain_ratio < 1.0:
            raise ValueError(
                f"min_input_gain_ratio must be in (0, 1), got {self.min_input_gain_ratio}"
            )
        if self.fault_persistence < 1:
            raise ValueError(f"fault_persistence must be >= 1, got {self.fault_persistence}")


class SelfTuningController(Controller):
    """Indirect self-tuning depth/pitch controller (chapter 5 comparison), see module doc.

    ``step(x, ref)``: x = [w ft/s, Q rad/s, theta rad, h ft]; ref.x_d the same
    layout, ref.xdot_d its derivative; ``known`` is unused (theta is in x).
    Returns u = [dB, dS] (rad), clipped to the design vehicle's plane limit; the
    auxiliary tank is not commanded here.
    """

    def __init__(
        self,
        config: SelfTuningConfig | None = None,
        design: Vehicle | None = None,
        nominal: LinearModel | None = None,
    ) -> None:
        """The RLS starts from ``design``'s reduced model (5.1) (default: the default
        vehicle's), or from ``nominal`` when given; speed and plane limit are ``design``'s."""
        self.config = config or SelfTuningConfig()
        cfg = self.config
        design = design or load_vehicle(vehicle.DEFAULT_VEHICLE)
        self.dt = cfg.dt
        self.speed = design.speed_ft_s
        self.nominal = EstimatedModel.from_linear_model(nominal or vehicle.reduced_model(design))
        self._scale = np.asarray(cfg.regressor_scale, dtype=float)
        # RLS works on phi / scale, so its parameters are scale * Theta (row-wise).
        self._theta_nominal_scaled = self._scale[:, None] * self.nominal.to_theta()
        self.rls = RecursiveLeastSquares(
            N_PARAMS,
            N_OUTPUTS,
            forgetting=cfg.forgetting,
            p0=cfg.p0,
            max_variance=cfg.max_variance,
            theta0=self._theta_nominal_scaled,
        )
        self.svf = StateVariableFilter(cfg.filter_time_constant_s, cfg.dt)
        tau_a = cfg.actuator_time_constant_s
        self._lag = math.exp(-cfg.dt / tau_a) if tau_a > 0.0 else 0.0
        # The SVF starts in steady state; its derivative error decays as exp(-t/tau).
        self._warmup_ticks = math.ceil(5.0 * cfg.filter_time_constant_s / cfg.dt)
        self.limits = InputLimits.symmetric(design.plane_limit_rad, 2)
        self._lam = np.asarray(cfg.surface_slopes, dtype=float)
        self._K = np.asarray(cfg.corrective_gain, dtype=float)
        self._phi_width = np.asarray(cfg.boundary_layer, dtype=float)
        self.reset()

    def reset(self) -> None:
        """Back to the nominal estimate, planes assumed centred, filters empty."""
        self.rls.reset()
        self.svf.reset()
        self._planes = np.zeros(2)
        self._u_prev = np.zeros(2)
        self._ticks = 0
        self._over_threshold = 0

    def estimate(self) -> EstimatedModel:
        """The current estimate of (5.1) with bias, in the thesis's units."""
        return EstimatedModel.from_theta(self.rls.theta / self._scale[:, None])

    def parameter_drift(self) -> Array:
        """Per output row [w', Q']: |theta_hat - theta_nom| / |theta_nom| (bias excluded).

        Measured in scaled coordinates, i.e. as the change of each row's
        contribution for typical-size signals.
        """
        d = self.rls.theta[:-1] - self._theta_nominal_scaled[:-1]
        return np.linalg.norm(d, axis=0) / np.linalg.norm(self._theta_nominal_scaled[:-1], axis=0)

    def step(self, x: Array, ref: Reference, known: Array | None = None) -> ControlOutput:
        x = np.asarray(x, dtype=float)
        if x.shape != (4,) or not np.all(np.isfinite(x)):
            raise ValueError(f"state must be 4 finite numbers [w, Q, theta, h], got {x}")
        x_d = np.asarray(ref.x_d, dtype=float)
        xdot_d = np.asarray(ref.xdot_d, dtype=float)
        if x_d.shape != (4,) or xdot_d.shape != (4,):
            raise ValueError(f"reference must have 4 components, got {x_d.shape}, {xdot_d.shape}")
        cfg = self.config
        w, q, theta, h = x[vehicle.W], x[vehicle.Q], x[vehicle.THETA], x[vehicle.H]
        x_n = np.array([w, q])

        # Identification: plane angles now, after the last command went through the lag.
        if self._ticks > 0:
            self._planes = self._lag * self._planes + (1.0 - self._lag) * self._u_prev
        filtered, deriv = self.svf.update(np.array([w, q, *self._planes, theta]))
        e_pred = np.zeros(N_OUTPUTS)
        updating = self._ticks >= self._warmup_ticks
        if updating:
            phi = np.append(filtered, 1.0) / self._scale
            e_pred = self.rls.update(phi, deriv[:2])
        self._ticks += 1

        est = self.estimate()
        gain_check = input_gain_check(est.B, self.nominal.B)
        fallback = gain_check < cfg.min_input_gain_ratio
        B = self.nominal.B if fallback else est.B

        drift = self.parameter_drift()
        self._over_threshold = (
            self._over_threshold + 1 if np.max(drift) > cfg.fault_drift_threshold else 0
        )
        fault = self._over_threshold >= cfg.fault_persistence

        # Certainty-equivalence sliding law (5.7)-(5.8) on the estimated model.
        x_err = x_n - x_d[:2]
        z = np.array([h - x_d[vehicle.H], theta - x_d[vehicle.THETA]])
        z_dot = np.array(
            [
                vehicle.depth_rate(w, theta, self.speed) - xdot_d[vehicle.H],
                q - xdot_d[vehicle.THETA],
            ]
        )
        s = x_err + self._lam * z
        corrective = self._K * np.clip(s / self._phi_width, -1.0, 1.0)
        v = xdot_d[:2] - est.A @ x_n - est.F * theta - est.bias - self._lam * z_dot - corrective
        u_raw = np.linalg.solve(B, v)
        u = self.limits.clip(u_raw)
        self._u_prev = u
        sat = self.limits.saturated(u_raw)

        telemetry = {
            "s_0": float(s[0]),
            "s_1": float(s[1]),
            "depth_error_ft": float(z[0]),
            "pitch_error_rad": float(z[1]),
            "rls_updating": float(updating),
            "rls_trace_p": self.rls.trace,
            "rls_log10_cond_p": math.log10(self.rls.condition),
            "rls_capped": float(self.rls.capped),
            "pred_error_w_ft_s2": float(e_pred[0]),
            "pred_error_q_rad_s2": float(e_pred[1]),
            "param_drift_w": float(drift[0]),
            "param_drift_q": float(drift[1]),
            "fault": float(fault),
            "input_gain_check": gain_check,
            "b_fallback": float(fallback),
            "sat_bow": float(sat[0]),
            "sat_stern": float(sat[1]),
            "bias_hat_w_ft_s2": float(est.bias[0]),
            "bias_hat_q_rad_s2": float(est.bias[1]),
        }
        for i in range(2):
            for j in range(2):
                telemetry[f"a_hat_{i}{j}"] = float(est.A[i, j])
                telemetry[f"b_hat_{i}{j}"] = float(est.B[i, j])
            telemetry[f"f_hat_{i}"] = float(est.F[i])
        return ControlOutput(u=u, telemetry=telemetry)
