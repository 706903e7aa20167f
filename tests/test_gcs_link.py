"""GcsLink over real UDP on 127.0.0.1: a pymavlink ground station talks to the vehicle.

The vehicle side is a ``MavEndpoint`` (udpin, ephemeral port) serviced by the
test itself, interleaved with the ground station's reads; every wait is
bounded. The ground station is a plain ``mavutil`` udpout connection, as
MAVProxy opens one.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pytest

from autopilot.gcs_link import (
    ARM_FORCE_MAGIC,
    FS_GCS_DISARM,
    MODE_ALT_HOLD,
    MODE_MANUAL,
    MODE_STABILIZE,
    SUPPORTED_MODES,
    CommandResult,
    GcsConfig,
    GcsLink,
    SensorState,
    VehicleSensors,
    VehicleStatus,
    global_position_msg,
    plane_to_pwm,
    scaled_pressure2_msg,
    servo_output_msg,
    statustext_msgs,
    sys_status_msg,
    vfr_hud_msg,
)
from autopilot.params import ParameterRegistry, ParamSpec
from hil.mavlink import MavEndpoint, mavlink, mavutil

VEHICLE_SYS, VEHICLE_COMP = 1, 1
GCS_SYS, GCS_COMP = 255, 190
N_TEST_PARAMS = 40
FT_PER_M = 1.0 / 0.3048


@dataclass
class FakeVehicle:
    """The autopilot core as the link sees it; refuses what a careful core refuses."""

    params: ParameterRegistry
    depth_ft: float = 10.0 * FT_PER_M
    armed: bool = False
    mode: int = MODE_MANUAL
    depth_healthy: bool = True
    targets: list[float] = field(default_factory=list)
    events: list[tuple[int, str]] = field(default_factory=list)
    named: dict[str, float] = field(default_factory=lambda: {"s_0": 0.5, "d_hat_0": -0.01})
    fail_targets: bool = False
    sticks: list[tuple[int, int, int, int]] = field(default_factory=list)
    t0: float = field(default_factory=time.monotonic)

    def status(self) -> VehicleStatus:
        return VehicleStatus(
            time_boot_ms=int((time.monotonic() - self.t0) * 1000),
            armed=self.armed,
            custom_mode=self.mode,
            system_state=mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY,
            depth_ft=self.depth_ft,
            depth_rate_ft_s=0.5,
            target_depth_ft=self.targets[-1] if self.targets else None,
            pitch_rad=0.01,
            pitch_rate_rad_s=-0.002,
            pressure_pa=200000.0,
            water_temperature_c=12.5,
            sensors=VehicleSensors(depth=SensorState(healthy=self.depth_healthy)),
            named_values=dict(self.named),
        )

    def arm(self, arm: bool, force: bool) -> CommandResult:
        if arm and not self.depth_healthy and not force:
            return CommandResult.refused("depth sensor unhealthy")
        self.armed = arm
        return CommandResult.ok()

    def set_mode(self, custom_mode: int) -> CommandResult:
        if custom_mode not in SUPPORTED_MODES:
            return CommandResult.refused(f"mode {custom_mode} not supported")
        self.mode = custom_mode
        return CommandResult.ok()

    def set_depth_target(self, depth_ft: float) -> CommandResult:
        if self.fail_targets:
            raise RuntimeError("guidance crashed")
        if not 0.0 <= depth_ft <= 300.0:
            return CommandResult.refused("outside 0..300 ft")
        self.targets.append(depth_ft)
        return CommandResult.ok()

    def pop_events(self) -> list[tuple[int, str]]:
        events, self.events = self.events, []
        return events

    def manual_control(self, x: int, z: int, s: int, enabled_extensions: int) -> None:
        self.sticks.append((x, z, s, enabled_extensions))


def _registry() -> ParameterRegistry:
    reg = ParameterRegistry()
    reg.register(ParamSpec("SMC_ETA", 0.05, 0.0, 0.3, unit="ft/s^2"))
    reg.register(ParamSpec("LOOP_DIV", 2, 1, 10, kind="int"))
    for i in range(N_TEST_PARAMS):
        reg.register(ParamSpec(f"TEST_P{i:02d}", float(i), -100.0, 100.0))
    return reg


class Harness:
    """The vehicle's link and a ground station, pumped in turn."""

    def __init__(self, config: GcsConfig | None = None) -> None:
        self.vehicle = FakeVehicle(_registry())
        self.endpoint = MavEndpoint("udpin", "127.0.0.1", 0, VEHICLE_SYS, VEHICLE_COMP)
        self.failsafe_calls: list[tuple[bool, int]] = []
        self.link = GcsLink(
            self.endpoint,
            self.vehicle,
            config,
            on_gcs_failsafe=lambda lost, action: self.failsafe_calls.append((lost, action)),
        )
        self.gcs = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{self.endpoint.port}",
            source_system=GCS_SYS,
            source_component=GCS_COMP,
        )

    def close(self) -> None:
        self.gcs.close()
        self.endpoint.close()

    def heartbeat(self, system: int = GCS_SYS) -> None:
        hb = self.gcs.mav.heartbeat_encode(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )
        if system == GCS_SYS:
            self.gcs.mav.send(hb)
        else:
            other = mavlink.MAVLink(self.gcs, srcSystem=system, srcComponent=GCS_COMP)
            other.send(hb)

    def pump(
        self,
        duration_s: float,
        until: Callable[[object], bool] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> list:
        """Service the link and collect what the GCS gets, for ``duration_s`` or until a match."""
        got = []
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            self.link.service(clock())
            msg = self.gcs.recv_match(blocking=True, timeout=0.002)
            while msg is not None:
                got.append(msg)
                if until is not None and until(msg):
                    return got
                msg = self.gcs.recv_match(blocking=False)
        if until is not None:
            raise AssertionError(f"no matching message in {duration_s} s; got {_types(got)}")
        return got

    def pump_until(
        self, cond: Callable[[], bool], timeout_s: float, clock: Callable[[], float]
    ) -> None:
        """Service the link (draining the GCS) until ``cond()`` holds."""
        deadline = time.monotonic() + timeout_s
        while not cond():
            assert time.monotonic() < deadline, f"condition not met in {timeout_s} s"
            self.link.service(clock())
            while self.gcs.recv_match(blocking=True, timeout=0.002) is not None:
                pass

    def wait(self, type_: str, cond: Callable = lambda m: True, timeout_s: float = 2.0):
        return self.pump(timeout_s, lambda m: m.get_type() == type_ and cond(m))[-1]

    def command(self, command: int, *params: float, target: tuple[int, int] = (1, 1)):
        p = [*params, *[0.0] * (7 - len(params))]
        self.gcs.mav.command_long_send(*target, command, 0, *p)

    def ack(self, command: int) -> int:
        return self.wait("COMMAND_ACK", lambda m: m.command == command).result


def _types(msgs: list) -> list[str]:
    return sorted({m.get_type() for m in msgs})


@pytest.fixture
def h() -> Iterator[Harness]:
    harness = Harness()
    harness.heartbeat()  # the vehicle's udpin can answer only once it has heard the GCS
    harness.wait("HEARTBEAT")
    yield harness
    harness.close()


def test_heartbeat_is_a_submarine_in_its_mode(h: Harness) -> None:
    hb = h.wait("HEARTBEAT")
    assert hb.type == mavlink.MAV_TYPE_SUBMARINE
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == MODE_MANUAL == 19
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert hb.get_srcSystem() == VEHICLE_SYS
    # pymavlink names the mode the way MAVProxy shows it.
    assert mavutil.mode_string_v10(hb) == "MANUAL"


def test_parameter_download_is_complete_and_consistent(h: Harness) -> None:
    n = h.vehicle.params.count
    assert n == N_TEST_PARAMS + 2 + 3  # the link's FS_GCS_ENABLE, FS_GCS_TIMEOUT, SYSID_MYGCS
    h.gcs.mav.param_request_list_send(VEHICLE_SYS, VEHICLE_COMP)
    seen: dict[int, object] = {}

    def complete(m) -> bool:
        if m.get_type() == "PARAM_VALUE":
            assert m.param_count == n
            assert m.param_index not in seen, f"index {m.param_index} sent twice"
            seen[m.param_index] = m
        return len(seen) == n

    h.pump(5.0, complete)
    assert sorted(seen) == list(range(n))
    for i, m in seen.items():
        spec = h.vehicle.params.by_index(i)
        assert m.param_id == spec.name
        assert m.param_value == pytest.approx(h.vehicle.params.get(spec.name), rel=1e-7)
        expected = mavlink.MAV_PARAM_TYPE_INT32 if spec.kind != "float" else 9
        assert m.param_type == expected
    assert seen[h.vehicle.params.index_of("FS_GCS_ENABLE")].param_value == FS_GCS_DISARM
    assert seen[h.vehicle.params.index_of("FS_GCS_TIMEOUT")].param_value == 5.0


def test_parameter_list_is_paced(h: Harness) -> None:
    burst = GcsConfig().param_burst
    h.gcs.mav.param_request_list_send(VEHICLE_SYS, VEHICLE_COMP)
    received = h.link.stats().packets_received
    # Service (without reading) until the request is handled; that call sends the first burst.
    deadline = time.monotonic() + 2.0
    while h.link.stats().packets_received == received and time.monotonic() < deadline:
        h.link.service(time.monotonic())
        time.sleep(0.001)
    for _ in range(2):
        got = []
        t_end = time.monotonic() + 0.2
        while time.monotonic() < t_end:
            m = h.gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.01)
            if m is not None:
                got.append(m.param_index)
        assert len(got) == burst
        h.link.service(time.monotonic())  # the next burst
    assert h.vehicle.params.count > 2 * burst


