"""The autopilot as a MAVLink vehicle: what QGroundControl, MAVProxy and MAVSDK talk to.

``GcsLink`` is serviced from the autopilot's loop (``service(now_s)``, never
blocking). It answers a ground station the way ArduSub does, so existing
ground stations work unchanged: a submarine heartbeat with ArduSub's mode
numbers, the command, mode, parameter and depth-target protocols, the
telemetry streams ArduSub sends, and the GCS-heartbeat failsafe detection.

Nothing a ground station sends can make ``service`` raise: damaged packets are
dropped by the endpoint, unknown messages are counted, out-of-range values are
refused with a reason, and an exception while handling one message is counted
and logged, and the next message is handled.

Units: the vehicle reports in the thesis's units (ft, rad, Pa, slug); MAVLink
is SI. Lengths and angles convert through ``hil.units``; the rest is MAVLink's
fixed-point wire scaling (mm, cm/s, cdeg, hPa = Pa/100, cdegC).

Wire conventions, as ArduSub (this vehicle has no horizontal position):
    altitude = -depth (the surface is 0 m above mean sea level and home);
    GLOBAL_POSITION_INT lat = lon = 0, vz positive down;
    VFR_HUD climb positive up;
    SERVO_OUTPUT_RAW servo1 = bow plane, servo2 = stern plane, 1100..1900 us
    linear over -30..+30 deg (``plane_to_pwm``);
    NAMED_VALUE_FLOAT values in the internal units of their names.
"""

from __future__ import annotations

import logging
import math
import struct
from collections import Counter, deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from autopilot.mission_protocol import MESSAGE_TYPES as MISSION_MESSAGE_TYPES
from autopilot.mission_protocol import MissionProtocol, Output
from autopilot.params import ParameterRegistry, ParamSpec
from hil.mavlink import mavlink
from hil.units import CM_PER_M, MM_PER_M, PA_PER_HPA, deg_to_rad, ft_to_m, m_to_ft, rad_to_deg

log = logging.getLogger(__name__)

Message = Any  # a pymavlink MAVLink_message

# -- modes (ArduSub's numbers, from the dialect's SUB_MODE enum) ---------------------------
MODE_STABILIZE: int = mavlink.SUB_MODE_STABILIZE
MODE_ALT_HOLD: int = mavlink.SUB_MODE_ALT_HOLD
MODE_SURFACE: int = mavlink.SUB_MODE_SURFACE
MODE_MANUAL: int = mavlink.SUB_MODE_MANUAL
MODE_AUTO: int = mavlink.SUB_MODE_AUTO
#: The modes this vehicle implements: pilot planes, pitch hold, depth hold, surface, mission.
SUPPORTED_MODES: Mapping[int, str] = {
    MODE_MANUAL: "MANUAL",
    MODE_STABILIZE: "STABILIZE",
    MODE_ALT_HOLD: "ALT_HOLD",
    MODE_SURFACE: "SURFACE",
    MODE_AUTO: "AUTO",
}

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming/disarming past the checks.
ARM_FORCE_MAGIC = 21196.0

# -- GCS failsafe (FS_GCS_ENABLE values, ArduSub's) -----------------------------------------
FS_GCS_DISABLED = 0
FS_GCS_WARN_ONLY = 1
FS_GCS_DISARM = 2
FS_GCS_DEPTH_HOLD = 3
FS_GCS_SURFACE = 4

# -- hydroplane command -> servo pulse width ------------------------------------------------
PLANE_FULL_SCALE_RAD = deg_to_rad(30.0)
PWM_MID_US = 1500
PWM_HALF_SPAN_US = 400

STATUSTEXT_LEN = 50
#: A depth target deeper (or an altitude higher) than this is no place in the sea: the
#: deepest sounding is about 10 935 m. Such values are refused whatever the envelope.
PHYSICAL_DEPTH_LIMIT_M = 11_000.0
NAMED_VALUE_NAME_LEN = 10
_UINT16_MAX = 65535
_RESULT_NAMES: Mapping[int, str] = {k: v.name for k, v in mavlink.enums["MAV_RESULT"].items()}


def plane_to_pwm(angle_rad: float) -> int:
    """Plane angle (rad) -> pulse width (us): -30 deg 1100, 0 1500, +30 deg 1900, clipped.

    Linear, as an ArduPilot servo output with SERVOn_MIN/TRIM/MAX = 1100/1500/1900.
    A non-finite command is reported as 0 (MAVLink's "channel not in use").
    """
    if not math.isfinite(angle_rad):
        return 0
    fraction = max(-1.0, min(1.0, angle_rad / PLANE_FULL_SCALE_RAD))
    return round(PWM_MID_US + PWM_HALF_SPAN_US * fraction)


def mode_name(custom_mode: int) -> str:
    entry = mavlink.enums["SUB_MODE"].get(custom_mode)
    return entry.name.removeprefix("SUB_MODE_") if entry is not None else f"mode {custom_mode}"


# -- what the vehicle tells the link --------------------------------------------------------
@dataclass(frozen=True)
class SensorState:
    """SYS_STATUS bits of one sensor: present, enabled, healthy."""

    present: bool = True
    enabled: bool = True
    healthy: bool = True


@dataclass(frozen=True)
class VehicleSensors:
    """The sensors SYS_STATUS reports, with the MAV_SYS_STATUS bits each one maps to.

    ``prearm_ok``: the arming checks pass now (PREARM_CHECK, always present and
    enabled, as ArduPilot reports it; MAVSDK's "armable" is its health bit).
    """

    depth: SensorState = SensorState()  # ABSOLUTE_PRESSURE (the external depth sensor)
    attitude: SensorState = SensorState()  # 3D_GYRO + AHRS
    servos: SensorState = SensorState()  # MOTOR_OUTPUTS (the plane servos)
    prearm_ok: bool = False

    def sys_status_bits(self) -> tuple[int, int, int]:
        """(present, enabled, health) bitmasks.

        Present and enabled name only what the vehicle has (no GPS, compass,
        battery or fence). Health is set for the present sensors that are
        healthy, and, as ArduPilot does, for the geofence when no fence is
        breached (there is none): ground stations read a clear GEOFENCE health
        bit as a breach (MAVProxy says "fence breach").
        """
        prearm = SensorState(healthy=self.prearm_ok)
        bits = (
            (self.depth, mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE),
            (self.attitude, mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_AHRS),
            (self.servos, mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS),
            (prearm, mavlink.MAV_SYS_STATUS_PREARM_CHECK),
        )
        present = sum(b for s, b in bits if s.present)
        enabled = sum(b for s, b in bits if s.present and s.enabled)
        health = sum(b for s, b in bits if s.present and s.healthy)
        return present, enabled, health | mavlink.MAV_SYS_STATUS_GEOFENCE


