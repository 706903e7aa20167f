"""The depth/pitch controllers of chapter 5, built from configuration.

Every controller here implements autopilot.controller.Controller on the
vehicle state x = [w, Q, theta, h] (autopilot.vehicle indices) with the
reference of the guidance (theta_d = 0, w_d = h_d', (5.10)-(5.11)) and
returns the plane commands [dB, dS] (rad) within the design vehicle's plane
limits (+-30 deg on the thesis's submarine). Every design here is made on the
design vehicle's matrices (``build_depth_controller``'s ``design``); the tuning
defaults are the thesis submarine's, and another vehicle's are in its
description's ``[tuning]`` (vehicles/). ``known`` (the
tank content) is not used by these controllers.

The sliding-mode controllers are designed on the reduced model (5.1):
x_n = [w, Q], u = [dB, dS], known input theta, unknown d = [Z_wave, M_wave].
The tank is set "a priori separate from hydroplane inputs" to carry the mean
wave load, so it is not in the model either: what the observer extracts is the
load the tank leaves to the planes (the wave load net of the tank's weight).

- ``standard_smc``: designed on the nominal plant, disturbances ignored
  ((4.32)-(4.33) on (5.1));
- ``approach1``: the extracted R_n d (5.4) in the corrective gain (5.8);
- ``approach2``: the extracted R_n d in the equivalent control (5.14).

and beside them the thesis's ``self_tuning`` comparison (RLS, forgetting 0.98)
and the baselines an engineer would otherwise pick: ``pid`` (successive loop)
and ``lqi``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from autopilot import vehicle
from autopilot.controller import (
    Array,
    Controller,
    ControlOutput,
    InputLimits,
    Reference,
)
from autopilot.linear_model import LinearModel
from autopilot.lqi import LqiConfig, LqiController
from autopilot.observers import ObserverDisturbanceEstimator, ResidualEvaluatorConfig
from autopilot.pid import CascadedPid, PidConfig
from autopilot.sea_state import design_encounter_frequency
from autopilot.self_tuning import SelfTuningConfig, SelfTuningController
from autopilot.smc import (
    Approach1SMC,
    Approach2SMC,
    SlidingModeController,
    SMCConfig,
    StandardSMC,
)
from vehicles import Vehicle

ControllerKind = Literal["standard_smc", "approach1", "approach2", "self_tuning", "pid", "lqi"]
CONTROLLER_KINDS: tuple[ControllerKind, ...] = (
    "standard_smc",
    "approach1",
    "approach2",
    "self_tuning",
    "pid",
    "lqi",
)


@dataclass(frozen=True)
class SubmarineSMCConfig:
    """Tuning of the sliding-mode depth/pitch controllers on (5.1).

    Surfaces s = x_tilde + Lambda sigma with sigma = integral of x_tilde (5.5):
    the heave channel's integral is (at small pitch) the depth error, the pitch
    rate channel's is the pitch error. Units: Lambda 1/s; phi in ft/s and rad/s;
    k and eta in ft/s^2 and rad/s^2. Inside the boundary layer the closed loop
    of each channel has poles at -Lambda and -k/phi; both are kept well below the
    hydroplane servo's 1/T = 1.22 rad/s (2.20)-(2.21) so the lag does not
    destabilise it: Lambda = (0.05, 0.1), k/phi = (0.3, 0.3) 1/s.

    k_nom/eta are small (nominal plant, chattering avoided): a fifth of each
    channel's plane authority (~0.066 ft/s^2 heave, ~1.1e-3 rad/s^2 pitch).

    These defaults, and the numbers above, are the thesis submarine's; another vehicle
    sets its own in its description's ``[tuning]`` (docs/vehicles.md).
    """

    lambda_diag: tuple[float, float] = (0.05, 0.1)
    phi: tuple[float, float] = (0.04, 6.0e-4)
    k_nom: tuple[float, float] = (0.012, 1.8e-4)
    eta: tuple[float, float] = (0.012, 1.8e-4)
    switching: Literal["sign", "sat", "tanh"] = "sat"
    #: Observer (5.2) poles, 1/s (A_n - L).
    observer_poles: tuple[float, float] = (-1.0, -1.5)
    #: Filters scheduled on the operator's sea state, in periods of its peak
    #: encounter frequency (autopilot.sea_state; 10.8 s at sea state 6, 0.78 s at 1).
    #: Wave filter: a first-order low-pass on the state fed to the controller and its
    #: observer, as in ship autopilots: first-order wave motion is several times what
    #: the planes can cancel at high sea states, so they act on the low-frequency
    #: motion and leave the wave band to the hull (8 s at sea state 6).
    wave_filter_periods: float = 0.75
    #: Low-pass of the extraction (5.4), the derivative filter: beyond the wave band,
    #: so only the slow part of the load (mean pitch moment, second-order drift) is
    #: cancelled (30 s at sea state 6). Never below ``min_tau_f_s``.
    extraction_filter_periods: float = 2.8
    min_tau_f_s: float = 0.5
    #: Residual thresholds (3.19) per component [w ft/s, Q rad/s] and persistence.
    residual_thresholds: tuple[float, float] = (2.0e-3, 4.0e-5)
    on_samples: int = 3
    off_samples: int = 20
    #: Approach 2: use the estimate every tick (chapter 5) or only while flagged.
    reconfigure: Literal["on_detection", "always"] = "always"
    #: Integral part of the surfaces: "internal" integrates x_tilde as (5.5) writes
    #: it; "measured" takes the depth and pitch errors, which are the integrals of
    #: the depth-rate and pitch-rate errors. The heave-velocity integral differs
    #: from the depth error by U times the integral of pitch (5.9): with it, a small
    #: mean pitch makes the depth drift (the thesis's approach 1 at sea state 1).
    integral: Literal["internal", "measured"] = "measured"
    #: When the planes cannot deliver the command: allocate them by weighted least
    #: squares on [w', Q'] (weights 1/authority of each channel, pitch first: an
    #: unheld pitch turns into depth error at U per rad), or None to clip each plane.
    allocation_weights: tuple[float, float] | None = (1.0 / 0.066, 3.0 / 1.1e-3)
    #: One plane left (the other held, autopilot.reconfiguration): the depth is steered
    #: through the pitch, theta_d = (c h_tilde - h_d') / U; c in 1/s and the bound on
    #: theta_d in deg. c = 0.09 1/s: measured best of 0.02-0.2 on the sea state 6 bow
    #: jam (in process) on the two planes' pitch slope; above 0.15 the pitch loop (poles
    #: 0.1 and 0.3 1/s) lagged it. With the degraded slope below at 0.2 1/s, c = 0.12
    #: was measured worse than 0.09 (docs/faults.md).
    degraded_depth_gain: float = 0.09
    degraded_pitch_limit_deg: float = 5.0
    #: One plane left: the pitch surface's slope Lambda_Q of (5.5), 1/s, in place of
    #: ``lambda_diag[1]`` (the same value keeps the surface as it is). The pitch loop is
    #: then the inner loop of the depth steered through it, and at 0.1 1/s it is barely
    #: faster than the depth gain c = 0.09 1/s; 0.4 1/s (a third of the servo's 1/T =
    #: 1.22 rad/s) separates the two. Measured against 0.15-0.4 on the sea state 6 bow
    #: jam (seeds 1-10) and stern jam (seeds 1-5) in process (docs/faults.md).
    degraded_pitch_lambda: float = 0.4

    def __post_init__(self) -> None:
        lam = self.degraded_pitch_lambda
        if not (math.isfinite(lam) and lam > 0):
            raise ValueError(f"degraded_pitch_lambda must be positive, got {lam!r}")
        if not (math.isfinite(self.degraded_depth_gain) and self.degraded_depth_gain > 0):
            raise ValueError(
                f"degraded_depth_gain must be positive, got {self.degraded_depth_gain!r}"
            )
        if not (0 < self.degraded_pitch_limit_deg <= 30):
            raise ValueError(
                "degraded_pitch_limit_deg must be in (0, 30] deg, "
                f"got {self.degraded_pitch_limit_deg!r}"
            )

    def smc(self) -> SMCConfig:
        return SMCConfig(
            lambda_diag=self.lambda_diag,
            switching=self.switching,
            phi=self.phi,
            k_nom=self.k_nom,
            eta=self.eta,
            reconfigure=self.reconfigure,
            allocation_weights=self.allocation_weights,
        )

    def filter_time_constants(self, sea_state: int, speed_ft_s: float) -> tuple[float, float]:
        """(wave filter s, extraction filter s) for the operator's ``sea_state``, met at
        the vehicle's speed ``speed_ft_s``."""
        w_e = design_encounter_frequency(sea_state, speed_ft_s)
        if w_e is None:  # calm water: nothing to filter
            return 0.0, self.min_tau_f_s
        period = 2.0 * math.pi / w_e
        return (
            self.wave_filter_periods * period,
            max(self.extraction_filter_periods * period, self.min_tau_f_s),
        )

    def observer(
        self, model: LinearModel, dt: float, tau_f_s: float
    ) -> ObserverDisturbanceEstimator:
        """The observer (5.2)-(5.4) on the reduced model ``model`` (5.1)."""
        evaluator = ResidualEvaluatorConfig(
            thresholds=self.residual_thresholds,
            on_samples=self.on_samples,
            off_samples=self.off_samples,
        )
        return ObserverDisturbanceEstimator(
            model,
            dt,
            evaluator,
            poles=self.observer_poles,
            tau_f=tau_f_s,
        )