def test_param_read_by_name_and_by_index(h: Harness) -> None:
    h.gcs.mav.param_request_read_send(VEHICLE_SYS, VEHICLE_COMP, b"LOOP_DIV", -1)
    m = h.wait("PARAM_VALUE", lambda m: m.param_id == "LOOP_DIV")
    assert m.param_value == 2.0 and m.param_index == 1
    h.gcs.mav.param_request_read_send(VEHICLE_SYS, VEHICLE_COMP, b"", 7)
    m = h.wait("PARAM_VALUE", lambda m: m.param_index == 7)
    assert m.param_id == "TEST_P05" and m.param_value == 5.0


def test_param_set_is_echoed(h: Harness) -> None:
    h.gcs.mav.param_set_send(
        VEHICLE_SYS, VEHICLE_COMP, b"SMC_ETA", 0.2, mavlink.MAV_PARAM_TYPE_REAL32
    )
    m = h.wait("PARAM_VALUE", lambda m: m.param_id == "SMC_ETA")
    assert m.param_value == pytest.approx(0.2, rel=1e-6)
    assert m.param_index == 0 and m.param_count == h.vehicle.params.count
    assert h.vehicle.params.get("SMC_ETA") == pytest.approx(0.2, rel=1e-6)


def test_param_set_to_the_maximum_survives_float32(h: Harness) -> None:
    # float32(0.3) = 0.30000001192..., above the maximum 0.3 in double precision.
    h.gcs.mav.param_set_send(VEHICLE_SYS, VEHICLE_COMP, b"SMC_ETA", 0.3, 9)
    h.wait("PARAM_VALUE", lambda m: m.param_id == "SMC_ETA")
    assert h.vehicle.params.get("SMC_ETA") == 0.3


