"""The autopilot runtime on real transports: a virtual CAN bus pair and UDP on 127.0.0.1.

A fake plant in the test drives the lockstep loop as the plant process does: per
tick it sends BOW/STERN_STATUS (and TRIM_STATUS every 100 ms) with
hil.can_db.FrameEncoder, then the sensor messages (hil.sensor_link.encode_sensors,
HIL_SENSOR last) from a MavEndpoint udpout to the runtime's sensor port, and reads
the frames the runtime answers with. Its servos are ideal (they report the last
command) and its depth stays where the test puts it. A pymavlink ground station
(udpin on an ephemeral port, the runtime's gcs_link) talks to the vehicle.
Everything runs in the test's thread, and every wait is bounded.
"""

from __future__ import annotations

import json
import math
import os
import selectors
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from autopilot import vehicle
from autopilot.gcs_link import MODE_ALT_HOLD
from autopilot.modes import MODE_AUTO, MissionItem
from autopilot.params import ParameterError
from autopilot.runtime import (
    NAMED_VALUES,
    PROCESS_RATE_HZ,
    AutopilotProcessConfig,
    AutopilotRuntime,
    config_from_mapping,
    load_config,
)
from autopilot.tunables import TUNABLES, get_path
from hil.can_db import (
    AUTOPILOT,
    BOW_STATUS,
    BOW_STATUS_ID,
    HEARTBEATS,
    PLANE_CMD,
    STERN_STATUS,
    TRIM_CMD,
    TRIM_STATUS,
    CommandMode,
    FrameEncoder,
    decode,
)
from hil.can_transport import CanConfig, CanHub, open_bus
from hil.config import ConfigError
from hil.mavlink import MavEndpoint, UdpLinkConfig, mavlink, mavutil
from hil.sensor_link import encode_sensors
from hil.tlog import read_tlog
from hil.units import deg_to_rad, depth_to_pressure_pa, ft_to_m, rad_to_deg
from plant_sim.sensors import SensorReading
from vehicles import THESIS_SUBMARINE

DT = 1.0 / PROCESS_RATE_HZ
DEPTH_FT = 30.0
GCS_SYS, GCS_COMP = 255, 190
Message = Any


class FakePlant:
    """Status frames and sensor messages per tick; ideal servos, a fixed depth."""

    def __init__(self, channel: str, sensor_port: int) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.encoder = FrameEncoder()
        self.link = MavEndpoint("udpout", "127.0.0.1", sensor_port, 42, 1)
        self.k = 0
        self.depth_ft = DEPTH_FT
        self.pressure_pa: float | None = None  # overrides the depth's pressure when set
        self.pitch_rad = 0.0
        self.planes_rad = [0.0, 0.0]
        self.jammed = {BOW_STATUS: 0, STERN_STATUS: 0}

    @property
    def t(self) -> float:
        return self.k * DT

    def send_tick(self) -> None:
        for i, name in enumerate((BOW_STATUS, STERN_STATUS)):
            values = {
                "MeasuredAngle": rad_to_deg(self.planes_rad[i]),
                "Ok": 1 - self.jammed[name],
                "Jammed": self.jammed[name],
                "OverLimit": 0,
                "CmdTimeoutFailsafe": 0,
                "AwaitingCmd": 0,
                "BusIntrusion": 0,
                "RejectedFrames": 0,
            }
            self.bus.send(self.encoder.encode(name, values))
        if self.k % 5 == 0:
            values = {"TankContent": 0.0, "Ok": 1, "Stuck": 0, "CmdTimeoutFailsafe": 0}
            values |= {"AwaitingCmd": 0, "BusIntrusion": 0, "RejectedFrames": 0}
            self.bus.send(self.encoder.encode(TRIM_STATUS, values))
        pressure = self.pressure_pa
        if pressure is None:
            pressure = depth_to_pressure_pa(self.depth_ft, 1025.0)
        reading = SensorReading(
            self.t, pressure, self.pitch_rad, 0.0, None, True, True, True, False
        )
        for msg in encode_sensors(self.link.mav, reading, round(self.t * 1e6)):
            assert self.link.send(msg)

    def received(self) -> list[tuple[str, dict[str, float]]]:
        """The runtime's frames since the last call, decoded; the servos follow PLANE_CMD."""
        frames = []
        while (frame := self.bus.recv(0.0)) is not None:
            name, values = decode(frame)
            if name == PLANE_CMD:
                self.planes_rad = [
                    deg_to_rad(values["BowAngleCmd"]),
                    deg_to_rad(values["SternAngleCmd"]),
                ]
            frames.append((name, values))
        return frames

    def close(self) -> None:
        self.link.close()
        self.bus.shutdown()


