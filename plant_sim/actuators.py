"""Actuators of the plant: bow and stern hydroplane servos and the trim-tank pump.

Thesis section 2.4: the hydroplanes are electro-hydraulic servos limited to
+-30 deg whose dynamics are the digital filter (2.20)-(2.21)

    dB_c(k+1) = 0.885 dB_c(k) + 0.115 dB(k),

and the third input of (2.4), the auxiliary-tank content M_e (slug, relative to
neutral trim), is set by a pump. Assumptions, none of them given by the thesis:

- (2.20)-(2.21) name dB_c the commanded and dB the actual angle, but the
  recursion filters dB into dB_c; read physically, the filtered (lagging)
  signal is the actual angle and the input is the command.
- No sample time is printed for (2.20)-(2.21). At 0.1 s per step the filter is
  a first-order lag with T = -0.1 / ln(0.885) = 0.8186 s. It is implemented as
  the exact discretisation x += (1 - exp(-dt/T)) (target - x), so the response
  does not depend on the simulator's step size and equals (2.20) at dt = 0.1 s.
- Rate limits are named ("saturation and rate limits", 2.5) but not given:
  10 deg/s for the planes and 3 slug/s for the pump are defaults, and the tank
  content is limited to +-500 slug.
- The encoder measures the plane's actual angle (bias and jam included); loss
  of effectiveness is invisible to it and only scales what the hull feels.

Angles are in rad internally; the configuration speaks deg, converted once here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.units import deg_to_rad
from vehicles import THESIS_SUBMARINE, Vehicle

Array = NDArray[np.float64]

#: Step of the printed filter (2.20)-(2.21) assumed by this project, s.
THESIS_FILTER_STEP_S = THESIS_SUBMARINE.planes.filter_step_s
#: Pole of the printed filter (2.20)-(2.21).
THESIS_FILTER_POLE = THESIS_SUBMARINE.planes.filter_pole
#: Time constant of the continuous lag equivalent to (2.20)-(2.21): 0.8186 s.
THESIS_TIME_CONSTANT_S = THESIS_SUBMARINE.planes.time_constant_s


class ActuatorError(ValueError):
    """A command, step size or fault an actuator cannot accept."""


def _check_dt(dt: float) -> None:
    if not (math.isfinite(dt) and dt > 0.0):
        raise ActuatorError(f"step size must be a positive finite number of seconds, got {dt!r}")


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ActuatorError(f"{name} must be finite, got {value!r}")


def lag_gain(dt: float, time_constant_s: float) -> float:
    """Exact ZOH gain 1 - exp(-dt/T) of the first-order lag (2.20)-(2.21) over ``dt`` s."""
    # expm1 keeps the gain accurate when dt << T.
    return -math.expm1(-dt / time_constant_s)


def rate_limited_step(x: float, desired: float, max_step: float) -> float:
    """Move from ``x`` towards ``desired`` by at most ``max_step`` (same units)."""
    return x + min(max(desired - x, -max_step), max_step)


@dataclass(frozen=True)
class ServoConfig:
    """A hydroplane servo: lag (2.20)-(2.21), position and rate limit (section 2.4)."""

    #: Lag time constant, s (0.8186 s reproduces (2.20) at 0.1 s per step).
    time_constant_s: float = THESIS_TIME_CONSTANT_S
    #: Mechanical limit, deg (section 2.4: +-30 deg).
    limit_deg: float = THESIS_SUBMARINE.planes.limit_deg
    #: Slew-rate limit, deg/s (assumption: the thesis gives no number).
    rate_limit_deg_s: float = THESIS_SUBMARINE.planes.rate_limit_deg_s
    #: Position the CAN servo node goes to on loss of commands, deg.
    failsafe_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("time_constant_s", "limit_deg", "rate_limit_deg_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"ServoConfig.{name} must be positive and finite, got {value!r}")
        if not abs(self.failsafe_deg) <= self.limit_deg:
            raise ValueError(
                f"ServoConfig.failsafe_deg {self.failsafe_deg!r} is outside "
                f"+-limit_deg {self.limit_deg!r}"
            )


@dataclass(frozen=True)
class ServoStatus:
    """Status flags a servo reports (what a CAN servo node would send)."""

    jammed: bool
    over_limit: bool
    bias_active: bool
    effectiveness: float
    #: The servo node's transmitter is silent (fault ``status_lost``): no status frames.
    status_lost: bool = False
    #: With its status lost, the node still acts on the commands it hears.
    obeys: bool = True


class Servo:
    """One hydroplane servo with its faults; angles in rad.

    State: the driven angle (the lag's output, what the hydraulics move) plus
    the active faults. ``position`` = clip(driven + bias, +-limit) is what the
    encoder reports; ``effective`` = position * effectiveness is what the hull
    feels (the B matrix of (2.4) multiplies it).
    """

    def __init__(self, config: ServoConfig | None = None) -> None:
        self.config = config or ServoConfig()
        self.limit_rad = deg_to_rad(self.config.limit_deg)
        self.rate_limit_rad_s = deg_to_rad(self.config.rate_limit_deg_s)
        self.reset()

    def reset(self, angle_rad: float = 0.0) -> None:
        """Put the plane at ``angle_rad`` with no fault and no over-limit flag."""
        self._check_angle("initial angle", angle_rad)
        self._driven = float(angle_rad)
        self._jammed = False
        self._bias = 0.0
        self._bias_active = False
        self._effectiveness = 1.0
        self._over_limit = False
        self._status_lost = False
        self._obeys = True

    # -- faults ---------------------------------------------------------------
    def jam(self, angle_rad: float | None = None) -> None:
        """Jam at ``angle_rad`` (the driven angle), or where the plane is now if None."""
        if angle_rad is not None:
            self._check_angle("jam angle", angle_rad)
            self._driven = float(angle_rad)
        self._jammed = True

    def release_jam(self) -> None:
        """Clear a jam; the plane moves on from where it was stuck, rate-limited."""
        self._jammed = False

    def set_bias(self, bias_rad: float) -> None:
        """Offset the actual angle by ``bias_rad`` (the result stays within the limit)."""
        _check_finite("servo bias", bias_rad)
        self._bias = float(bias_rad)
        self._bias_active = True

    def clear_bias(self) -> None:
        self._bias = 0.0
        self._bias_active = False

    def set_effectiveness(self, factor: float) -> None:
        """Scale the plane's hydrodynamic effect by ``factor`` in [0, 1]."""
        if not 0.0 <= factor <= 1.0:
            raise ActuatorError(f"effectiveness must be in [0, 1], got {factor!r}")
        self._effectiveness = float(factor)

    def clear_effectiveness(self) -> None:
        self._effectiveness = 1.0

    def set_status_lost(self, obeys: bool) -> None:
        """Silence the servo node's status frames; ``obeys``: it still hears commands
        (False: it hears nothing either and drives to its command-timeout failsafe)."""
        self._status_lost = True
        self._obeys = bool(obeys)

    def clear_status_lost(self) -> None:
        self._status_lost = False
        self._obeys = True

    # -- dynamics -------------------------------------------------------------
    def step(self, command_rad: float, dt: float) -> float:
        """Apply ``command_rad`` for ``dt`` s; return the effective angle (rad).

        The command is clipped to the limit (flagged as over-limit), the lag
        (2.20)-(2.21) moves the driven angle towards it, and the move is capped
        at rate_limit * dt. A jammed plane does not move.
        """
        _check_finite("servo command", command_rad)
        _check_dt(dt)
        target = min(max(command_rad, -self.limit_rad), self.limit_rad)
        self._over_limit = target != command_rad
        if not self._jammed:
            desired = self._driven + lag_gain(dt, self.config.time_constant_s) * (
                target - self._driven
            )
            self._driven = rate_limited_step(self._driven, desired, self.rate_limit_rad_s * dt)
        return self.effective

    @property
    def position(self) -> float:
        """Actual plane angle as the encoder reports it, rad."""
        return min(max(self._driven + self._bias, -self.limit_rad), self.limit_rad)

    @property
    def effective(self) -> float:
        """Angle the hull feels (position scaled by effectiveness), rad."""
        return self.position * self._effectiveness

    @property
    def status(self) -> ServoStatus:
        return ServoStatus(
            jammed=self._jammed,
            over_limit=self._over_limit,
            bias_active=self._bias_active,
            effectiveness=self._effectiveness,
            status_lost=self._status_lost,
            obeys=self._obeys,
        )

    def _check_angle(self, what: str, angle_rad: float) -> None:
        _check_finite(what, angle_rad)
        if abs(angle_rad) > self.limit_rad:
            raise ActuatorError(
                f"{what} {angle_rad!r} rad is outside the mechanical limit "
                f"+-{self.limit_rad:.4f} rad"
            )


@dataclass(frozen=True)
class PumpConfig:
    """Auxiliary (trim) tank pump; content M_e relative to neutral trim, (2.4) input 3."""

    #: Pump rate, slug/s (assumption).
    rate_slug_s: float = THESIS_SUBMARINE.tank.pump_rate_slug_s
    #: Content limit, +-slug (assumption).
    limit_slug: float = THESIS_SUBMARINE.tank.limit_slug

    def __post_init__(self) -> None:
        for name in ("rate_slug_s", "limit_slug"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"PumpConfig.{name} must be positive and finite, got {value!r}")


@dataclass(frozen=True)
class PumpStatus:
    stuck: bool
    over_limit: bool


class Pump:
    """Trim-tank pump: the content approaches the command at the pump rate."""

    def __init__(self, config: PumpConfig | None = None) -> None:
        self.config = config or PumpConfig()
        self.reset()

    def reset(self, content_slug: float = 0.0) -> None:
        _check_finite("tank content", content_slug)
        if abs(content_slug) > self.config.limit_slug:
            raise ActuatorError(
                f"tank content {content_slug!r} slug is outside +-{self.config.limit_slug!r} slug"
            )
        self._content = float(content_slug)
        self._stuck = False
        self._over_limit = False

    def set_stuck(self) -> None:
        """Pump fault: the content stays where it is."""
        self._stuck = True

    def clear_stuck(self) -> None:
        self._stuck = False

    def step(self, command_slug: float, dt: float) -> float:
        """Pump towards ``command_slug`` for ``dt`` s; return the content M_e (slug)."""
        _check_finite("tank command", command_slug)
        _check_dt(dt)
        limit = self.config.limit_slug
        target = min(max(command_slug, -limit), limit)
        self._over_limit = target != command_slug
        if not self._stuck:
            self._content = rate_limited_step(self._content, target, self.config.rate_slug_s * dt)
        return self._content

    @property
    def content(self) -> float:
        """Tank content relative to neutral trim, slug (what the level gauge reports)."""
        return self._content

    @property
    def status(self) -> PumpStatus:
        return PumpStatus(stuck=self._stuck, over_limit=self._over_limit)


@dataclass(frozen=True)
class ActuatorConfig:
    """Both servos and the pump; the defaults are the thesis submarine's (``of_vehicle``
    gives any vehicle's, as its description states them)."""

    bow: ServoConfig = field(default_factory=ServoConfig)
    stern: ServoConfig = field(default_factory=ServoConfig)
    pump: PumpConfig = field(default_factory=PumpConfig)

    @classmethod
    def of_vehicle(cls, vehicle: Vehicle) -> ActuatorConfig:
        """The actuators of ``vehicle``'s description: planes (lag, limit, rate) and tank."""
        p = vehicle.planes
        servo = ServoConfig(
            time_constant_s=p.time_constant_s,
            limit_deg=p.limit_deg,
            rate_limit_deg_s=p.rate_limit_deg_s,
        )
        pump = PumpConfig(
            rate_slug_s=vehicle.tank.pump_rate_slug_s, limit_slug=vehicle.tank.limit_slug
        )
        return cls(bow=servo, stern=servo, pump=pump)


class ActuatorSet:
    """Bow servo, stern servo and pump, stepped together: u = [dB, dS, M_e] of (2.4)."""

    def __init__(self, config: ActuatorConfig | None = None) -> None:
        self.config = config or ActuatorConfig()
        self.bow = Servo(self.config.bow)
        self.stern = Servo(self.config.stern)
        self.pump = Pump(self.config.pump)

    def reset(self) -> None:
        self.bow.reset()
        self.stern.reset()
        self.pump.reset()

    def step(self, command: ArrayLike, dt: float) -> Array:
        """Apply ``command`` = [dB rad, dS rad, M_e slug] for ``dt`` s.

        Returns the effective input the plant (2.4) feels, ndarray[3] in the same units.
        """
        return np.array(self.step_floats(command_floats(command), dt))

    def step_floats(self, command: Floats3, dt: float) -> Floats3:
        """``step`` on a command already made three floats (``command_floats``), the
        effective input as three floats: the plant's per-step path, no array made."""
        bow, stern, tank = command
        return self.bow.step(bow, dt), self.stern.step(stern, dt), self.pump.step(tank, dt)

    def measured(self) -> Array:
        """What the actuators report: [bow rad, stern rad, tank content slug]."""
        return np.array([self.bow.position, self.stern.position, self.pump.content])


#: [dB rad, dS rad, M_e slug] as plain floats.
Floats3 = tuple[float, float, float]


def command_floats(command: ArrayLike) -> Floats3:
    """``command`` = [dB rad, dS rad, M_e slug] as three floats (the devices' scalar
    arithmetic is slower on numpy scalars); ActuatorError unless it has that shape."""
    if type(command) in (list, tuple) and len(command) == 3:  # type: ignore[arg-type]
        bow, stern, tank = command  # type: ignore[misc]
        if type(bow) is float and type(stern) is float and type(tank) is float:
            return bow, stern, tank
    u = np.asarray(command, dtype=float)
    if u.shape != (3,):
        raise ActuatorError(f"command must be [dB, dS, M_e], got shape {u.shape}")
    bow, stern, tank = u.tolist()
    return bow, stern, tank