@dataclass(frozen=True)
class DepthControlConfig:
    """Which controller flies the boat, and the tuning of each."""

    kind: ControllerKind = "approach2"
    smc: SubmarineSMCConfig = field(default_factory=SubmarineSMCConfig)
    pid: PidConfig = field(default_factory=PidConfig)
    lqi: LqiConfig = field(default_factory=LqiConfig)
    self_tuning: SelfTuningConfig = field(default_factory=SelfTuningConfig)

    def __post_init__(self) -> None:
        if self.kind not in CONTROLLER_KINDS:
            raise ValueError(
                f"controller kind must be one of {CONTROLLER_KINDS}, got {self.kind!r}"
            )


class ReducedModelController(Controller):
    """Runs a controller designed on (5.1) on the vehicle state [w, Q, theta, h].

    Maps x to x_n = [w, Q] and the known input theta; the reference's [w_d, Q_d]
    and their derivatives. Telemetry gains the depth and pitch errors. With a plane
    held (``hold_inputs``) the depth is steered through the pitch
    (``_depth_through_pitch``) with the gain ``degraded_depth_gain`` (1/s) within
    +-``degraded_pitch_limit_rad``, and the pitch surface's slope is
    ``degraded_pitch_lambda`` (1/s; None: the inner controller's own).
    """

    def __init__(
        self,
        inner: SlidingModeController,
        measured_integral: bool,
        speed_ft_s: float,
        wave_filter_s: float = 0.0,
        degraded_depth_gain: float = 0.09,
        degraded_pitch_limit_rad: float = math.radians(5.0),
        degraded_pitch_lambda: float | None = None,
    ) -> None:
        self.inner = inner
        self.degraded_pitch_lambda = degraded_pitch_lambda
        self.speed = speed_ft_s
        self.degraded_depth_gain = degraded_depth_gain
        self.degraded_pitch_limit = degraded_pitch_limit_rad
        self.dt = inner.dt
        self.measured_integral = measured_integral
        self.wave_filter_s = wave_filter_s
        self._alpha = -math.expm1(-self.dt / wave_filter_s) if wave_filter_s > 0 else 1.0
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self._x: list[float] | None = None
        self._degraded = False
        self.inner.set_surface_lambda(None)

    def hold_inputs(self, held: Mapping[int, float]) -> None:
        """Planes (input index -> angle, rad) the law treats as known inputs from the
        next tick (SlidingModeController.hold_inputs). With one plane left the pitch
        surface takes its degraded slope (``degraded_pitch_lambda``), and gives it back
        when every plane is commanded again."""
        self.inner.hold_inputs(held)
        degraded = bool(held)
        if degraded == self._degraded or self.degraded_pitch_lambda is None:
            return
        self._degraded = degraded
        lam = None
        if degraded:
            lam = list(self.inner.surface.lambda_diag)  # the reduced model's [w, Q] surfaces
            lam[1] = self.degraded_pitch_lambda
        self.inner.set_surface_lambda(lam)

    def set_effectiveness(self, factors: Sequence[float] | None) -> None:
        """The planes' known effectiveness [bow, stern] in (0, 1] from the next tick
        (SlidingModeController.set_effectiveness); None: both 1."""
        self.inner.set_effectiveness(factors)

    def step(self, x: Array, ref: Reference, known: Array | None = None) -> ControlOutput:
        # Plain floats throughout: numpy's per-call cost dominates at this size.
        xs = np.asarray(x, dtype=float).ravel().tolist()
        if len(xs) != 4:
            raise ValueError(f"state x must be [w, Q, theta, h], got {x}")
        if self._x is not None:  # the wave filter, first order (exact for x held)
            a = self._alpha
            xs = [p + a * (v - p) for p, v in zip(self._x, xs, strict=True)]
        self._x = xs
        W, Q, TH, H = vehicle.W, vehicle.Q, vehicle.THETA, vehicle.H
        x_d, xdot_d = ref.x_d.tolist(), ref.xdot_d.tolist()
        if self.inner.held_inputs:
            self._depth_through_pitch(xs, x_d, xdot_d)
        integral = None
        if self.measured_integral:
            w_d, w_d_dot = _pitch_compensated_heave(xs[TH], xs[Q], xdot_d[H], xdot_d[W], self.speed)
            sigma = [xs[H] - x_d[H], xs[TH] - x_d[TH]]
            sigma_rate = [
                vehicle.depth_rate(xs[W], xs[TH], self.speed) - xdot_d[H],
                xs[Q] - x_d[Q],
            ]
            integral = (sigma, sigma_rate)
            ref_n, refdot_n = [w_d, x_d[Q]], [w_d_dot, xdot_d[Q]]
        else:
            ref_n, refdot_n = [x_d[W], x_d[Q]], [xdot_d[W], xdot_d[Q]]
        out = self.inner.step_floats(
            [xs[W], xs[Q]], ref_n, refdot_n, [xs[TH]], measured_integral=integral
        )
        out.telemetry["depth_err_ft"] = xs[H] - x_d[H]
        out.telemetry["pitch_err_rad"] = xs[TH] - x_d[TH]
        if self.inner.held_inputs:
            out.telemetry["pitch_ref_rad"] = x_d[TH]
        return out

    def _depth_through_pitch(self, xs: list[float], x_d: list[float], xdot_d: list[float]) -> None:
        """Set the reference's pitch (in ``x_d``, ``xdot_d``) to one that steers the
        depth, for one plane left.

        A single plane cannot hold both surfaces; the allocation keeps the pitch
        (weighted first), so the depth is steered through it: (5.9) at small angles,
        h' = w - U theta, and asking the pitch's share of it for the depth rate
        h_d' - c h_tilde gives theta_d = (c h_tilde - h_d') / U, within
        +-``degraded_pitch_limit``. The heave velocity is left out of theta_d: it
        follows the pitch through the hull's coupling (A[0, 1] of (2.4)), and fed
        back there it lags the loop (measured: 2.5 ft of depth error instead of 1.3
        in the sea state 6 bow jam). theta_d' is not fed forward (Q_d = 0) for the
        same reason.
        """
        TH, Q, H = vehicle.THETA, vehicle.Q, vehicle.H
        arg = (self.degraded_depth_gain * (xs[H] - x_d[H]) - xdot_d[H]) / self.speed
        limit = self.degraded_pitch_limit
        x_d[TH] = min(max(arg, -limit), limit)
        x_d[Q] = 0.0
        xdot_d[Q] = 0.0


