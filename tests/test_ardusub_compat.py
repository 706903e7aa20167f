"""ArduSub compatibility against a live vehicle: the messages and replies ground stations wait for.

Each test runs the real autopilot runtime (lockstep, virtual CAN, UDP on
127.0.0.1) with the fake plant of tests.test_autopilot_process, and a scripted
pymavlink ground station asks what QGroundControl, MAVProxy or MAVSDK ask.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from autopilot.gcs_link import GcsConfig
from autopilot.pilot_input import PlaneMix
from hil.mavlink import mavlink
from hil.units import deg_to_rad, depth_to_pressure_pa
from tests.test_autopilot_process import DEPTH_FT, DT, Rig
from vehicles import THESIS_SUBMARINE

REQUEST = mavlink.MAV_CMD_REQUEST_MESSAGE


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path)
    r.connect_gcs()
    yield r
    r.close()


def _texts(rig: Rig) -> list[str]:
    return [m.text for m in rig.inbox if m.get_type() == "STATUSTEXT"]


# -- (1) messages and replies -----------------------------------------------------------------
def test_system_time_streams_and_takes_the_ground_station_clock(rig: Rig) -> None:
    first = rig.wait("SYSTEM_TIME", ticks=60)
    # Lockstep: no host clock (the logs stay repeatable), so Unix time 0 as ArduPilot with
    # no clock source; the boot time is the autopilot clock.
    assert first.time_unix_usec == 0
    assert first.time_boot_ms == pytest.approx(rig.runtime.status().time_boot_ms, abs=1000)
    gcs_unix_us = 1_800_000_000_000_000
    rig.gcs.mav.system_time_send(gcs_unix_us, 0)
    later = rig.wait("SYSTEM_TIME", lambda m: m.time_unix_usec != 0, ticks=60)
    # Unix time goes on with the vehicle's clock from when the ground station's arrived.
    elapsed_us = (later.time_boot_ms - first.time_boot_ms) * 1000
    assert gcs_unix_us < later.time_unix_usec <= gcs_unix_us + elapsed_us + 1000


def test_timesync_requests_are_answered_on_the_vehicle_clock(rig: Rig) -> None:
    def answer_to(ts1: int) -> Any:
        rig.gcs.mav.timesync_send(0, ts1)  # a request: tc1 = 0
        return rig.wait("TIMESYNC", lambda m: m.ts1 == ts1)

    rig.tick(10)
    first = answer_to(1_000_000_007)
    assert first.tc1 > 0  # an answer, not another request
    assert first.tc1 / 1e6 == pytest.approx(rig.runtime.status().time_boot_ms, abs=1.0)
    rig.tick(25)
    second = answer_to(2_000_000_011)
    # tc1 is the vehicle clock in ns (lockstep: the simulated time the ticks advanced).
    assert second.tc1 - first.tc1 == pytest.approx(25 * DT * 1e9, rel=1e-6)
    # An answer (tc1 != 0) is not answered in turn: no TIMESYNC ping-pong.
    rig.gcs.mav.timesync_send(5, 3_000_000_013)
    rig.tick(5)
    assert not [m for m in rig.inbox if m.get_type() == "TIMESYNC" and m.ts1 == 3_000_000_013]
    assert not _texts(rig)


def test_home_position_is_the_dive_point_at_the_surface(rig: Rig) -> None:
    for _ in range(3):  # MAVSDK asks again and again: every request is answered
        assert rig.command(REQUEST, float(mavlink.MAVLINK_MSG_ID_HOME_POSITION)) == 0
        home = rig.wait("HOME_POSITION")
        assert (home.latitude, home.longitude, home.altitude) == (0, 0, 0)
        assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
        assert list(home.q) == [1.0, 0.0, 0.0, 0.0]
    assert rig.command(mavlink.MAV_CMD_GET_HOME_POSITION) == mavlink.MAV_RESULT_ACCEPTED
    assert rig.wait("HOME_POSITION").altitude == 0
    assert not _texts(rig)


def test_scaled_pressure_and_scaled_pressure2_carry_the_depth_sensor(rig: Rig) -> None:
    expected_hpa = depth_to_pressure_pa(DEPTH_FT, 1025.0) / 100.0
    for kind in ("SCALED_PRESSURE", "SCALED_PRESSURE2"):
        msg = rig.wait(kind, ticks=60)
        assert msg.press_abs == pytest.approx(expected_hpa, rel=1e-6)
        assert msg.press_diff == 0.0
        msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{kind}")
        assert rig.command(REQUEST, float(msg_id)) == mavlink.MAV_RESULT_ACCEPTED
        assert rig.wait(kind).press_abs == pytest.approx(expected_hpa, rel=1e-6)


def test_no_battery_is_reported_as_ardusub_reports_it(rig: Rig) -> None:
    battery = float(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS)
    # Requests and rates accepted (no denial, no text), and nothing is ever sent.
    assert rig.command(REQUEST, battery) == mavlink.MAV_RESULT_ACCEPTED
    assert rig.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, battery, 200_000.0) == 0
    status = rig.wait("SYS_STATUS", ticks=60)
    rig.tick(60)
    assert not [m for m in rig.inbox if m.get_type() == "BATTERY_STATUS"]
    assert not _texts(rig)
    assert not status.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    assert (status.voltage_battery, status.current_battery, status.battery_remaining) == (
        0,
        -1,
        -1,
    )


def test_set_mode_message_is_acknowledged_with_command_11(rig: Rig) -> None:
    rig.tick(3)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    rig.gcs.mav.set_mode_send(1, custom, mavlink.SUB_MODE_ALT_HOLD)
    ack = rig.wait("COMMAND_ACK", lambda m: m.command == mavlink.MAVLINK_MSG_ID_SET_MODE)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    rig.wait("HEARTBEAT", lambda m: m.custom_mode == mavlink.SUB_MODE_ALT_HOLD, ticks=60)
    rig.gcs.mav.set_mode_send(1, custom, mavlink.SUB_MODE_POSHOLD)
    ack = rig.wait("COMMAND_ACK", lambda m: m.command == mavlink.MAVLINK_MSG_ID_SET_MODE)
    assert ack.result == mavlink.MAV_RESULT_FAILED
    assert rig.runtime.modes.mode == mavlink.SUB_MODE_ALT_HOLD


def test_sys_status_describes_only_what_exists(rig: Rig) -> None:
    status = rig.wait("SYS_STATUS", ticks=60)
    pressure = mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    fence = mavlink.MAV_SYS_STATUS_GEOFENCE
    absent = (
        mavlink.MAV_SYS_STATUS_SENSOR_GPS
        | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
        | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        | fence
    )
    assert status.onboard_control_sensors_present & pressure
    assert not status.onboard_control_sensors_present & absent
    # Exactly what exists (docs/ardusub.md), each one enabled: depth sensor, attitude, servos.
    exists = (
        pressure
        | mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | mavlink.MAV_SYS_STATUS_AHRS
        | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | prearm
    )
    assert status.onboard_control_sensors_present == exists
    assert status.onboard_control_sensors_enabled == exists
    # No fence, so none breached: MAVProxy prints "fence breach" when this bit is clear.
    assert status.onboard_control_sensors_health & fence
    # The fake plant's sensors and servos are healthy: the arming checks pass, so MAVSDK
    # (PREARM_CHECK health) calls the vehicle armable.
    assert status.onboard_control_sensors_present & prearm
    assert status.onboard_control_sensors_health & prearm
    # A jammed plane fails the arming checks: not armable.
    rig.plant.jammed[next(iter(rig.plant.jammed))] = 1
    rig.wait("SYS_STATUS", lambda m: not m.onboard_control_sensors_health & prearm, ticks=120)


def test_denials_are_acks_with_one_statustext_per_message_id(rig: Rig) -> None:
    for _ in range(4):
        assert rig.command(REQUEST, 9999.0) == mavlink.MAV_RESULT_DENIED
        assert rig.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999.0, 1e5) == 2
    rig.tick(3)
    texts = _texts(rig)
    assert len(texts) == 2, texts
    assert all("9999" in t and "9999.0" not in t for t in texts)


# -- (2) parameters on the wire ---------------------------------------------------------------
def _param_set(rig: Rig, name: str, value: float, param_type: int):
    rig.gcs.mav.param_set_send(1, 1, name.encode(), value, param_type)
    return rig.wait("PARAM_VALUE", lambda m: m.param_id == name)


def test_param_set_type_must_match_the_parameter(rig: Rig) -> None:
    before = rig.runtime.params.get("GUID_SPD_MAX")
    for wrong in (mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_INT32, 250):
        echo = _param_set(rig, "GUID_SPD_MAX", 0.2, wrong)
        assert echo.param_value == pytest.approx(before)  # answered with the value in force
        assert echo.param_type == mavlink.MAV_PARAM_TYPE_REAL32
        text = rig.wait("STATUSTEXT", lambda m: "Param write denied (GUID_SPD_MAX)" in m.text)
        assert "): type " in text.text  # the rest (what it needs) in the next chunk
    assert rig.runtime.params.get("GUID_SPD_MAX") == before
    assert _param_set(rig, "GUID_SPD_MAX", 0.2, mavlink.MAV_PARAM_TYPE_REAL32).param_value == (
        pytest.approx(0.2)
    )
    # An integer parameter takes the integer type it is sent as, or REAL32; not a value
    # its type cannot hold.
    assert _param_set(rig, "RES_ON_N", 7, mavlink.MAV_PARAM_TYPE_INT32).param_value == 7
    assert _param_set(rig, "RES_ON_N", 9, mavlink.MAV_PARAM_TYPE_UINT8).param_value == 9
    assert _param_set(rig, "RES_ON_N", 8, mavlink.MAV_PARAM_TYPE_REAL32).param_value == 8
    assert _param_set(rig, "RES_ON_N", 300, mavlink.MAV_PARAM_TYPE_UINT8).param_value == 8
    assert _param_set(rig, "RES_ON_N", 5, mavlink.MAV_PARAM_TYPE_REAL64).param_value == 8


def test_mavlink1_frames_are_refused_and_counted(rig: Rig) -> None:
    rig.tick(3)
    arm = rig.gcs.mav.command_long_encode(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    rig.gcs.mav.send(arm, force_mavlink1=True)
    rig.tick(5)
    assert not [m for m in rig.inbox if m.get_type() == "COMMAND_ACK"]
    assert not rig.runtime.modes.armed
    assert rig.runtime.gcs.stats().mavlink1_refused == 1
    assert rig.runtime.status_report()["gcs_link"]["mavlink1_refused"] == 1


def test_mavlink1_frames_are_obeyed_when_configured(tmp_path: Path) -> None:
    rig = Rig(tmp_path, gcs=GcsConfig(accept_mavlink1=True))
    try:
        rig.connect_gcs()
        rig.tick(3)
        arm = rig.gcs.mav.command_long_encode(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        rig.gcs.mav.send(arm, force_mavlink1=True)
        ack = rig.wait("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED and rig.runtime.modes.armed
        assert rig.runtime.gcs.stats().mavlink1_refused == 0
    finally:
        rig.close()


# -- (3) the depth envelope -------------------------------------------------------------------
def _armed_alt_hold(rig: Rig) -> None:
    rig.tick(3)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert rig.command(mavlink.MAV_CMD_DO_SET_MODE, custom, mavlink.SUB_MODE_ALT_HOLD) == 0
    rig.tick(2)


def _send_alt(rig: Rig, alt_m: float) -> None:
    frame = mavlink.MAV_FRAME_GLOBAL_INT
    rig.gcs.mav.set_position_target_global_int_send(
        0, 1, 1, frame, 0b110111111000, 0, 0, alt_m, *[0] * 8
    )


def _text(rig: Rig, part: str, ticks: int = 5):
    return rig.wait("STATUSTEXT", lambda m: part in m.text, ticks=ticks)


def test_non_physical_depth_targets_are_always_refused(rig: Rig) -> None:
    _armed_alt_hold(rig)
    target = rig.runtime.core.guidance.target_ft
    for alt_m in (-3e38, 3e38, -20_000.0, float("nan"), float("inf"), float("-inf")):
        _send_alt(rig, alt_m)
        text = _text(rig, "Depth target refused")
        assert text.severity == mavlink.MAV_SEVERITY_WARNING
    assert rig.runtime.core.guidance.target_ft == target


def test_targets_beyond_the_envelope_are_clipped_or_refused_by_parameter(rig: Rig) -> None:
    _armed_alt_hold(rig)
    # GUID_ENVELOPE 0 (clip, the default): moved onto the envelope, with a warning.
    _send_alt(rig, -200.0)  # 656 ft, beyond GUID_DEPTH_MAX 300 ft
    text = _text(rig, "clipped")
    assert text.severity == mavlink.MAV_SEVERITY_WARNING
    assert rig.runtime.core.guidance.target_ft == 300.0
    # GUID_ENVELOPE 1 (refuse): the target stays, a WARNING says why.
    assert rig.param_set("GUID_ENVELOPE", 1).param_value == 1
    rig.tick(2)
    _send_alt(rig, -10.0)
    rig.tick(2)
    assert rig.runtime.core.guidance.target_ft == pytest.approx(10.0 / 0.3048)
    _send_alt(rig, -200.0)
    text = _text(rig, "Depth target refused")
    assert text.severity == mavlink.MAV_SEVERITY_WARNING and "envelope" in text.text
    assert rig.runtime.core.guidance.target_ft == pytest.approx(10.0 / 0.3048)


def test_depth_max_set_above_the_boat_warns_and_ascends(rig: Rig) -> None:
    _armed_alt_hold(rig)
    assert rig.runtime.core.guidance.target_ft == pytest.approx(DEPTH_FT, abs=0.1)
    assert rig.param_set("GUID_DEPTH_MAX", 20.0).param_value == 20.0
    text = _text(rig, "GUID_DEPTH_MAX")
    assert text.severity == mavlink.MAV_SEVERITY_WARNING and "20 ft above boat" in text.text
    assert "ascending" in text.text
    assert rig.runtime.core.guidance.target_ft == 20.0
    rig.tick(50)
    # The reference climbs toward the new maximum (at the guidance's acceleration limit).
    ref = rig.runtime.core.guidance.reference()
    assert ref.x_d[0] < 0.0 and ref.x_d[3] < DEPTH_FT


def test_a_new_envelope_that_moves_the_target_says_so(rig: Rig) -> None:
    """The boat at 30 ft, GUID_DEPTH_MIN set to 40: the target moves onto the envelope
    and a WARNING says from where to where (one: the boat is not below the maximum)."""
    _armed_alt_hold(rig)
    target = rig.runtime.core.guidance.target_ft
    assert rig.param_set("GUID_DEPTH_MIN", 40.0).param_value == 40.0
    text = _text(rig, "Depth target")
    assert text.severity == mavlink.MAV_SEVERITY_WARNING
    assert text.text == f"Depth target {target:.1f} -> 40.0 ft: envelope"
    assert rig.runtime.core.guidance.target_ft == 40.0
    assert rig.param_set("GUID_DEPTH_MAX", 500.0).param_value == 500.0  # the target stays
    rig.tick(5)
    texts = [m.text for m in rig.inbox if m.get_type() == "STATUSTEXT"]
    assert not [t for t in texts if "Depth target" in t], texts


def test_max_depth_failsafe_surfaces_by_default(rig: Rig) -> None:
    _armed_alt_hold(rig)
    assert rig.runtime.params.get("FS_DEPTH_ENABLE") == 3  # surface
    rig.param_set("FS_DEPTH_MAX", 25.0)  # the boat is at 30 ft
    text = _text(rig, "Max depth failsafe", ticks=5)
    assert text.severity == mavlink.MAV_SEVERITY_CRITICAL
    rig.wait("HEARTBEAT", lambda m: m.custom_mode == mavlink.SUB_MODE_SURFACE, ticks=60)
    hb = rig.wait("HEARTBEAT", ticks=60)
    assert hb.system_status == mavlink.MAV_STATE_CRITICAL
    assert "max_depth" in rig.runtime.status_report()["failsafes"]
    assert rig.runtime.core.guidance.target_ft == 0.0
    # Back above the maximum (less 1 ft): cleared.
    rig.plant.depth_ft = 23.0
    _text(rig, "Max depth failsafe cleared", ticks=100)


def test_max_depth_failsafe_warn_only_and_disarm(rig: Rig) -> None:
    _armed_alt_hold(rig)
    rig.param_set("FS_DEPTH_ENABLE", 1)
    rig.param_set("FS_DEPTH_MAX", 25.0)
    _text(rig, "Max depth failsafe", ticks=5)
    rig.tick(5)
    assert rig.runtime.modes.mode == mavlink.SUB_MODE_ALT_HOLD and rig.runtime.modes.armed
    rig.param_set("FS_DEPTH_MAX", 100.0)
    _text(rig, "cleared", ticks=5)
    rig.param_set("FS_DEPTH_ENABLE", 2)
    rig.param_set("FS_DEPTH_MAX", 25.0)
    _text(rig, "Max depth failsafe: disarmed", ticks=5)
    assert not rig.runtime.modes.armed


# -- (4) pilot input ----------------------------------------------------------------------------
def _arm_in(rig: Rig, mode: int) -> None:
    rig.tick(3)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert rig.command(mavlink.MAV_CMD_DO_SET_MODE, custom, mode) == mavlink.MAV_RESULT_ACCEPTED
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED


def _stick(rig: Rig, x: int = 0, z: int = 500, sysid: int | None = None, ticks: int = 2) -> dict:
    """MANUAL_CONTROL as QGroundControl sends it each tick; the last PLANE_CMD."""
    for _ in range(ticks):
        rig.gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if sysid is None:
            rig.gcs.mav.manual_control_send(1, x, 0, z, 0, 0)
        else:
            other = mavlink.MAVLink(rig.gcs, srcSystem=sysid, srcComponent=190)
            other.manual_control_send(1, x, 0, z, 0, 0)
        rig.tick()
    return rig.plane_cmd()


def _accels(cmd: dict) -> tuple[float, float]:
    """(w', Q') the PLANE_CMD's angles command, (2.4)."""
    u = np.array([deg_to_rad(cmd["BowAngleCmd"]), deg_to_rad(cmd["SternAngleCmd"])])
    w_dot, q_dot = THESIS_SUBMARINE.B[:2, :2] @ u
    return float(w_dot), float(q_dot)


