"""Reconfiguration on hydroplane faults: which planes the controller may still command.

The thesis's reconfiguring SMC treats an actuator fault as the term R f = Delta B u of
(3.4)-(3.5) and cancels its estimate in the equivalent control (4.41), (5.14). That
works while the faulty plane still moves: a plane that is jammed (or whose position is
no longer known) cannot deliver a correction, and an allocation that keeps it in its
columns asks it for one forever (the sea state 6 bow jam: the bow commanded to +25 deg
while it sits at 10 deg). Here such a plane leaves the controller's inputs:

- its angle becomes a known input: in (5.1), B_n u = b_free u_free + b_j delta_j, and
  b_j delta_j joins F theta among the known terms of (5.6); the law is solved on the
  remaining column (``SlidingModeController.hold_inputs``);
- with one plane left, the depth is steered through the pitch (5.9)
  (``depth_control.ReducedModelController``, whose pitch surface (5.5) is then steeper,
  ``degraded_pitch_lambda``, so that the pitch loop is the faster inner loop of that
  steering), and the trim tank takes the mean heave
  load that pitch would otherwise carry: its content moves slowly with the pitch the
  remaining plane is asked to hold (``update_tank``), so the remaining plane is not
  spent on a constant. (Cancelling the held plane's own heave force b_j delta_j with
  the tank instead was tried: the plane was carrying part of the mean load before it
  jammed, and the boat rose 10 ft in the sea state 6 bow jam.)

Each plane is in one of three states:

- ``ok``: commanded by the controller;
- ``jammed``: its servo reports Jammed, or the servo observer's residual (below) says it
  does not follow its commands; held at its measured angle (known);
- ``lost``: its status frames stopped, and whether its node still hears the bus is not
  known. It is commanded to a fixed angle and its angle on the way there is the servo
  model's prediction (2.20)-(2.21) from the last angle reported, the known input of
  (5.6). By default (``lost_plane_angle_deg`` None) that angle is the plane's mean
  over the last ``lost_mean_s`` before it was lost: where it was carrying the mean
  load, so a node that still hears (its transmitter alone failed) keeps carrying it.
  (Its last reported angle, a sample of its swing through the waves, was measured
  worse: 10.6 ft of depth error in the sea state 6 stern loss, docs/faults.md.) A
  deaf node drives to its own command-timeout failsafe angle instead, and the
  extraction (5.4) sees the difference as a disturbance. With
  ``lost_plane_angle_deg`` set to the nodes' failsafe angle the plane is commanded
  there, where it goes either way (on the command, or on its own timeout): the model
  is then right for both, at the cost of moving a plane that hears off its trim.

Servo observer: the plane servo's model (2.20)-(2.21), a first-order lag T = 0.8186 s
(the printed filter at 0.1 s per step) with a 10 deg/s rate limit and +-30 deg, run on
the commands, corrected by the measured angle with a Luenberger gain (3.6):

    delta_hat_k = f(delta_hat_(k-1), c_(k-1)) + l_d (delta_(k-1) - delta_hat_(k-1))
    r_k         = delta_k - delta_hat_k                                          (3.7)

A plane that follows its model gives r ~ 0; a jammed one r ~ (delta - c) a / (a + l_d)
(a: the lag's gain per sample). The residual is evaluated one-sided, as how much
farther the plane is from its command than the model, |c - delta| - |c - delta_hat|
(a faster servo is not a fault; by the triangle inequality it never exceeds |r|),
with the threshold and persistence rule (3.19) (``observers.ResidualEvaluator``).
A residual-detected jam is latched until the servo's own Jammed flag falls or the
controller is reset: a plane held at its jam angle gives no residual that could show
it free again.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal, NamedTuple

from autopilot import vehicle
from autopilot.modes import INFO, WARNING, Event
from autopilot.observers import ResidualEvaluator, ResidualEvaluatorConfig
from autopilot.stern_effectiveness import SternEffectivenessConfig
from vehicles import Vehicle
from vehicles.description import Planes

PlaneState = Literal["ok", "jammed", "lost"]
#: What the servo's status frames say of a plane (from the transport; None: not known).
PlaneReport = Literal["ok", "jammed", "lost"]
PLANE_NAMES = ("bow", "stern")


@dataclass(frozen=True)
class ServoObserverConfig:
    """The servo observer and its residual evaluation (3.19).

    ``time_constant_s`` and ``rate_limit_deg_s``: the servo model (2.20)-(2.21), None:
    the design vehicle's (its description's ``[planes]``, as the plant's nominal servos
    are); ``gain_per_s``: the
    Luenberger correction (1/s); ``threshold_deg``, ``on_samples``: the residual
    threshold and its persistence.
    """

    time_constant_s: float | None = None
    rate_limit_deg_s: float | None = None
    gain_per_s: float = 1.0
    threshold_deg: float = 2.0
    on_samples: int = 5

    def __post_init__(self) -> None:
        for name in ("time_constant_s", "rate_limit_deg_s", "gain_per_s", "threshold_deg"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"servo observer {name} must be positive, got {value!r}")
        if self.on_samples < 1:
            raise ValueError(f"servo observer on_samples must be >= 1, got {self.on_samples}")


class ServoObserver:
    """Luenberger observer of one plane servo on its commands (module docstring), rad."""

    def __init__(self, config: ServoObserverConfig, dt: float, planes: Planes) -> None:
        """``planes``: the design vehicle's servos (limit; lag and rate limit unless
        ``config`` sets them)."""
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"sample time must be positive, got {dt!r}")
        self.config = config
        self.dt = dt
        tau = planes.time_constant_s if config.time_constant_s is None else config.time_constant_s
        rate = config.rate_limit_deg_s
        self._lag = -math.expm1(-dt / tau)
        self._ld = -math.expm1(-dt * config.gain_per_s)
        self._max_step = math.radians(planes.rate_limit_deg_s if rate is None else rate) * dt
        self._limit = math.radians(planes.limit_deg)
        self._evaluator = ResidualEvaluator(
            ResidualEvaluatorConfig(
                thresholds=math.radians(config.threshold_deg),
                on_samples=config.on_samples,
                off_samples=config.on_samples,
            ),
            1,
        )
        self.reset()

    def reset(self) -> None:
        self._hat: float | None = None
        self._y_prev = 0.0
        self._cmd_prev = 0.0
        self._k = 0
        self.residual = 0.0
        self._evaluator.reset()

    def update(self, command_prev: float, measured: float) -> bool:
        """The command held over the interval that just ended and the angle measured now
        (rad); True while the residual is over its threshold (3.19)."""
        if self._hat is None:
            self._hat = measured
        else:
            hat = self._hat
            self._hat = self.predict(command_prev) + self._ld * (self._y_prev - hat)
        self.residual = measured - self._hat
        self._y_prev = measured
        # One-sided: a plane farther from its command than the model is at fault; one
        # nearer is a faster servo than (2.20)-(2.21), not a fault (a test rig's servo
        # that follows at once, a real one quicker than the thesis's filter).
        behind = max(abs(command_prev - measured) - abs(command_prev - self._hat), 0.0)
        if not math.isfinite(behind):
            raise ValueError(f"servo residual must be finite, got {behind}")
        detection = self._evaluator.evaluate_floats([behind], self._k * self.dt)
        self._k += 1
        return detection.fault

    def predict(self, command_prev: float) -> float:
        """The model's angle now, no measurement (a plane that stopped reporting): one
        step of (2.20)-(2.21) on the command held over the interval that just ended, rad."""
        hat = self._y_prev if self._hat is None else self._hat
        wanted = hat + self._lag * (command_prev - hat)
        step = min(max(wanted - hat, -self._max_step), self._max_step)
        limit = self._limit
        self._hat = min(max(hat + step, -limit), limit)
        return self._hat

    def resync(self, measured: float) -> None:
        """Restart the estimate at ``measured`` (a plane back in use), rad."""
        self.reset()
        self._hat = measured
        self._y_prev = measured


@dataclass(frozen=True)
class ReconfigurationConfig:
    """Plane-fault handling of the control core.

    ``enabled``: take failed planes out of the controller (False: the thesis's
    controller, which keeps every plane whatever happens). ``tank_compensation``: the
    tank takes the mean heave load while a plane is held (``update_tank``).
    ``servo_loss_action``: what to do when no plane can be commanded (both held):
    ``"surface"`` drives the tank to its most buoyant content and the depth target to
    the surface; ``"none"`` only announces.
    """

    enabled: bool = True
    tank_compensation: bool = True
    servo_observer: ServoObserverConfig = ServoObserverConfig()
    #: The stern's loss of effectiveness from the residuals (autopilot.stern_effectiveness).
    stern_effectiveness: SternEffectivenessConfig = field(default_factory=SternEffectivenessConfig)
    servo_loss_action: Literal["none", "surface"] = "surface"
    #: Where a plane whose status stopped is commanded and modelled to go, deg (the
    #: servo nodes' command-timeout failsafe angle), or None: to its mean angle over
    #: ``lost_mean_s`` before it was lost (module docstring).
    lost_plane_angle_deg: float | None = None
    #: Time constant of that mean (first-order, on the measured angle), s: several
    #: wave encounter periods (about 8 s at sea state 6).
    lost_mean_s: float = 20.0
    #: Time constant of the tank's share of the load while degraded, s: slow beside the
    #: depth-through-pitch loop (measured on the sea state 6 bow jam: 15 s makes the
    #: depth error 2.4 times larger, 30 s 1.4 times, 120 s and no tank alike).
    tank_time_constant_s: float = 120.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lost_mean_s) and self.lost_mean_s > 0):
            raise ValueError(f"lost_mean_s must be positive, got {self.lost_mean_s!r}")
        if not (math.isfinite(self.tank_time_constant_s) and self.tank_time_constant_s > 0):
            raise ValueError(
                f"tank_time_constant_s must be positive, got {self.tank_time_constant_s!r}"
            )
        if self.servo_loss_action not in ("none", "surface"):
            raise ValueError(
                f"servo_loss_action must be 'none' or 'surface', got {self.servo_loss_action!r}"
            )


class PlaneDecision(NamedTuple):
    """One tick's verdict: each plane's state, the held angles (rad, known inputs) and
    what to command the held planes (rad) by input index, and the transitions as
    (severity, text) to announce (a named tuple: one is made every tick)."""

    states: tuple[PlaneState, PlaneState]
    held: Mapping[int, float]
    announcements: tuple[Event, ...] = ()
    commands: Mapping[int, float] = MappingProxyType({})

    @property
    def all_lost(self) -> bool:
        return len(self.held) == len(PLANE_NAMES)


class PlaneReconfiguration:
    """Decides each tick which planes the controller commands (module docstring)."""

    def __init__(self, config: ReconfigurationConfig, dt: float, design: Vehicle) -> None:
        """On the design vehicle ``design``: its servos, plane limit, (2.4) and speed."""
        angle = config.lost_plane_angle_deg
        if angle is not None and not abs(angle) <= design.planes.limit_deg:
            raise ValueError(
                f"lost_plane_angle_deg must be within the planes' limit "
                f"+-{design.planes.limit_deg} deg, got {angle!r}"
            )
        self.config = config
        self.design = design
        self.observers = [
            ServoObserver(config.servo_observer, dt, design.planes) for _ in PLANE_NAMES
        ]
        self._mean_gain = -math.expm1(-dt / config.lost_mean_s)
        self.reset()

    def reset(self) -> None:
        """Every plane back in use (a controller reset: engaging, a new configuration)."""
        for obs in self.observers:
            obs.reset()
        self.states: list[PlaneState] = ["ok", "ok"]
        self._latched = [False, False]
        self._held: dict[int, float] = {}
        self._reported_jam = [False, False]
        self._last_measured: list[float | None] = [None, None]
        self._mean: list[float | None] = [None, None]  # rad, over lost_mean_s
        self._lost_target = [0.0, 0.0]  # rad, what a lost plane is commanded
        self._tank_offset = 0.0

    def update(
        self,
        commanded_prev: Sequence[float],
        measured: Sequence[float | None],
        reports: Sequence[PlaneReport | None] = (None, None),
    ) -> PlaneDecision:
        """One tick: the plane commands held over the interval that just ended (rad), the
        angles measured now (None: no fresh status) and what the servos' status says."""
        notes: list[Event] = []
        angle_deg = self.config.lost_plane_angle_deg
        lost_rad = None if angle_deg is None else math.radians(angle_deg)
        for i, name in enumerate(PLANE_NAMES):
            y, report = measured[i], reports[i]
            lost = y is None or report == "lost"
            reported_jam = report == "jammed"
            if reported_jam != self._reported_jam[i] and not reported_jam:
                self._latched[i] = False  # the servo says it is free again
            self._reported_jam[i] = reported_jam
            if not lost and y is not None:
                if self.states[i] == "lost":
                    self.observers[i].resync(y)
                elif self.observers[i].update(float(commanded_prev[i]), y):
                    self._latched[i] = True
                self._last_measured[i] = y
                mean = self._mean[i]
                self._mean[i] = y if mean is None else mean + self._mean_gain * (y - mean)
            state: PlaneState
            if lost and self._last_measured[i] is not None:
                state = "lost"
                if self.states[i] != "lost":  # its model starts from the last report
                    self.observers[i].resync(float(self._last_measured[i]))
                    mean = float(self._mean[i] or 0.0)  # set with _last_measured
                    self._lost_target[i] = mean if lost_rad is None else lost_rad
            elif reported_jam or self._latched[i]:
                state = "jammed"
            else:
                state = "ok"
            if not self.config.enabled:
                state = "ok"
            if state != self.states[i]:
                notes.append(self._transition(name, self.states[i], state))
                if state == "ok" and y is not None:
                    self.observers[i].resync(y)
            self.states[i] = state
            if state == "jammed" and y is not None:
                self._held[i] = y
            elif state == "lost":
                self._held[i] = self.observers[i].predict(float(commanded_prev[i]))
            else:
                self._held.pop(i, None)
        commands = {
            i: self._lost_target[i] if self.states[i] == "lost" else angle
            for i, angle in self._held.items()
        }
        return PlaneDecision(
            states=(self.states[0], self.states[1]),
            held=dict(self._held),
            announcements=tuple(notes),
            commands=commands,
        )

    @staticmethod
    def _transition(name: str, old: PlaneState, new: PlaneState) -> Event:
        if new == "ok":
            return INFO, f"{name.capitalize()} plane back in use: {old} cleared"
        # STATUSTEXT holds 50 characters.
        what = "jammed" if new == "jammed" else "lost: held"
        return WARNING, f"{name.capitalize()} plane {what}, reconfigured without it"

    def tank_offset_slug(self) -> float:
        """The tank content (slug) added to the trim's while a plane is held."""
        return self._tank_offset

    def update_tank(self, pitch_ref_rad: float, dt: float) -> float:
        """The tank's share while degraded (slug): integrate the pitch the remaining
        plane is asked to hold for depth, so the mean heave load moves to the tank.

        Held depth with a steady pitch theta needs w = U theta (5.9), i.e. a heave
        acceleration a_w = -A[0, 0] U theta of (2.4); the tank content giving it is
        a_w / B[0, M_e], reached with the time constant ``tank_time_constant_s``. No
        plane held: the share is released."""
        if not self._held or not self.config.tank_compensation:
            self._tank_offset = 0.0
            return 0.0
        design = self.design
        b_tank = vehicle.tank_gain(design)
        per_rad = float(design.A[vehicle.W, vehicle.W]) * design.speed_ft_s / b_tank  # < 0
        self._tank_offset += dt / self.config.tank_time_constant_s * per_rad * pitch_ref_rad
        return self._tank_offset