def test_param_set_out_of_range_echoes_the_old_value(h: Harness) -> None:
    h.gcs.mav.param_set_send(VEHICLE_SYS, VEHICLE_COMP, b"LOOP_DIV", 50.0, 6)
    got = h.pump(2.0, lambda m: m.get_type() == "STATUSTEXT" and "LOOP_DIV" in m.text)
    echo = [m for m in got if m.get_type() == "PARAM_VALUE" and m.param_id == "LOOP_DIV"]
    assert len(echo) == 1 and echo[0].param_value == 2.0
    assert "out of range" in got[-1].text
    assert h.vehicle.params.get("LOOP_DIV") == 2


def test_arm_accepted_shows_in_heartbeat(h: Harness) -> None:
    h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert h.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED
    hb = h.wait("HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    assert h.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED
    assert not h.vehicle.armed


def test_arm_refused_is_denied_with_a_reason(h: Harness) -> None:
    h.vehicle.depth_healthy = False
    h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    got = h.pump(2.0, lambda m: m.get_type() == "STATUSTEXT" and "unhealthy" in m.text)
    acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [mavlink.MAV_RESULT_DENIED]
    assert acks[0].target_system == GCS_SYS and acks[0].target_component == GCS_COMP
    assert not h.vehicle.armed
    # The force magic overrides the vehicle's checks.
    h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, ARM_FORCE_MAGIC)
    assert h.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED
    assert h.vehicle.armed