class Rig:
    """Runtime + fake plant + ground station."""

    def __init__(self, tmp_path: Path, **overrides: Any) -> None:
        channel = f"ap-{uuid.uuid4()}"
        self.gcs = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=GCS_SYS, source_component=GCS_COMP
        )
        gcs_port = self.gcs.port.getsockname()[1]
        config = AutopilotProcessConfig(
            clock="lockstep",
            can=CanConfig(interface="virtual", channel=channel),
            sensor_link=UdpLinkConfig(role="udpin", port=0),
            gcs_link=UdpLinkConfig(role="udpout", port=gcs_port),
            **overrides,
        )
        try:
            self.runtime = AutopilotRuntime(config)
        except BaseException:
            self.gcs.close()
            raise
        self.plant = FakePlant(channel, self.runtime.sensor_endpoint.port)
        self.frames: list[list[tuple[str, dict[str, float]]]] = []
        self.inbox: list[Message] = []

    def close(self) -> None:
        self.runtime.close()
        self.plant.close()
        self.gcs.close()

    def tick(self, n: int = 1) -> list[tuple[str, dict[str, float]]]:
        """n lockstep ticks; each must answer with exactly one PLANE_CMD."""
        for _ in range(n):
            self.plant.send_tick()
            assert self.runtime.run_once(2.0), "the runtime did not tick on HIL_SENSOR"
            frames = self.plant.received()
            assert [name for name, _ in frames].count(PLANE_CMD) == 1, frames
            self.frames.append(frames)
            self.plant.k += 1
            self._drain_gcs()
        return self.frames[-1]

    def _drain_gcs(self) -> None:
        while (msg := self.gcs.recv_match(blocking=False)) is not None:
            self.inbox.append(msg)
        del self.inbox[:-1000]  # the streams would grow it without bound

    def wait(
        self, kind: str, cond: Callable[[Message], bool] = lambda m: True, ticks: int = 0
    ) -> Message:
        """The first ground-station message of ``kind`` satisfying ``cond`` (taken out of
        the inbox): serviced without ticking (``ticks`` = 0, at most 2 s of wall time) or
        over at most ``ticks`` ticks."""
        deadline = time.monotonic() + 2.0
        for step in range(ticks + 1 if ticks else 10**6):
            for i, msg in enumerate(self.inbox):
                if msg.get_type() == kind and cond(msg):
                    del self.inbox[i]
                    return msg
            if ticks and step < ticks:
                self.tick()
            elif ticks or time.monotonic() > deadline:
                break
            else:
                self.runtime.run_once(0.002)
                self._drain_gcs()
        raise AssertionError(f"no {kind} matching the condition")

    def plane_cmd(self, frames: list[tuple[str, dict[str, float]]] | None = None) -> dict:
        frames = self.frames[-1] if frames is None else frames
        return next(values for name, values in frames if name == PLANE_CMD)

    def connect_gcs(self) -> None:
        """The GCS hears the vehicle's heartbeat (udpin answers only a peer it heard)."""
        self.tick()
        self.wait("HEARTBEAT", ticks=60)
        self.gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, command: int, *params: float) -> int:
        p = [*params, *[0.0] * (7 - len(params))]
        self.gcs.mav.command_long_send(1, 1, command, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == command).result

    def param_set(self, name: str, value: float) -> Message:
        self.gcs.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
        return self.wait("PARAM_VALUE", lambda m: m.param_id == name)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path)
    yield r
    r.close()


def heave_accel(planes_rad: list[float]) -> float:
    """w' (ft/s^2, positive down: diving) the planes command, (2.4)."""
    return float(THESIS_SUBMARINE.B[0, :2] @ np.asarray(planes_rad))


# -- the lockstep loop on CAN --------------------------------------------------------------
def test_one_plane_command_per_tick_neutral_while_disarmed(rig: Rig) -> None:
    rig.tick(30)
    assert len(rig.frames) == 30
    first = [name for name, _ in rig.frames[0]]
    # TRIM_CMD before PLANE_CMD, so the plant has it when PLANE_CMD completes its tick.
    assert first == [TRIM_CMD, PLANE_CMD, HEARTBEATS[AUTOPILOT]]
    for frames in rig.frames:
        cmd = rig.plane_cmd(frames)
        assert cmd["Mode"] == CommandMode.POSITION
        assert cmd["BowAngleCmd"] == 0.0 and cmd["SternAngleCmd"] == 0.0
    trims = [v for frames in rig.frames for name, v in frames if name == TRIM_CMD]
    assert len(trims) == 6  # t = 0, 0.1, ..., 0.5 s of the 0..0.58 s run
    assert all(v["Mode"] == CommandMode.HOLD for v in trims)
    status = rig.runtime.status()
    assert not status.armed
    assert status.system_state == mavlink.MAV_STATE_STANDBY
    assert status.depth_ft == pytest.approx(DEPTH_FT, abs=0.05)
    assert rig.runtime.status_report()["can"]["status_wait_timeouts"] == 0


