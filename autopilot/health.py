"""The runtime's health: what the arming checks and the failsafes see of sensors and servos.

Pure functions of the last times each part was heard (autopilot clock, s), the time now
and the silence allowed (``SensorTimeouts``: FS_DEPTH_TMO, FS_ATT_TMO, FS_SERVO_TMO,
FS_PUMP_TMO). A part is fresh while the time since it was last heard is at most its
timeout: silent for exactly the timeout it is still healthy, a part never heard is
not. The same rule ages the pilot's input against FS_PILOT_TIMEOUT. The failsafes that
act on this health are ``autopilot.modes``'s; the servo reports come from the status
frames (``autopilot.can_link.VehicleCan.servo_report``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from autopilot.modes import Health, ServoReport
from autopilot.reconfiguration import PlaneReport


@dataclass(frozen=True)
class SensorTimeouts:
    """Silence after which a sensor or actuator counts as unhealthy, s (autopilot clock).

    Defaults: depth and attitude 0.5 s (25 ticks at 50 Hz); plane servos 0.3 s
    (15 of their 20 ms status cycles, the DBC's command timeout rule); pump 1.5 s
    (15 of its 100 ms cycles). On a loaded host the loop has stalled up to 143 ms
    (docs/performance.md): these leave twice that before a healthy part is declared lost.
    """

    depth_s: float = 0.5
    attitude_s: float = 0.5
    servo_s: float = 0.3
    pump_s: float = 1.5

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"timeouts.{f.name} must be a positive number of s, got {value!r}")


def fresh(last_s: float | None, now_s: float, timeout_s: float) -> bool:
    """Heard at ``last_s`` (s; None: never) and not silent for longer than ``timeout_s``
    (s) at ``now_s`` (s): at the timeout exactly, still fresh."""
    return last_s is not None and now_s - last_s <= timeout_s


def age_s(last_s: float | None, now_s: float) -> float | None:
    """Time since ``last_s`` at ``now_s``, s (None: never heard)."""
    return None if last_s is None else now_s - last_s


def vehicle_health(
    now_s: float,
    last_depth_s: float | None,
    last_attitude_s: float | None,
    bow: ServoReport,
    stern: ServoReport,
    timeouts: SensorTimeouts,
) -> Health:
    """The health the arming checks and the failsafes watch at ``now_s`` (s): the depth
    and attitude sensors fresh within ``timeouts.depth_s`` and ``attitude_s`` of their
    last readings (s), and the two servos as their status frames report them."""
    return Health(
        depth_ok=fresh(last_depth_s, now_s, timeouts.depth_s),
        attitude_ok=fresh(last_attitude_s, now_s, timeouts.attitude_s),
        bow=bow,
        stern=stern,
    )


def plane_report(servo: ServoReport, vehicle_stopped: bool) -> PlaneReport:
    """One plane for the core's reconfiguration: jammed (its status says so), lost (it
    reported, then fell silent) or ok. A planned shutdown (``vehicle_stopped``: the
    nodes announced it) silences the servos, so then no plane is lost."""
    if servo.jammed:
        return "jammed"
    lost = servo.ever_reported and not servo.reporting and not vehicle_stopped
    return "lost" if lost else "ok"
