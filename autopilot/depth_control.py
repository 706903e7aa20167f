"""The depth/pitch controllers of chapter 5, built from configuration.

Every controller here implements autopilot.controller.Controller on the
vehicle state x = [w, Q, theta, h] (autopilot.vehicle indices) with the
reference of the guidance (theta_d = 0, w_d = h_d', (5.10)-(5.11)) and
returns the plane commands [dB, dS] (rad) within +-30 deg. ``known`` carries
the auxiliary-tank content M_e (slug) that the trim set, so observers do not
mistake the tank for a disturbance.

The sliding-mode controllers are designed on the reduced model (5.1):
x_n = [w, Q], u = [dB, dS], known inputs [theta, M_e] (theta as in (5.1), M_e
because the thesis computes it "a priori separate from hydroplane inputs"),
unknown d = [Z_wave, M_wave]:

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
from autopilot.self_tuning import SelfTuningConfig, SelfTuningController
from autopilot.smc import (
    Approach1SMC,
    Approach2SMC,
    SlidingModeController,
    SMCConfig,
    StandardSMC,
)

ControllerKind = Literal["standard_smc", "approach1", "approach2", "self_tuning", "pid", "lqi"]
CONTROLLER_KINDS: tuple[ControllerKind, ...] = (
    "standard_smc",
    "approach1",
    "approach2",
    "self_tuning",
    "pid",
    "lqi",
)

_REDUCED = [vehicle.W, vehicle.Q]


def reduced_model_with_tank() -> LinearModel:
    """(5.1) with the known inputs [theta, M_e]: F = [theta column, tank column] of (2.4)."""
    m = vehicle.reduced_model()
    F = np.hstack([m.F, vehicle.tank_column()[:, None]])
    return LinearModel(A=m.A, B=m.B, F=F, R=m.R)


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

    k_nom/eta are small (nominal plant, chattering avoided): a tenth of each
    channel's plane authority (~0.066 ft/s^2 heave, ~1.1e-3 rad/s^2 pitch).
    """

    lambda_diag: tuple[float, float] = (0.05, 0.1)
    phi: tuple[float, float] = (0.02, 3.0e-4)
    k_nom: tuple[float, float] = (0.006, 9.0e-5)
    eta: tuple[float, float] = (0.006, 9.0e-5)
    switching: Literal["sign", "sat", "tanh"] = "sat"
    #: Observer (5.2) poles, 1/s (A_n - L).
    observer_poles: tuple[float, float] = (-1.0, -1.5)
    #: Low-pass of the extraction (5.4), s: the derivative filter.
    tau_f_s: float = 0.5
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

    def smc(self) -> SMCConfig:
        return SMCConfig(
            lambda_diag=self.lambda_diag,
            switching=self.switching,
            phi=self.phi,
            k_nom=self.k_nom,
            eta=self.eta,
            reconfigure=self.reconfigure,
        )

    def observer(self, dt: float) -> ObserverDisturbanceEstimator:
        evaluator = ResidualEvaluatorConfig(
            thresholds=self.residual_thresholds,
            on_samples=self.on_samples,
            off_samples=self.off_samples,
        )
        return ObserverDisturbanceEstimator(
            reduced_model_with_tank(),
            dt,
            evaluator,
            poles=self.observer_poles,
            tau_f=self.tau_f_s,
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

    Maps x to x_n = [w, Q] and the known inputs [theta, M_e]; the reference's
    [w_d, Q_d] and their derivatives. Telemetry gains the depth and pitch errors.
    """

    def __init__(self, inner: SlidingModeController, measured_integral: bool) -> None:
        self.inner = inner
        self.dt = inner.dt
        self.measured_integral = measured_integral

    def reset(self) -> None:
        self.inner.reset()

    def step(self, x: Array, ref: Reference, known: Array | None = None) -> ControlOutput:
        tank = float(known[0]) if known is not None and len(known) else 0.0
        ref_n = Reference(x_d=ref.x_d[_REDUCED], xdot_d=ref.xdot_d[_REDUCED])
        integral = None
        if self.measured_integral:
            W, Q, TH, H = vehicle.W, vehicle.Q, vehicle.THETA, vehicle.H
            sigma = np.array([x[H] - ref.x_d[H], x[TH] - ref.x_d[TH]])
            sigma_rate = np.array(
                [vehicle.depth_rate(x[W], x[TH]) - ref.xdot_d[H], x[Q] - ref.x_d[Q]]
            )
            integral = (sigma, sigma_rate)
        out = self.inner.step(
            x[_REDUCED],
            ref_n,
            np.array([x[vehicle.THETA], tank]),
            measured_integral=integral,
        )
        out.telemetry["depth_err_ft"] = float(x[vehicle.H] - ref.x_d[vehicle.H])
        out.telemetry["pitch_err_rad"] = float(x[vehicle.THETA] - ref.x_d[vehicle.THETA])
        return out


def build_depth_controller(config: DepthControlConfig, dt: float) -> Controller:
    """The controller ``config.kind`` names, running at sample time ``dt`` (s)."""
    limits = InputLimits.symmetric(vehicle.PLANE_LIMIT_RAD, 2)
    kind = config.kind
    if kind in ("standard_smc", "approach1", "approach2"):
        model = reduced_model_with_tank()
        smc = config.smc.smc()
        if kind == "standard_smc":
            inner: SlidingModeController = StandardSMC(model, dt, smc, limits)
        elif kind == "approach1":
            inner = Approach1SMC(model, dt, config.smc.observer(dt), smc, limits)
        else:
            inner = Approach2SMC(model, dt, config.smc.observer(dt), smc, limits)
        return ReducedModelController(inner, config.smc.integral == "measured")
    if kind == "pid":
        return CascadedPid(dataclasses.replace(config.pid, dt=dt))
    if kind == "lqi":
        return LqiController(dataclasses.replace(config.lqi, dt=dt))
    return SelfTuningController(dataclasses.replace(config.self_tuning, dt=dt))