@dataclass(frozen=True)
class VehicleStatus:
    """A snapshot of the vehicle in internal units (ft, rad, s, Pa, slug, degC).

    ``depth_rate_ft_s`` is positive down. ``nav_alt_error_ft`` is the
    altitude error as NAV_CONTROLLER_OUTPUT defines it (target altitude minus
    altitude = depth - target depth; positive when deeper than the target).
    ``plane_cmd_rad`` / ``plane_meas_rad`` are (bow, stern). ``named_values``
    are extra scalars for NAMED_VALUE_FLOAT (sliding variables, disturbance
    estimate, corrective gain, residual...), names of at most 10 ASCII
    characters.
    """

    time_boot_ms: int
    armed: bool
    custom_mode: int
    system_state: int
    depth_ft: float
    depth_rate_ft_s: float
    target_depth_ft: float | None
    pitch_rad: float
    pitch_rate_rad_s: float
    pressure_pa: float | None
    water_temperature_c: float
    heading_rad: float = 0.0
    plane_cmd_rad: tuple[float, float] = (0.0, 0.0)
    plane_meas_rad: tuple[float, float] | None = None
    tank_slug: float = 0.0
    sensors: VehicleSensors = VehicleSensors()
    load_pct: float = 0.0
    named_values: Mapping[str, float] = field(default_factory=dict)
    nav_alt_error_ft: float = 0.0

    def __post_init__(self) -> None:
        for name in self.named_values:
            if not (0 < len(name) <= NAMED_VALUE_NAME_LEN and name.isascii()):
                raise ValueError(
                    f"named value {name!r}: NAMED_VALUE_FLOAT names are 1-10 ASCII characters"
                )


@dataclass(frozen=True)
class CommandResult:
    """What the vehicle did with a request: accepted, or refused with a reason.

    ``result`` is the MAV_RESULT the ground station gets (ACCEPTED or
    IN_PROGRESS when accepted; DENIED, TEMPORARILY_REJECTED, FAILED,
    UNSUPPORTED... when not); left out it is ACCEPTED or DENIED.
    """

    accepted: bool
    reason: str = ""
    result: int | None = None

    def __post_init__(self) -> None:
        if self.result is None:
            default = mavlink.MAV_RESULT_ACCEPTED if self.accepted else mavlink.MAV_RESULT_DENIED
            object.__setattr__(self, "result", default)
        if self.result not in _RESULT_NAMES:
            raise ValueError(f"result {self.result!r} is not a MAV_RESULT")
        ok = self.result in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS)
        if ok != self.accepted:
            raise ValueError(f"accepted={self.accepted} contradicts {_RESULT_NAMES[self.result]}")

    @staticmethod
    def ok() -> CommandResult:
        return CommandResult(True)

    @staticmethod
    def refused(reason: str, result: int = mavlink.MAV_RESULT_DENIED) -> CommandResult:
        return CommandResult(False, reason, result)


class GcsVehicle(Protocol):
    """What the autopilot core offers the ground-station link."""

    params: ParameterRegistry

    def status(self) -> VehicleStatus: ...

    def arm(self, arm: bool, force: bool) -> CommandResult: ...

    def set_mode(self, custom_mode: int) -> CommandResult: ...

    def set_depth_target(self, depth_ft: float) -> CommandResult:
        """A depth target (ft, positive down); the vehicle applies its guidance limits."""
        ...

    def pop_events(self) -> list[tuple[int, str]]:
        """Events since the last call as (MAV_SEVERITY, text), sent as STATUSTEXT."""
        ...

    def manual_control(self, x: int, z: int, s: int, enabled_extensions: int) -> None:
        """The pilot's joystick (MANUAL_CONTROL's axes, ArduSub's ranges), from SYSID_MYGCS."""
        ...


class Channel(Protocol):
    """Where a ground station's messages came from, and its replies go: one link of
    ArduPilot's GCS_MAVLINK (hashable: parameter downloads are kept per channel)."""

    def send(self, msg: Message) -> bool: ...


class Endpoint(Channel, Protocol):
    """The transport (``hil.mavlink.MavEndpoint`` and ``hil.gcs_endpoints.EndpointGroup``
    satisfy it): ``send`` goes to every ground station, ``origin()`` is the channel of
    the message ``recv`` last returned, ``channels()`` every channel it has (each with
    its own stream rates, as each of ArduPilot's links)."""

    bad_packets: int

    @property
    def mav(self) -> Any: ...

    def recv(self, timeout_s: float) -> Message | None: ...

    def origin(self) -> Channel: ...

    def channels(self) -> tuple[Channel, ...]: ...


# -- configuration and statistics -----------------------------------------------------------
@dataclass(frozen=True)
class GcsConfig:
    """Default stream rates (Hz, 0 = off) and the link's pacing."""

    heartbeat_hz: float = 1.0
    attitude_hz: float = 10.0
    global_position_hz: float = 5.0
    vfr_hud_hz: float = 4.0
    scaled_pressure_hz: float = 2.0
    scaled_pressure2_hz: float = 2.0
    sys_status_hz: float = 1.0
    system_time_hz: float = 1.0
    #: Off by default, as ArduPilot streams it only when asked (MAV_CMD_REQUEST_MESSAGE).
    home_position_hz: float = 0.0
    #: The vehicle has no battery: settable as in ArduSub, but nothing is ever sent.
    battery_status_hz: float = 0.0
    servo_output_hz: float = 4.0
    nav_controller_hz: float = 2.0
    #: Total NAMED_VALUE_FLOAT rate, shared round-robin by the named values.
    named_value_hz: float = 5.0
    #: SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM faster than this are clamped to it.
    max_stream_hz: float = 50.0
    #: PARAM_VALUEs sent per service() while a parameter list is being downloaded.
    param_burst: int = 10
    #: Messages handled per service() at most, so a flood cannot stall the loop.
    max_rx_per_service: int = 100
    #: AUTOPILOT_VERSION.flight_sw_version (major, minor, patch).
    flight_sw_version: tuple[int, int, int] = (0, 1, 0)
    #: Obey MAVLink 1 frames; off, they are dropped and counted (``LinkStats.mavlink1_refused``).
    accept_mavlink1: bool = False

    def __post_init__(self) -> None:
        for name in (
            "heartbeat_hz",
            "attitude_hz",
            "global_position_hz",
            "vfr_hud_hz",
            "scaled_pressure_hz",
            "scaled_pressure2_hz",
            "sys_status_hz",
            "system_time_hz",
            "home_position_hz",
            "battery_status_hz",
            "servo_output_hz",
            "nav_controller_hz",
            "named_value_hz",
        ):
            rate = getattr(self, name)
            if not (math.isfinite(rate) and 0.0 <= rate <= self.max_stream_hz):
                raise ValueError(f"{name} = {rate} must be in [0, max_stream_hz]")
        if not (math.isfinite(self.max_stream_hz) and self.max_stream_hz > 0.0):
            raise ValueError(f"max_stream_hz = {self.max_stream_hz} must be positive")
        if self.param_burst < 1 or self.max_rx_per_service < 1:
            raise ValueError("param_burst and max_rx_per_service must be at least 1")
        if not all(0 <= v <= 255 for v in self.flight_sw_version):
            raise ValueError(f"flight_sw_version {self.flight_sw_version} must be bytes")

    def default_rates_hz(self) -> dict[int, float]:
        """Message id -> default rate of every stream."""
        return {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat_hz,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self.attitude_hz,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_hz,
            mavlink.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud_hz,
            mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE: self.scaled_pressure_hz,
            mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE2: self.scaled_pressure2_hz,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status_hz,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time_hz,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self.home_position_hz,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status_hz,
            mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self.servo_output_hz,
            mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: self.nav_controller_hz,
            mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: self.named_value_hz,
        }


