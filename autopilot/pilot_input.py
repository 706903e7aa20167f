"""Pilot input as ArduSub takes it: MANUAL_CONTROL sticks -> heave and pitch demands -> planes.

MANUAL_CONTROL (69) carries the joystick as ArduSub reads it: x (forward),
y (lateral) and r (yaw) in -1000..1000, z (throttle, vertical) in 0..1000
with 500 neutral, and, when ``enabled_extensions`` bit 0 is set, s (pitch)
in -1000..1000. INT16_MAX marks an axis not in use (neutral). Out-of-range
values are clipped to the range, as ArduSub clips its RC overrides.

The axis mapping of this vehicle (it has no surge, sway or yaw actuator; its
hydroplanes act on heave and pitch only):

    heave demand = (z - 500) / 500     +1 full up (ascend), -1 full down (dive)
    pitch demand = s / 1000 if the pitch extension is enabled, else x / 1000
                   +1 full nose down (stick forward), as ArduSub's roll/pitch
                   mode turns its x axis into pitch
    y, r: ignored

Each demand passes a deadband around neutral (JS_DEADZONE, a fraction of
full stick; the rest is rescaled so full stick stays full) and then ArduPilot's
expo curve (JS_EXPO): out = (1 - e) v + e v^3.

``plane_mix`` turns the two demands into plane angles through the inverse of
the plane columns of (2.4), B_n^-1 [w', Q']: a heave demand alone moves the
boat in heave with no pitch acceleration and a pitch demand alone pitches it
with no heave acceleration. Full single-axis stick is the largest acceleration
for which no plane passes its limit (the design vehicle's: 30 deg on the thesis's
submarine); combined demands are clipped. ``PlaneMix`` holds both for one vehicle.

``pitch_hold`` is STABILIZE's attitude loop: a PD law on pitch and pitch rate
toward level (the thesis's theta_d = 0), added to the pilot's heave demand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vehicles import Vehicle

#: MANUAL_CONTROL's "axis not in use".
AXIS_UNUSED = 32767
#: enabled_extensions bit of the pitch axis s.
PITCH_EXTENSION = 0x01
Z_NEUTRAL = 500
STICK_FULL = 1000


@dataclass(frozen=True)
class PilotInputConfig:
    """Shaping of the sticks (JS_DEADZONE, JS_EXPO) and STABILIZE's pitch hold.

    ``deadzone``: fraction of full stick around neutral read as neutral.
    ``expo``: 0 linear .. 1 cubic. ``pitch_hold_hz`` / ``pitch_hold_damping``:
    natural frequency (Hz) and damping ratio of the pitch-hold loop.
    """

    deadzone: float = 0.05
    expo: float = 0.0
    pitch_hold_hz: float = 0.02
    pitch_hold_damping: float = 0.9

    def __post_init__(self) -> None:
        if not (math.isfinite(self.deadzone) and 0.0 <= self.deadzone < 1.0):
            raise ValueError(f"deadzone must be in [0, 1), got {self.deadzone!r}")
        if not (math.isfinite(self.expo) and 0.0 <= self.expo <= 1.0):
            raise ValueError(f"expo must be in [0, 1], got {self.expo!r}")
        if not (math.isfinite(self.pitch_hold_hz) and self.pitch_hold_hz > 0.0):
            raise ValueError(f"pitch_hold_hz must be positive, got {self.pitch_hold_hz!r}")
        if not (math.isfinite(self.pitch_hold_damping) and self.pitch_hold_damping > 0.0):
            raise ValueError(
                f"pitch_hold_damping must be positive, got {self.pitch_hold_damping!r}"
            )


@dataclass(frozen=True)
class Sticks:
    """The pilot's demands, each in [-1, 1]: heave (+ up) and pitch (+ nose down)."""

    heave: float = 0.0
    pitch: float = 0.0

    @property
    def centred(self) -> bool:
        return self.heave == 0.0 and self.pitch == 0.0


NEUTRAL = Sticks()