def test_do_set_mode_alt_hold(h: Harness) -> None:
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    h.command(mavlink.MAV_CMD_DO_SET_MODE, custom, MODE_ALT_HOLD)
    assert h.ack(mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
    hb = h.wait("HEARTBEAT", lambda m: m.custom_mode == MODE_ALT_HOLD, timeout_s=3.0)
    assert mavutil.mode_string_v10(hb) == "ALT_HOLD"
    # As ArduPilot answers: without the custom-mode flag UNSUPPORTED, a mode the vehicle
    # refuses FAILED; the mode is unchanged.
    h.command(mavlink.MAV_CMD_DO_SET_MODE, 0.0, MODE_STABILIZE)
    assert h.ack(mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_UNSUPPORTED
    h.command(mavlink.MAV_CMD_DO_SET_MODE, custom, mavlink.SUB_MODE_POSHOLD)
    assert h.ack(mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_FAILED
    assert h.vehicle.mode == MODE_ALT_HOLD


def test_command_int_sets_mode(h: Harness) -> None:
    h.gcs.mav.command_int_send(
        VEHICLE_SYS, VEHICLE_COMP, 0, mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 1.0, 9.0, 0, 0, 0, 0, 0
    )
    assert h.ack(mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
    assert h.vehicle.mode == mavlink.SUB_MODE_SURFACE


def test_set_mode_message_is_acknowledged_as_command_11(h: Harness) -> None:
    set_mode = mavlink.MAVLINK_MSG_ID_SET_MODE
    assert set_mode == 11
    h.gcs.mav.set_mode_send(VEHICLE_SYS, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_ALT_HOLD)
    assert h.ack(set_mode) == mavlink.MAV_RESULT_ACCEPTED
    h.wait("HEARTBEAT", lambda m: m.custom_mode == MODE_ALT_HOLD, timeout_s=3.0)
    h.gcs.mav.set_mode_send(VEHICLE_SYS, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 16)
    assert h.ack(set_mode) == mavlink.MAV_RESULT_FAILED
    text = h.wait("STATUSTEXT", lambda m: "SET_MODE" in m.text).text
    assert "mode 16 not supported" in text and h.vehicle.mode == MODE_ALT_HOLD
    h.gcs.mav.set_mode_send(VEHICLE_SYS, 0, MODE_MANUAL)
    assert h.ack(set_mode) == mavlink.MAV_RESULT_UNSUPPORTED
    assert h.vehicle.mode == MODE_ALT_HOLD


def test_unsupported_and_foreign_commands(h: Harness) -> None:
    h.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
    assert h.ack(mavlink.MAV_CMD_NAV_TAKEOFF) == mavlink.MAV_RESULT_UNSUPPORTED
    # Addressed to another vehicle: no ACK at all.
    h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=(7, 1))
    got = h.pump(0.3)
    assert not [m for m in got if m.get_type() == "COMMAND_ACK"]
    assert not h.vehicle.armed
    stats = h.link.stats()
    assert stats.not_for_us == 1
    assert stats.commands == {mavlink.MAV_RESULT_UNSUPPORTED: 1}


def test_autopilot_version_on_request(h: Harness) -> None:
    for command, params in (
        (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1.0,)),
        (mavlink.MAV_CMD_REQUEST_MESSAGE, (float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),)),
    ):
        h.command(command, *params)
        got = h.pump(2.0, lambda m: m.get_type() == "AUTOPILOT_VERSION")
        acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == command]
        assert [a.result for a in acks] == [mavlink.MAV_RESULT_ACCEPTED]
        version = got[-1]
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert version.flight_sw_version >> 8 == 0x000100  # 0.1.0
    h.command(mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_HEARTBEAT))
    assert h.ack(mavlink.MAV_CMD_REQUEST_MESSAGE) == mavlink.MAV_RESULT_ACCEPTED
    h.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999.0)
    assert h.ack(mavlink.MAV_CMD_REQUEST_MESSAGE) == mavlink.MAV_RESULT_DENIED


def _rate(h: Harness, type_: str, window_s: float) -> float:
    h.pump(0.15)  # let the new interval take hold
    got = h.pump(window_s)
    return sum(1 for m in got if m.get_type() == type_) / window_s