def test_manual_control_moves_the_planes_in_manual(rig: Rig) -> None:
    _arm_in(rig, mavlink.SUB_MODE_MANUAL)
    cmd = _stick(rig)
    assert (cmd["BowAngleCmd"], cmd["SternAngleCmd"]) == (0.0, 0.0)
    # z full up: ascend (w' < 0), no pitch acceleration; a full-stick plane at its limit.
    cmd = _stick(rig, z=1000)
    w_dot, q_dot = _accels(cmd)
    # (PLANE_CMD carries the angles at the DBC's resolution.)
    assert w_dot < 0 and abs(q_dot) < 1e-3 * PlaneMix(THESIS_SUBMARINE).pitch_accel_full
    assert max(abs(cmd["BowAngleCmd"]), abs(cmd["SternAngleCmd"])) == pytest.approx(30.0, abs=0.1)
    w_down, _ = _accels(_stick(rig, z=0))
    assert w_down == pytest.approx(-w_dot, rel=1e-3)
    # x forward: nose down (Q' < 0), no heave acceleration.
    w_dot, q_dot = _accels(_stick(rig, x=1000))
    assert q_dot < 0 and abs(w_dot) < 1e-3 * PlaneMix(THESIS_SUBMARINE).heave_accel_full
    servo = rig.wait("SERVO_OUTPUT_RAW", lambda m: m.servo1_raw != 1500, ticks=30)
    assert servo.servo1_raw != 1500
    # Inside the deadband (JS_DEADZONE 0.05 of full stick): neutral.
    cmd = _stick(rig, x=40, z=520)
    assert (cmd["BowAngleCmd"], cmd["SternAngleCmd"]) == (0.0, 0.0)
    # Another ground station's joystick is not obeyed (SYSID_MYGCS 255).
    cmd = _stick(rig, z=1000, sysid=77)
    assert (cmd["BowAngleCmd"], cmd["SternAngleCmd"]) == (0.0, 0.0)