@dataclass(frozen=True)
class LinkStats:
    """Counts since the link was created."""

    packets_received: int
    packets_sent: int
    #: Sends dropped because no ground station had been heard from yet.
    packets_unsent: int
    #: Damaged packets and messages outside the dialect (counted by the endpoint).
    bad_packets: int
    #: Messages whose handling raised (logged; the link carried on).
    handler_errors: int
    #: Messages addressed to another system or component.
    not_for_us: int
    #: Messages this link does not handle, by type.
    unhandled: Mapping[str, int]
    #: COMMAND_ACKs sent, by MAV_RESULT.
    commands: Mapping[int, int]
    #: Packets missing from each (system, component)'s MAVLink sequence.
    seq_gaps: Mapping[tuple[int, int], int] = field(default_factory=dict)
    #: MAVLink 1 frames dropped (GcsConfig.accept_mavlink1 off).
    mavlink1_refused: int = 0


# -- telemetry messages (pure: encoder + snapshot -> message) -------------------------------
def heartbeat_msg(mav: Any, s: VehicleStatus) -> Message:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if s.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return mav.heartbeat_encode(
        mavlink.MAV_TYPE_SUBMARINE,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        base,
        s.custom_mode,
        s.system_state,
    )


def _yaw(heading_rad: float) -> float:
    return math.remainder(heading_rad, 2.0 * math.pi)


def _heading_cdeg(heading_rad: float) -> int:
    return round(rad_to_deg(heading_rad) * 100.0) % 36000


def attitude_msg(mav: Any, s: VehicleStatus) -> Message:
    return mav.attitude_encode(
        s.time_boot_ms, 0.0, s.pitch_rad, _yaw(s.heading_rad), 0.0, s.pitch_rate_rad_s, 0.0
    )


def global_position_msg(mav: Any, s: VehicleStatus) -> Message:
    alt_mm = round(-ft_to_m(s.depth_ft) * MM_PER_M)
    vz_cm_s = round(ft_to_m(s.depth_rate_ft_s) * CM_PER_M)
    return mav.global_position_int_encode(
        s.time_boot_ms, 0, 0, alt_mm, alt_mm, 0, 0, vz_cm_s, _heading_cdeg(s.heading_rad)
    )


def vfr_hud_msg(mav: Any, s: VehicleStatus) -> Message:
    heading_deg = _heading_cdeg(s.heading_rad) // 100
    return mav.vfr_hud_encode(
        0.0, 0.0, heading_deg, 0, -ft_to_m(s.depth_ft), -ft_to_m(s.depth_rate_ft_s)
    )


def _pressure_fields(s: VehicleStatus) -> tuple[int, float, float, int] | None:
    """(time_boot_ms, press_abs hPa, press_diff hPa, temperature cdegC) of the depth sensor."""
    if s.pressure_pa is None:
        return None
    return (s.time_boot_ms, s.pressure_pa / PA_PER_HPA, 0.0, round(s.water_temperature_c * 100.0))


def scaled_pressure_msg(mav: Any, s: VehicleStatus) -> Message | None:
    """The vehicle's one barometer, the water-pressure depth sensor, as ArduSub's instance 0
    (an ArduSub with a single water sensor reports it here)."""
    fields = _pressure_fields(s)
    return None if fields is None else mav.scaled_pressure_encode(*fields)


def scaled_pressure2_msg(mav: Any, s: VehicleStatus) -> Message | None:
    """The same depth sensor where a BlueROV2's ArduSub reports its external sensor (Bar30),
    which ground stations written for it read the depth from."""
    fields = _pressure_fields(s)
    return None if fields is None else mav.scaled_pressure2_encode(*fields)


def system_time_msg(mav: Any, s: VehicleStatus, unix_usec: int) -> Message:
    """SYSTEM_TIME: Unix time in us (0 while no clock source is known, as ArduPilot's RTC)."""
    return mav.system_time_encode(unix_usec, s.time_boot_ms & 0xFFFFFFFF)


def home_position_msg(mav: Any, s: VehicleStatus) -> Message:
    """HOME_POSITION: the dive point at the surface (lat = lon = 0 as in GLOBAL_POSITION_INT,
    0 m above mean sea level, the origin of the local frame), level, heading north."""
    return mav.home_position_encode(
        0, 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, s.time_boot_ms * 1000
    )


def sys_status_msg(mav: Any, s: VehicleStatus, drop_rate_cpct: int, errors: int) -> Message:
    present, enabled, health = s.sensors.sys_status_bits()
    load_dpct = max(0, min(1000, round(s.load_pct * 10.0)))
    # No battery, in ArduPilot's encoding with no battery monitor: no BATTERY bit, 0 mV,
    # current -1 (not measured), remaining -1 (unknown).
    return mav.sys_status_encode(
        present,
        enabled,
        health,
        load_dpct,
        0,
        -1,
        -1,
        drop_rate_cpct,
        min(errors, _UINT16_MAX),
        0,
        0,
        0,
        0,
    )


def servo_output_msg(mav: Any, s: VehicleStatus) -> Message:
    bow, stern = (plane_to_pwm(a) for a in s.plane_cmd_rad)
    time_usec = (s.time_boot_ms * 1000) & 0xFFFFFFFF
    return mav.servo_output_raw_encode(time_usec, 0, bow, stern, 0, 0, 0, 0, 0, 0)


