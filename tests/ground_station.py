"""A scripted pymavlink ground station for the end-to-end tests against live processes.

Its waits keep the heartbeat going (the vehicle's GCS failsafe counts it), keep every
message seen, and it arms only once the vehicle says it may (SYS_STATUS's PREARM_CHECK
health bit, what QGroundControl's "Ready To Arm" shows): on a loaded host the plant's
first sample can come after the ground station's first commands.

The sessions run free (lockstep without the barrier): the vehicle's clock runs at
whatever speed the host allows, 40x real time on a quiet one, while this station beats
on wall time. Before its first heartbeat it sets FS_GCS_TIMEOUT to its maximum, 120 s
of vehicle time, so a heartbeat every few tenths of a wall second never looks lost.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from hil.mavlink import MavEndpoint, mavlink

WALL_TIMEOUT_S = 90.0
HEARTBEAT_PERIOD_S = 0.2
#: FS_GCS_TIMEOUT's maximum (autopilot.gcs_link), s of vehicle time.
GCS_TIMEOUT_S = 120.0


class Station:
    """The ground station of one session; ``vehicle`` is the (system, component) seen."""

    def __init__(self, gcs: MavEndpoint, timeout_s: float = WALL_TIMEOUT_S) -> None:
        self.gcs = gcs
        self.mav = gcs.mav
        self.timeout_s = timeout_s
        self.seen: list[Any] = []
        self._beat: float | None = None  # no heartbeat until the timeout is widened
        hb = self.wait("HEARTBEAT", lambda m: m.type == mavlink.MAV_TYPE_SUBMARINE)
        self.heartbeat = hb
        self.vehicle = (hb.get_srcSystem(), hb.get_srcComponent())
        name = b"FS_GCS_TIMEOUT"
        self.send(
            self.mav.param_set_encode(
                *self.vehicle, name, GCS_TIMEOUT_S, mavlink.MAV_PARAM_TYPE_REAL32
            )
        )
        echo = self.wait("PARAM_VALUE", lambda m: m.param_id == name.decode())
        assert echo.param_value == GCS_TIMEOUT_S, echo
        self._beat = 0.0

    def send(self, msg: Any) -> None:
        self.gcs.send(msg)

    def beat(self) -> None:
        """A GCS heartbeat now."""
        self._beat = time.monotonic()
        self.send(
            self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        )

    def wait(self, kind: str | None, cond: Callable[[Any], bool] = lambda m: True) -> Any:
        """The next message of type ``kind`` (None: any) for which ``cond`` holds."""
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            if self._beat is not None and time.monotonic() - self._beat > HEARTBEAT_PERIOD_S:
                self.beat()
            msg = self.gcs.recv(0.1)
            if msg is None:
                continue
            self.seen.append(msg)
            if kind in (None, msg.get_type()) and cond(msg):
                return msg
        raise AssertionError(f"no {kind} within {self.timeout_s} s; texts: {self.texts()}")

    def texts(self) -> list[str]:
        """Every STATUSTEXT seen so far."""
        return [m.text for m in self.seen if m.get_type() == "STATUSTEXT"]

    def command(self, command: int, *params: float) -> int:
        """COMMAND_LONG ``command``; its COMMAND_ACK's result."""
        p = (*params, *(0.0,) * (7 - len(params)))
        self.send(self.mav.command_long_encode(*self.vehicle, command, 0, *p))
        return int(self.wait("COMMAND_ACK", lambda m: m.command == command).result)

    def wait_armable(self) -> None:
        """Until the vehicle reports its arming checks passing."""
        prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        self.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & prearm)

    def arm(self) -> int:
        """Arm once the vehicle is ready; the ACK's result."""
        self.wait_armable()
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def set_mode(self, sub_mode: int) -> int:
        """MAV_CMD_DO_SET_MODE to ArduSub's ``sub_mode``; the ACK's result."""
        flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, flag, sub_mode)