def _pitch_compensated_heave(
    theta: float, q: float, h_d_dot: float, w_d_dot_ref: float, u: float
) -> tuple[float, float]:
    """(w_d, w_d') of (5.9) solved for the heave velocity at the measured pitch theta
    (rad) and pitch rate q (rad/s) at the speed U = ``u`` (ft/s): w_d = (h_d' + U sin
    theta) / cos theta and its time derivative, ``w_d_dot_ref`` the reference's own w_d'
    (ft/s^2)."""
    c, s = math.cos(theta), math.sin(theta)
    num = h_d_dot + u * s
    return num / c, (w_d_dot_ref + u * c * q) / c + num * s * q / (c * c)


def pitch_compensated_reference(x: Array, ref: Reference, speed_ft_s: float) -> Reference:
    """[w_d, Q_d] and derivatives with (5.9) solved for the heave velocity at the
    *measured* pitch: w_d = (h_d' + U sin theta) / cos theta.

    (5.10)-(5.11) use theta_d = 0, so w_d = h_d': at a steady pitch theta the
    vehicle then holds w = 0 and drifts in depth at -U sin theta. With the measured
    pitch, tracking w_d is tracking the depth rate, which the measured depth
    integral of the surface needs to be consistent (s_w = h_tilde' + Lambda h_tilde).
    """
    W, Q, TH, H = vehicle.W, vehicle.Q, vehicle.THETA, vehicle.H
    w_d, w_d_dot = _pitch_compensated_heave(
        float(x[TH]), float(x[Q]), float(ref.xdot_d[H]), float(ref.xdot_d[W]), speed_ft_s
    )
    return Reference(x_d=np.array([w_d, ref.x_d[Q]]), xdot_d=np.array([w_d_dot, ref.xdot_d[Q]]))


