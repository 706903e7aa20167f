"""Successive-loop (cascaded) PID depth autopilot: the chapter-5 baseline an engineer picks.

The structure of Fossen's DSRV/REMUS depth autopilots (Handbook of Marine Craft
Hydrodynamics and Motion Control, 2011, ch. 12), on the submarine of (2.4) with the
depth kinematics (5.9), h' = w cos(theta) - U sin(theta) (ft/s, h positive down):

    outer (depth):  v = h_d' + Kp_h e_h + Ki_h int(e_h) + Kd_h (h_d' - h')   e_h = h_d - h
                    v is the depth rate (ft/s) the loop asks for; h' from (5.9).
    allocation:     theta_c = clip(-v / K_theta, +-theta_max)     pitch does the depth work
                    dB = clip((v + K_theta theta_c) / K_bow, +-30 deg)
    inner (pitch):  dS = (Kp_t e_t + Ki_t int(e_t) - Kd_t Q) / b_S     e_t = theta_c - theta

Allocation ("daisy chain"): the stern plane, through pitch, is the primary depth actuator,
since pitch moves the hull more than the bow plane's heave force can (steady depth rate
per radian: K_theta = 4.06 ft/s through pitch, K_bow = 0.78 ft/s through the bow plane at
zero pitch, both from (2.4)). The bow plane takes only the part of ``v`` that pitch cannot
deliver inside +-theta_max; otherwise it stays at zero. The guidance's theta_d (zero) and
w_d are not used: this autopilot makes its own pitch command and feeds the reference depth
rate h_d' forward.

Tuning rule (from the model, not per sea state):

* Inner loop, Fossen's PID pole placement on the pitch dynamics of (2.4),
  theta'' = -d Q - k theta + b_S dS (d = -A[Q,Q], k = -A[Q,theta], b_S = B[Q,dS]):
  Kp_t = w_t^2 - k, Kd_t = 2 z_t w_t - d, Ki_t = Kp_t w_t / 10.
  w_t is the largest bandwidth for which a step over the whole pitch-command range
  (theta_max) asks no more than full stern plane of the proportional term:
  (w_t^2 - k) theta_max = |b_S| delta_max. Pitch authority, not the actuator, is the limit:
  theta_max = 5 deg gives w_t = 0.131 rad/s, under a quarter of the plane lag's 1/T.
* Outer loop w_h = w_t / ratio (ratio 4, the usual separation of successive loops);
  PI pole placement on the kinematic model h' = v: Kp_h = 2 z_h w_h, Ki_h = w_h^2.
  The closed pitch loop is not the fast ideal lag that rule assumes: the stern plane's own
  heave force and the ~30 s heave mode make the depth rate per pitch move from 6.9 ft/s at
  first to 4.06 ft/s, and the depth response lags ~40 deg at w_h. A plain PI at ratio 4 is
  unstable on the loop linearised with the plane lag (phase margin -6 deg); unit depth-rate
  feedback Kd_h = 1 (h' is a function of the state: nothing is differentiated) adds the
  lead that makes it stable (gain margin 1.4, phase margin 33 deg on that loop).

theta_max = 5 deg: at U = 8.43 ft/s a pitch of 5 deg moves the hull at U theta = 0.74 ft/s
kinematically and 0.35 ft/s in steady state (once the heave the stern plane induces has
built up), about the pure-heave rate of the bow plane at full deflection (0.4 ft/s); it
holds depth against a steady downward heave load of half the bow plane's authority
(4.6 deg needed). Larger angles slow the pitch loop (rule above), smaller ones cost depth
authority.

Anti-windup: conditional integration. An integrator is frozen for a tick when a saturated
actuator downstream of it is being pushed further into its limit by its error.

Units: ft, rad, s. The auxiliary tank is not commanded here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.controller import Array, Controller, ControlOutput, InputLimits, Reference
from autopilot.linear_model import LinearModel
from autopilot.vehicle import BOW, DEFAULT_VEHICLE, STERN, THETA, H, Vehicle, W, full_model
from autopilot.vehicle import Q as QI
from vehicles import load_vehicle

#: Fossen's rule for the integral gain of the pole-placement PID: Ki = Kp w_n / 10.
_INTEGRAL_RATIO = 10.0
#: The pitch loop stays at least 4x slower than the plane lag: w_t T <= 0.25.
_MAX_OMEGA_T = 0.25


@dataclass(frozen=True)
class PidConfig:
    """Design parameters of the cascaded autopilot; gains follow from the model."""

    dt: float = 0.1
    #: Limit on the pitch command theta_c, deg.
    theta_max_deg: float = 5.0
    #: Relative damping of the pitch loop.
    pitch_damping: float = 1.0
    #: Pitch-loop bandwidth over depth-loop bandwidth.
    bandwidth_ratio: float = 4.0
    #: Depth-rate feedback, ft/s of demanded depth rate per ft/s of depth-rate error.
    depth_rate_gain: float = 1.0
    #: Relative damping of the depth loop.
    depth_damping: float = 1.0
    #: Hydroplane limit, deg; None: the design vehicle's (section 2.4: 30 deg).
    plane_limit_deg: float | None = None
    #: Plane actuator time constant, s (2.20)-(2.21): the pitch loop must stay slower.
    actuator_time_constant_s: float = 0.82
    #: Conditional integration; off only to show what it prevents.
    anti_windup: bool = True

    def __post_init__(self) -> None:
        checks = {
            "dt": self.dt > 0,
            "theta_max_deg": 0 < self.theta_max_deg < 45,
            "pitch_damping": self.pitch_damping > 0,
            "bandwidth_ratio": self.bandwidth_ratio >= 1,
            "depth_rate_gain": self.depth_rate_gain >= 0,
            "depth_damping": self.depth_damping > 0,
            "plane_limit_deg": self.plane_limit_deg is None or 0 < self.plane_limit_deg <= 90,
            "actuator_time_constant_s": self.actuator_time_constant_s >= 0,
        }
        bad = [f"{k}={getattr(self, k)!r}" for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid PID configuration: {', '.join(bad)}")


@dataclass(frozen=True)
class PidGains:
    """Gains of both loops and the allocation constants (rad, ft, s)."""

    #: Pitch loop, in rad/s^2 of pitch acceleration per rad, per rad s, per rad/s.
    kp_theta: float
    ki_theta: float
    kd_theta: float
    #: Pitch acceleration per rad of stern plane, 1/s^2 (B[Q, dS] of (2.4)).
    b_stern: float
    #: Depth loop: 1/s, 1/s^2, 1 (desired depth rate per ft, per ft s, per ft/s).
    kp_depth: float
    ki_depth: float
    kd_depth: float
    #: Steady depth rate per rad of pitch held by the stern plane, ft/s (positive).
    k_theta: float
    #: Steady depth rate per rad of bow plane with the pitch held at zero, ft/s.
    k_bow: float
    #: Pitch-loop natural frequency, rad/s.
    omega_theta: float


def steady_depth_rate_gains(model: LinearModel, speed: float) -> tuple[float, float]:
    """(K_theta, K_bow) of the allocation, ft/s per rad, from (2.4) and (5.10).

    K_theta: the stern plane alone holds a steady pitch theta (A x + B_S dS = 0); then
    h' = w - U theta = -K_theta theta. K_bow: the bow plane with the stern holding
    theta = Q = 0; then h' = w = K_bow dB.
    """
    A, B = model.A, model.B
    x = np.linalg.solve(A, -B[:, STERN])
    k_theta = -(x[W] - speed * x[THETA]) / x[THETA]
    M = np.column_stack([A[:2, W], B[:2, STERN]])
    w_per_bow, _ = np.linalg.solve(M, -B[:2, BOW])
    return float(k_theta), float(w_per_bow)


def design_pid(
    config: PidConfig, model: LinearModel, speed: float, plane_limit_deg: float
) -> PidGains:
    """Gains by the rule in the module docstring for planes of +-``plane_limit_deg``
    (``config``'s if it sets one); ValueError if the model does not allow it."""
    if model.n_states != 3 or model.n_inputs < 2:
        raise ValueError(f"need the 3-state model (2.4) with [dB, dS, ...], got {model.A.shape}")
    if not speed > 0:
        raise ValueError(f"forward speed must be positive, got {speed}")
    d, k, b = -model.A[QI, QI], -model.A[QI, THETA], model.B[QI, STERN]
    if b == 0:
        raise ValueError("the stern plane has no pitch authority in this model (B[Q, dS] = 0)")
    theta_max = np.deg2rad(config.theta_max_deg)
    plane = np.deg2rad(
        plane_limit_deg if config.plane_limit_deg is None else config.plane_limit_deg
    )
    kp = abs(b) * plane / theta_max
    omega = float(np.sqrt(kp + k))
    if omega * config.actuator_time_constant_s > _MAX_OMEGA_T:
        raise ValueError(
            f"pitch-loop bandwidth {omega:.3f} rad/s is too fast for planes with time constant "
            f"{config.actuator_time_constant_s} s (need w T <= {_MAX_OMEGA_T}): "
            "raise theta_max_deg"
        )
    k_theta, k_bow = steady_depth_rate_gains(model, speed)
    # K_bow's sign is the bow plane's convention (the thesis's pushes the hull down, the
    # NPS AUV II's up); the allocation divides by it, so only zero is refused.
    if k_theta <= 0 or k_bow == 0:
        raise ValueError(
            f"allocation gains must be K_theta > 0 and K_bow != 0, got {k_theta}, {k_bow}"
        )
    omega_h = omega / config.bandwidth_ratio
    return PidGains(
        kp_theta=float(kp),
        ki_theta=float(kp * omega / _INTEGRAL_RATIO),
        kd_theta=float(2 * config.pitch_damping * omega - d),
        b_stern=float(b),
        kp_depth=float(2 * config.depth_damping * omega_h),
        ki_depth=float(omega_h**2),
        kd_depth=config.depth_rate_gain,
        k_theta=k_theta,
        k_bow=k_bow,
        omega_theta=omega,
    )


def depth_vectors(x: Array, ref: Reference) -> tuple[Array, Array, Array]:
    """x, x_d, xdot_d as float 4-vectors [w, Q, theta, h]; ValueError if not."""
    vectors = tuple(np.asarray(v, dtype=float) for v in (x, ref.x_d, ref.xdot_d))
    for name, v in zip(("state", "x_d", "xdot_d"), vectors, strict=True):
        if v.shape != (4,) or not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be 4 finite numbers [w, Q, theta, h], got {v}")
    return vectors


def pushes_into_limit(unclipped: float, limit: float, push: float) -> bool:
    """True if a command beyond its limit would be driven further out by ``push``."""
    return abs(unclipped) > limit and unclipped * push > 0


class CascadedPid(Controller):
    """Depth -> pitch -> stern-plane PID with the bow plane as helper; state: two integrals."""

    def __init__(
        self,
        config: PidConfig | None = None,
        design: Vehicle | None = None,
        model: LinearModel | None = None,
    ) -> None:
        """Gains from ``design``'s model (2.4), speed and plane limit (default: the
        default vehicle's); ``model`` replaces the vehicle's matrices when given."""
        self.config = config or PidConfig()
        design = design or load_vehicle(DEFAULT_VEHICLE)
        limit_deg = self.config.plane_limit_deg or design.planes.limit_deg
        self.dt = self.config.dt
        self.speed = design.speed_ft_s
        self.gains = design_pid(self.config, model or full_model(design), self.speed, limit_deg)
        self._theta_max = float(np.deg2rad(self.config.theta_max_deg))
        self._plane = float(np.deg2rad(limit_deg))
        self.limits = InputLimits.symmetric(self._plane, 2)
        self.reset()

    def reset(self) -> None:
        self._int_depth = 0.0  # ft s
        self._int_pitch = 0.0  # rad s

    def step(self, x: Array, ref: Reference, known: Array | None = None) -> ControlOutput:
        x, x_d, xdot_d = depth_vectors(x, ref)
        g = self.gains
        e_h = x_d[H] - x[H]
        e_rate = xdot_d[H] - (x[W] * np.cos(x[THETA]) - self.speed * np.sin(x[THETA]))  # (5.9)
        v = xdot_d[H] + g.kp_depth * e_h + g.ki_depth * self._int_depth + g.kd_depth * e_rate
        theta_c = float(np.clip(-v / g.k_theta, -self._theta_max, self._theta_max))
        bow = (v + g.k_theta * theta_c) / g.k_bow
        e_t = theta_c - x[THETA]
        stern = (g.kp_theta * e_t + g.ki_theta * self._int_pitch - g.kd_theta * x[QI]) / g.b_stern
        u_unclipped = np.array([bow, stern])
        u = self.limits.clip(u_unclipped)

        # A growing depth integral raises v: more bow plane, or (theta_c falls, b_S < 0)
        # more stern plane while theta_c is inside its limits. A growing pitch integral
        # moves the stern plane as e_t / b_S.
        theta_clipped = abs(v / g.k_theta) > self._theta_max
        depth_blocked = pushes_into_limit(bow, self._plane, e_h) or (
            not theta_clipped and pushes_into_limit(stern, self._plane, e_h)
        )
        pitch_blocked = pushes_into_limit(stern, self._plane, e_t / g.b_stern)
        if not (self.config.anti_windup and depth_blocked):
            self._int_depth += e_h * self.dt
        if not (self.config.anti_windup and pitch_blocked):
            self._int_pitch += e_t * self.dt

        sat = self.limits.saturated(u_unclipped)
        return ControlOutput(
            u=u,
            telemetry={
                "depth_error_ft": float(e_h),
                "pitch_error_rad": float(e_t),
                "theta_c_rad": theta_c,
                "depth_rate_demand_ft_s": float(v),
                "depth_integral_ft_s": self._int_depth,
                "pitch_integral_rad_s": self._int_pitch,
                "bow_saturated": float(sat[BOW]),
                "stern_saturated": float(sat[STERN]),
            },
        )