def test_manual_control_expo_and_deadband_are_parameters(rig: Rig) -> None:
    _arm_in(rig, mavlink.SUB_MODE_MANUAL)
    linear, _ = _accels(_stick(rig, z=750))
    rig.param_set("JS_EXPO", 1.0)
    cubic, _ = _accels(_stick(rig, z=750))
    assert cubic == pytest.approx(linear * ((0.5 - 0.05) / 0.95) ** 2, rel=1e-3)
    rig.param_set("JS_DEADZONE", 0.5)
    assert _accels(_stick(rig, z=750)) == (0.0, 0.0)


def test_stabilize_holds_pitch_and_the_pilot_commands_heave(rig: Rig) -> None:
    _arm_in(rig, mavlink.SUB_MODE_STABILIZE)
    rig.wait("HEARTBEAT", lambda m: m.custom_mode == mavlink.SUB_MODE_STABILIZE, ticks=60)
    # Level: nothing to correct, the pilot's heave alone.
    w_dot, q_dot = _accels(_stick(rig, z=1000, ticks=5))
    assert w_dot < 0 and abs(q_dot) < 1e-5
    # Nose up 2 deg: the autopilot pitches it down with no pilot input.
    rig.plant.pitch_rad = 0.035
    w_dot, q_dot = _accels(_stick(rig, ticks=20))
    assert q_dot < 0 and abs(w_dot) < 1e-6
    rig.plant.pitch_rad = -0.035
    _, q_dot = _accels(_stick(rig, ticks=40))
    assert q_dot > 0