def test_armed_in_alt_hold_a_deeper_target_dives_and_disarming_neutralises(rig: Rig) -> None:
    rig.tick(10)
    rt = rig.runtime
    assert rt.set_mode(MODE_ALT_HOLD).accepted
    assert rt.arm(True, False).accepted
    assert rt.core.guidance.target_ft == pytest.approx(DEPTH_FT, abs=0.05)
    assert rt.set_depth_target(40.0).accepted
    rig.tick(100)
    planes = rig.plant.planes_rad
    assert planes[0] > deg_to_rad(1.0)  # bow plane down
    assert heave_accel(planes) > 0.005  # the planes push the boat down
    trims = [v for frames in rig.frames[-10:] for name, v in frames if name == TRIM_CMD]
    assert trims and all(v["Mode"] == CommandMode.POSITION for v in trims)
    assert rt.status().target_depth_ft == 40.0
    assert rt.arm(False, False).accepted
    cmd = rig.plane_cmd(rig.tick())
    assert (cmd["BowAngleCmd"], cmd["SternAngleCmd"]) == (0.0, 0.0)


def test_a_jammed_servo_is_reported_and_blocks_arming(rig: Rig) -> None:
    rig.connect_gcs()
    rig.plant.jammed[STERN_STATUS] = 1
    text = rig.wait("STATUSTEXT", lambda m: "jammed" in m.text, ticks=5)
    assert text.text == "Fault detected, isolated: stern plane jammed"
    assert text.severity == mavlink.MAV_SEVERITY_CRITICAL
    assert rig.runtime.status().system_state == mavlink.MAV_STATE_CRITICAL
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_DENIED
    refusal = rig.wait("STATUSTEXT", lambda m: "Arm:" in m.text)
    assert "stern plane jammed" in refusal.text