def test_set_message_interval_changes_the_observed_rate(h: Harness) -> None:
    attitude = mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert 7.0 <= _rate(h, "ATTITUDE", 0.8) <= 13.0  # default 10 Hz
    h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 40_000.0)  # 25 Hz
    assert h.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) == mavlink.MAV_RESULT_ACCEPTED
    assert 19.0 <= _rate(h, "ATTITUDE", 0.8) <= 31.0
    h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 500_000.0)  # 2 Hz
    h.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert 1.0 <= _rate(h, "ATTITUDE", 1.0) <= 3.0
    h.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, attitude)
    assert h.wait("MESSAGE_INTERVAL").interval_us == 500_000
    h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, -1.0)  # off
    h.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert _rate(h, "ATTITUDE", 0.5) == 0.0
    h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 0.0)  # back to the default
    h.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert h.link.stream_interval_s(attitude) == pytest.approx(0.1)
    h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999.0, 1000.0)  # not a stream
    assert h.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) == mavlink.MAV_RESULT_DENIED


def test_request_data_stream_sets_groups(h: Harness) -> None:
    h.gcs.mav.request_data_stream_send(VEHICLE_SYS, VEHICLE_COMP, mavlink.MAV_DATA_STREAM_ALL, 4, 1)
    h.pump(0.1)
    for msg_id in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_SYS_STATUS):
        assert h.link.stream_interval_s(msg_id) == pytest.approx(0.25)
    assert h.link.stream_interval_s(mavlink.MAVLINK_MSG_ID_HEARTBEAT) == pytest.approx(1.0)
    h.gcs.mav.request_data_stream_send(
        VEHICLE_SYS, VEHICLE_COMP, mavlink.MAV_DATA_STREAM_EXTRA1, 0, 0
    )
    h.pump(0.1)
    assert h.link.stream_interval_s(mavlink.MAVLINK_MSG_ID_ATTITUDE) is None


@pytest.mark.parametrize(
    ("stream", "members"),
    [
        ("RAW_SENSORS", ("SCALED_PRESSURE", "SCALED_PRESSURE2")),
        ("EXTENDED_STATUS", ("SYS_STATUS", "NAV_CONTROLLER_OUTPUT", "NAMED_VALUE_FLOAT")),
        ("RC_CHANNELS", ("SERVO_OUTPUT_RAW",)),
        ("POSITION", ("GLOBAL_POSITION_INT",)),
        ("EXTRA1", ("ATTITUDE",)),
        ("EXTRA2", ("VFR_HUD",)),
        ("EXTRA3", ("SYSTEM_TIME", "BATTERY_STATUS")),
    ],
)
def test_a_data_stream_is_ardusubs_group_of_messages(
    h: Harness, stream: str, members: tuple[str, ...]
) -> None:
    """REQUEST_DATA_STREAM sets the messages ArduSub groups under the stream (its SRn_*
    parameters) and nothing else."""
    ids = {getattr(mavlink, f"MAVLINK_MSG_ID_{m}") for m in members}
    before = {i: h.link.stream_interval_s(i) for i in GcsConfig().default_rates_hz()}
    stream_id = getattr(mavlink, f"MAV_DATA_STREAM_{stream}")
    h.gcs.mav.request_data_stream_send(VEHICLE_SYS, VEHICLE_COMP, stream_id, 7, 1)
    h.pump(0.1)
    for msg_id, interval in before.items():
        expected = pytest.approx(1 / 7) if msg_id in ids else interval
        assert h.link.stream_interval_s(msg_id) == expected, msg_id


def test_global_int_target_reaches_the_vehicle_in_feet(h: Harness) -> None:
    frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    ignore_xy = 0b0000_1111_1111_1011  # everything but z ignored
    send = h.gcs.mav.set_position_target_global_int_send
    send(0, VEHICLE_SYS, VEHICLE_COMP, frame, ignore_xy, 0, 0, -9.144, 0, 0, 0, 0, 0, 0, 0, 0)
    h.pump(1.0, lambda m: bool(h.vehicle.targets))
    assert h.vehicle.targets == [pytest.approx(30.0, abs=1e-4)]  # 9.144 m = 30 ft
    # With the z-ignore bit set the message carries no depth and is not used.
    send(0, VEHICLE_SYS, VEHICLE_COMP, frame, 0xFFF, 0, 0, -50.0, 0, 0, 0, 0, 0, 0, 0, 0)
    h.pump(0.2)
    assert len(h.vehicle.targets) == 1
    # The vehicle refuses a target above the surface: a warning tells the GCS why.
    send(0, VEHICLE_SYS, VEHICLE_COMP, frame, ignore_xy, 0, 0, 5.0, 0, 0, 0, 0, 0, 0, 0, 0)
    text = h.wait("STATUSTEXT", lambda m: "Depth target refused" in m.text)
    assert text.severity == mavlink.MAV_SEVERITY_WARNING and "0..300 ft" in text.text


