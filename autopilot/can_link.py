"""The vehicle side of the CAN bus: plane and trim commands out, servo and pump status in.

PLANE_CMD every tick, TRIM_CMD at its DBC cycle, the autopilot heartbeat; status
frames through a ``FrameValidator`` (rejections counted). Angles travel in the DBC's
deg and convert through hil.units.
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

from autopilot.modes import (
    ServoReport,
)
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
    Accepted,
    CommandMode,
    FrameEncoder,
    FrameValidator,
    NodeState,
    command_timeout_s,
    cycle_time_s,
    message,
)
from hil.clock import TickSchedule
from hil.units import deg_to_rad, rad_to_deg

log = logging.getLogger(__name__)

US_PER_S: Final = 1_000_000
_PLANE_STATUS: Final = {"bow": BOW_STATUS, "stern": STERN_STATUS}
_STATUS_CYCLE_US: Final = round(cycle_time_s(BOW_STATUS) * US_PER_S)
#: A servo reports CmdTimeoutFailsafe from its start until its first command; only a
#: timeout reported this long after the first PLANE_CMD went out is a fault, s.
_TIMEOUT_GRACE_S: Final = command_timeout_s(PLANE_CMD) + cycle_time_s(BOW_STATUS)
#: Frames read per drain at most, so a flooded bus cannot stall a tick.
_MAX_DRAIN: Final = 1000


def _signal_range(name: str, signal: str) -> tuple[float, float]:
    sig = message(name).get_signal_by_name(signal)
    return float(sig.minimum), float(sig.maximum)


_PLANE_CMD_DEG: Final = _signal_range(PLANE_CMD, "BowAngleCmd")  # SternAngleCmd's too
_TANK_CMD_SLUG: Final = _signal_range(TRIM_CMD, "TankContentCmd")


#: Core telemetry -> NAMED_VALUE_FLOAT name (<= 10 characters), internal units.
# -- vehicle CAN --------------------------------------------------------------------------------
@dataclass
class _NodeStatus:
    """The latest valid status frame of one node (autopilot clock, s)."""

    received: int = 0
    last_s: float | None = None
    values: Mapping[str, float] = field(default_factory=dict)

    def fresh(self, now_s: float, timeout_s: float) -> bool:
        return self.last_s is not None and now_s - self.last_s <= timeout_s


class VehicleCan:
    """The autopilot's side of the vehicle CAN (hil/vehicle.dbc) on an open bus.

    Receives BOW/STERN/TRIM_STATUS and the nodes' heartbeats through a
    FrameValidator; sends PLANE_CMD per tick, TRIM_CMD at its 100 ms cycle and
    AUTOPILOT_HEARTBEAT at 1 s, on the autopilot clock. Bus errors and bad
    frames are counted, never raised.
    """

    def __init__(self, bus: can.BusABC, stamp_s: Callable[[], float] | None = None) -> None:
        self.bus = bus
        #: The clock the frames sent are stamped with, s since the epoch (None: the bus's).
        self._stamp_s = stamp_s
        nodes = (BOW_SERVO, STERN_SERVO, TRIM_PUMP)
        self._validator = FrameValidator(
            [BOW_STATUS, STERN_STATUS, TRIM_STATUS, *(HEARTBEATS[n] for n in nodes)]
        )
        self._encoder = FrameEncoder()
        self.status = {name: _NodeStatus() for name in (BOW_STATUS, STERN_STATUS, TRIM_STATUS)}
        self.heartbeats: dict[str, float] = {}
        self._trim_ticks = TickSchedule(cycle_time_s(TRIM_CMD))
        self._heartbeat_ticks = TickSchedule(cycle_time_s(HEARTBEATS[AUTOPILOT]))
        self._first_command_s: float | None = None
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
            result = self._validator.validate(frame)
        except Exception:  # a frame the codec chokes on must not stop the loop
            self.malformed += 1
            log.debug("malformed CAN frame %s", frame, exc_info=True)
            return
        if result is None:
            self.ignored += 1
        elif isinstance(result, Accepted):
            if result.name in self.status:
                st = self.status[result.name]
                st.received += 1
                st.last_s = now_s
                st.values = result.values
                if result.name in self._awaited:
                    self._awaited[result.name] = True
            else:
                self.heartbeats[result.name] = now_s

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
        st = self.status[_PLANE_STATUS[plane]]
        reporting = st.fresh(now_s, timeout_s)
        commanding = self._first_command_s is not None and (
            now_s - self._first_command_s > _TIMEOUT_GRACE_S
        )
        return ServoReport(
            reporting=reporting,
            jammed=reporting and bool(st.values.get("Jammed", 0)),
            timed_out=reporting and commanding and bool(st.values.get("CmdTimeoutFailsafe", 0)),
            ever_reported=st.received > 0,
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
    def _send(self, name: str, values: Mapping[str, float]) -> None:
        try:
            frame = self._encoder.encode(name, values)
            if self._stamp_s is not None:
                frame.timestamp = self._stamp_s()
            self.bus.send(frame)
            self.frames_sent += 1
        except (can.CanError, OSError, ValueError) as exc:
            self.send_errors += 1
            log.debug("CAN send of %s failed: %s", name, exc)

    def _checked(self, value: float, limits: tuple[float, float]) -> float:
        """``value`` clipped to a signal's DBC range; a non-finite one is 0 (counted)."""
        if not math.isfinite(value):
            self.bad_commands += 1
            return 0.0
        return min(max(value, limits[0]), limits[1])

    def send_commands(
        self, now_s: float, planes_rad: np.ndarray, tank_slug: float, tank_position: bool
    ) -> None:
        """TRIM_CMD when its cycle is due, PLANE_CMD (POSITION), the heartbeat when due."""
        if self._trim_ticks.take(now_s) is not None:
            tank_mode = CommandMode.POSITION if tank_position else CommandMode.HOLD
            tank = self._checked(tank_slug, _TANK_CMD_SLUG)
            self._send(TRIM_CMD, {"TankContentCmd": tank, "Mode": tank_mode})
        bow, stern = (self._checked(rad_to_deg(float(a)), _PLANE_CMD_DEG) for a in planes_rad)
        self._send(
            PLANE_CMD, {"BowAngleCmd": bow, "SternAngleCmd": stern, "Mode": CommandMode.POSITION}
        )
        if self._first_command_s is None:
            self._first_command_s = now_s
        if self._heartbeat_ticks.take(now_s) is not None:
            values = {STATE_SIGNAL: NodeState.OPERATIONAL, "Uptime": max(0, math.floor(now_s))}
            self._send(HEARTBEATS[AUTOPILOT], values)

    def stats(self) -> dict[str, Any]:
        return {
            "frames_received": self.frames_received,
            "frames_sent": self.frames_sent,
            "rejected": {str(k): v for k, v in self._validator.rejections.items()},
            "ignored": self.ignored,
            "malformed": self.malformed,
            "receive_errors": self.receive_errors,
            "send_errors": self.send_errors,
            "bad_commands": self.bad_commands,
            "status_wait_timeouts": self.status_wait_timeouts,
            "status_frames": {name: st.received for name, st in self.status.items()},
            "heartbeats_from": sorted(self.heartbeats),
        }