def test_alt_hold_pilot_moves_the_depth_target_at_the_guidance_limits(rig: Rig) -> None:
    _arm_in(rig, mavlink.SUB_MODE_ALT_HOLD)
    guidance = rig.runtime.core.guidance
    start = guidance.target_ft
    assert start == pytest.approx(DEPTH_FT, abs=0.1)
    _stick(rig, ticks=20)  # centred: holds
    assert guidance.target_ft == start
    v_max, a_max = guidance.config.max_speed_ft_s, guidance.config.max_accel_ft_s2
    rates, refs = [], []
    for _ in range(150):  # 3 s of full stick up
        _stick(rig, z=1000, ticks=1)
        ref = guidance.reference()
        rates.append(float(ref.x_d[0]))
        refs.append(float(ref.x_d[3]))
        assert abs(ref.xdot_d[0]) <= a_max + 1e-12
    assert all(-v_max - 1e-12 <= r <= 1e-12 for r in rates)
    assert guidance.target_ft < refs[-1] < start  # climbing, the target ahead of it
    # Centred (the link hands a MANUAL_CONTROL to the tick after it arrives): the target
    # becomes where the reference stops from its rate, and is held.
    _stick(rig, ticks=2)
    released = guidance.target_ft
    assert refs[-1] - 0.2 < released < refs[-1]
    _stick(rig, ticks=400)
    assert guidance.target_ft == released
    ref = guidance.reference()
    assert float(ref.x_d[3]) == pytest.approx(released, abs=0.03)
    assert abs(float(ref.x_d[0])) < abs(rates[-1]) / 3  # coming to rest on it