def test_local_ned_target_reaches_the_vehicle_in_feet(h: Harness) -> None:
    send = h.gcs.mav.set_position_target_local_ned_send
    mask = 0b0000_1111_1111_1011
    send(0, VEHICLE_SYS, VEHICLE_COMP, mavlink.MAV_FRAME_LOCAL_NED, mask, 0, 0, 15.24, *[0] * 8)
    h.pump(1.0, lambda m: len(h.vehicle.targets) == 1)
    assert h.vehicle.targets[-1] == pytest.approx(50.0, abs=1e-4)  # 15.24 m = 50 ft
    # An offset frame adds to the current depth (10 m).
    send(
        0, VEHICLE_SYS, VEHICLE_COMP, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mask, 0, 0, 2.0, *[0] * 8
    )
    h.pump(1.0, lambda m: len(h.vehicle.targets) == 2)
    assert h.vehicle.targets[-1] == pytest.approx(12.0 * FT_PER_M, abs=1e-4)


def test_statustext_delivered_and_long_text_chunked(h: Harness) -> None:
    long_text = "".join(f"{i:02d}-" for i in range(40))  # 120 characters
    h.vehicle.events.append((mavlink.MAV_SEVERITY_CRITICAL, "Leak detected"))
    h.vehicle.events.append((mavlink.MAV_SEVERITY_INFO, long_text))
    got = h.pump(2.0, lambda m: m.get_type() == "STATUSTEXT" and m.chunk_seq == 2)
    texts = [m for m in got if m.get_type() == "STATUSTEXT"]
    assert (texts[0].severity, texts[0].text, texts[0].id) == (
        mavlink.MAV_SEVERITY_CRITICAL,
        "Leak detected",
        0,
    )
    chunks = texts[1:]
    assert [c.chunk_seq for c in chunks] == [0, 1, 2]
    assert len({c.id for c in chunks}) == 1 and chunks[0].id != 0
    assert "".join(c.text for c in chunks) == long_text


def test_statustext_of_exactly_100_characters_gets_a_closing_chunk() -> None:
    mav = mavlink.MAVLink(None)
    msgs = statustext_msgs(mav, mavlink.MAV_SEVERITY_INFO, "x" * 100, 7)
    assert [len(m.text) for m in msgs] == [50, 50, 0]
    assert [m.chunk_seq for m in msgs] == [0, 1, 2] and {m.id for m in msgs} == {7}


def test_garbage_does_not_break_the_link(h: Harness) -> None:
    good = mavlink.MAVLink(None, srcSystem=GCS_SYS, srcComponent=GCS_COMP)
    packet = bytearray(good.ping_encode(0, 0, 0, 0).pack(good))
    corrupted = bytes(packet[:12]) + bytes([packet[12] ^ 0xFF]) + bytes(packet[13:])
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for datagram in (
            b"\x00" * 40,
            bytes(range(256)),
            b"\xfd\x09",  # a MAVLink 2 start and nothing else
            bytes(packet[: len(packet) // 2]),
            corrupted,
            b"\xfe" * 300,
        ):
            raw.sendto(datagram, ("127.0.0.1", h.endpoint.port))
        # Serviced until counted (bounded): a loaded host may take more than a few ticks.
        h.pump_until(lambda: h.endpoint.bad_packets >= 4, 5.0, time.monotonic)
    finally:
        raw.close()
    h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert h.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED
    assert h.link.stats().handler_errors == 0


def test_hostile_values_are_refused_not_raised(h: Harness) -> None:
    nan = math.nan
    h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, nan)
    assert h.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_DENIED
    h.command(mavlink.MAV_CMD_DO_SET_MODE, 1.0, nan)
    assert h.ack(mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_DENIED
    h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 1e12, -5.0)
    assert h.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) == mavlink.MAV_RESULT_DENIED
    h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -5.0)
    assert h.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) == mavlink.MAV_RESULT_DENIED
    h.gcs.mav.param_set_send(VEHICLE_SYS, VEHICLE_COMP, b"SMC_ETA", nan, 9)
    h.wait("STATUSTEXT", lambda m: "not finite" in m.text)
    h.gcs.mav.param_set_send(VEHICLE_SYS, VEHICLE_COMP, b"NO_SUCH_PARAM", 1.0, 9)
    h.wait("STATUSTEXT", lambda m: "NO_SUCH_PARAM" in m.text)
    frame = mavlink.MAV_FRAME_GLOBAL_INT
    h.gcs.mav.set_position_target_global_int_send(
        0, VEHICLE_SYS, VEHICLE_COMP, frame, 0, 0, 0, nan, *[0] * 8
    )
    h.wait("STATUSTEXT", lambda m: "not finite" in m.text and "Depth" in m.text)
    assert h.vehicle.params.get("SMC_ETA") == 0.05 and h.vehicle.targets == []
    # A core that raises while handling a message: counted, and the link goes on.
    h.vehicle.fail_targets = True
    h.gcs.mav.set_position_target_global_int_send(
        0, VEHICLE_SYS, VEHICLE_COMP, frame, 0, 0, 0, -3.0, *[0] * 8
    )
    h.pump(0.3)
    assert h.link.stats().handler_errors == 1
    h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert h.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED


def test_sequence_gaps_are_counted(h: Harness) -> None:
    for skip in (0, 3, 0, 2):
        h.gcs.mav.seq = (h.gcs.mav.seq + skip) % 256
        h.gcs.mav.ping_send(0, 0, 0, 0)
    h.pump(0.3)
    stats = h.link.stats()
    assert stats.seq_gaps == {(GCS_SYS, GCS_COMP): 5}
    assert stats.unhandled.get("PING") == 4
    assert stats.packets_sent > 0 and stats.packets_received >= 5


def test_gcs_lost_after_timeout() -> None:
    h = Harness()
    try:
        t = [1000.0]
        clock = lambda: t[0]  # noqa: E731 (the link runs on the test's clock here)
        # A heartbeat from some other system does not arm the failsafe.
        h.heartbeat(system=200)
        h.pump(0.3, clock=clock)
        t[0] += 60.0
        h.pump(0.05, clock=clock)
        assert not h.link.gcs_lost(t[0]) and h.failsafe_calls == []
        # The GCS (SYSID_MYGCS = 255) is heard at t = 1060 s.
        h.heartbeat()
        h.pump_until(lambda: h.link.stats().packets_received >= 2, 1.0, clock)
        assert not h.link.gcs_lost(t[0] + 4.9)
        assert h.link.gcs_lost(t[0] + 5.1)
        t[0] += 5.1
        got = h.pump(1.0, lambda m: m.get_type() == "STATUSTEXT", clock=clock)
        assert "GCS failsafe" in got[-1].text and got[-1].severity == mavlink.MAV_SEVERITY_CRITICAL
        assert h.failsafe_calls == [(True, FS_GCS_DISARM)]
        # It comes back: cleared once.
        h.heartbeat()
        h.pump_until(lambda: len(h.failsafe_calls) == 2, 1.0, clock)
        assert h.failsafe_calls == [(True, FS_GCS_DISARM), (False, FS_GCS_DISARM)]
        # FS_GCS_TIMEOUT is a parameter; FS_GCS_ENABLE = 0 turns the detection off.
        assert h.vehicle.params.set("FS_GCS_TIMEOUT", 2.0).accepted
        assert h.link.gcs_lost(t[0] + 2.5)
        assert h.vehicle.params.set("FS_GCS_ENABLE", 0).accepted
        assert not h.link.gcs_lost(t[0] + 100.0)
    finally:
        h.close()


def test_named_values_round_robin(h: Harness) -> None:
    def names_within(seconds: float) -> dict[str, float]:
        got = h.pump(seconds)
        return {m.name: m.value for m in got if m.get_type() == "NAMED_VALUE_FLOAT"}

    seen = names_within(1.0)  # 5 Hz shared by 3 names
    assert set(seen) == {"s_0", "d_hat_0", "tank_slug"}
    assert seen["s_0"] == 0.5 and seen["d_hat_0"] == pytest.approx(-0.01)
    h.vehicle.targets.append(42.0)
    assert names_within(1.0)["tgt_dep_ft"] == 42.0