def shape(value: float, deadzone: float, expo: float) -> float:
    """A stick in [-1, 1] through the deadband (rescaled) and the expo curve."""
    v = max(-1.0, min(1.0, value))
    if abs(v) <= deadzone:
        return 0.0
    v = math.copysign((abs(v) - deadzone) / (1.0 - deadzone), v)
    return (1.0 - expo) * v + expo * v**3


def _axis(raw: int, centre: int, half_span: int) -> float:
    if raw == AXIS_UNUSED:
        return 0.0
    return max(-1.0, min(1.0, (raw - centre) / half_span))


def sticks_from_manual_control(
    x: int, z: int, s: int, enabled_extensions: int, config: PilotInputConfig
) -> Sticks:
    """MANUAL_CONTROL's axes as this vehicle's demands (the module docstring's mapping)."""
    pitch_raw = s if enabled_extensions & PITCH_EXTENSION else x
    heave = _axis(z, Z_NEUTRAL, Z_NEUTRAL)
    pitch = _axis(pitch_raw, 0, STICK_FULL)
    return Sticks(
        heave=shape(heave, config.deadzone, config.expo),
        pitch=shape(pitch, config.deadzone, config.expo),
    )


def climb_lead_ft(rate_ft_s: float, max_accel_ft_s2: float, braking: float, gain: float) -> float:
    """How far ahead of the reference depth (ft) a target must be for the guidance's braking
    law to let it move at ``rate_ft_s`` (the inverse of guidance.braking_speed)."""
    a = braking * max_accel_ft_s2
    v = abs(rate_ft_s)
    d_lin = a / gain**2
    if v <= gain * d_lin:
        return v / gain
    return v * v / (2.0 * a) + 0.5 * d_lin


class PlaneMix:
    """B_n^-1 of a vehicle's (2.4) and its full-stick accelerations (module docstring)."""

    def __init__(self, design: Vehicle) -> None:
        self.limit_rad = design.plane_limit_rad
        self._b_inv = np.linalg.inv(np.asarray(design.B[:2, :2], dtype=float))
        #: Full-stick accelerations: heave (ft/s^2) and pitch (rad/s^2).
        self.heave_accel_full = self._full_scale(self._b_inv[:, 0])
        self.pitch_accel_full = self._full_scale(self._b_inv[:, 1])

    def _full_scale(self, column: np.ndarray) -> float:
        """Largest acceleration along one axis with no plane beyond its limit."""
        return self.limit_rad / float(np.max(np.abs(column)))

    def planes(self, heave_accel_ft_s2: float, pitch_accel_rad_s2: float) -> np.ndarray:
        """[bow, stern] plane angles (rad) for w' (ft/s^2, + down) and Q' (rad/s^2, + nose
        up), B_n^-1 of (2.4), clipped to the planes' limit."""
        u = self._b_inv @ np.array([heave_accel_ft_s2, pitch_accel_rad_s2])
        return np.clip(u, -self.limit_rad, self.limit_rad)

    def manual(self, sticks: Sticks) -> np.ndarray:
        """MANUAL: the sticks straight onto the planes (up = negative w', nose down =
        negative Q')."""
        return self.planes(
            -sticks.heave * self.heave_accel_full, -sticks.pitch * self.pitch_accel_full
        )

    def pitch_hold(
        self, sticks: Sticks, pitch_rad: float, pitch_rate_rad_s: float, config: PilotInputConfig
    ) -> np.ndarray:
        """STABILIZE: the pilot's heave demand, and a PD law holding the pitch level.

        Q' = -omega^2 theta - 2 zeta omega Q (omega = 2 pi pitch_hold_hz), within the
        planes' pitch authority.
        """
        omega = 2.0 * math.pi * config.pitch_hold_hz
        q_dot = -(omega**2) * pitch_rad - 2.0 * config.pitch_hold_damping * omega * pitch_rate_rad_s
        full = self.pitch_accel_full
        return self.planes(-sticks.heave * self.heave_accel_full, max(-full, min(full, q_dot)))