# -- the ground station ----------------------------------------------------------------------
def test_gcs_sees_a_submarine_and_downloads_every_parameter(rig: Rig) -> None:
    rig.tick()
    hb = rig.wait("HEARTBEAT", ticks=5)
    assert (hb.type, hb.autopilot) == (
        mavlink.MAV_TYPE_SUBMARINE,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    )
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    rig.gcs.mav.param_request_list_send(1, 1)
    values: dict[int, Message] = {}
    count = rig.runtime.params.count
    while len(values) < count:
        msg = rig.wait("PARAM_VALUE")
        values[msg.param_index] = msg
    assert sorted(values) == list(range(count))
    assert {m.param_count for m in values.values()} == {count}
    names = [values[i].param_id for i in range(count)]
    assert len(set(names)) == count
    assert names == [spec.name for spec in rig.runtime.params]
    for name in ("CTRL_TYPE", "SMC_LAM_H", "SMC_PHI_Q", "OBS_POLE1", "TRIM_MODE", "GUID_SPD_MAX"):
        assert name in names
    assert {"FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "LOOP_RATE", "FS_DEPTH_TMO"} <= set(names)
    ctrl = values[names.index("CTRL_TYPE")]
    assert ctrl.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert ctrl.param_value == 2.0  # approach2, the default


def test_parameter_changes_are_echoed_installed_or_refused(rig: Rig) -> None:
    rig.connect_gcs()
    rt = rig.runtime
    controller, estimator = rt.core.controller, rt.core.estimator
    echo = rig.param_set("SMC_LAM_H", 0.2)
    assert echo.param_value == pytest.approx(0.2, rel=1e-6)
    assert rt.settings.core.control.smc.lambda_diag == pytest.approx((0.2, 0.1), rel=1e-6)
    assert rt.core.controller is controller  # installed at the next tick, not before
    rig.tick()
    assert rt.core.controller is not controller
    assert rt.core.estimator is estimator  # the estimate is kept

    old = rig.param_set("SMC_LAM_H", 50.0)
    assert old.param_value == pytest.approx(0.2, rel=1e-6)
    text = rig.wait("STATUSTEXT", lambda m: "SMC_LAM_H" in m.text)
    assert "out of range" in text.text

    # In range, but it empties the depth envelope [0, 300] ft: refused, old value stays.
    old = rig.param_set("GUID_DEPTH_MIN", 400.0)
    assert old.param_value == 0.0
    text = rig.wait("STATUSTEXT", lambda m: "GUID_DEPTH_MIN" in m.text)
    assert "empty depth envelope" in text.text  # the first 50-character chunk
    assert rt.settings.core.guidance.min_depth_ft == 0.0

    echo = rig.param_set("LOOP_RATE", 20.0)
    assert echo.param_value == 20.0
    text = rig.wait("STATUSTEXT", lambda m: "LOOP_RATE" in m.text)
    assert "takes effect at restart" in text.text
    rig.tick()
    assert rt.core.dt == pytest.approx(DT)


def test_gcs_arms_holds_depth_and_sets_a_target(rig: Rig) -> None:
    rig.connect_gcs()
    # Nothing from the sensors yet would be refused; after a tick the checks pass.
    rig.tick(5)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert rig.command(mavlink.MAV_CMD_DO_SET_MODE, custom, MODE_ALT_HOLD) == 0
    hb = rig.wait("HEARTBEAT", lambda m: m.custom_mode == MODE_ALT_HOLD, ticks=60)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    type_mask = 0xFFF & ~mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
    rig.gcs.mav.set_position_target_global_int_send(
        0, 1, 1, mavlink.MAV_FRAME_GLOBAL_INT, type_mask, 0, 0, -ft_to_m(40.0), *[0.0] * 8
    )
    nav = rig.wait(
        "NAV_CONTROLLER_OUTPUT", lambda m: m.alt_error < -1.0, ticks=100
    )  # depth - target, m
    assert nav.alt_error == pytest.approx(ft_to_m(DEPTH_FT - 40.0), abs=0.05)
    target = rig.wait("NAMED_VALUE_FLOAT", lambda m: m.name == "tgt_dep_ft", ticks=400)
    assert target.value == pytest.approx(40.0, rel=1e-5)
    assert rig.runtime.core.guidance.target_ft == pytest.approx(40.0, rel=1e-5)


def test_named_values_carry_the_controller_telemetry(rig: Rig) -> None:
    rig.tick(3)
    named = rig.runtime.status().named_values
    for name in ("s_0", "s_1", "rf_0", "rf_1", "k_0", "k_1", "fault", "depth_err", "tank_cmd"):
        assert name in named
    assert all(len(n) <= 10 for n in NAMED_VALUES.values())


def test_lost_gcs_heartbeat_disarms(rig: Rig) -> None:
    rig.connect_gcs()  # one GCS heartbeat, then silence
    rig.tick(5)
    assert rig.runtime.arm(True, False).accepted
    text = rig.wait("STATUSTEXT", lambda m: m.text == "GCS failsafe: disarmed", ticks=300)
    assert text.severity == mavlink.MAV_SEVERITY_CRITICAL
    assert not rig.runtime.modes.armed
    assert rig.runtime.status().system_state == mavlink.MAV_STATE_CRITICAL
    assert rig.plane_cmd()["BowAngleCmd"] == 0.0


def test_parameter_change_in_flight_keeps_the_estimate_and_the_reference(rig: Rig) -> None:
    rig.tick(5)
    rt = rig.runtime
    rt.set_mode(MODE_ALT_HOLD)
    rt.arm(True, False)
    rt.set_depth_target(45.0)
    rig.tick(50)
    before = rt._output
    assert before is not None
    assert rt.params.set("EST_NSE_DEPTH", 0.05).accepted
    assert rt.params.set("CTRL_TYPE", 4).accepted  # pid
    rig.tick()
    after = rt._output
    assert after is not None
    assert rt.core.estimator.config.depth_noise_ft == 0.05
    assert type(rt.core.controller).__name__ == "CascadedPid"
    # Guidance state continues: one tick of at most GUID_SPD_MAX.
    h_before, h_after = before.reference.x_d[vehicle.H], after.reference.x_d[vehicle.H]
    assert 0.0 < h_after - h_before <= rt.settings.core.guidance.max_speed_ft_s * DT + 1e-9
    assert after.x_hat[vehicle.H] == pytest.approx(before.x_hat[vehicle.H], abs=0.05)
    rig.tick(20)  # the new controller flies: PID dives by pitching nose down (stern plane +)
    assert rig.plant.planes_rad[1] > deg_to_rad(0.5)


def test_disturbance_flag_rises_and_clears_as_statustext(rig: Rig) -> None:
    rig.connect_gcs()
    rig.tick(5)
    rt = rig.runtime
    rt.set_mode(MODE_ALT_HOLD)
    rt.arm(True, False)
    rt.set_depth_target(45.0)
    # Thresholds at their minimum: the still plant leaves a residual that exceeds them.
    assert rt.params.set("RES_THR_H", 1e-6).accepted
    assert rt.params.set("RES_THR_Q", 1e-8).accepted
    detected = rig.wait("STATUSTEXT", lambda m: m.text.startswith("Disturbance"), ticks=200)
    assert detected.text == "Disturbance detected: reconfigured"
    assert detected.severity == mavlink.MAV_SEVERITY_WARNING
    assert rt.status().named_values["fault"] == 1.0
    # A new controller starts on its nominal gains, and says so.
    assert rt.params.set("RES_THR_H", 1.0).accepted
    cleared = rig.wait("STATUSTEXT", lambda m: m.text.startswith("Disturbance"), ticks=3)
    assert cleared.text == "Disturbance cleared: nominal gains"


def test_auto_mission_from_the_configuration(tmp_path: Path) -> None:
    mission = (MissionItem(0.0, 32.0), MissionItem(0.5, 45.0))
    r = Rig(tmp_path, mission=mission, auto_arm=True, initial_mode=MODE_AUTO)
    try:
        r.tick()
        rt = r.runtime
        assert rt.modes.armed and rt.modes.controlling  # auto-armed on the first tick
        assert rt.core.guidance.target_ft == 32.0
        r.tick(24)  # up to t = 0.48 s
        assert rt.core.guidance.target_ft == 32.0
        r.tick()  # t = 0.5 s
        assert rt.core.guidance.target_ft == 45.0
    finally:
        r.close()


def test_real_time_loop_ticks_on_its_own_and_takes_the_latest_sensor_values(
    tmp_path: Path,
) -> None:
    channel = f"ap-{uuid.uuid4()}"
    config = AutopilotProcessConfig(
        clock="realtime",
        can=CanConfig(interface="virtual", channel=channel),
        sensor_link=UdpLinkConfig(role="udpin", port=0),
        gcs_link=UdpLinkConfig(role="udpout", port=9),
        status_path=str(tmp_path / "status.json"),
    )
    listener = can.Bus(interface="virtual", channel=channel)
    rt = AutopilotRuntime(config)
    sender = MavEndpoint("udpout", "127.0.0.1", rt.sensor_endpoint.port, 42, 1)
    loop = threading.Thread(target=rt.run, daemon=True)
    loop.start()
    try:
        for k in range(10):
            reading = SensorReading(k * DT, 150000.0, 0.0, 0.0, None, True, True, True, False)
            for msg in encode_sensors(sender.mav, reading, round(k * DT * 1e6)):
                sender.send(msg)
            time.sleep(DT)
        deadline = time.monotonic() + 5.0
        while rt.decoder.samples < 10 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        rt.stop()
        loop.join(timeout=5.0)
        sender.close()
    assert not loop.is_alive()
    rt.close()
    commands = []
    while (frame := listener.recv(0.0)) is not None:
        if decode(frame)[0] == PLANE_CMD:
            commands.append(frame)
    listener.shutdown()
    report = json.loads((tmp_path / "status.json").read_text())
    assert report["sensor_link"]["samples"] == 10
    assert report["ticks"] > 0 and len(commands) == report["ticks"]
    assert report["timing"]["ticks"] == report["ticks"]  # the scheduler's own count
    expected = (150000.0 - 101325.0) / (1025.0 * 9.80665) / 0.3048
    assert rt.status().depth_ft == pytest.approx(expected, abs=0.2)


class RealTimeRig:
    """The runtime's real-time loop in a thread, a plant that only sends samples (UDP on
    127.0.0.1) and listens for the commands (virtual CAN), a ground-station socket."""

    def __init__(
        self, tmp_path: Path, rate_hz: float, trigger: str = "sample", spin_s: float = 5e-4
    ) -> None:
        channel = f"ap-{uuid.uuid4()}"
        self.gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0")
        self.status_path = tmp_path / "status.json"
        config = config_from_mapping(
            {
                "clock": "realtime",
                "realtime_trigger": trigger,
                "realtime_spin_s": spin_s,
                "core": {"rate_hz": rate_hz},
                "can": {"interface": "virtual", "channel": channel},
                "sensor_link": {"role": "udpin", "port": 0},
                "gcs_link": {"role": "udpout", "port": self.gcs.port.getsockname()[1]},
                "status_path": str(self.status_path),
            }
        )
        self.listener = can.Bus(interface="virtual", channel=channel)
        self.runtime = AutopilotRuntime(config)
        self.sender = MavEndpoint("udpout", "127.0.0.1", self.runtime.sensor_endpoint.port, 42, 1)
        self.thread = threading.Thread(target=self.runtime.run, daemon=True)
        self.started = time.monotonic()
        self.thread.start()

    def send_sample(self, k: int) -> None:
        """One plant tick's sensor messages (HIL_SENSOR last), 150 kPa, level."""
        reading = SensorReading(k * DT, 150000.0, 0.0, 0.0, None, True, True, True, False)
        for msg in encode_sensors(self.sender.mav, reading, round(k * DT * 1e6)):
            assert self.sender.send(msg)

    def plane_cmds(self, wanted: int = 0, bound_s: float = 2.0) -> int:
        """PLANE_CMDs received since the last call: all that are queued, waiting (at most
        ``bound_s`` s) until there are ``wanted``."""
        count, deadline = 0, time.monotonic() + bound_s
        while True:
            wait = max(0.0, deadline - time.monotonic()) if count < wanted else 0.0
            frame = self.listener.recv(wait)
            if frame is None:
                return count
            count += decode(frame)[0] == PLANE_CMD

    def stop(self) -> tuple[dict[str, Any], float]:
        """Stop the loop and close; the status report and the wall time the loop ran, s."""
        self.runtime.stop()
        self.thread.join(timeout=5.0)
        span = time.monotonic() - self.started
        assert not self.thread.is_alive()
        self.runtime.close()
        self.sender.close()
        return json.loads(self.status_path.read_text()), span

    def close(self) -> None:
        self.listener.shutdown()
        self.gcs.close()


@pytest.fixture
def rt_rig(tmp_path: Path) -> Iterator[Callable[..., RealTimeRig]]:
    made: list[RealTimeRig] = []

    def make(rate_hz: float, trigger: str = "sample", spin_s: float = 5e-4) -> RealTimeRig:
        made.append(RealTimeRig(tmp_path, rate_hz, trigger, spin_s))
        return made[-1]

    yield make
    for r in made:
        r.runtime.stop()
        r.thread.join(timeout=5.0)
        r.runtime.close()
        r.close()


@pytest.mark.parametrize("spin_s", [0.0, 0.05])  # sleeping, and polling round each sample
def test_each_sample_triggers_a_tick_whose_plane_cmd_follows_it(
    rt_rig: Callable[..., RealTimeRig], spin_s: float
) -> None:
    rate_hz = 4.0  # a long period: a tick between two samples could only be a timeout
    rig = rt_rig(rate_hz, spin_s=spin_s)
    sent = 6
    for k in range(sent):
        due = time.monotonic() + 1.0 / rate_hz
        rig.send_sample(k)
        # Its PLANE_CMD comes after it, and before the next sample is sent.
        assert rig.plane_cmds(wanted=1) == 1, f"no PLANE_CMD answered sample {k}"
        time.sleep(max(0.0, due - time.monotonic()))
    report, _ = rig.stop()
    assert report["sensor_link"]["samples"] == sent
    assert report["sensor_link"]["sample_timeouts"] == 0
    assert report["ticks"] == report["timing"]["ticks"] == sent
    assert report["timing"]["trigger"] == "sample"
    assert report["timing"]["overruns"] == 0
    assert rig.plane_cmds() == 0  # nothing more was sent


def test_without_samples_the_loop_keeps_its_rate_and_its_gcs_link(
    rt_rig: Callable[..., RealTimeRig],
) -> None:
    rig = rt_rig(PROCESS_RATE_HZ)
    time.sleep(1.0)
    report, span = rig.stop()
    ticks = report["ticks"]
    # A behaviour, not a benchmark: about the rate (1.5 periods to the first tick).
    assert 0.5 * span * PROCESS_RATE_HZ <= ticks <= 1.5 * span * PROCESS_RATE_HZ
    assert report["sensor_link"]["sample_timeouts"] == ticks
    assert rig.plane_cmds() == ticks
    assert report["tick_errors"] == 0
    heartbeats = []
    while (msg := rig.gcs.recv_match(type="HEARTBEAT", blocking=False)) is not None:
        heartbeats.append(msg)
    assert heartbeats, "the GCS link was not serviced"
    assert not rig.runtime.status().sensors.depth.healthy  # the estimator predicted


def test_samples_faster_than_the_rate_do_not_raise_the_tick_rate(
    rt_rig: Callable[..., RealTimeRig],
) -> None:
    rig = rt_rig(PROCESS_RATE_HZ)
    k, end = 0, time.monotonic() + 1.0
    while time.monotonic() < end:
        for _ in range(4):  # a sensor at four times the control rate, in bursts of a period
            rig.send_sample(k)  # (so a loaded host's longer sleeps keep four to a period)
            k += 1
        time.sleep(DT)
    report, span = rig.stop()
    ticks, samples = report["ticks"], report["sensor_link"]["samples"]
    assert samples == k
    # The rate limit's bound (TriggeredScheduler): at most span / period + 2 ticks.
    assert 0.5 * span * PROCESS_RATE_HZ <= ticks <= span * PROCESS_RATE_HZ + 2
    assert samples >= 2 * ticks  # folded, several to a tick
    assert rig.plane_cmds() == ticks
    expected = (150000.0 - 101325.0) / (1025.0 * 9.80665) / 0.3048
    assert rig.runtime.status().depth_ft == pytest.approx(expected, abs=0.2)


def test_the_schedule_trigger_ticks_on_its_own_deadlines(
    rt_rig: Callable[..., RealTimeRig],
) -> None:
    rig = rt_rig(PROCESS_RATE_HZ, trigger="schedule")
    time.sleep(0.5)
    report, span = rig.stop()
    assert report["timing"]["trigger"] == "schedule"
    assert 0.5 * span * PROCESS_RATE_HZ <= report["ticks"] <= 1.5 * span * PROCESS_RATE_HZ
    assert report["sensor_link"]["sample_timeouts"] == 0  # a schedule does not wait for one
    assert rig.plane_cmds() == report["ticks"]


def test_the_real_time_trigger_is_validated() -> None:
    assert AutopilotProcessConfig().realtime_trigger == "sample"
    assert config_from_mapping({"realtime_trigger": "schedule"}).realtime_trigger == "schedule"
    with pytest.raises(ConfigError, match="realtime_trigger"):
        config_from_mapping({"realtime_trigger": "imu"})
    assert config_from_mapping({"realtime_spin_s": 0.0}).realtime_spin_s == 0.0
    for bad in (-1e-3, 0.01, math.nan):  # a quarter period at 50 Hz is 5 ms
        with pytest.raises(ConfigError, match="realtime_spin_s"):
            config_from_mapping({"realtime_spin_s": bad})


# -- what the outside world may throw at it ----------------------------------------------------
def test_garbage_frames_packets_and_values_do_not_break_the_loop(rig: Rig) -> None:
    rig.connect_gcs()
    rig.tick(5)
    bus = rig.plant.bus
    good = rig.plant.encoder.encode(
        BOW_STATUS,
        {
            "MeasuredAngle": 0.0,
            "Ok": 1,
            "Jammed": 0,
            "OverLimit": 0,
            "CmdTimeoutFailsafe": 0,
            "AwaitingCmd": 0,
            "BusIntrusion": 0,
            "RejectedFrames": 0,
        },
    )
    bad_crc = bytearray(good.data)
    bad_crc[-1] ^= 0xFF
    bus.send(can.Message(arbitration_id=BOW_STATUS_ID, data=bad_crc, is_extended_id=False))
    bus.send(can.Message(arbitration_id=BOW_STATUS_ID, data=b"\x01\x02", is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x123, data=os.urandom(8), is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x1ABCDEF, data=b"\x00" * 8, is_extended_id=True))
    rig.plant.link.connection.port.sendto(b"\xfd\x09garbage datagram", rig.plant.link.peers[0])
    vehicle_address = rig.runtime.gcs_endpoint.connection.port.getsockname()
    rig.gcs.port.sendto(b"\xfe\x21not mavlink at all", vehicle_address)
    rig.plant.pressure_pa = -5.0  # an impossible pressure: dropped by the decoder
    rig.tick(3)
    rig.plant.pressure_pa = None
    rig.tick(20)
    report = rig.runtime.status_report()
    assert report["can"]["rejected"]["crc"] == 1
    assert report["can"]["rejected"]["length"] == 1
    assert report["can"]["ignored"] == 2
    assert report["sensor_link"]["bad_packets"] >= 1
    assert report["sensor_link"]["rejected"]["pressure"] == 3
    assert report["gcs_link"]["bad_packets"] >= 1
    assert report["tick_errors"] == 0
    assert rig.runtime.status().sensors.depth.healthy
    assert rig.runtime.status().depth_ft == pytest.approx(DEPTH_FT, abs=0.1)


def test_status_file_and_gcs_tlog_on_the_simulation_clock(tmp_path: Path) -> None:
    tlog, status = tmp_path / "gcs.tlog", tmp_path / "status.json"
    start_usec = 1_766_000_000_000_000  # the run's wall-clock start the runner hands over
    r = Rig(tmp_path, gcs_tlog=str(tlog), status_path=str(status), log_start_usec=start_usec)
    try:
        r.connect_gcs()
        r.tick(100)
    finally:
        r.close()
    report = json.loads(status.read_text())
    assert report["ticks"] == len(r.frames)
    assert report["can"]["status_frames"][BOW_STATUS] == len(r.frames)
    assert report["timing"]["tick_max_ms"] > 0.0
    records = list(read_tlog(tlog))
    heartbeats = [rec for rec in records if rec.message.get_type() == "HEARTBEAT"]
    sent = [rec for rec in heartbeats if rec.message.get_srcSystem() == 1]
    received = [rec for rec in heartbeats if rec.message.get_srcSystem() == GCS_SYS]
    assert len(received) == 1
    # Stamped with the start plus simulation time: on the 20 ms tick grid, about 1 s apart
    # (GcsLink sends a stream up to 10 % early), within the 2.02 s the run lasted.
    stamps = np.array([round(rec.timestamp_s * 1e6) - start_usec for rec in sent]) / 1e6
    assert len(stamps) >= 2 and stamps[0] == 0.0 and stamps[-1] <= 101 * DT
    assert np.allclose(stamps / DT, np.round(stamps / DT), atol=1e-6)
    assert np.all(np.abs(np.diff(stamps) - 1.0) <= 0.1 + 1e-9)


# -- configuration and tunables ----------------------------------------------------------------
def test_toml_configuration(tmp_path: Path) -> None:
    path = tmp_path / "ap.toml"
    path.write_text(
        """
clock = "lockstep"
initial_mode = 2
auto_arm = true
mission = [{time_s = 0.0, depth_ft = 20.0}, {time_s = 60.0, depth_ft = 35.5}]

[core.control]
kind = "approach1"

[timeouts]
servo_s = 0.2
""",
        encoding="utf-8",
    )
    cfg = load_config(path)
    assert cfg.core.rate_hz == PROCESS_RATE_HZ  # the process's 50 Hz, not the core's 10
    assert cfg.core.control.kind == "approach1"
    assert cfg.mission == (MissionItem(0.0, 20.0), MissionItem(60.0, 35.5))
    assert (cfg.clock, cfg.initial_mode, cfg.auto_arm, cfg.timeouts.servo_s) == (
        "lockstep",
        MODE_ALT_HOLD,
        True,
        0.2,
    )
    assert load_config(None) == AutopilotProcessConfig()
    with pytest.raises(ConfigError, match="unknown key"):
        config_from_mapping({"core": {"rate": 5}})
    with pytest.raises(ConfigError, match="strictly increasing"):
        config_from_mapping(
            {"mission": [{"time_s": 5, "depth_ft": 1}, {"time_s": 5, "depth_ft": 2}]}
        )
    with pytest.raises(ConfigError, match="initial mode 7"):
        config_from_mapping({"initial_mode": 7})


def test_a_configured_value_outside_its_parameter_range_is_a_clear_error() -> None:
    cfg = config_from_mapping(
        {"core": {"guidance": {"max_speed_ft_s": 9.0}}, "can": {"interface": "virtual"}}
    )
    with pytest.raises(ParameterError, match=r"core\.guidance\.max_speed_ft_s.*GUID_SPD_MAX"):
        AutopilotRuntime(cfg)


def test_a_parameter_file_sets_what_the_configuration_cannot(tmp_path: Path) -> None:
    path = tmp_path / "vehicle.param"
    path.write_text("# ground-station settings\nFS_GCS_ENABLE 1\nLOOP_RATE 25\nSMC_LAM_H, 0.3\n")
    r = Rig(tmp_path, param_file=str(path))
    try:
        rt = r.runtime
        assert rt.params.get("FS_GCS_ENABLE") == 1
        assert rt.core.dt == pytest.approx(0.04)  # at start, LOOP_RATE applies at once
        assert rt.core.config.control.smc.lambda_diag == (0.3, 0.1)
    finally:
        r.close()
    path.write_text("SMC_LAM_H 0.3\nNO_SUCH_PARAM 1\nGUID_SPD_MAX 99\n")
    with pytest.raises(ParameterError, match=r"line 2.*NO_SUCH_PARAM.*line 3.*out of range"):
        Rig(tmp_path, param_file=str(path))


def test_every_tunable_names_a_configured_field_and_accepts_its_own_value(rig: Rig) -> None:
    names = [t.name for t in TUNABLES]
    assert len(set(names)) == len(names)
    assert all(len(n) <= 16 for n in names)
    defaults = AutopilotProcessConfig()
    for t in TUNABLES:
        get_path(defaults, t.path)  # raises if a field was renamed
        assert t.description
        result = rig.runtime.params.set(t.name, rig.runtime.params.get(t.name))
        assert result.accepted, result.reason
    assert "restart" in rig.runtime.params.spec("LOOP_RATE").description
    rig.tick()  # everything rebuilt installs and flies


# -- the process -------------------------------------------------------------------------------
def _module_env() -> dict[str, str]:
    root = Path(__file__).resolve().parents[1]
    return {**os.environ, "PYTHONPATH": str(root)}


@pytest.mark.untraced
def test_the_autopilot_process_does_not_load_the_plant_simulator() -> None:
    code = (
        "import sys, autopilot.runtime, autopilot.__main__; "
        "print(sorted(m for m in sys.modules if m.startswith('plant_sim')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=60,
        env=_module_env(),
        check=True,
    )
    assert out.stdout.strip() == "[]"


@pytest.mark.untraced
def test_help() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "autopilot", "--help"],
        capture_output=True,
        text=True,
        timeout=30,
        env=_module_env(),
        check=True,
    )
    for option in ("--config", "--lockstep", "--sensor-port", "--gcs", "--status"):
        assert option in out.stdout