# -- telemetry encodings, from independent numbers ---------------------------------------------
def _status(**kw) -> VehicleStatus:
    base = dict(
        time_boot_ms=12_345,
        armed=True,
        custom_mode=MODE_ALT_HOLD,
        system_state=mavlink.MAV_STATE_ACTIVE,
        depth_ft=10.0 * FT_PER_M,  # 10 m
        depth_rate_ft_s=0.5 * FT_PER_M,  # 0.5 m/s down
        target_depth_ft=None,
        pitch_rad=0.05,
        pitch_rate_rad_s=0.01,
        pressure_pa=201_325.0,
        water_temperature_c=11.27,
        plane_cmd_rad=(math.radians(15.0), math.radians(-30.0)),
    )
    base.update(kw)
    return VehicleStatus(**base)


def _wire(mav, msg):
    """Through the encoder and back, as a ground station decodes it."""
    return mav.decode(bytearray(msg.pack(mav)))


def test_position_and_hud_are_altitude_up_and_si() -> None:
    mav = mavlink.MAVLink(None)
    pos = _wire(mav, global_position_msg(mav, _status()))
    assert (pos.relative_alt, pos.alt, pos.vz) == (-10_000, -10_000, 50)
    assert (pos.lat, pos.lon, pos.hdg) == (0, 0, 0)
    hud = _wire(mav, vfr_hud_msg(mav, _status()))
    assert hud.alt == pytest.approx(-10.0, abs=1e-5) and hud.climb == pytest.approx(-0.5, abs=1e-6)


def test_pressure_in_hpa_and_cdegc() -> None:
    mav = mavlink.MAVLink(None)
    p = _wire(mav, scaled_pressure2_msg(mav, _status()))
    assert p.press_abs == pytest.approx(2013.25, abs=1e-3) and p.temperature == 1127
    assert scaled_pressure2_msg(mav, _status(pressure_pa=None)) is None


def test_servo_outputs_map_plus_minus_30_degrees_to_1100_1900() -> None:
    assert plane_to_pwm(0.0) == 1500
    assert plane_to_pwm(math.radians(30.0)) == 1900
    assert plane_to_pwm(math.radians(-30.0)) == 1100
    assert plane_to_pwm(math.radians(7.5)) == 1600
    assert plane_to_pwm(math.radians(45.0)) == 1900  # clipped
    assert plane_to_pwm(math.nan) == 0
    mav = mavlink.MAVLink(None)
    servo = _wire(mav, servo_output_msg(mav, _status()))
    assert (servo.servo1_raw, servo.servo2_raw, servo.servo3_raw) == (1700, 1100, 0)
    assert servo.time_usec == 12_345_000


def test_sys_status_bits_are_honest() -> None:
    mav = mavlink.MAVLink(None)
    sensors = VehicleSensors(
        depth=SensorState(healthy=False), servos=SensorState(present=False, enabled=False)
    )
    st = _wire(mav, sys_status_msg(mav, _status(sensors=sensors, load_pct=37.5), 120, 3))
    pressure = mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    gyro_ahrs = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_AHRS
    motors = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    fence = mavlink.MAV_SYS_STATUS_GEOFENCE
    assert st.onboard_control_sensors_present == pressure | gyro_ahrs | prearm
    assert st.onboard_control_sensors_enabled == pressure | gyro_ahrs | prearm
    # No fence, never breached (ArduPilot's reading); arming checks failing: not armable.
    assert st.onboard_control_sensors_health == gyro_ahrs | fence
    assert not st.onboard_control_sensors_present & (motors | fence)
    assert not st.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    assert (st.load, st.drop_rate_comm, st.errors_comm) == (375, 120, 3)
    # No battery, as ArduPilot with no battery monitor: 0 mV, current and remaining -1.
    assert (st.voltage_battery, st.current_battery, st.battery_remaining) == (0, -1, -1)
    armable = _wire(mav, sys_status_msg(mav, _status(sensors=VehicleSensors(prearm_ok=True)), 0, 0))
    assert armable.onboard_control_sensors_health & prearm


def test_vehicle_status_and_command_result_validate() -> None:
    with pytest.raises(ValueError, match="1-10 ASCII"):
        _status(named_values={"much_too_long": 1.0})
    with pytest.raises(ValueError, match="contradicts"):
        CommandResult(True, "", mavlink.MAV_RESULT_DENIED)
    assert CommandResult(False, "no").result == mavlink.MAV_RESULT_DENIED
    with pytest.raises(ValueError):
        GcsConfig(attitude_hz=-1.0)
