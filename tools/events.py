"""A run's events, read back from the vehicle's ground-station log (gcs.tlog).

What a ground station saw is what happened, so the events come from the MAVLink the
vehicle sent and received, not from the autopilot's internals, and any .tlog recorded on
the vehicle's link (the runner's, MAVProxy's, QGroundControl's) gives them:

- every STATUSTEXT (chunked texts joined by their id), with its severity;
- mode changes and arming/disarming, from the vehicle's HEARTBEAT (custom_mode, the
  SAFETY_ARMED flag of base_mode);
- failsafes: the vehicle's system_status entering and leaving MAV_STATE_CRITICAL, which
  ArduSub (and this autopilot, autopilot.modes) reports while any failsafe is active.

A mode change or an arming change is ``commanded`` when a ground station asked for it:
a COMMAND_LONG/COMMAND_INT (MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM) or a
SET_MODE the vehicle received earlier in the log for that mode or arming state; the
first HEARTBEAT is the initial state, not a change. Times are the vehicle's clock
(s since its start, the simulation time in lockstep): each record's stamp less the
offset between the stamps and the vehicle's ``time_boot_ms``, taken from the first
message that carries both, so the same log gives the same times whatever clock stamped it.

``end_stamp_s`` (the stamp of the simulation's last sample, which the plant's logs carry
on the same clock as the vehicle's) marks what came after the run: in real time the
vehicle goes on ticking until it is stopped, and sees its sensors and servos fall silent.
Those events are listed (``after_end``), and the verdict does not count them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final, Literal

from hil.mavlink import mavlink
from hil.tlog import TlogRecord, read_tlog

EventKind = Literal["text", "mode", "arm", "disarm", "failsafe", "failsafe_cleared"]

#: Kinds of event the verdict counts (``unscripted``): what the vehicle did by itself.
CHANGE_KINDS: Final = frozenset({"mode", "arm", "disarm"})


@dataclass(frozen=True)
class RunEvent:
    """One event; ``time_s`` on the vehicle's clock, s."""

    time_s: float
    kind: EventKind
    text: str
    #: MAV_SEVERITY of a STATUSTEXT (0 EMERGENCY .. 7 DEBUG); None for other kinds.
    severity: int | None = None
    #: Mode and arming changes: a ground station asked for it.
    commanded: bool = False
    #: Recorded after the simulation's last sample (the run's shutdown).
    after_end: bool = False

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _mode_name(custom_mode: int) -> str:
    from autopilot.gcs_link import mode_name  # the vehicle's own names (ArduSub's numbers)

    return mode_name(custom_mode)


class _Requests:
    """What ground stations have asked the vehicle for and it has not done yet."""

    def __init__(self) -> None:
        self.modes: list[int] = []
        self.arming: list[bool] = []

    def note(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                self.modes.append(int(msg.param2))
            elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                self.arming.append(msg.param1 >= 0.5)
        elif kind == "SET_MODE":
            self.modes.append(int(msg.custom_mode))

    def take_mode(self, mode: int) -> bool:
        if mode in self.modes:
            self.modes.clear()  # later requests superseded by the one carried out
            return True
        return False

    def take_arming(self, armed: bool) -> bool:
        if armed in self.arming:
            self.arming.clear()
            return True
        return False


def events_from_records(
    records: Iterable[TlogRecord], vehicle_system: int = 1, end_stamp_s: float | None = None
) -> list[RunEvent]:
    """The events of a ground-station link's records (see the module docstring);
    ``vehicle_system`` is the vehicle's MAVLink system id (everything else is a ground
    station); events stamped after ``end_stamp_s`` are ``after_end``."""
    offset_s: float | None = None
    pending: list[tuple[float, Any]] = []  # records before the clock offset is known
    events: list[RunEvent] = []
    requests = _Requests()
    state: dict[str, Any] = {"mode": None, "armed": None, "critical": None}
    texts: dict[int, list[str]] = {}

    def handle(stamp_s: float, msg: Any) -> None:
        assert offset_s is not None
        t = round(stamp_s - offset_s, 6)
        kind = msg.get_type()
        if msg.get_srcSystem() != vehicle_system:
            requests.note(msg)
            return
        new: list[RunEvent] = []
        if kind == "STATUSTEXT":
            text = _statustext(msg, texts)
            if text is not None:
                new.append(RunEvent(t, "text", text, severity=int(msg.severity)))
        elif kind == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_SUBMARINE:
            _heartbeat(t, msg, state, requests, new)
        if end_stamp_s is not None and stamp_s > end_stamp_s:
            new = [dataclasses.replace(e, after_end=True) for e in new]
        events.extend(new)

    for stamp_s, msg in records:
        if offset_s is None:
            boot_ms = getattr(msg, "time_boot_ms", None)
            if boot_ms is None or msg.get_srcSystem() != vehicle_system:
                pending.append((stamp_s, msg))
                continue
            offset_s = stamp_s - boot_ms / 1000.0
            for early in pending:
                handle(*early)
            pending.clear()
        handle(stamp_s, msg)
    if offset_s is None and pending:  # no clock in the log: times relative to its start
        offset_s = pending[0][0]
        for early in pending:
            handle(*early)
    return events


def _statustext(msg: Any, texts: dict[int, list[str]]) -> str | None:
    """The text of a STATUSTEXT, or None while a chunked one (``id`` != 0) goes on."""
    part = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
    part = part.rstrip("\x00")
    chunk_id = getattr(msg, "id", 0)
    if not chunk_id:
        return part
    texts.setdefault(chunk_id, []).append(part)
    if len(part) < 50:  # a chunk shorter than the field ends the text
        return "".join(texts.pop(chunk_id))
    return None


def _heartbeat(
    t: float, msg: Any, state: dict[str, Any], requests: _Requests, events: list[RunEvent]
) -> None:
    mode = int(msg.custom_mode)
    armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    critical = msg.system_status == mavlink.MAV_STATE_CRITICAL
    if state["mode"] is not None and mode != state["mode"]:
        text = f"{_mode_name(state['mode'])} -> {_mode_name(mode)}"
        events.append(RunEvent(t, "mode", text, commanded=requests.take_mode(mode)))
    if state["armed"] is not None and armed != state["armed"]:
        kind: EventKind = "arm" if armed else "disarm"
        events.append(RunEvent(t, kind, kind, commanded=requests.take_arming(armed)))
    if critical != bool(state["critical"]) and (critical or state["critical"] is not None):
        kind = "failsafe" if critical else "failsafe_cleared"
        events.append(RunEvent(t, kind, "MAV_STATE_CRITICAL" if critical else "cleared"))
    state.update(mode=mode, armed=armed, critical=critical)


def read_events(
    path: str | Path, vehicle_system: int = 1, end_stamp_s: float | None = None
) -> list[RunEvent]:
    """The events of the .tlog at ``path``; a damaged tail ends them where it starts."""
    return events_from_records(read_tlog(path), vehicle_system, end_stamp_s)