def nav_controller_msg(mav: Any, s: VehicleStatus) -> Message:
    return mav.nav_controller_output_encode(
        0.0, 0.0, 0, 0, 0, ft_to_m(s.nav_alt_error_ft), 0.0, 0.0
    )


def named_values_of(s: VehicleStatus) -> dict[str, float]:
    """The vehicle's named values plus the status fields no standard message carries."""
    extra: dict[str, float] = {"tank_slug": s.tank_slug}
    if s.target_depth_ft is not None:
        extra["tgt_dep_ft"] = s.target_depth_ft
    if s.plane_meas_rad is not None:
        extra["bow_meas"], extra["stern_meas"] = s.plane_meas_rad
    return extra | dict(s.named_values)


def statustext_msgs(mav: Any, severity: int, text: str, chunk_id: int) -> list[Message]:
    """``text`` as STATUSTEXTs: one (id 0) if it fits 50 characters, else chunks.

    MAVLink 2 chunking: every chunk carries ``chunk_id`` (non-zero) and its
    ``chunk_seq``; a chunk shorter than 50 characters ends the text, so a text
    of exactly 50 n characters gets an empty closing chunk.
    """
    data = text.encode("ascii", errors="replace")
    if len(data) <= STATUSTEXT_LEN:
        return [mav.statustext_encode(severity, data, 0, 0)]
    chunks = [data[i : i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    return [mav.statustext_encode(severity, c, chunk_id, i) for i, c in enumerate(chunks)]


# -- the link ---------------------------------------------------------------------------------
@dataclass
class _Stream:
    default_s: float | None
    interval_s: float | None
    due_s: float = -math.inf

    def due(self, now_s: float) -> bool:
        # 10 % early is on time: a loop ticking at the stream's own rate has jitter.
        return self.interval_s is not None and now_s >= self.due_s - 0.1 * self.interval_s

    def sent(self, now_s: float) -> None:
        assert self.interval_s is not None
        # Keep the phase (no drift), but after a stall restart instead of bursting.
        nxt = self.due_s + self.interval_s
        self.due_s = nxt if nxt > now_s else now_s + self.interval_s


def _interval(rate_hz: float) -> float | None:
    return 1.0 / rate_hz if rate_hz > 0.0 else None


def _as_int(x: float) -> int | None:
    """An integral finite command parameter as int, else None."""
    return int(x) if math.isfinite(x) and x == int(x) else None


_DATA_STREAM_GROUPS: Mapping[int, tuple[int, ...]] = {
    # ArduSub's grouping of the streams this link has (its SRn_* parameters, the
    # STREAM_*_msgs lists of its GCS_Mavlink.cpp); HEARTBEAT and HOME_POSITION are in none,
    # MISSION_CURRENT is a stream only on a link with the mission protocol.
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: (
        mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE,
        mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE2,
    ),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
        mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
    ),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: (mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,),
    mavlink.MAV_DATA_STREAM_POSITION: (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    ),
}
_GLOBAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    }
)
_LOCAL_OFFSET_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
        mavlink.MAV_FRAME_BODY_NED,
        mavlink.MAV_FRAME_BODY_OFFSET_NED,
    }
)
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
)

GcsFailsafeCallback = Callable[[bool, int], None]

#: The link's own parameters, registered after the vehicle's by every GcsLink.
GCS_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "FS_GCS_ENABLE",
        FS_GCS_DISARM,
        0,
        4,
        kind="enum",
        description="Action when the GCS heartbeat is lost (ArduSub's values)",
        choices={
            FS_GCS_DISABLED: "Disabled",
            FS_GCS_WARN_ONLY: "Warn only",
            FS_GCS_DISARM: "Disarm",
            FS_GCS_DEPTH_HOLD: "Enter depth hold mode",
            FS_GCS_SURFACE: "Enter surface mode",
        },
    ),
    ParamSpec(
        "FS_GCS_TIMEOUT",
        5.0,
        1.0,
        120.0,
        unit="s",
        description="GCS heartbeat silence before the GCS failsafe",
    ),
    ParamSpec(
        "SYSID_MYGCS",
        255,
        1,
        255,
        kind="int",
        description="MAVLink system id of the ground station the failsafe watches "
        "and the pilot input is taken from",
    ),
)

#: Earliest plausible Unix time (us) for the clock, 2015-01-01 (MAVLink signing's epoch).
_UNIX_2015_US = 1_420_070_400_000_000
#: 2100-01-01: a ground station's clock past it is not believed (SYSTEM_TIME's uint64
#: must still hold the vehicle's time after it).
_UNIX_2100_US = 4_102_444_800_000_000
#: PARAM_SET types an integer parameter accepts, with their value ranges; REAL32 too,
#: as clients with no cached type send it (the value must still be integral).
_INT_PARAM_TYPES: Mapping[int, tuple[int, int]] = {
    mavlink.MAV_PARAM_TYPE_UINT8: (0, 2**8 - 1),
    mavlink.MAV_PARAM_TYPE_INT8: (-(2**7), 2**7 - 1),
    mavlink.MAV_PARAM_TYPE_UINT16: (0, 2**16 - 1),
    mavlink.MAV_PARAM_TYPE_INT16: (-(2**15), 2**15 - 1),
    mavlink.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1),
    mavlink.MAV_PARAM_TYPE_INT32: (-(2**31), 2**31 - 1),
}


def param_type_refusal(spec: ParamSpec, param_type: int, value: float) -> str | None:
    """Why a PARAM_SET of ``spec`` with ``param_type`` is refused, or None.

    A float parameter takes REAL32 only; an integer one an integer type whose
    range holds the value, or REAL32. Anything else (REAL64, INT64, an unknown
    number) is refused: the float32 on the wire cannot carry it as meant.
    """
    name = mavlink.enums["MAV_PARAM_TYPE"].get(param_type)
    label = name.name.removeprefix("MAV_PARAM_TYPE_") if name is not None else str(param_type)
    if param_type == mavlink.MAV_PARAM_TYPE_REAL32:
        return None
    if spec.is_integer and param_type in _INT_PARAM_TYPES:
        lo, hi = _INT_PARAM_TYPES[param_type]
        if math.isfinite(value) and lo <= value <= hi:
            return None
        return f"{value:g} does not fit type {label}"
    want = "an integer type or REAL32" if spec.is_integer else "REAL32"
    return f"type {label} (needs {want})"


