"""Scheduled faults of the plant's actuators and sensors.

A fault is a ``ScheduledEvent`` with a start time and an optional end time
(None: it lasts to the end of the run). ``EventSchedule.apply(t, actuators,
sensors)`` is called once per tick, before the devices are stepped at ``t``; it
starts each event once when t >= start_s and clears it once when t >= end_s
(with TIME_EPS_S of slack for accumulated float time) and returns the
transitions for the logs. Sea-state changes are not faults and live elsewhere.

Targets and kinds (value in internal units):

    bow, stern                  jam (angle rad, optional: None jams where the plane is),
                                bias (rad), effectiveness (factor in [0, 1]),
                                status_lost (no value; ``obeys``, default true: the
                                servo node sends no frame but still acts on the
                                commands it hears; false: it hears nothing either and
                                drives to its command-timeout failsafe angle)
    pump                        pump_stuck (no value)
    depth_sensor                stuck, dropout (no value), bias_step (Pa)
    pitch_sensor                stuck, dropout (no value), bias_step (rad)
    pitch_rate_sensor           stuck, dropout (no value), bias_step (rad/s)

In a TOML scenario (``[[faults]]`` tables, see ``faults_from_toml``) angles
are in deg and pitch rates in deg/s; they are converted to rad once, there.
Pressure bias steps stay in Pa, effectiveness is a plain factor.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

from hil.config import ConfigError, from_mapping
from hil.units import deg_to_rad
from plant_sim.actuators import ActuatorSet
from plant_sim.sensors import SensorSuite

#: Slack on tick times when comparing them with event times, s.
TIME_EPS_S = 1e-9

_SERVO_KINDS = frozenset({"jam", "bias", "effectiveness", "status_lost"})
_SENSOR_KINDS = frozenset({"stuck", "dropout", "bias_step"})
#: Which fault kinds each target accepts.
KINDS_BY_TARGET: Mapping[str, frozenset[str]] = {
    "bow": _SERVO_KINDS,
    "stern": _SERVO_KINDS,
    "pump": frozenset({"pump_stuck"}),
    "depth_sensor": _SENSOR_KINDS,
    "pitch_sensor": _SENSOR_KINDS,
    "pitch_rate_sensor": _SENSOR_KINDS,
}
_VALUE_REQUIRED = frozenset({"bias", "effectiveness", "bias_step"})
_VALUE_OPTIONAL = frozenset({"jam"})


class EventError(ValueError):
    """A fault event or schedule that is not valid."""


@dataclass(frozen=True)
class ScheduledEvent:
    """One fault on one device from ``start_s`` to ``end_s`` (None: never cleared).

    ``value`` is in internal units (see the module doc for which kind needs one);
    ``obeys`` applies to ``status_lost`` only (None there: true).
    """

    start_s: float
    end_s: float | None
    target: str
    kind: str
    value: float | None = None
    obeys: bool | None = None

    def __post_init__(self) -> None:
        if self.target not in KINDS_BY_TARGET:
            raise EventError(
                f"unknown fault target {self.target!r}; expected one of {sorted(KINDS_BY_TARGET)}"
            )
        kinds = KINDS_BY_TARGET[self.target]
        if self.kind not in kinds:
            raise EventError(
                f"fault kind {self.kind!r} does not apply to {self.target!r}; "
                f"expected one of {sorted(kinds)}"
            )
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise EventError(f"start_s must be a finite time >= 0 s, got {self.start_s!r}")
        if self.end_s is not None and not (math.isfinite(self.end_s) and self.end_s > self.start_s):
            raise EventError(
                f"end_s {self.end_s!r} must be finite and after start_s {self.start_s!r}"
            )
        if self.value is None:
            if self.kind in _VALUE_REQUIRED:
                raise EventError(f"fault kind {self.kind!r} needs a value")
        elif self.kind not in _VALUE_REQUIRED | _VALUE_OPTIONAL:
            raise EventError(f"fault kind {self.kind!r} takes no value, got {self.value!r}")
        elif not math.isfinite(self.value):
            raise EventError(f"fault value must be finite, got {self.value!r}")
        elif self.kind == "effectiveness" and not 0.0 <= self.value <= 1.0:
            raise EventError(f"effectiveness must be in [0, 1], got {self.value!r}")
        if self.obeys is not None and self.kind != "status_lost":
            raise EventError(f"obeys applies to status_lost only, not to {self.kind!r}")


@dataclass(frozen=True)
class EventTransition:
    """An event started or ended at tick ``time_s``."""

    time_s: float
    action: Literal["start", "end"]
    event: ScheduledEvent


def _device(target: str, actuators: ActuatorSet, sensors: SensorSuite) -> Any:
    return {
        "bow": actuators.bow,
        "stern": actuators.stern,
        "pump": actuators.pump,
        "depth_sensor": sensors.depth,
        "pitch_sensor": sensors.pitch,
        "pitch_rate_sensor": sensors.pitch_rate,
    }[target]


#: kind -> (start(device, event), clear(device)).
_ACTIONS: Mapping[str, tuple[Callable[[Any, ScheduledEvent], None], Callable[[Any], None]]] = {
    "jam": (lambda d, e: d.jam(e.value), lambda d: d.release_jam()),
    "bias": (lambda d, e: d.set_bias(e.value), lambda d: d.clear_bias()),
    "effectiveness": (
        lambda d, e: d.set_effectiveness(e.value),
        lambda d: d.clear_effectiveness(),
    ),
    "status_lost": (
        lambda d, e: d.set_status_lost(e.obeys is not False),
        lambda d: d.clear_status_lost(),
    ),
    "pump_stuck": (lambda d, _e: d.set_stuck(), lambda d: d.clear_stuck()),
    "stuck": (lambda d, _e: d.set_stuck(), lambda d: d.clear_stuck()),
    "dropout": (lambda d, _e: d.set_dropout(), lambda d: d.clear_dropout()),
    "bias_step": (lambda d, e: d.set_bias_step(e.value), lambda d: d.clear_bias_step()),
}


class EventSchedule:
    """A fixed list of fault events, started and cleared as time passes.

    Events on the same target and of the same kind must not overlap in time
    (clearing one would clear the other). An event that ends exactly when the
    next one starts is cleared first.
    """

    def __init__(self, events: Sequence[ScheduledEvent] = ()) -> None:
        self.events = tuple(events)
        _check_no_overlap(self.events)
        self.reset()

    def reset(self) -> None:
        """Forget which events have run (for a new run with fresh devices)."""
        self._started = [False] * len(self.events)
        self._ended = [False] * len(self.events)
        self._last_t = -math.inf
        self._next_due = self._earliest_pending()

    def _earliest_pending(self) -> float:
        """The earliest start or end time not yet applied, s (inf when none is left)."""
        starts = (e.start_s for e, s in zip(self.events, self._started, strict=True) if not s)
        ends = (
            e.end_s
            for e, d in zip(self.events, self._ended, strict=True)
            if not d and e.end_s is not None
        )
        return min(itertools.chain(starts, ends), default=math.inf)

    def active(self) -> tuple[ScheduledEvent, ...]:
        """Events started and not yet ended."""
        return tuple(
            e
            for e, s, d in zip(self.events, self._started, self._ended, strict=True)
            if s and not d
        )

    def apply(
        self, t: float, actuators: ActuatorSet, sensors: SensorSuite
    ) -> list[EventTransition]:
        """Start and clear what is due at tick ``t``; return the transitions, in time order."""
        if not math.isfinite(t):
            raise EventError(f"tick time must be finite, got {t!r}")
        if t < self._last_t:
            raise EventError(f"tick time went back from {self._last_t!r} s to {t!r} s")
        self._last_t = t
        if self._next_due > t + TIME_EPS_S:  # the common tick: nothing is due
            return []
        due: list[tuple[float, int, int]] = []  # (event time, 0 end / 1 start, index)
        for i, event in enumerate(self.events):
            if not self._started[i] and event.start_s <= t + TIME_EPS_S:
                due.append((event.start_s, 1, i))
            if not self._ended[i] and event.end_s is not None and event.end_s <= t + TIME_EPS_S:
                due.append((event.end_s, 0, i))
        transitions = []
        for _when, is_start, i in sorted(due):
            event = self.events[i]
            start, clear = _ACTIONS[event.kind]
            device = _device(event.target, actuators, sensors)
            if is_start:
                start(device, event)
                self._started[i] = True
            else:
                clear(device)
                self._ended[i] = True
            transitions.append(EventTransition(t, "start" if is_start else "end", event))
        self._next_due = self._earliest_pending()
        return transitions


def _check_no_overlap(events: Sequence[ScheduledEvent]) -> None:
    by_channel: dict[tuple[str, str], list[ScheduledEvent]] = {}
    for event in events:
        by_channel.setdefault((event.target, event.kind), []).append(event)
    for (target, kind), group in by_channel.items():
        group.sort(key=lambda e: e.start_s)
        for a, b in itertools.pairwise(group):
            if a.end_s is None or a.end_s > b.start_s:
                raise EventError(
                    f"{kind!r} faults on {target!r} overlap: one from {a.start_s} s "
                    f"to {a.end_s} s, another from {b.start_s} s"
                )


def _to_internal(event: ScheduledEvent) -> ScheduledEvent:
    """Convert a file event's value (deg, deg/s) to internal units (rad, rad/s)."""
    angular = event.kind in ("jam", "bias") or (
        event.kind == "bias_step" and event.target in ("pitch_sensor", "pitch_rate_sensor")
    )
    if angular and event.value is not None:
        return replace(event, value=deg_to_rad(event.value))
    return event


def faults_from_toml(tables: Any, where: str = "faults") -> tuple[ScheduledEvent, ...]:
    """Events from a TOML array of tables (``[[faults]]``), values in file units.

    Each table has start_s, optional end_s, target, kind, (where the kind
    needs one) value and (status_lost) obeys; angles in deg, pitch rates in deg/s,
    pressures in Pa.
    Raises ConfigError naming the offending table.
    """
    if not isinstance(tables, Sequence) or isinstance(tables, str):
        raise ConfigError(f"{where}: expected an array of tables, got {type(tables).__name__}")
    events = []
    for i, table in enumerate(tables):
        key = f"{where}[{i}]"
        if not isinstance(table, Mapping):
            raise ConfigError(f"{key}: expected a table, got {type(table).__name__}")
        missing = sorted({"start_s", "target", "kind"} - set(table))
        if missing:
            raise ConfigError(f"{key}: missing key(s) {missing}")
        events.append(_to_internal(from_mapping(ScheduledEvent, {"end_s": None, **table}, key)))
    return tuple(events)
