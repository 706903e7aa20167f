"""The autopilot process's failsafes and timeouts, driven for real.

``python -m autopilot`` runs in lockstep on the loopback UDP CAN hub; the test is its
plant (BOW/STERN_STATUS every tick, each servo at its last command, TRIM_STATUS every
5 ticks, the sensor messages of hil.sensor_link) and its ground station (pymavlink,
heartbeats every tick). Each test silences or corrupts one real input at a known
tick and reads what the process did from its own ground-station .tlog (lockstep:
stamped on the autopilot clock) and the PLANE_CMD frames on the bus: the mode
(HEARTBEAT), the STATUSTEXT, the SYS_STATUS health bits, and when, against the
timeout parameter set in the process's parameter file (FS_DEPTH_TMO, FS_ATT_TMO,
FS_SERVO_TMO, FS_PUMP_TMO, FS_GCS_TIMEOUT).

Each timeout is chosen off the 20 ms tick grid, so the first tick past it is exact:
``ticks_past(tmo)`` = floor(tmo / DT) + 1 ticks after the last good input.
"""

from __future__ import annotations

import json
import math
import os
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from autopilot.gcs_link import (
    FS_GCS_DEPTH_HOLD,
    FS_GCS_DISARM,
    FS_GCS_SURFACE,
    FS_GCS_WARN_ONLY,
    MODE_ALT_HOLD,
    MODE_MANUAL,
    MODE_SURFACE,
)
from autopilot.modes import MODE_AUTO
from hil.can_db import (
    BOW_STATUS,
    PLANE_CMD,
    STERN_STATUS,
    TRIM_CMD,
    TRIM_STATUS,
    FrameEncoder,
    decode,
)
from hil.can_transport import CanHub, open_bus
from hil.mavlink import MavEndpoint, mavlink, mavutil
from hil.sensor_link import encode_sensors
from hil.tlog import read_tlog
from hil.units import depth_to_pressure_pa
from plant_sim.sensors import SensorReading

# Every line these tests reach, their processes' included, other tests reach too
# (tests/coverage_contexts.py; docs/testing.md, "Coverage").
pytestmark = pytest.mark.untraced

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 50.0
DT = 1.0 / RATE_HZ
DT_US = 20_000
DEPTH_FT = 30.0
MISSION_DEPTH_FT = 45.0
TANK_REPORTED_SLUG = 2.5
GCS_SYS, GCS_COMP = 255, 190
WAIT_S = 120.0  # bound on every wall-clock wait (generous: a loaded machine)
HEALTH_DEPTH = mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
HEALTH_ATTITUDE = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_AHRS
HEALTH_SERVOS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def ticks_past(timeout_s: float) -> int:
    """Ticks after the last good input at which ``now - last > timeout`` first holds."""
    return math.floor(timeout_s / DT) + 1


def t_of(k: int) -> float:
    """Tick k's time as the process computes it (HIL_SENSOR time_usec / 1e6)."""
    return k * DT_US / 1e6


@dataclass
class Inputs:
    """What the plant and the ground station send at a tick (the test flips these)."""

    depth: str = "ok"  # "ok", "silent", "nan", "negative"
    attitude: bool = True
    bow: str = "ok"  # "ok", "silent", "corrupt"
    pump: bool = True
    gcs: bool = True


@dataclass
class Run:
    """What a finished process run left: its ground-station log, its frames, its status."""

    records: list[tuple[float, Any]]  # (t, message) sent by the vehicle
    gcs_heartbeats_s: list[float]  # when the vehicle received the GCS's heartbeats
    plane_cmds: dict[int, dict[str, float]]  # tick -> PLANE_CMD
    trim_cmds: list[dict[str, float]]
    status: dict[str, Any]
    returncode: int
    stderr: str

    def texts(self) -> list[tuple[float, int, str]]:
        return [(t, m.severity, m.text) for t, m in self.records if m.get_type() == "STATUSTEXT"]

    def text_at(self, text: str) -> tuple[float, int]:
        """(t, severity) of the first STATUSTEXT ``text``."""
        for t, severity, got in self.texts():
            if got == text:
                return t, severity
        raise AssertionError(f"no STATUSTEXT {text!r} in {self.texts()}")

    def of(self, kind: str) -> list[tuple[float, Any]]:
        """The vehicle's ``kind`` messages from the first tick on (t > 0: the link is
        also serviced before the first sample, stamped 0, with nothing measured yet)."""
        return [(t, m) for t, m in self.records if m.get_type() == kind and t > 0.0]