class GcsLink:
    """One ground-station link of the vehicle; call ``service(now_s)`` every loop tick.

    ``on_gcs_failsafe(lost, action)`` is called when the GCS heartbeat is lost
    (``lost=True``) and when it returns (``False``); ``action`` is
    FS_GCS_ENABLE at that moment. The core decides what to do (and reports
    MAV_STATE_CRITICAL in its status while the failsafe is active, as ArduSub).

    Registers FS_GCS_ENABLE, FS_GCS_TIMEOUT and SYSID_MYGCS in ``vehicle.params``.

    Replies go on the channel the request came on, as ArduPilot answers on the
    GCS_MAVLINK a message arrived on: COMMAND_ACK and what a command returns,
    PARAM_VALUE to PARAM_REQUEST_READ and PARAM_REQUEST_LIST (one download per
    channel), a refused PARAM_SET's PARAM_VALUE, TIMESYNC and the mission protocol's
    replies (its upload's retries too). The rest goes to every channel: heartbeats and
    streams, STATUSTEXT, and an accepted PARAM_SET's PARAM_VALUE, as ArduPilot's
    parameter save sends it to all links so that every ground station sees the change.
    """

    def __init__(
        self,
        endpoint: Endpoint,
        vehicle: GcsVehicle,
        config: GcsConfig | None = None,
        on_gcs_failsafe: GcsFailsafeCallback | None = None,
        missions: MissionProtocol | None = None,
        unix_clock: Callable[[], float] | None = None,
    ) -> None:
        self._ep = endpoint
        self._missions = missions
        self._vehicle = vehicle
        self._params = vehicle.params
        self._config = config if config is not None else GcsConfig()
        self._on_gcs_failsafe = on_gcs_failsafe
        mav = endpoint.mav
        self._mav = mav
        self._sysid: int = mav.srcSystem
        self._compid: int = mav.srcComponent
        self._register_params()

        #: Each channel's streams, as each of ArduPilot's links has its own rates: what
        #: one ground station asks for (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM) changes
        #: what its channel gets, not what another station gets.
        rates = self._config.default_rates_hz()
        if missions is not None:
            rates[mavlink.MAVLINK_MSG_ID_MISSION_CURRENT] = missions.config.current_hz
        self._channels = endpoint.channels()
        self._streams: dict[Channel, dict[int, _Stream]] = {
            channel: {msg_id: _Stream(_interval(hz), _interval(hz)) for msg_id, hz in rates.items()}
            for channel in self._channels
        }
        #: Each message of a stream or MAV_CMD_REQUEST_MESSAGE, from the status, for a
        #: channel (NAMED_VALUE_FLOAT: each channel's turn through the values).
        self._builders: dict[int, Callable[[VehicleStatus, Channel], Message | None]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: lambda s, _: heartbeat_msg(mav, s),
            mavlink.MAVLINK_MSG_ID_ATTITUDE: lambda s, _: attitude_msg(mav, s),
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: lambda s, _: global_position_msg(mav, s),
            mavlink.MAVLINK_MSG_ID_VFR_HUD: lambda s, _: vfr_hud_msg(mav, s),
            mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE: lambda s, _: scaled_pressure_msg(mav, s),
            mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE2: lambda s, _: scaled_pressure2_msg(mav, s),
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: lambda s, _: sys_status_msg(
                mav, s, self._drop_rate_cpct(), self._ep.bad_packets
            ),
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: lambda s, _: system_time_msg(
                mav, s, self.unix_time_usec()
            ),
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: lambda s, _: home_position_msg(mav, s),
            # No battery: ArduSub with no battery monitor sends no BATTERY_STATUS.
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: lambda s, _: None,
            mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: lambda s, _: servo_output_msg(mav, s),
            mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: lambda s, _: nav_controller_msg(mav, s),
            mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: self._next_named_value,
        }
        self._handlers: dict[str, Callable[[Message], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_target_global,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_target_local,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "TIMESYNC": self._on_timesync,
            "SYSTEM_TIME": self._on_system_time,
            "MANUAL_CONTROL": self._on_manual_control,
        }
        self._commands: dict[int, Callable[[tuple[float, ...]], tuple[CommandResult, list]]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home_position,
        }
        if missions is not None:  # the mission protocol (autopilot.mission_protocol)
            self._builders[mavlink.MAVLINK_MSG_ID_MISSION_CURRENT] = lambda s, _: (
                missions.current_msg()
            )
            self._handlers.update(dict.fromkeys(MISSION_MESSAGE_TYPES, self._on_mission))
            self._commands[mavlink.MAV_CMD_DO_SET_MISSION_CURRENT] = self._cmd_mission_current

        self._now_s = 0.0
        #: Parameter indices still to send, per channel that asked for the list.
        self._param_queues: dict[Channel, deque[int]] = {}
        #: The channel of the message being handled: where its replies go.
        self._origin: Channel = endpoint
        self._named_cursor: dict[Channel, int] = {}
        self._text_id = 0
        self._last_gcs_heartbeat_s: float | None = None
        self._failsafe_active = False
        self._last_seq: dict[tuple[int, int], int] = {}
        self._received = self._sent = self._unsent = 0
        self._handler_errors = self._not_for_us = 0
        self._unhandled: Counter[str] = Counter()
        self._acks: Counter[int] = Counter()
        self._seq_gaps: Counter[tuple[int, int]] = Counter()
        self._mavlink1_refused = 0
        #: Message ids whose denial was already reported as STATUSTEXT (once per id).
        self._denial_reported: set[tuple[int, int]] = set()
        #: Unix time (us) minus the link's clock (us); None until a clock source is known.
        self._unix_clock = unix_clock
        self._unix_offset_us: int | None = None

    def _register_params(self) -> None:
        for spec in GCS_PARAMS:
            self._params.register(spec)

    # -- public -----------------------------------------------------------------------------
    def service(self, now_s: float) -> None:
        """Handle what arrived (without blocking), then send what is due at ``now_s`` (s)."""
        self.receive(now_s)
        self.send_due(now_s)

    def receive(self, now_s: float) -> int:
        """Handle what has arrived, at most ``max_rx_per_service`` messages, without
        blocking (replies go out as each is handled); the number handled."""
        self._now_s = now_s
        if self._unix_offset_us is None and self._unix_clock is not None:
            self._set_unix_time(round(self._unix_clock() * 1e6))
        handled = 0
        for _ in range(self._config.max_rx_per_service):
            msg = self._ep.recv(0.0)
            if msg is None:
                break
            self._handle(msg, self._ep.origin())
            handled += 1
        return handled

    def send_due(self, now_s: float) -> None:
        """Check the GCS failsafe and the mission protocol's timeouts, then send the
        vehicle's events, the streams due at ``now_s`` (s) and the next burst of a
        parameter download."""
        self._now_s = now_s
        if self._missions is not None:
            self._send_output(self._missions.update(now_s))
        self._check_failsafe(now_s)
        for severity, text in self._vehicle.pop_events():
            self._send_text(severity, text)
        self._send_streams(now_s)
        for channel, queue in list(self._param_queues.items()):
            for _ in range(min(self._config.param_burst, len(queue))):
                self._send_param(queue.popleft(), channel)
            if not queue:
                del self._param_queues[channel]

    def gcs_lost(self, now_s: float) -> bool:
        """The GCS failsafe condition: enabled, a GCS was seen, and it is silent too long."""
        if self._params.get("FS_GCS_ENABLE") == FS_GCS_DISABLED:
            return False
        last = self._last_gcs_heartbeat_s
        return last is not None and now_s - last > self._params.get("FS_GCS_TIMEOUT")

    def unix_time_usec(self) -> int:
        """Unix time now (us): the host clock or a ground station's SYSTEM_TIME; 0 with
        neither (ArduPilot's SYSTEM_TIME with no clock source)."""
        if self._unix_offset_us is None:
            return 0
        return max(0, round(self._now_s * 1e6) + self._unix_offset_us)

    def stream_interval_s(self, msg_id: int, channel: Channel | None = None) -> float | None:
        """The current interval of a stream on ``channel`` (default: the endpoint's first),
        s; None: off."""
        return self._streams[self._channels[0] if channel is None else channel][msg_id].interval_s

    def stats(self) -> LinkStats:
        return LinkStats(
            packets_received=self._received,
            packets_sent=self._sent,
            packets_unsent=self._unsent,
            bad_packets=self._ep.bad_packets,
            handler_errors=self._handler_errors,
            not_for_us=self._not_for_us,
            unhandled=dict(self._unhandled),
            commands=dict(self._acks),
            seq_gaps=dict(self._seq_gaps),
            mavlink1_refused=self._mavlink1_refused,
        )

    # -- sending ------------------------------------------------------------------------------
    def _send(self, msg: Message, channel: Channel | None = None) -> None:
        """``msg`` on ``channel``, or on every channel (None)."""
        if (self._ep if channel is None else channel).send(msg):
            self._sent += 1
        else:
            self._unsent += 1

    def _reply(self, msg: Message) -> None:
        """``msg`` on the channel of the message being handled."""
        self._send(msg, self._origin)

    def _send_text(self, severity: int, text: str) -> None:
        self._text_id = self._text_id % _UINT16_MAX + 1  # 1..65535: 0 means "not chunked"
        for msg in statustext_msgs(self._mav, severity, text, self._text_id):
            self._send(msg)

    def _send_streams(self, now_s: float) -> None:
        """Each channel's streams due at ``now_s``, each message built for its channel."""
        status: VehicleStatus | None = None
        for channel, streams in self._streams.items():
            for msg_id, stream in streams.items():
                if not stream.due(now_s):
                    continue
                stream.sent(now_s)
                if status is None:
                    status = self._vehicle.status()
                try:
                    msg = self._builders[msg_id](status, channel)
                except (ValueError, OverflowError, TypeError, struct.error):
                    # A non-finite or out-of-range status value: skip this message, not the loop.
                    log.warning("cannot encode message %d from %s", msg_id, status, exc_info=True)
                    continue
                if msg is not None:
                    self._send(msg, channel)

    def _next_named_value(self, status: VehicleStatus, channel: Channel) -> Message | None:
        """The next of the named values in ``channel``'s turn through them (each ground
        station gets every one, whatever its rate and the others')."""
        values = named_values_of(status)
        if not values:
            return None
        names = sorted(values)
        turn = self._named_cursor.get(channel, 0)
        self._named_cursor[channel] = turn + 1
        name = names[turn % len(names)]
        return self._mav.named_value_float_encode(
            status.time_boot_ms, name.encode("ascii"), values[name]
        )

    def _asker_streams(self) -> dict[int, _Stream]:
        """The streams a request sets: those of the channel it came on."""
        return self._streams[self._origin]

    def _drop_rate_cpct(self) -> int:
        lost = sum(self._seq_gaps.values())
        total = lost + self._received
        return round(10000 * lost / total) if total else 0

    def _param_value_msg(self, index: int) -> Message:
        spec = self._params.by_index(index)
        kind = mavlink.MAV_PARAM_TYPE_INT32 if spec.is_integer else mavlink.MAV_PARAM_TYPE_REAL32
        # ArduPilot casts integer values to float on the wire (PARAM_ENCODE_C_CAST).
        value = float(self._params.get(spec.name))
        return self._mav.param_value_encode(
            spec.name.encode("ascii"), value, kind, self._params.count, index
        )

    def _send_param(self, index: int, channel: Channel) -> None:
        if index < self._params.count:
            self._send(self._param_value_msg(index), channel)

    def _autopilot_version_msg(self) -> Message:
        major, minor, patch = self._config.flight_sw_version
        version = (
            (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
        )
        return self._mav.autopilot_version_encode(
            _CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0
        )

    # -- receiving ----------------------------------------------------------------------------
    def _handle(self, msg: Message, origin: Channel) -> None:
        self._received += 1
        self._origin = origin
        if not self._config.accept_mavlink1 and _is_mavlink1(msg):
            self._mavlink1_refused += 1
            return
        try:
            self._track_seq(msg)
            handler = self._handlers.get(msg.get_type())
            if handler is None:
                self._unhandled[msg.get_type()] += 1
            else:
                handler(msg)
        except Exception:
            # Whatever a ground station sent (or the core did with it), the loop goes on.
            self._handler_errors += 1
            log.exception("error handling %s", msg)

    def _track_seq(self, msg: Message) -> None:
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = msg.get_seq()
        last = self._last_seq.get(key)
        if last is not None:
            gap = (seq - last - 1) % 256
            if gap:
                self._seq_gaps[key] += gap
        self._last_seq[key] = seq

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        ok = target_system in (0, self._sysid) and target_component in (None, 0, self._compid)
        if not ok:
            self._not_for_us += 1
        return ok

    def _on_heartbeat(self, msg: Message) -> None:
        if msg.get_srcSystem() == self._params.get("SYSID_MYGCS"):
            self._last_gcs_heartbeat_s = self._now_s

    def _check_failsafe(self, now_s: float) -> None:
        lost = self.gcs_lost(now_s)
        if lost == self._failsafe_active:
            return
        self._failsafe_active = lost
        action = int(self._params.get("FS_GCS_ENABLE"))
        if lost:
            self._send_text(mavlink.MAV_SEVERITY_CRITICAL, "GCS failsafe: heartbeat lost")
        else:
            self._send_text(mavlink.MAV_SEVERITY_INFO, "GCS failsafe cleared")
        if self._on_gcs_failsafe is not None:
            self._on_gcs_failsafe(lost, action)

    # commands
    def _on_command_long(self, msg: Message) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6)
            self._run_command(msg, (*params, msg.param7))

    def _on_command_int(self, msg: Message) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y))
            self._run_command(msg, (*params, msg.z))

    def _run_command(self, msg: Message, params: tuple[float, ...]) -> None:
        handler = self._commands.get(msg.command)
        replies: list[Message] = []
        if handler is None:
            result = CommandResult.refused("", mavlink.MAV_RESULT_UNSUPPORTED)
        else:
            try:
                result, replies = handler(params)
            except Exception:
                log.exception("command %d failed", msg.command)
                result = CommandResult.refused("internal error", mavlink.MAV_RESULT_FAILED)
        self._ack(msg, msg.command, result)
        for reply in replies:
            self._reply(reply)
        if not result.accepted and result.reason:
            name = mavlink.enums["MAV_CMD"][msg.command].name.removeprefix("MAV_CMD_")
            self._send_text(mavlink.MAV_SEVERITY_WARNING, f"{name}: {result.reason}")

    def _ack(self, msg: Message, command: int, result: CommandResult) -> None:
        assert result.result is not None
        self._acks[result.result] += 1
        self._reply(
            self._mav.command_ack_encode(
                command, result.result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _deny_message(
        self, command: int, msg_id: int, why: str, result: int = mavlink.MAV_RESULT_DENIED
    ) -> CommandResult:
        """A request about message ``msg_id`` denied: the ACK says it each time, a
        STATUSTEXT only the first time (MAVSDK repeats some requests twice a second)."""
        key = (command, msg_id)
        reason = "" if key in self._denial_reported else f"message {msg_id} {why}"
        self._denial_reported.add(key)
        return CommandResult.refused(reason, result)

    def _cmd_arm(self, p: tuple[float, ...]) -> tuple[CommandResult, list]:
        if p[0] not in (0.0, 1.0):
            return CommandResult.refused(f"param1 {p[0]} is neither 1 (arm) nor 0 (disarm)"), []
        return self._vehicle.arm(p[0] == 1.0, p[1] == ARM_FORCE_MAGIC), []

    def _cmd_set_mode(self, p: tuple[float, ...]) -> tuple[CommandResult, list]:
        base, mode = _as_int(p[0]), _as_int(p[1])
        if base is None:
            return CommandResult.refused(f"param1 {p[0]} is not a base mode"), []
        if mode is None or mode < 0:
            return CommandResult.refused(f"param2 {p[1]} is not a mode number"), []
        return self._set_mode(base, mode), []

    def _set_mode(self, base_mode: int, custom_mode: int) -> CommandResult:
        """A mode change, answered as ArduPilot answers it: UNSUPPORTED without the
        custom-mode flag, FAILED when the vehicle refuses the mode."""
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return CommandResult.refused(
                "base mode needs MAV_MODE_FLAG_CUSTOM_MODE_ENABLED", mavlink.MAV_RESULT_UNSUPPORTED
            )
        result = self._vehicle.set_mode(custom_mode)
        if result.accepted:
            return result
        return CommandResult.refused(result.reason, mavlink.MAV_RESULT_FAILED)

    def _cmd_set_interval(self, p: tuple[float, ...]) -> tuple[CommandResult, list]:
        msg_id, interval_us = _as_int(p[0]), p[1]
        if msg_id is None:
            return CommandResult.refused(f"param1 {p[0]} is not a message id"), []
        if msg_id not in self._streams[self._channels[0]]:
            cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            return self._deny_message(cmd, msg_id, "is not sent"), []
        if not (interval_us in (-1.0, 0.0) or (math.isfinite(interval_us) and interval_us > 0.0)):
            return CommandResult.refused(f"interval {interval_us} us is not -1, 0 or > 0"), []
        stream = self._asker_streams()[msg_id]
        if interval_us == -1.0:
            stream.interval_s = None
        elif interval_us == 0.0:
            stream.interval_s = stream.default_s
        else:
            stream.interval_s = max(interval_us * 1e-6, 1.0 / self._config.max_stream_hz)
        stream.due_s = -math.inf
        return CommandResult.ok(), []

    def _cmd_get_interval(self, p: tuple[float, ...]) -> tuple[CommandResult, list]:
        msg_id = _as_int(p[0])
        if msg_id is None or not 0 <= msg_id <= 0xFFFF:
            return CommandResult.refused(f"param1 {p[0]} is not a message id"), []
        stream = self._asker_streams().get(msg_id)
        # MESSAGE_INTERVAL: -1 disabled, 0 not available, else the interval in us.
        if stream is None:
            interval_us = 0
        elif stream.interval_s is None:
            interval_us = -1
        else:
            interval_us = round(stream.interval_s * 1e6)
        return CommandResult.ok(), [self._mav.message_interval_encode(msg_id, interval_us)]

    def _cmd_request_message(self, p: tuple[float, ...]) -> tuple[CommandResult, list]:
        msg_id = _as_int(p[0])
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return CommandResult.ok(), [self._autopilot_version_msg()]
        if msg_id is None:
            return CommandResult.refused(f"param1 {p[0]} is not a message id"), []
        if msg_id not in self._builders:
            cmd = mavlink.MAV_CMD_REQUEST_MESSAGE
            return self._deny_message(cmd, msg_id, "cannot be requested"), []
        msg = self._builders[msg_id](self._vehicle.status(), self._origin)
        if msg is None and msg_id != mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            cmd, failed = mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_FAILED
            return self._deny_message(cmd, msg_id, "has no data yet", failed), []
        # No battery: accepted with nothing sent, as ArduSub with no battery monitor does.
        return CommandResult.ok(), [] if msg is None else [msg]

    def _cmd_capabilities(self, _p: tuple[float, ...]) -> tuple[CommandResult, list]:
        return CommandResult.ok(), [self._autopilot_version_msg()]

    def _cmd_get_home_position(self, _p: tuple[float, ...]) -> tuple[CommandResult, list]:
        return CommandResult.ok(), [home_position_msg(self._mav, self._vehicle.status())]

    def _on_set_mode(self, msg: Message) -> None:
        # Acknowledged as ArduPilot does: a COMMAND_ACK whose command is SET_MODE's id, 11.
        if not self._for_us(msg.target_system):
            return
        result = self._set_mode(msg.base_mode, msg.custom_mode)
        self._ack(msg, mavlink.MAVLINK_MSG_ID_SET_MODE, result)
        if not result.accepted:
            self._send_text(mavlink.MAV_SEVERITY_WARNING, f"SET_MODE: {result.reason}")

    def _on_manual_control(self, msg: Message) -> None:
        # As ArduSub: addressed to this vehicle, and only from the ground station it follows.
        if msg.target != self._sysid or msg.get_srcSystem() != self._params.get("SYSID_MYGCS"):
            self._not_for_us += 1
            return
        self._vehicle.manual_control(msg.x, msg.z, msg.s, msg.enabled_extensions)

    def _on_system_time(self, msg: Message) -> None:
        # A ground station's clock sets the vehicle's (ArduPilot's RTC takes it, 0 ignored).
        if _UNIX_2015_US <= msg.time_unix_usec < _UNIX_2100_US:
            self._set_unix_time(msg.time_unix_usec)

    def _set_unix_time(self, unix_usec: int) -> None:
        self._unix_offset_us = unix_usec - round(self._now_s * 1e6)

    # depth targets
    def _on_target_global(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            return  # no altitude in it; this vehicle has nothing else to track
        if msg.coordinate_frame not in _GLOBAL_FRAMES:
            self._refuse_target(f"frame {msg.coordinate_frame} not supported")
            return
        # The surface is both mean sea level and home: alt is -depth in every global frame.
        self._set_depth(-msg.alt)

    def _on_target_local(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            return
        if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED:
            self._set_depth(msg.z)
        elif msg.coordinate_frame in _LOCAL_OFFSET_FRAMES:
            # Offsets from the current position, z down (ArduPilot's reading of these frames).
            self._set_depth(ft_to_m(self._vehicle.status().depth_ft) + msg.z)
        else:
            self._refuse_target(f"frame {msg.coordinate_frame} not supported")

    def _set_depth(self, depth_m: float) -> None:
        if not math.isfinite(depth_m):
            self._refuse_target(f"depth {depth_m} m is not finite")
            return
        if abs(depth_m) > PHYSICAL_DEPTH_LIMIT_M:
            self._refuse_target(f"depth {depth_m:.3g} m is not a depth in the sea")
            return
        result = self._vehicle.set_depth_target(m_to_ft(depth_m))
        if not result.accepted:
            self._refuse_target(f"{depth_m:.2f} m: {result.reason}")

    def _refuse_target(self, reason: str) -> None:
        self._send_text(mavlink.MAV_SEVERITY_WARNING, f"Depth target refused: {reason}")

    # parameters
    def _on_param_request_list(self, msg: Message) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            self._param_queues[self._origin] = deque(range(self._params.count))

    def _on_param_request_read(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            index = msg.param_index
        elif msg.param_id in self._params:
            index = self._params.index_of(msg.param_id)
        else:
            index = -1
        if 0 <= index < self._params.count:
            self._reply(self._param_value_msg(index))
        else:
            # ArduPilot does not answer a read of an unknown parameter either.
            self._unhandled["PARAM_REQUEST_READ of an unknown parameter"] += 1

    def _on_param_set(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = msg.param_id
        if name not in self._params:
            self._send_text(mavlink.MAV_SEVERITY_WARNING, f"Unknown parameter {name}")
            return
        spec = self._params.spec(name)
        refusal = param_type_refusal(spec, msg.param_type, msg.param_value)
        if refusal is not None:
            # Answered as ArduPilot answers a denied write: the value in force, and a text.
            self._reply(self._param_value_msg(self._params.index_of(name)))
            self._send_text(mavlink.MAV_SEVERITY_WARNING, f"Param write denied ({name}): {refusal}")
            return
        result = self._params.set(name, _from_float32(spec, msg.param_value))
        value = self._param_value_msg(self._params.index_of(name))
        if result.accepted:
            self._send(value)  # every ground station sees the change
        else:
            self._reply(value)
            self._send_text(mavlink.MAV_SEVERITY_WARNING, result.reason)

    # old ground stations and mission clients
    def _on_request_data_stream(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL:
            ids = [i for group in _DATA_STREAM_GROUPS.values() for i in group]
        else:
            ids = list(_DATA_STREAM_GROUPS.get(msg.req_stream_id, ()))
        on = msg.start_stop != 0 and msg.req_message_rate > 0
        rate = min(float(msg.req_message_rate), self._config.max_stream_hz)
        streams = self._asker_streams()
        for msg_id in ids:
            if msg_id in streams:  # MISSION_CURRENT only with the mission protocol
                streams[msg_id].interval_s = 1.0 / rate if on else None
                streams[msg_id].due_s = -math.inf

    def _on_timesync(self, msg: Message) -> None:
        # A request has tc1 = 0; the answer echoes ts1 with the vehicle's clock in ns (as
        # ArduPilot's GCS_MAVLINK::handle_timesync). In lockstep that clock is simulation
        # time, so the answer also tells the sender that everything it sent before the
        # request has been handled (the runner's ground station relies on it).
        # At boot (t = 0 in lockstep) the answer says 1 ns: tc1 = 0 would make it a request.
        if msg.tc1 == 0:
            self._reply(self._mav.timesync_encode(max(round(self._now_s * 1e9), 1), msg.ts1))

    def _on_mission(self, msg: Message) -> None:
        if self._missions is not None and self._for_us(msg.target_system, msg.target_component):
            self._send_output(self._missions.handle(msg, self._now_s, self._origin))

    def _cmd_mission_current(self, p: tuple[float, ...]) -> tuple[CommandResult, list]:
        seq = _as_int(p[0])
        if seq is None or not 0 <= seq <= _UINT16_MAX:
            return CommandResult.refused(f"param1 {p[0]} is not an item number"), []
        assert self._missions is not None
        current = self._missions.set_current(seq)
        if current is None:
            return CommandResult.refused(f"no item {seq}", mavlink.MAV_RESULT_FAILED), []
        return CommandResult.ok(), [current]

    def _send_output(self, out: Output) -> None:
        for reply in out.messages:
            self._send(reply, out.link)
        for msg in out.broadcast:
            self._send(msg)
        for severity, text in out.texts:
            self._send_text(severity, text)

    def _on_mission_request_list(self, msg: Message) -> None:
        # No missions: an empty list lets a ground station finish its start-up download.
        if self._for_us(msg.target_system, msg.target_component):
            self._reply(
                self._mav.mission_count_encode(
                    msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
                )
            )


def _is_mavlink1(msg: Message) -> bool:
    """The message came in a MAVLink 1 frame (start marker 0xFE)."""
    buf = msg.get_msgbuf()
    return bool(buf) and buf[0] == mavlink.PROTOCOL_MARKER_V1


def _from_float32(spec: ParamSpec, value: float) -> float:
    """A PARAM_SET value as meant: a float32 rounding of a range bound is that bound.

    PARAM_SET carries a float32, so a ground station setting e.g. the maximum
    0.3 sends 0.30000001192..., just outside the range.
    """
    for bound in (spec.minimum, spec.maximum):
        if math.isclose(value, bound, rel_tol=2.0**-23, abs_tol=0.0):
            return bound
    return value
