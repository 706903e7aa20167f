"""Depth guidance: the desired trajectory the depth/pitch controllers track.

The chapter 5 controllers track a reference over the vehicle state
[w ft/s, Q rad/s, theta rad, h ft]. The thesis keeps the desired pitch at zero,
so the small-angle depth kinematics (5.10) reduce to (5.11), w_d = h_d', and
the whole reference follows from a depth profile and its first two derivatives:

    x_d    = [h_d',  0, 0, h_d ]
    xdot_d = [h_d'', 0, 0, h_d']

A zero-pitch dive is a pure-heave dive, and the planes' heave authority is
small: the heave-only trim of (5.1) (B_n^-1 (-A_n [w, 0])) needs
dB = 1.283 w rad, so full bow plane (30 deg) holds only about 0.41 ft/s, and
full deflection gives at most ~0.024 ft/s^2 (bow) + ~0.042 ft/s^2 (stern) of
heave acceleration. The defaults here (0.25 ft/s, 0.005 ft/s^2) are about 60 %
of the speed authority and an eighth of the acceleration authority, leaving the
rest of the planes' range for the wave loads; a faster profile would saturate
the planes before any disturbance acts.

``DepthTargetFilter`` shapes depth targets (a mission's or a ground station's)
online with a speed- and acceleration-limited generator that never asks for
more than the limits, even when the target changes mid-transit. The thesis's
dive (Figure 5.1, surface to 30 ft; its exact shape is not printed) is a 30 ft
target given to it: a rest-to-rest profile within the same limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from autopilot.controller import Reference

Array = NDArray[np.float64]


class DepthEnvelopeError(ValueError):
    """A depth target outside the configured envelope (when clipping is off)."""


def depth_reference(h_ft: float, h_rate_ft_s: float, h_accel_ft_s2: float) -> Reference:
    """Reference over [w, Q, theta, h] for a zero-pitch depth profile, (5.10)-(5.11).

    ``h_ft`` desired depth (ft, positive down), ``h_rate_ft_s`` its rate (ft/s)
    and ``h_accel_ft_s2`` its acceleration (ft/s^2). With theta_d = 0,
    w_d = h_d' (5.11), Q_d = theta_d' = 0, hence w_d' = h_d''.
    """
    return Reference(
        x_d=np.array([h_rate_ft_s, 0.0, 0.0, h_ft]),
        xdot_d=np.array([h_accel_ft_s2, 0.0, 0.0, h_rate_ft_s]),
    )


def _require_finite(**values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")


def _require_positive(**values: float) -> None:
    _require_finite(**values)
    for name, value in values.items():
        if value <= 0.0:
            raise ValueError(f"{name} must be positive, got {value}")


@dataclass(frozen=True)
class DepthFilterConfig:
    """Limits and envelope of the online depth-target generator.

    ``braking_fraction``: the generator plans its braking at this fraction of
    ``max_accel_ft_s2``; the remainder absorbs the discrete-time lag and lets a
    state on the braking curve still stop short of the old target if a new one
    arrives mid-braking (so the envelope is never left). ``approach_gain_per_s``
    sets the final, exponential approach (time constant 1/gain) within
    a_brake / gain^2 of the target, where the square-root braking law would
    chatter. ``out_of_envelope``: ``"clip"`` moves a target outside
    [min_depth_ft, max_depth_ft] onto the envelope and flags it; ``"raise"``
    rejects it with DepthEnvelopeError. ``max_substep_s`` bounds the internal
    integration step so long ticks do not coarsen the law.
    """

    max_speed_ft_s: float = 0.25
    max_accel_ft_s2: float = 0.005
    braking_fraction: float = 0.8
    approach_gain_per_s: float = 0.2
    min_depth_ft: float = 0.0
    max_depth_ft: float = 300.0
    out_of_envelope: Literal["clip", "raise"] = "clip"
    max_substep_s: float = 0.05

    def __post_init__(self) -> None:
        _require_positive(
            max_speed_ft_s=self.max_speed_ft_s,
            max_accel_ft_s2=self.max_accel_ft_s2,
            approach_gain_per_s=self.approach_gain_per_s,
            max_substep_s=self.max_substep_s,
        )
        _require_finite(min_depth_ft=self.min_depth_ft, max_depth_ft=self.max_depth_ft)
        if not 0.0 < self.braking_fraction <= 1.0:
            raise ValueError(f"braking_fraction must be in (0, 1], got {self.braking_fraction}")
        if self.min_depth_ft >= self.max_depth_ft:
            raise ValueError(
                f"empty depth envelope: min_depth_ft {self.min_depth_ft} >= "
                f"max_depth_ft {self.max_depth_ft}"
            )
        if self.out_of_envelope not in ("clip", "raise"):
            raise ValueError(
                f"out_of_envelope must be 'clip' or 'raise', got {self.out_of_envelope}"
            )


def braking_speed(distance_ft: float, accel_ft_s2: float, gain_per_s: float) -> float:
    """Highest speed (ft/s) from which ``distance_ft`` (>= 0) suffices to stop.

    The square-root law v = sqrt(2 a (d - d_lin / 2)) (constant deceleration
    ``accel_ft_s2``) joined, with matching slope, to a linear law v = k d inside
    d_lin = a / k^2, so the approach ends exponentially instead of chattering.
    Following it never needs more than ``accel_ft_s2``.
    """
    d_lin = accel_ft_s2 / gain_per_s**2
    if distance_ft <= d_lin:
        return gain_per_s * distance_ft
    return math.sqrt(2.0 * accel_ft_s2 * (distance_ft - 0.5 * d_lin))


class DepthTargetFilter:
    """Online reference generator for run-time depth targets.

    State: desired depth h_d (ft) and its rate (ft/s); the acceleration is
    constant over each sub-step (at most ``max_substep_s``), so h_d and h_d'
    are continuous in time and h_d'' is piecewise constant. This is the
    "equivalent" of a critically damped second-order shaper with speed and
    acceleration saturation, without its overshoot when saturated. Each
    sub-step commands the rate the braking law allows at the sub-step's end,
    ``braking_speed`` capped at ``max_speed_ft_s``, reached as fast as
    ``max_accel_ft_s2`` permits. By construction |h_d'| <= v_max and
    |h_d''| <= a_max; a new target only changes which rate is commanded, so it
    is followed without a step in h_d or h_d'.
    """

    def __init__(
        self, config: DepthFilterConfig | None = None, initial_depth_ft: float = 0.0
    ) -> None:
        self.config = config or DepthFilterConfig()
        self.reset(initial_depth_ft)

    def set_limits(self, config: DepthFilterConfig) -> None:
        """New limits and envelope from now on; the motion goes on from where it is and
        the target is moved into the new envelope."""
        self.config = config
        self.set_target(min(max(self.target_ft, config.min_depth_ft), config.max_depth_ft))

    def reset(self, depth_ft: float) -> None:
        """Rest at ``depth_ft`` (ft) and hold it (the target is the depth, clipped)."""
        _require_finite(depth_ft=depth_ft)
        self._h = float(depth_ft)
        self._v = 0.0
        self._a = 0.0
        c = self.config
        self._target = min(max(self._h, c.min_depth_ft), c.max_depth_ft)
        self.target_clipped = False

    @property
    def target_ft(self) -> float:
        """The target being approached (after clipping), ft."""
        return self._target

    def set_target(self, depth_ft: float) -> float:
        """Approach ``depth_ft`` (ft) from the current state; returns the accepted target.

        Outside the envelope: clipped onto it (``target_clipped`` set) or
        DepthEnvelopeError, as configured. A non-finite target is a ValueError.
        """
        _require_finite(depth_ft=depth_ft)
        c = self.config
        clipped = min(max(float(depth_ft), c.min_depth_ft), c.max_depth_ft)
        if clipped != depth_ft and c.out_of_envelope == "raise":
            raise DepthEnvelopeError(
                f"depth target {depth_ft} ft outside the envelope "
                f"[{c.min_depth_ft}, {c.max_depth_ft}] ft"
            )
        self.target_clipped = clipped != depth_ft
        self._target = clipped
        return clipped

    def reference(self) -> Reference:
        """Reference at the current time; h_d'' is the acceleration of the last sub-step."""
        return depth_reference(self._h, self._v, self._a)

    def step(self, dt: float) -> Reference:
        """Advance by ``dt`` (s) and return the reference at the new time."""
        if not (math.isfinite(dt) and dt > 0.0):
            _require_positive(dt=dt)  # raises, naming it
        n = max(1, math.ceil(dt / self.config.max_substep_s - 1e-9))
        for _ in range(n):
            self._substep(dt / n)
        return depth_reference(self._h, self._v, self._a)

    def _substep(self, dt: float) -> None:
        c = self.config
        a_brake = c.braking_fraction * c.max_accel_ft_s2
        # Aim at the rate allowed where the sub-step ends, not where it starts,
        # so the rate does not lag behind the braking curve.
        remaining = self._target - (self._h + self._v * dt)
        allowed = min(
            c.max_speed_ft_s, braking_speed(abs(remaining), a_brake, c.approach_gain_per_s)
        )
        v_cmd = math.copysign(allowed, remaining)
        a = min(max((v_cmd - self._v) / dt, -c.max_accel_ft_s2), c.max_accel_ft_s2)
        self._h += self._v * dt + 0.5 * a * dt * dt
        self._v += a * dt
        self._a = a