@dataclass
class ProcessRig:
    """``python -m autopilot --lockstep`` on a CAN hub, this test as its plant and GCS."""

    tmp_path: Path
    params: dict[str, float]
    config: dict[str, Any] = field(default_factory=dict)
    inputs: Inputs = field(default_factory=Inputs)
    k: int = 0

    def __post_init__(self) -> None:
        self.hub = CanHub(start_timeout_s=WAIT_S)
        self.hub.start()
        self.gcs = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=GCS_SYS, source_component=GCS_COMP
        )
        self.gcs_tlog = self.tmp_path / "gcs.tlog"
        self.status_path = self.tmp_path / "status.json"
        cfg = self.tmp_path / "autopilot.toml"
        base = {
            "lockstep_status_wait_s": 0.2,
            # The gcs.tlog's stamps are then the autopilot clock itself (its time base).
            "log_start_usec": 0,
            # Every stream each tick, so the log shows every tick's mode and health.
            "gcs": {"heartbeat_hz": RATE_HZ, "sys_status_hz": RATE_HZ},
            "auto_arm": True,
            "initial_mode": MODE_AUTO,
            "mission": [{"time_s": 0.0, "depth_ft": MISSION_DEPTH_FT}],
        }
        cfg.write_text(tomli_w.dumps(base | self.config), encoding="utf-8")
        params = self.tmp_path / "params.parm"
        params.write_text("".join(f"{n} {v}\n" for n, v in self.params.items()))
        cmd = [sys.executable, "-m", "autopilot", "--config", str(cfg), "--lockstep"]
        cmd += ["--sensor-port", "0", "--params", str(params)]
        cmd += ["--can-interface", self.hub.interface, "--can-channel", self.hub.url]
        cmd += ["--gcs", f"127.0.0.1:{self.gcs.port.getsockname()[1]}"]
        cmd += ["--gcs-tlog", str(self.gcs_tlog), "--status", str(self.status_path)]
        self.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        try:
            self.bus = open_bus(self.hub.config)
            ready = self._ready()
        except BaseException:  # nothing is left running when the start fails
            self.proc.kill()
            self.proc.wait()
            if hasattr(self, "bus"):
                self.bus.shutdown()
            self.gcs.close()
            self.hub.close()
            raise
        self.plant = MavEndpoint("udpout", "127.0.0.1", ready["sensor_port"], 42, 1)
        self.encoder = FrameEncoder()
        self.plane_cmds: dict[int, dict[str, float]] = {}
        self.trim_cmds: list[dict[str, float]] = []
        self._gcs_heard = False

    def _ready(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            if not sel.select(2 * WAIT_S):  # imports take long on a loaded machine
                raise AssertionError("the autopilot printed no READY line")
        line = self.proc.stdout.readline()
        assert line.startswith("READY "), line + (
            self.proc.stderr.read() if self.proc.stderr else ""
        )
        return json.loads(line.removeprefix("READY "))

    # -- one tick -----------------------------------------------------------------------------
    def _status_frames(self) -> None:
        for name in (BOW_STATUS, STERN_STATUS):
            mode = self.inputs.bow if name == BOW_STATUS else "ok"
            if mode == "silent":
                continue
            # An ideal servo: at its last command (the servo observer's residual, one-sided,
            # sees no jam in a plane ahead of its model).
            last = self.plane_cmds.get(self.k - 1, {})
            angle = last.get("BowAngleCmd" if name == BOW_STATUS else "SternAngleCmd", 0.0)
            values = {"MeasuredAngle": angle, "Ok": 1, "Jammed": 0, "OverLimit": 0}
            values |= {"CmdTimeoutFailsafe": 0, "AwaitingCmd": 0, "BusIntrusion": 0}
            values |= {"RejectedFrames": 0}
            frame = self.encoder.encode(name, values)
            if mode == "corrupt":
                frame.data[0] ^= 0x5A  # the end-to-end CRC no longer matches
            self.bus.send(frame)
        if self.k % 5 == 0 and self.inputs.pump:
            values = {"TankContent": TANK_REPORTED_SLUG, "Ok": 1, "Stuck": 0}
            values |= {"CmdTimeoutFailsafe": 0, "AwaitingCmd": 0, "BusIntrusion": 0}
            values |= {"RejectedFrames": 0}
            self.bus.send(self.encoder.encode(TRIM_STATUS, values))

    def _sensors(self) -> None:
        depth = self.inputs.depth
        pressure = {"ok": depth_to_pressure_pa(DEPTH_FT, 1025.0), "silent": None}.get(
            depth, math.nan if depth == "nan" else -1000.0
        )
        fresh = pressure is not None
        pitch = 0.0 if self.inputs.attitude else None
        reading = SensorReading(
            self.k * DT, pressure, pitch, pitch, None, fresh, pitch is not None, True, False
        )
        for msg in encode_sensors(self.plant.mav, reading, self.k * DT_US):
            assert self.plant.send(msg)

    def tick(self, n: int = 1) -> None:
        """n lockstep ticks, each answered by its PLANE_CMD (bounded wait)."""
        for _ in range(n):
            while self.gcs.recv_match(blocking=False) is not None:
                self._gcs_heard = True  # udpin answers the peer it heard
            if self.inputs.gcs and self._gcs_heard:
                # Before the sensors: the process reads it in this tick's GCS service.
                self.gcs.mav.heartbeat_send(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                )
            self._status_frames()
            self._sensors()
            deadline = time.monotonic() + WAIT_S
            while self.k not in self.plane_cmds:
                frame = self.bus.recv(max(0.0, deadline - time.monotonic()))
                assert frame is not None, f"no PLANE_CMD for tick {self.k}"
                name, values = decode(frame)
                if name == PLANE_CMD:
                    self.plane_cmds[self.k] = values
                elif name == TRIM_CMD:
                    self.trim_cmds.append(values)
            self.k += 1

    def until_gcs_heard(self) -> None:
        """Tick until the GCS has heard the vehicle (so its heartbeats reach it)."""
        for _ in range(50):
            self.tick()
            if self._gcs_heard:
                return
        raise AssertionError("the ground station never heard the vehicle")

    def finish(self) -> Run:
        self.plant.close()
        self.proc.send_signal(signal.SIGINT)
        try:
            _, err = self.proc.communicate(timeout=WAIT_S)
        finally:
            self.close()
        records, heard = [], []
        for rec in read_tlog(self.gcs_tlog):
            if rec.message.get_srcSystem() == 1:
                records.append((rec.timestamp_s, rec.message))
            elif rec.message.get_type() == "HEARTBEAT":
                heard.append(rec.timestamp_s)
        status = json.loads(self.status_path.read_text())
        return Run(
            records, heard, self.plane_cmds, self.trim_cmds, status, self.proc.returncode, err
        )

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.bus.shutdown()
        self.gcs.close()
        self.hub.close()


@pytest.fixture
def make_rig(tmp_path: Path) -> Iterator[Any]:
    made: list[ProcessRig] = []

    def make(params: dict[str, float], **config: Any) -> ProcessRig:
        made.append(ProcessRig(tmp_path, params, config))
        return made[-1]

    yield make
    for rig in made:
        rig.close()


def _series(run: Run, kind: str, attr: str) -> dict[float, Any]:
    return {t: getattr(m, attr) for t, m in run.of(kind)}


def _armed(run: Run) -> dict[float, bool]:
    return {t: bool(m.base_mode & ARMED) for t, m in run.of("HEARTBEAT")}


def _healthy(run: Run, bits: int) -> dict[float, bool]:
    return {t: (m.onboard_control_sensors_health & bits) == bits for t, m in run.of("SYS_STATUS")}


def _split(series: dict[float, Any], t_switch: float) -> tuple[set[Any], set[Any]]:
    """The values a per-tick series takes before ``t_switch`` and from it on."""
    before = {v for t, v in series.items() if t < t_switch - 1e-9}
    after = {v for t, v in series.items() if t >= t_switch - 1e-9}
    return before, after


def _clean_exit(run: Run) -> None:
    assert run.returncode == 0, run.stderr
    assert run.status["tick_errors"] == 0


# -- depth sensor -----------------------------------------------------------------------------
@pytest.mark.parametrize("fault", ["silent", "nan", "negative"])
def test_depth_sensor_loss_leaves_the_depth_mode_after_fs_depth_tmo(make_rig, fault: str) -> None:
    tmo = 0.31  # default 0.5
    rig = make_rig({"FS_DEPTH_TMO": tmo})
    rig.tick(40)
    last_good = rig.k - 1
    rig.inputs.depth = fault
    rig.tick(40)
    rig.inputs.depth = "ok"
    back = rig.k
    rig.tick(10)
    run = rig.finish()
    _clean_exit(run)

    t_lost = t_of(last_good + ticks_past(tmo))
    assert run.text_at("Depth sensor lost: mode MANUAL") == (
        pytest.approx(t_lost, abs=1e-6),
        mavlink.MAV_SEVERITY_CRITICAL,
    )
    assert _split(_series(run, "HEARTBEAT", "custom_mode"), t_lost) == (
        {MODE_AUTO},
        {MODE_MANUAL},
    )
    states = _split(_series(run, "HEARTBEAT", "system_status"), t_lost)
    assert states[0] == {mavlink.MAV_STATE_ACTIVE}
    t_back = t_of(back)
    assert run.text_at("Depth sensor recovered") == (
        pytest.approx(t_back),
        mavlink.MAV_SEVERITY_INFO,
    )
    health = _healthy(run, HEALTH_DEPTH)
    assert {h for t, h in health.items() if t < t_lost - 1e-9} == {True}
    assert {h for t, h in health.items() if t_lost - 1e-9 <= t < t_back - 1e-9} == {False}
    # Flying AUTO to 45 ft from 30 ft the planes dive; in MANUAL they are neutral.
    k_lost = last_good + ticks_past(tmo)
    assert any(rig.plane_cmds[k]["SternAngleCmd"] != 0.0 for k in range(20, k_lost))
    for k in range(k_lost, rig.k):
        assert (run.plane_cmds[k]["BowAngleCmd"], run.plane_cmds[k]["SternAngleCmd"]) == (0.0, 0.0)
    if fault != "silent":
        assert run.status["sensor_link"]["rejected"]["pressure"] == 40


# -- attitude sensor --------------------------------------------------------------------------
def test_attitude_loss_is_unhealthy_after_fs_att_tmo_and_refuses_arming(make_rig) -> None:
    tmo = 0.23  # default 0.5
    rig = make_rig({"FS_ATT_TMO": tmo}, auto_arm=False, initial_mode=MODE_MANUAL)
    rig.until_gcs_heard()
    rig.tick(10)
    last_good = rig.k - 1
    rig.inputs.attitude = False
    rig.tick(30)
    rig.gcs.mav.command_long_send(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    rig.tick(5)
    run = rig.finish()
    _clean_exit(run)

    t_unhealthy = t_of(last_good + ticks_past(tmo))
    assert _split(_healthy(run, HEALTH_ATTITUDE), t_unhealthy) == ({True}, {False})
    assert _split(_healthy(run, HEALTH_DEPTH), t_unhealthy) == ({True}, {True})
    (ack,) = [m for _, m in run.of("COMMAND_ACK")]
    assert ack.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert "COMPONENT_ARM_DISARM: Arm: attitude unhealthy" in [text for _, _, text in run.texts()]
    assert set(_armed(run).values()) == {False}


# -- plane servos -----------------------------------------------------------------------------
@pytest.mark.parametrize("fault", ["silent", "corrupt"])
def test_a_silent_or_corrupt_servo_is_isolated_after_fs_servo_tmo(make_rig, fault: str) -> None:
    tmo = 0.13  # default 0.1
    rig = make_rig({"FS_SERVO_TMO": tmo})
    rig.tick(30)
    last_good = rig.k - 1
    rig.inputs.bow = fault
    rig.tick(20)
    rig.inputs.bow = "ok"
    back = rig.k
    rig.tick(5)
    run = rig.finish()
    _clean_exit(run)

    t_lost = t_of(last_good + ticks_past(tmo))
    assert run.text_at("Fault detected, isolated: bow plane not reporting") == (
        pytest.approx(t_lost, abs=1e-6),
        mavlink.MAV_SEVERITY_CRITICAL,
    )
    # A servo that missed the lockstep wait is not waited for until it sends again
    # (autopilot.runtime), so its first frame back may be read a tick late.
    t_clear, severity = run.text_at("Bow plane fault cleared")
    assert severity == mavlink.MAV_SEVERITY_INFO
    assert t_clear in (pytest.approx(t_of(back)), pytest.approx(t_of(back + 1)))
    states = _split(_series(run, "HEARTBEAT", "system_status"), t_lost)
    assert states[0] == {mavlink.MAV_STATE_ACTIVE}
    during = {
        s for t, s in _series(run, "HEARTBEAT", "system_status").items() if t_lost <= t < t_of(back)
    }
    assert during == {mavlink.MAV_STATE_CRITICAL}
    health = _healthy(run, HEALTH_SERVOS)
    assert {h for t, h in health.items() if t_lost - 1e-9 <= t < t_of(back) - 1e-9} == {False}
    # The fault is isolated, not a mode change: AUTO flies on with the stern plane.
    assert set(_series(run, "HEARTBEAT", "custom_mode").values()) == {MODE_AUTO}
    assert set(_armed(run).values()) == {True}
    if fault == "corrupt":
        assert run.status["can"]["rejected"]["crc"] == 20


# -- trim pump --------------------------------------------------------------------------------
def test_pump_silence_falls_back_to_the_commanded_tank_after_fs_pump_tmo(make_rig) -> None:
    tmo = 1.07  # default 0.5
    rig = make_rig({"FS_PUMP_TMO": tmo}, gcs={"named_value_hz": RATE_HZ})
    rig.tick(50)
    last_good = 45  # the last TRIM_STATUS: every 5th tick
    rig.inputs.pump = False
    rig.tick(150)
    run = rig.finish()
    _clean_exit(run)

    commanded = {round(v["TankContentCmd"], 6) for v in run.trim_cmds}
    assert len(commanded) == 1  # a priori trim, calm sea: one command throughout
    (command,) = commanded
    assert command != TANK_REPORTED_SLUG
    tank = {t: m.value for t, m in run.of("NAMED_VALUE_FLOAT") if m.name == "tank_slug"}
    # TRIM_STATUS is not waited for in lockstep: the hub may deliver the last one a tick
    # late, so the tick at t_stale itself may go either way.
    t_stale = t_of(last_good + ticks_past(tmo))
    fresh = [v for t, v in tank.items() if 0.0 < t < t_stale - 1e-9]
    stale = [v for t, v in tank.items() if t > t_stale + 1e-9]
    # Both sides of the timeout are seen, including between the default and FS_PUMP_TMO.
    assert any(t_of(last_good) + 0.5 < t < t_stale - 1e-9 for t in tank) and stale
    assert fresh == pytest.approx([TANK_REPORTED_SLUG] * len(fresh), abs=0.05)
    assert stale == pytest.approx([command] * len(stale), abs=0.05)


# -- ground station ---------------------------------------------------------------------------
GCS_ACTIONS = {
    FS_GCS_WARN_ONLY: (None, MODE_AUTO, True),
    FS_GCS_DISARM: ("GCS failsafe: disarmed", MODE_AUTO, False),
    FS_GCS_DEPTH_HOLD: ("GCS failsafe: mode ALT_HOLD", MODE_ALT_HOLD, True),
    FS_GCS_SURFACE: ("GCS failsafe: mode SURFACE", MODE_SURFACE, True),
}


@pytest.mark.parametrize("action", sorted(GCS_ACTIONS))
def test_gcs_heartbeat_loss_acts_as_fs_gcs_enable_after_fs_gcs_timeout(
    make_rig, action: int
) -> None:
    tmo = 1.13  # default 5 s
    rig = make_rig({"FS_GCS_ENABLE": action, "FS_GCS_TIMEOUT": tmo})
    rig.until_gcs_heard()
    rig.tick(20)
    rig.inputs.gcs = False
    silent = rig.k
    rig.tick(ticks_past(tmo) + 20)
    rig.inputs.gcs = True
    rig.tick(5)
    run = rig.finish()
    _clean_exit(run)

    # When the vehicle read each heartbeat, from its log: one sent right after a tick's
    # PLANE_CMD may still be read in that tick's GCS service, so not from the test's count.
    heard = run.gcs_heartbeats_s
    middle = t_of(silent + ticks_past(tmo) // 2)
    last = max(t for t in heard if t < middle)
    t_lost = last + ticks_past(tmo) * DT
    assert run.text_at("GCS failsafe: heartbeat lost") == (
        pytest.approx(t_lost, abs=1e-6),
        mavlink.MAV_SEVERITY_CRITICAL,
    )
    text, mode, armed = GCS_ACTIONS[action]
    if text is not None:
        assert run.text_at(text) == (pytest.approx(t_lost, abs=1e-6), mavlink.MAV_SEVERITY_CRITICAL)
    assert _split(_series(run, "HEARTBEAT", "custom_mode"), t_lost) == ({MODE_AUTO}, {mode})
    assert _split(_armed(run), t_lost) == ({True}, {armed})
    states = _series(run, "HEARTBEAT", "system_status")
    t_back = min(t for t in heard if t > middle)
    assert {s for t, s in states.items() if t_lost <= t < t_back} == {mavlink.MAV_STATE_CRITICAL}
    # In lockstep a heartbeat is handled between ticks, stamped with the last tick's time,
    # and acts from the next tick on: the recovery is announced a tick after its stamp.
    cleared = (pytest.approx(t_back + DT), mavlink.MAV_SEVERITY_INFO)
    assert run.text_at("GCS failsafe cleared") == cleared