def build_depth_controller(
    config: DepthControlConfig, dt: float, design: Vehicle, sea_state: int = 0
) -> Controller:
    """The controller ``config.kind`` names, designed on the vehicle ``design`` (its
    matrices, speed and plane limit) and running at sample time ``dt`` (s);
    ``sea_state`` is the operator's, which the SMCs' wave filters are scheduled on."""
    limits = InputLimits.symmetric(design.plane_limit_rad, 2)
    speed = design.speed_ft_s
    kind = config.kind
    if kind in ("standard_smc", "approach1", "approach2"):
        model = vehicle.reduced_model(design)
        smc = config.smc.smc()
        wave_s, tau_f = config.smc.filter_time_constants(sea_state, speed)
        if kind == "standard_smc":
            inner: SlidingModeController = StandardSMC(model, dt, smc, limits)
        elif kind == "approach1":
            inner = Approach1SMC(model, dt, config.smc.observer(model, dt, tau_f), smc, limits)
        else:
            inner = Approach2SMC(model, dt, config.smc.observer(model, dt, tau_f), smc, limits)
        return ReducedModelController(
            inner,
            config.smc.integral == "measured",
            speed,
            wave_s,
            config.smc.degraded_depth_gain,
            math.radians(config.smc.degraded_pitch_limit_deg),
            config.smc.degraded_pitch_lambda,
        )
    if kind == "pid":
        return CascadedPid(dataclasses.replace(config.pid, dt=dt), design)
    if kind == "lqi":
        return LqiController(dataclasses.replace(config.lqi, dt=dt), design)
    return SelfTuningController(dataclasses.replace(config.self_tuning, dt=dt), design)