def _read_ready(proc: subprocess.Popen[str], timeout_s: float) -> dict[str, Any]:
    assert proc.stdout is not None
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout_s):
            raise AssertionError("no READY line in time")
    line = proc.stdout.readline()
    assert line.startswith("READY "), line
    return json.loads(line.removeprefix("READY "))


def test_process_over_the_can_hub_ticks_and_stops_on_sigint(tmp_path: Path) -> None:
    status = tmp_path / "status.json"
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0")
    gcs_port = gcs.port.getsockname()[1]
    with CanHub() as hub:
        cmd = [sys.executable, "-m", "autopilot", "--lockstep", "--sensor-port", "0"]
        cmd += ["--can-interface", hub.interface, "--can-channel", hub.url]
        cmd += ["--gcs", f"127.0.0.1:{gcs_port}", "--status", str(status)]
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_module_env()
        )
        bus = open_bus(hub.config)
        try:
            ready = _read_ready(proc, 30.0)
            assert ready["sensor_port"] > 0
            assert ready["gcs"] == f"127.0.0.1:{gcs_port}"
            assert ready["clock"] == "lockstep"
            plant = MavEndpoint("udpout", "127.0.0.1", ready["sensor_port"], 42, 1)
            encoder = FrameEncoder()
            for name in (BOW_STATUS, STERN_STATUS):
                values = {"MeasuredAngle": 0.0, "Ok": 1, "Jammed": 0, "OverLimit": 0}
                values |= {"CmdTimeoutFailsafe": 0, "AwaitingCmd": 1, "BusIntrusion": 0}
                values |= {"RejectedFrames": 0}
                bus.send(encoder.encode(name, values))
            reading = SensorReading(0.0, 150000.0, 0.0, 0.0, None, True, True, True, False)
            for msg in encode_sensors(plant.mav, reading, 0):
                plant.send(msg)
            deadline = time.monotonic() + 10.0
            plane_cmd = None
            while plane_cmd is None and time.monotonic() < deadline:
                frame = bus.recv(0.5)
                if frame is not None and decode(frame)[0] == PLANE_CMD:
                    plane_cmd = decode(frame)[1]
            assert plane_cmd is not None, "no PLANE_CMD over the hub"
            assert plane_cmd["Mode"] == CommandMode.POSITION
            plant.close()
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=15)
        finally:
            bus.shutdown()
            gcs.close()
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, err
    report = json.loads(status.read_text())
    assert report["ticks"] == 1
    assert report["can"]["frames_received"] >= 2
    assert math.isfinite(report["time_s"])
