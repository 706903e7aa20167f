"""The vehicle side of the CAN bus: plane and trim commands out, servo and pump status in.

PLANE_CMD every tick, TRIM_CMD at its DBC cycle, the autopilot heartbeat; status
frames through a ``FrameValidator`` (rejections counted; with the run's key the
frames are authenticated, SecOC-style: hil.secoc). Angles travel in the DBC's deg
and convert through hil.units.

Events for STATUSTEXT (``pop_events``): CRITICAL on a CAN bus intrusion, whether
this side sees it in the status frames (a forged or replayed status, a second
sender of one) or a node reports it (``BusIntrusion``: a second sender of its
command). A node that announces a planned shutdown (a heartbeat with State
STOPPED) is not reported as lost when its status frames stop; once every node has,
the vehicle is shutting down (``vehicle_stopped``, an INFO event) and the runtime
stops looking for failsafes, since sensors and servos fall silent together.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import can
import numpy as np

from autopilot.health import fresh
from autopilot.modes import CRITICAL, INFO, Event, ServoReport
from hil.can_db import (
    AUTOPILOT,
    BOW_SERVO,
    BOW_STATUS,
    HEARTBEATS,
    PLANE_CMD,
    STATE_SIGNAL,
    STERN_SERVO,
    STERN_STATUS,
    TRIM_CMD,
    TRIM_PUMP,
    TRIM_STATUS,
    CommandMode,
    FrameEncoder,
    FrameValidator,
    NodeState,
    Rejected,
    cycle_time_s,
    message,
)
from hil.can_transport import flush_bus, send_frames
from hil.clock import TickSchedule
from hil.secoc import SecOcKey
from hil.units import deg_to_rad, rad_to_deg

log = logging.getLogger(__name__)

US_PER_S: Final = 1_000_000
_PLANE_STATUS: Final = {"bow": BOW_STATUS, "stern": STERN_STATUS}
_STATUS_CYCLE_US: Final = round(cycle_time_s(BOW_STATUS) * US_PER_S)
#: Node of each status message, as an intrusion event names it.
_STATUS_NODE: Final = {BOW_STATUS: BOW_SERVO, STERN_STATUS: STERN_SERVO, TRIM_STATUS: TRIM_PUMP}
_HEARTBEAT_NODE: Final = {HEARTBEATS[n]: n for n in (BOW_SERVO, STERN_SERVO, TRIM_PUMP)}
#: While intrusions go on, the CRITICAL event is repeated at most this often, s.
INTRUSION_REPEAT_S: Final = 10.0
#: Frames read per drain at most, so a flooded bus cannot stall a tick.
_MAX_DRAIN: Final = 1000


def _signal_range(name: str, signal: str) -> tuple[float, float]:
    sig = message(name).get_signal_by_name(signal)
    return float(sig.minimum), float(sig.maximum)


_PLANE_CMD_DEG: Final = _signal_range(PLANE_CMD, "BowAngleCmd")  # SternAngleCmd's too
_TANK_CMD_SLUG: Final = _signal_range(TRIM_CMD, "TankContentCmd")
_UPTIME_MAX_S: Final = _signal_range(HEARTBEATS[AUTOPILOT], "Uptime")[1]


#: Core telemetry -> NAMED_VALUE_FLOAT name (<= 10 characters), internal units.
# -- vehicle CAN --------------------------------------------------------------------------------
@dataclass
class _NodeStatus:
    """The latest valid status frame of one node (autopilot clock, s)."""

    received: int = 0
    last_s: float | None = None
    values: Mapping[str, float] = field(default_factory=dict)
    #: The node reported BusIntrusion (a second sender of its command).
    intrusion: bool = False

    def fresh(self, now_s: float, timeout_s: float) -> bool:
        return fresh(self.last_s, now_s, timeout_s)


class VehicleCan:
    """The autopilot's side of the vehicle CAN (hil/vehicle.dbc) on an open bus.

    Receives BOW/STERN/TRIM_STATUS and the nodes' heartbeats through a
    FrameValidator; sends PLANE_CMD per tick, TRIM_CMD at its 100 ms cycle and
    AUTOPILOT_HEARTBEAT at 1 s, on the autopilot clock. Bus errors and bad
    frames are counted, never raised. ``key``: the run's SecOC key (None: the
    E2E protection only).
    """

    def __init__(
        self,
        bus: can.BusABC,
        key: SecOcKey | None = None,
        stamp_s: Callable[[], float] | None = None,
    ) -> None:
        self.bus = bus
        #: The clock the frames sent are stamped with, s since the epoch (None: the bus's).
        self._stamp_s = stamp_s
        nodes = (BOW_SERVO, STERN_SERVO, TRIM_PUMP)
        self._validator = FrameValidator(
            [BOW_STATUS, STERN_STATUS, TRIM_STATUS, *(HEARTBEATS[n] for n in nodes)], key
        )
        self._encoder = FrameEncoder(key)
        self.status = {name: _NodeStatus() for name in (BOW_STATUS, STERN_STATUS, TRIM_STATUS)}
        self.heartbeats: dict[str, float] = {}
        #: Nodes that announced a planned shutdown (heartbeat State STOPPED).
        self.stopped: set[str] = set()
        self._events: list[Event] = []
        self._intrusions_announced = 0
        self._intrusion_announced_s = -math.inf
        self._trim_ticks = TickSchedule(cycle_time_s(TRIM_CMD))
        self._heartbeat_ticks = TickSchedule(cycle_time_s(HEARTBEATS[AUTOPILOT]))
        # Lockstep: status frames expected by t = floor(t / cycle) + 1 + offset.
        self._offset = dict.fromkeys(_PLANE_STATUS.values(), 0)
        self._awaited = dict.fromkeys(_PLANE_STATUS.values(), True)
        self._lockstep_ticks = 0
        self.frames_received = 0
        self.ignored = 0
        self.malformed = 0
        self.receive_errors = 0
        self.send_errors = 0
        self.bad_commands = 0
        self.frames_sent = 0
        self.status_wait_timeouts = 0

    # -- reception ----------------------------------------------------------------------------
    def _recv(self, timeout_s: float) -> can.Message | None:
        try:
            return self.bus.recv(timeout_s)
        except (can.CanError, OSError, ValueError) as exc:
            self.receive_errors += 1
            log.debug("CAN receive failed: %s", exc)
            return None

    def handle(self, frame: can.Message, now_s: float) -> None:
        """One received frame at ``now_s``; whatever it holds, it does not raise."""
        self.frames_received += 1
        try:
            result = self._validator.validate(frame, now_s)
        except Exception:  # a frame the codec chokes on must not stop the loop
            self.malformed += 1
            log.debug("malformed CAN frame %s", frame, exc_info=True)
            return
        if result is None:
            self.ignored += 1
        elif isinstance(result, Rejected):
            self._check_intrusions(now_s)
        elif result.name in self.status:
            st = self.status[result.name]
            st.received += 1
            st.last_s = now_s
            st.values = result.values
            if result.name in self._awaited:
                self._awaited[result.name] = True
            if result.values.get("BusIntrusion") and not st.intrusion:
                st.intrusion = True
                command = TRIM_CMD if result.name == TRIM_STATUS else PLANE_CMD
                text = f"CAN intrusion: 2 {command} senders ({_STATUS_NODE[result.name]})"
                self._events.append((CRITICAL, text))
        else:
            self.heartbeats[result.name] = now_s
            node = _HEARTBEAT_NODE[result.name]
            if int(result.values[STATE_SIGNAL]) != NodeState.STOPPED:
                self.stopped.discard(node)
                return
            was_stopped = self.vehicle_stopped
            self.stopped.add(node)
            if self.vehicle_stopped and not was_stopped:
                self._events.append((INFO, "Vehicle CAN nodes stopped: shutting down"))

    @property
    def vehicle_stopped(self) -> bool:
        """Every node of the vehicle announced a planned shutdown."""
        return self.stopped == set(_HEARTBEAT_NODE.values())

    def _check_intrusions(self, now_s: float) -> None:
        """A CRITICAL event on the first intrusion seen here, then at most every
        INTRUSION_REPEAT_S while more come."""
        count = self._validator.intrusions
        if count == self._intrusions_announced:
            return
        if now_s - self._intrusion_announced_s < INTRUSION_REPEAT_S:
            return
        self._events.append(
            (CRITICAL, f"CAN intrusion ({count}): {self._validator.last_intrusion}")
        )
        self._intrusions_announced = count
        self._intrusion_announced_s = now_s

    def pop_events(self) -> list[Event]:
        """(MAV_SEVERITY, text) events since the last call."""
        events, self._events = self._events, []
        return events

    def drain(self, now_s: float) -> None:
        """Handle the frames already received, without waiting."""
        for _ in range(_MAX_DRAIN):
            frame = self._recv(0.0)
            if frame is None:
                return
            self.handle(frame, now_s)

    def await_status(self, time_usec: int, wait_s: float, now_s: float) -> None:
        """Lockstep: handle frames until both plane servos' status frames due by
        ``time_usec`` have arrived, or ``wait_s`` of wall time has passed.

        Called once per plant tick. A node sends at most one status frame per tick
        (plant_sim.servo_nodes), so below the status cycle's rate fewer are due than
        the cycle alone says."""
        self._lockstep_ticks += 1
        due = min(time_usec // _STATUS_CYCLE_US + 1, self._lockstep_ticks)
        deadline = time.monotonic() + wait_s
        while True:
            late = [
                name
                for name, awaited in self._awaited.items()
                if awaited and self.status[name].received < due + self._offset[name]
            ]
            if not late:
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                self.status_wait_timeouts += 1
                for name in late:
                    # Resynchronise on what has arrived; wait again once it sends again.
                    self._offset[name] = self.status[name].received - due
                    self._awaited[name] = False
                log.warning("t = %.3f s: no %s within %.1f s", now_s, ", ".join(late), wait_s)
                return
            frame = self._recv(min(remaining, 0.05))
            if frame is not None:
                self.handle(frame, now_s)

    # -- what the frames say ------------------------------------------------------------------
    def servo_report(self, plane: str, now_s: float, timeout_s: float) -> ServoReport:
        name = _PLANE_STATUS[plane]
        st = self.status[name]
        reporting = st.fresh(now_s, timeout_s)
        return ServoReport(
            reporting=reporting,
            jammed=reporting and bool(st.values.get("Jammed", 0)),
            # A servo awaiting its first command reports no timeout (hil/vehicle.dbc).
            timed_out=reporting and bool(st.values.get("CmdTimeoutFailsafe", 0)),
            ever_reported=st.received > 0,
            stopped=_STATUS_NODE[name] in self.stopped,
        )

    def measured(
        self, now_s: float, servo_timeout_s: float, pump_timeout_s: float
    ) -> tuple[float | None, float | None, float | None]:
        """[bow rad, stern rad, tank slug] from fresh status frames (None: not fresh)."""
        bow, stern, pump = (self.status[n] for n in (BOW_STATUS, STERN_STATUS, TRIM_STATUS))
        return (
            deg_to_rad(bow.values["MeasuredAngle"]) if bow.fresh(now_s, servo_timeout_s) else None,
            deg_to_rad(stern.values["MeasuredAngle"])
            if stern.fresh(now_s, servo_timeout_s)
            else None,
            float(pump.values["TankContent"]) if pump.fresh(now_s, pump_timeout_s) else None,
        )

    # -- transmission -------------------------------------------------------------------------
    def _frame(self, name: str, values: Mapping[str, float]) -> can.Message | None:
        """The frame of message ``name``, stamped; None if it cannot be encoded (counted)."""
        try:
            frame = self._encoder.encode(name, values)
        except (can.CanError, ValueError) as exc:
            self.send_errors += 1
            log.debug("CAN encoding of %s failed: %s", name, exc)
            return None
        if self._stamp_s is not None:
            frame.timestamp = self._stamp_s()
        return frame

    def _send(self, frames: list[can.Message]) -> None:
        """A tick's frames, in order (one datagram per receiver on the UDP bus); the
        copies for the bus's listeners (a recorder, a live viewer) wait for
        ``flush_listeners``, so that the servos have them first."""
        try:
            send_frames(self.bus, frames, listeners_later=True)
        except (can.CanError, OSError, ValueError) as exc:
            self.send_errors += len(frames)
            log.debug("CAN send of %s failed: %s", frames, exc)
        else:
            self.frames_sent += len(frames)

    def flush_listeners(self) -> None:
        """Send the listeners' copies of the frames sent since the last call (the next
        send would send them first): once the tick's command is out."""
        try:
            flush_bus(self.bus)
        except (can.CanError, OSError, ValueError) as exc:
            self.send_errors += 1
            log.debug("CAN send of the listeners' copies failed: %s", exc)

    def _checked(self, value: float, limits: tuple[float, float]) -> float:
        """``value`` clipped to a signal's DBC range; a non-finite one is 0 (counted)."""
        if not math.isfinite(value):
            self.bad_commands += 1
            return 0.0
        return min(max(value, limits[0]), limits[1])

    def send_commands(
        self, now_s: float, planes_rad: np.ndarray, tank_slug: float, tank_position: bool
    ) -> None:
        """TRIM_CMD when its cycle is due, PLANE_CMD (POSITION), the heartbeat when due: in
        that order, sent together."""
        frames = []
        if self._trim_ticks.take(now_s) is not None:
            tank_mode = CommandMode.POSITION if tank_position else CommandMode.HOLD
            tank = self._checked(tank_slug, _TANK_CMD_SLUG)
            frames.append(self._frame(TRIM_CMD, {"TankContentCmd": tank, "Mode": tank_mode}))
        bow, stern = (self._checked(rad_to_deg(float(a)), _PLANE_CMD_DEG) for a in planes_rad)
        values = {"BowAngleCmd": bow, "SternAngleCmd": stern, "Mode": CommandMode.POSITION}
        frames.append(self._frame(PLANE_CMD, values))
        if self._heartbeat_ticks.take(now_s) is not None:
            uptime = min(max(0, math.floor(now_s)), _UPTIME_MAX_S)
            values = {STATE_SIGNAL: NodeState.OPERATIONAL, "Uptime": uptime}
            frames.append(self._frame(HEARTBEATS[AUTOPILOT], values))
        self._send([frame for frame in frames if frame is not None])

    def stats(self) -> dict[str, Any]:
        return {
            "frames_received": self.frames_received,
            "frames_sent": self.frames_sent,
            "rejected": {str(k): v for k, v in self._validator.rejections.items()},
            "authenticated": self._validator.authenticating,
            "intrusions": self._validator.intrusions,
            "last_intrusion": self._validator.last_intrusion,
            "nodes_stopped": sorted(self.stopped),
            "ignored": self.ignored,
            "malformed": self.malformed,
            "receive_errors": self.receive_errors,
            "send_errors": self.send_errors,
            "bad_commands": self.bad_commands,
            "status_wait_timeouts": self.status_wait_timeouts,
            "status_frames": {name: st.received for name, st in self.status.items()},
            "heartbeats_from": sorted(self.heartbeats),
        }
