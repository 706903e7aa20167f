"""LQR with integral action (LQI) on the linearised depth/pitch model: a chapter-5 baseline.

Design model: (2.4) for x = [w, Q, theta] plus the depth kinematics (5.9) linearised as in
(5.10), h' = w - U theta, so x = [w, Q, theta, h] (ft/s, rad/s, rad, ft) and u = [dB, dS]
(rad; the auxiliary tank is left to the trim function). It is augmented with the integrals
of the depth and pitch errors, z = [int(h - h_d), int(theta - theta_d)] (ft s, rad s):
with two planes and B_n of (5.1) invertible both errors can be driven to zero under a
constant load, so the vehicle ends at the guidance's theta_d = 0 rather than at whatever
pitch a depth-only integrator would leave.

Discretisation, consistent with what ``step`` runs: the 4-state model by exact ZOH at dt
(autopilot.linear_model.discretise) and the integrators as z[k+1] = z[k] + dt e[k]; the
gain is the discrete LQR of that model (scipy's discrete Riccati solver),
u = u_ff - K [x - x_d; z].

Weights by Bryson's rule, Q = diag(1 / x_max^2), R = diag(1 / u_max^2), with the largest
acceptable values: depth error 0.5 ft, pitch error 0.2 deg (the thesis's approach-2 result
at sea state 6, chapter 5), heave-rate error 0.5 ft/s, pitch-rate error 0.5 deg/s, the
integrals those errors held for 20 s, and the planes' 30 deg. The plane lag (T = 0.82 s)
is left out of the design model: the fastest closed-loop pole is 0.59 rad/s, under the
lag's 1/T = 1.22 rad/s, and the loop stays well damped with the lag in the plant.

Feed-forward of the reference derivative: u_ff = B_n^-1 (xdot_d - A x_d)[w, Q], the plane
angles that make the design model follow the reference exactly (for the guidance's pure
heave reference, the equivalent control of (5.7) without its Lambda term); the feedback
then only corrects errors.

Anti-windup: conditional integration. The integrators stop for a tick when their increment
would push a saturated plane further into its limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from autopilot.controller import Array, Controller, ControlOutput, InputLimits, Reference
from autopilot.linear_model import LinearModel, discretise
from autopilot.pid import depth_vectors, pushes_into_limit
from autopilot.vehicle import BOW, DEFAULT_VEHICLE, STERN, THETA, H, Vehicle, W, full_model
from vehicles import load_vehicle

#: Rows of the augmented state that are integrated: depth, pitch.
_INTEGRATED = (H, THETA)


@dataclass(frozen=True)
class LqiConfig:
    """Bryson maxima of the LQI weights (thesis units; angles in deg for readability)."""

    dt: float = 0.1
    max_depth_error_ft: float = 0.5
    max_pitch_error_deg: float = 0.2
    max_heave_rate_error_ft_s: float = 0.5
    max_pitch_rate_error_deg_s: float = 0.5
    #: The integrals' maxima are the error maxima held this long, s.
    integral_time_s: float = 20.0
    #: Hydroplane limit, deg, also the Bryson maximum of the inputs; None: the design
    #: vehicle's (section 2.4: 30 deg).
    plane_limit_deg: float | None = None
    #: Conditional integration; off only to show what it prevents.
    anti_windup: bool = True

    def __post_init__(self) -> None:
        positive = (
            "dt",
            "max_depth_error_ft",
            "max_pitch_error_deg",
            "max_heave_rate_error_ft_s",
            "max_pitch_rate_error_deg_s",
            "integral_time_s",
        )
        bad = [f"{k}={getattr(self, k)!r}" for k in positive if not getattr(self, k) > 0]
        if self.plane_limit_deg is not None and not 0 < self.plane_limit_deg <= 90:
            bad.append(f"plane_limit_deg={self.plane_limit_deg!r}")
        if bad:
            raise ValueError(f"invalid LQI configuration (must be positive): {', '.join(bad)}")


def depth_pitch_model(model: LinearModel, speed: float) -> LinearModel:
    """x = [w, Q, theta, h], u = [dB, dS]: (2.4) with h' = w - U theta (5.10)."""
    if model.n_states != 3 or model.n_inputs < 2:
        raise ValueError(f"need the 3-state model (2.4) with [dB, dS, ...], got {model.A.shape}")
    if np.linalg.cond(model.B[:2, :2]) > 1e12:
        raise ValueError(
            f"B_n of (5.1) is singular, the planes cannot steer w and Q apart:\n{model.B}"
        )
    if not speed > 0:
        raise ValueError(f"forward speed must be positive, got {speed}")
    A = np.zeros((4, 4))
    A[:3, :3] = model.A
    A[H, W], A[H, THETA] = 1.0, -speed
    B = np.vstack([model.B[:, :2], np.zeros((1, 2))])
    return LinearModel(A=A, B=B)