def test_pilot_input_failsafe(rig: Rig) -> None:
    _arm_in(rig, mavlink.SUB_MODE_MANUAL)
    rig.param_set("FS_PILOT_TIMEOUT", 0.5)
    rig.tick(60)  # no pilot input yet: never trips (runs without a joystick are unchanged)
    assert "pilot_input" not in rig.runtime.modes.failsafes
    cmd = _stick(rig, z=1000)
    assert cmd["BowAngleCmd"] != 0.0
    text = _text(rig, "Lost manual control", ticks=40)  # 0.5 s = 25 ticks of silence
    assert text.severity == mavlink.MAV_SEVERITY_CRITICAL
    assert (rig.plane_cmd()["BowAngleCmd"], rig.plane_cmd()["SternAngleCmd"]) == (0.0, 0.0)
    assert rig.runtime.modes.armed  # FS_PILOT_INPUT 1: warn only (ArduSub's default)
    assert _stick(rig, z=1000)["BowAngleCmd"] != 0.0  # input back: cleared
    rig.param_set("FS_PILOT_INPUT", 2)
    _text(rig, "Pilot input failsafe: disarmed", ticks=40)
    assert not rig.runtime.modes.armed


def test_the_parameter_reference_is_the_live_vehicles_registry(rig: Rig) -> None:
    from autopilot.param_docs import parameter_docs

    docs = parameter_docs()
    live = list(rig.runtime.params)
    assert [s.name for s in live] == [d.spec.name for d in docs]
    assert live == [d.spec for d in docs]  # same default, range, unit, description, values