def bryson_weights(config: LqiConfig, plane_limit_deg: float) -> tuple[Array, Array]:
    """(Q, R) for the augmented state [w, Q, theta, h, z_h, z_theta] and u = [dB, dS],
    the planes' maximum +-``plane_limit_deg`` (``config``'s if it sets one)."""
    if config.plane_limit_deg is not None:
        plane_limit_deg = config.plane_limit_deg
    pitch, rate = (
        np.deg2rad(config.max_pitch_error_deg),
        np.deg2rad(config.max_pitch_rate_error_deg_s),
    )
    x_max = np.array(
        [
            config.max_heave_rate_error_ft_s,
            rate,
            pitch,
            config.max_depth_error_ft,
            config.max_depth_error_ft * config.integral_time_s,
            pitch * config.integral_time_s,
        ]
    )
    u_max = np.full(2, np.deg2rad(plane_limit_deg))
    return np.diag(1.0 / x_max**2), np.diag(1.0 / u_max**2)


def lqi_gain(config: LqiConfig, model: LinearModel, speed: float, plane_limit_deg: float) -> Array:
    """K (2 x 6) of u = u_ff - K [x - x_d; z]: the discrete LQR of the augmented model,
    K = (R + B^T P B)^-1 B^T P A with P from the discrete algebraic Riccati equation."""
    dm = discretise(depth_pitch_model(model, speed), config.dt)
    C_int = np.eye(4)[list(_INTEGRATED)]
    Ad = np.block([[dm.Ad, np.zeros((4, 2))], [config.dt * C_int, np.eye(2)]])
    Bd = np.vstack([dm.Bd, np.zeros((2, 2))])
    Qw, Rw = bryson_weights(config, plane_limit_deg)
    P = solve_discrete_are(Ad, Bd, Qw, Rw)
    return np.linalg.solve(Rw + Bd.T @ P @ Bd, Bd.T @ P @ Ad)


class LqiController(Controller):
    """u = u_ff - K [x - x_d; z], clipped; state: the two error integrals z."""

    def __init__(
        self,
        config: LqiConfig | None = None,
        design: Vehicle | None = None,
        model: LinearModel | None = None,
    ) -> None:
        """The gain of ``design``'s model (2.4), speed and plane limit (default: the
        default vehicle's); ``model`` replaces the vehicle's matrices when given."""
        self.config = config or LqiConfig()
        design = design or load_vehicle(DEFAULT_VEHICLE)
        limit_deg = self.config.plane_limit_deg or design.planes.limit_deg
        self.dt = self.config.dt
        model = model or full_model(design)
        self.K = lqi_gain(self.config, model, design.speed_ft_s, limit_deg)
        self._A = np.array(model.A)
        self._Bn = np.array(model.B[:2, :2])
        self._plane = float(np.deg2rad(limit_deg))
        self.limits = InputLimits.symmetric(self._plane, 2)
        self.reset()

    def reset(self) -> None:
        self._z = np.zeros(2)  # [ft s, rad s]

    def feed_forward(self, x_d: Array, xdot_d: Array) -> Array:
        """Planes [dB, dS] (rad) that make the [w, Q] rows of (2.4) follow the reference."""
        return np.linalg.solve(self._Bn, (xdot_d[:3] - self._A @ x_d[:3])[:2])

    def step(self, x: Array, ref: Reference, known: Array | None = None) -> ControlOutput:
        x, x_d, xdot_d = depth_vectors(x, ref)
        error = x - x_d
        u_ff = self.feed_forward(x_d, xdot_d)
        u_unclipped = u_ff - self.K @ np.concatenate([error, self._z])
        u = self.limits.clip(u_unclipped)

        increment = self.dt * error[list(_INTEGRATED)]
        du = -self.K[:, 4:] @ increment
        blocked = any(pushes_into_limit(u_unclipped[i], self._plane, du[i]) for i in (BOW, STERN))
        integrating = not (self.config.anti_windup and blocked)
        if integrating:
            self._z += increment

        sat = self.limits.saturated(u_unclipped)
        return ControlOutput(
            u=u,
            telemetry={
                "depth_error_ft": float(-error[H]),
                "pitch_error_rad": float(-error[THETA]),
                "depth_integral_ft_s": float(self._z[0]),
                "pitch_integral_rad_s": float(self._z[1]),
                "bow_ff_rad": float(u_ff[BOW]),
                "stern_ff_rad": float(u_ff[STERN]),
                "integrating": float(integrating),
                "bow_saturated": float(sat[BOW]),
                "stern_saturated": float(sat[STERN]),
            },
        )
