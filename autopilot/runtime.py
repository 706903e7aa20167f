"""The vehicle runtime: the control core on real transports (CAN, sensor link, ground station).

One ``AutopilotRuntime`` is the autopilot process: it owns

- the control core (``autopilot.core.DepthAutopilot``), rebuilt in parts when a
  parameter changes;
- the arming/mode/failsafe machine (``autopilot.modes.ModeMachine``);
- the parameter registry with every tunable of the core and the runtime
  (``TUNABLES``), served to ground stations by ``autopilot.gcs_link.GcsLink``;
- the vehicle CAN (``VehicleCan``): PLANE_CMD every tick, TRIM_CMD at its DBC
  cycle, the autopilot heartbeat; the servos' and the pump's status frames in,
  through a ``FrameValidator`` (rejections counted);
- the sensor link (udpin; ``hil.sensor_link.SensorDecoder``) and the
  ground-station link (udpout to 127.0.0.1:14550 by default).

Nothing in ``autopilot`` imports the plant simulator: the same runtime drives
real servos on a real bus. (``hil.sensor_link`` still imports two plant_sim
modules for its type hints; they belong under TYPE_CHECKING there.) Nothing
received can stop the loop: bad frames, packets and values are counted
(``status_report``) and the loop goes on.

Clocks (``AutopilotProcessConfig.clock``):

- ``lockstep``: each HIL_SENSOR is one tick at its ``time_usec`` (the autopilot
  clock). Before the tick the runtime waits (bounded by
  ``lockstep_status_wait_s`` of wall time) for the BOW_STATUS and STERN_STATUS
  frames the plant sent by then (floor(t / 20 ms) + 1 of each from t = 0), so a
  run reads the same values every time. A servo that misses the wait is not
  waited for again until it sends again (counted in ``status_wait_timeouts``).
- ``realtime``: ``hil.clock.RealTimeScheduler`` at ``core.rate_hz``; each tick
  takes the latest sensor values that arrived (none: the estimator predicts, and
  stale sensors fail their health timeouts).

Per tick: parameter changes are installed, the sample's freshness is noted, the
mode machine ticks (auto-arm, failsafes, mission), its decisions are applied,
the core ticks with the servos' measured angles and tank content, then TRIM_CMD
(when due), PLANE_CMD and the heartbeat go out, and the GCS link is serviced.

Units: internal (ft, slug, rad, s); the DBC's deg convert through hil.units.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Final, Literal, get_args

import can
import numpy as np

from autopilot import vehicle
from autopilot.core import AutopilotConfig, AutopilotOutput, CoreParts, DepthAutopilot
from autopilot.depth_control import CONTROLLER_KINDS
from autopilot.gcs_link import (
    CommandResult,
    GcsConfig,
    GcsLink,
    SensorState,
    VehicleSensors,
    VehicleStatus,
)
from autopilot.guidance import DepthEnvelopeError
from autopilot.modes import (
    INFO,
    MODE_MANUAL,
    MODES,
    WARNING,
    Health,
    MissionItem,
    ModeMachine,
    ServoReport,
    Snapshot,
)
from autopilot.params import ParameterError, ParameterRegistry, ParamKind, ParamSpec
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
from hil.can_transport import CanConfig, open_bus
from hil.clock import RealTimeScheduler, TickSchedule
from hil.config import from_mapping, load_toml
from hil.mavlink import MavEndpoint, UdpLinkConfig
from hil.sensor_link import SensorDecoder, SensorSample
from hil.tlog import TlogWriter, wall_clock_usec
from hil.units import deg_to_rad, rad_to_deg

log = logging.getLogger(__name__)

ClockKind = Literal["lockstep", "realtime"]

#: The process's control rate; AutopilotConfig's own default stays as it is.
PROCESS_RATE_HZ: Final = 50.0
SENSOR_PORT: Final = 14560
GCS_PORT: Final = 14550

_US_PER_S: Final = 1_000_000
_PLANE_STATUS: Final = {"bow": BOW_STATUS, "stern": STERN_STATUS}
_STATUS_CYCLE_US: Final = round(cycle_time_s(BOW_STATUS) * _US_PER_S)
#: A servo reports CmdTimeoutFailsafe from its start until its first command; only a
#: timeout reported this long after the first PLANE_CMD went out is a fault, s.
_TIMEOUT_GRACE_S: Final = command_timeout_s(PLANE_CMD) + cycle_time_s(BOW_STATUS)
#: Frames read per drain at most, so a flooded bus cannot stall a tick.
_MAX_DRAIN: Final = 1000
_TICK_HISTORY: Final = 10_000


def _signal_range(name: str, signal: str) -> tuple[float, float]:
    sig = message(name).get_signal_by_name(signal)
    return float(sig.minimum), float(sig.maximum)


_PLANE_CMD_DEG: Final = _signal_range(PLANE_CMD, "BowAngleCmd")  # SternAngleCmd's too
_TANK_CMD_SLUG: Final = _signal_range(TRIM_CMD, "TankContentCmd")

#: Core telemetry -> NAMED_VALUE_FLOAT name (<= 10 characters), internal units.
NAMED_VALUES: Final[Mapping[str, str]] = MappingProxyType(
    {
        "s_0": "s_0",
        "s_1": "s_1",
        "rf_0": "rf_0",
        "rf_1": "rf_1",
        "k_0": "k_0",
        "k_1": "k_1",
        "fault": "fault",
        "depth_err_ft": "depth_err",
        "depth_error_ft": "depth_err",
        "pitch_err_rad": "pitch_err",
        "pitch_error_rad": "pitch_err",
        "depth_ref_ft": "depth_ref",
        "tank_cmd_slug": "tank_cmd",
    }
)

DISTURBANCE_DETECTED: Final = "Disturbance detected: reconfigured"
DISTURBANCE_CLEARED: Final = "Disturbance cleared: nominal gains"


# -- configuration ----------------------------------------------------------------------------
@dataclass(frozen=True)
class SensorTimeouts:
    """Silence after which a sensor or actuator counts as unhealthy, s (autopilot clock).

    Defaults: depth and attitude 0.5 s (25 ticks at 50 Hz); plane servos 0.1 s
    (5 of their 20 ms status cycles, the DBC's command timeout rule); pump 0.5 s
    (5 of its 100 ms cycles).
    """

    depth_s: float = 0.5
    attitude_s: float = 0.5
    servo_s: float = 0.1
    pump_s: float = 0.5

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"timeouts.{f.name} must be a positive number of s, got {value!r}")


def _default_core() -> AutopilotConfig:
    return AutopilotConfig(rate_hz=PROCESS_RATE_HZ)


@dataclass(frozen=True)
class AutopilotProcessConfig:
    """The autopilot process, as its TOML file describes it (every field has a default).

    ``core.rate_hz`` defaults to 50 Hz here (``config_from_mapping`` keeps that
    default when a [core] table leaves it out). ``initial_mode`` is an ArduSub
    mode number of ``autopilot.modes.MODES``; ``auto_arm`` arms at the first tick
    whose arming checks pass. ``mission`` is AUTO's list of {time_s, depth_ft}
    (autopilot clock, strictly increasing). The vehicle's MAVLink ids are
    ``gcs_link.source_system`` / ``source_component`` (1, 1).
    ``lockstep_status_wait_s``: wall-clock bound of the wait for the servos'
    status frames before a lockstep tick. ``param_file``: a MAVProxy-style parameter
    file (``NAME VALUE`` lines) applied at start, after the configuration: the way
    to set the parameters that have no configuration field (FS_GCS_ENABLE...).
    Log paths: None = not written.
    """

    core: AutopilotConfig = field(default_factory=_default_core)
    clock: ClockKind = "realtime"
    can: CanConfig = field(default_factory=CanConfig)
    sensor_link: UdpLinkConfig = field(
        default_factory=lambda: UdpLinkConfig(role="udpin", port=SENSOR_PORT)
    )
    gcs_link: UdpLinkConfig = field(
        default_factory=lambda: UdpLinkConfig(role="udpout", port=GCS_PORT)
    )
    gcs: GcsConfig = field(default_factory=GcsConfig)
    mission: tuple[MissionItem, ...] = ()
    auto_arm: bool = False
    initial_mode: int = MODE_MANUAL
    timeouts: SensorTimeouts = field(default_factory=SensorTimeouts)
    lockstep_status_wait_s: float = 1.0
    gcs_tlog: str | None = None
    sensor_tlog: str | None = None
    status_path: str | None = None
    param_file: str | None = None

    def __post_init__(self) -> None:
        if self.clock not in get_args(ClockKind):
            raise ValueError(f"clock must be one of {get_args(ClockKind)}, got {self.clock!r}")
        if self.sensor_link.role != "udpin":
            raise ValueError("sensor_link.role must be udpin: the plant sends to the autopilot")
        if not (math.isfinite(self.lockstep_status_wait_s) and self.lockstep_status_wait_s > 0):
            raise ValueError(
                f"lockstep_status_wait_s must be positive, got {self.lockstep_status_wait_s!r}"
            )
        ModeMachine(self.mission, self.initial_mode)  # validates the mission and the mode


def config_from_mapping(data: Mapping[str, Any]) -> AutopilotProcessConfig:
    """The process configuration from a TOML table; ``core.rate_hz`` defaults to 50 Hz."""
    table = dict(data)
    core = table.get("core", {})
    if isinstance(core, Mapping) and "rate_hz" not in core:
        table["core"] = {**core, "rate_hz": PROCESS_RATE_HZ}
    return from_mapping(AutopilotProcessConfig, table)


def load_config(path: str | Path | None) -> AutopilotProcessConfig:
    """The configuration in the TOML file ``path``; None: the embedded defaults."""
    return AutopilotProcessConfig() if path is None else config_from_mapping(load_toml(path))


# -- tunables ---------------------------------------------------------------------------------
PathPart = str | int


def get_path(obj: Any, path: tuple[PathPart, ...]) -> Any:
    """The value at ``path`` (attribute names, tuple indexes) inside ``obj``."""
    for part in path:
        obj = obj[part] if isinstance(part, int) else getattr(obj, part)
    return obj


def replace_path(obj: Any, path: tuple[PathPart, ...], value: Any) -> Any:
    """A copy of the frozen ``obj`` with ``value`` at ``path``; every level re-validates."""
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(head, int):
        items = list(obj)
        items[head] = replace_path(items[head], rest, value)
        return tuple(items)
    return dataclasses.replace(obj, **{head: replace_path(getattr(obj, head), rest, value)})


@dataclass(frozen=True)
class Tunable:
    """A parameter bound to a field of AutopilotProcessConfig (``path``).

    ``labels``: an enum's values 0, 1, ... name these configuration strings.
    ``restart``: the change is stored but takes effect when the process restarts.
    The component it rebuilds is ``path[1]`` for the core's parts, else ``path[0]``.
    """

    name: str
    path: tuple[PathPart, ...]
    minimum: float
    maximum: float
    unit: str = ""
    description: str = ""
    kind: ParamKind = "float"
    labels: tuple[str, ...] = ()
    restart: bool = False

    @property
    def component(self) -> str:
        part = self.path[1] if self.path[0] == "core" and len(self.path) > 2 else self.path[0]
        return str(part)

    def read(self, config: AutopilotProcessConfig) -> float:
        """The parameter value of the configured field."""
        value = get_path(config, self.path)
        if self.labels:
            if value not in self.labels:
                raise ParameterError(f"{self.name}: {value!r} is not one of {self.labels}")
            return float(self.labels.index(value))
        return float(value)

    def to_config(self, value: float) -> Any:
        """The field value of a parameter value."""
        if self.labels:
            return self.labels[int(value)]
        if self.kind == "bool":
            return bool(value)
        return int(value) if self.kind == "int" else float(value)

    def spec(self, config: AutopilotProcessConfig) -> ParamSpec:
        choices = dict(enumerate(self.labels)) if self.labels else None
        return ParamSpec(
            self.name,
            self.read(config),
            self.minimum,
            self.maximum,
            kind="enum" if self.labels else self.kind,
            unit=self.unit,
            description=self.description,
            choices=choices,
        )


def _enum(name: str, path: tuple[PathPart, ...], labels: tuple[str, ...], what: str) -> Tunable:
    return Tunable(
        name, path, 0, len(labels) - 1, description=f"{what}: {', '.join(labels)}", labels=labels
    )


def _channels(
    name: str,
    path: tuple[PathPart, ...],
    bounds: tuple[tuple[float, float], tuple[float, float]],
    units: tuple[str, str],
    what: str,
) -> tuple[Tunable, ...]:
    """The heave (_H, index 0) and pitch-rate (_Q, index 1) entries of a per-channel pair."""
    return tuple(
        Tunable(f"{name}_{ch}", (*path, i), lo, hi, unit, f"{what}, {label} channel")
        for i, (ch, label, (lo, hi), unit) in enumerate(
            zip("HQ", ("heave", "pitch-rate"), bounds, units, strict=True)
        )
    )


_CTRL: Final = ("core", "control")
_SMC: Final = (*_CTRL, "smc")
_PID: Final = (*_CTRL, "pid")
_LQI: Final = (*_CTRL, "lqi")
_STC: Final = (*_CTRL, "self_tuning")
_GUID: Final = ("core", "guidance")
_TRIM: Final = ("core", "trim")
_EST: Final = ("core", "estimator")
_TMO: Final = ("timeouts",)

#: Every tunable, in registration (index) order. Names <= 16 characters, ArduPilot style.
TUNABLES: Final[tuple[Tunable, ...]] = (
    _enum("CTRL_TYPE", (*_CTRL, "kind"), CONTROLLER_KINDS, "Depth/pitch controller"),
    # Sliding-mode controllers on (5.1): surfaces (5.5), law (5.8)/(5.14), observer (5.2)-(5.4).
    *_channels(
        "SMC_LAM",
        (*_SMC, "lambda_diag"),
        ((0.0, 5.0), (0.0, 5.0)),
        ("1/s", "1/s"),
        "SMC surface slope Lambda (5.5)",
    ),
    *_channels(
        "SMC_PHI",
        (*_SMC, "phi"),
        ((1e-5, 1.0), (1e-7, 0.1)),
        ("ft/s", "rad/s"),
        "SMC boundary-layer width",
    ),
    *_channels(
        "SMC_K",
        (*_SMC, "k_nom"),
        ((0.0, 1.0), (0.0, 0.01)),
        ("ft/s^2", "rad/s^2"),
        "SMC nominal corrective gain k",
    ),
    *_channels(
        "SMC_ETA",
        (*_SMC, "eta"),
        ((1e-6, 1.0), (1e-8, 0.01)),
        ("ft/s^2", "rad/s^2"),
        "SMC approach-1 margin eta (5.8)",
    ),
    _enum("SMC_SWITCH", (*_SMC, "switching"), ("sign", "sat", "tanh"), "SMC switching function"),
    _enum(
        "SMC_RECONF",
        (*_SMC, "reconfigure"),
        ("on_detection", "always"),
        "Approach 2: disturbance estimate in the law",
    ),
    _enum(
        "SMC_INTEGRAL",
        (*_SMC, "integral"),
        ("internal", "measured"),
        "SMC surface integral",
    ),
    Tunable(
        "OBS_POLE1", (*_SMC, "observer_poles", 0), -20.0, -0.01, "1/s", "Observer (5.2) pole 1"
    ),
    Tunable(
        "OBS_POLE2", (*_SMC, "observer_poles", 1), -20.0, -0.01, "1/s", "Observer (5.2) pole 2"
    ),
    Tunable(
        "OBS_TAU_MIN",
        (*_SMC, "min_tau_f_s"),
        0.0,
        60.0,
        "s",
        "Extraction (5.4) low-pass: shortest time constant",
    ),
    Tunable(
        "OBS_TAU_PER",
        (*_SMC, "extraction_filter_periods"),
        0.0,
        20.0,
        "",
        "Extraction low-pass, in wave periods of TRIM_SEA_STATE",
    ),
    Tunable(
        "SMC_WAVE_PER",
        (*_SMC, "wave_filter_periods"),
        0.0,
        10.0,
        "",
        "SMC wave filter, in wave periods of TRIM_SEA_STATE",
    ),
    *_channels(
        "RES_THR",
        (*_SMC, "residual_thresholds"),
        ((1e-6, 1.0), (1e-8, 0.1)),
        ("ft/s", "rad/s"),
        "Residual threshold (3.19)",
    ),
    Tunable(
        "RES_ON_N",
        (*_SMC, "on_samples"),
        1,
        1000,
        kind="int",
        description="Ticks over the threshold that declare a disturbance",
    ),
    Tunable(
        "RES_OFF_N",
        (*_SMC, "off_samples"),
        1,
        10000,
        kind="int",
        description="Ticks under the threshold that clear it",
    ),
    # Successive-loop PID baseline.
    Tunable("PID_THETA_MAX", (*_PID, "theta_max_deg"), 0.5, 30.0, "deg", "PID pitch command limit"),
    Tunable("PID_PIT_ZETA", (*_PID, "pitch_damping"), 0.1, 5.0, "", "PID pitch-loop damping"),
    Tunable("PID_BW_RATIO", (*_PID, "bandwidth_ratio"), 1.0, 20.0, "", "PID pitch/depth bandwidth"),
    Tunable(
        "PID_DRATE_GAIN",
        (*_PID, "depth_rate_gain"),
        0.0,
        10.0,
        "",
        "PID depth-rate feedback (ft/s per ft/s)",
    ),
    Tunable("PID_DEP_ZETA", (*_PID, "depth_damping"), 0.1, 5.0, "", "PID depth-loop damping"),
    Tunable(
        "PID_ACT_TAU",
        (*_PID, "actuator_time_constant_s"),
        0.0,
        5.0,
        "s",
        "PID design: plane servo time constant",
    ),
    Tunable(
        "PID_ANTIWINDUP", (*_PID, "anti_windup"), 0, 1, kind="bool", description="PID anti-windup"
    ),
    # LQI baseline (Bryson maxima).
    Tunable("LQI_DEP_ERR", (*_LQI, "max_depth_error_ft"), 0.01, 50.0, "ft", "LQI max depth error"),
    Tunable(
        "LQI_PIT_ERR", (*_LQI, "max_pitch_error_deg"), 0.01, 20.0, "deg", "LQI max pitch error"
    ),
    Tunable(
        "LQI_W_ERR", (*_LQI, "max_heave_rate_error_ft_s"), 0.01, 5.0, "ft/s", "LQI max heave error"
    ),
    Tunable(
        "LQI_Q_ERR",
        (*_LQI, "max_pitch_rate_error_deg_s"),
        0.01,
        20.0,
        "deg/s",
        "LQI max pitch-rate error",
    ),
    Tunable("LQI_INT_TIME", (*_LQI, "integral_time_s"), 0.1, 600.0, "s", "LQI integral horizon"),
    Tunable(
        "LQI_ANTIWINDUP", (*_LQI, "anti_windup"), 0, 1, kind="bool", description="LQI anti-windup"
    ),
    # Self-tuning (RLS) comparison.
    Tunable("STC_FORGET", (*_STC, "forgetting"), 0.8, 1.0, "", "RLS forgetting factor"),
    *_channels(
        "STC_LAM",
        (*_STC, "surface_slopes"),
        ((1e-3, 5.0), (1e-3, 5.0)),
        ("1/s", "1/s"),
        "Self-tuning surface slope",
    ),
    *_channels(
        "STC_K",
        (*_STC, "corrective_gain"),
        ((1e-6, 1.0), (1e-8, 0.01)),
        ("ft/s^2", "rad/s^2"),
        "Self-tuning corrective gain",
    ),
    *_channels(
        "STC_PHI",
        (*_STC, "boundary_layer"),
        ((1e-5, 1.0), (1e-7, 0.1)),
        ("ft/s", "rad/s"),
        "Self-tuning boundary layer",
    ),
    Tunable(
        "STC_FILT_TAU",
        (*_STC, "filter_time_constant_s"),
        0.05,
        20.0,
        "s",
        "Self-tuning state-variable filter",
    ),
    Tunable(
        "STC_FLT_DRIFT",
        (*_STC, "fault_drift_threshold"),
        0.01,
        10.0,
        "",
        "Self-tuning fault flag: relative parameter drift",
    ),
    Tunable(
        "STC_FLT_PERS",
        (*_STC, "fault_persistence"),
        1,
        1000,
        kind="int",
        description="Self-tuning fault flag: ticks of drift that raise it",
    ),
    # Guidance: rate/accel-limited depth target filter and the depth envelope.
    Tunable("GUID_SPD_MAX", (*_GUID, "max_speed_ft_s"), 0.01, 5.0, "ft/s", "Max depth rate"),
    Tunable(
        "GUID_ACC_MAX", (*_GUID, "max_accel_ft_s2"), 1e-4, 0.5, "ft/s^2", "Max depth acceleration"
    ),
    Tunable("GUID_DEPTH_MIN", (*_GUID, "min_depth_ft"), 0.0, 1000.0, "ft", "Envelope: shallowest"),
    Tunable("GUID_DEPTH_MAX", (*_GUID, "max_depth_ft"), 0.0, 1000.0, "ft", "Envelope: deepest"),
    Tunable(
        "GUID_APPR_GAIN",
        (*_GUID, "approach_gain_per_s"),
        0.01,
        5.0,
        "1/s",
        "Final approach gain",
    ),
    Tunable(
        "GUID_BRAKE_FRAC",
        (*_GUID, "braking_fraction"),
        0.05,
        1.0,
        "",
        "Braking at this fraction of the max acceleration",
    ),
    _enum(
        "GUID_ENVELOPE",
        (*_GUID, "out_of_envelope"),
        ("clip", "raise"),
        "Target outside the envelope: clip or refuse",
    ),
    # Trim tank.
    _enum("TRIM_MODE", (*_TRIM, "mode"), ("none", "a_priori", "adaptive"), "Trim tank"),
    Tunable(
        "TRIM_SEA_STATE",
        (*_TRIM, "sea_state"),
        0,
        6,
        kind="int",
        description="Expected sea state (Table 2.3's mean load)",
    ),
    Tunable(
        "TRIM_TAU", (*_TRIM, "time_constant_s"), 1.0, 7200.0, "s", "Adaptive trim time constant"
    ),
    Tunable("TRIM_LIMIT", (*_TRIM, "limit_slug"), 1.0, 3000.0, "slug", "Tank content limit"),
    # State estimator.
    _enum("EST_TYPE", (*_EST, "kind"), ("kalman", "pass_through"), "State estimator"),
    Tunable("EST_NSE_DEPTH", (*_EST, "depth_noise_ft"), 1e-4, 5.0, "ft", "Depth noise (1 sigma)"),
    Tunable("EST_NSE_PITCH", (*_EST, "pitch_noise_rad"), 1e-5, 0.1, "rad", "Pitch noise"),
    Tunable(
        "EST_NSE_QRATE", (*_EST, "pitch_rate_noise_rad_s"), 1e-5, 0.1, "rad/s", "Pitch-rate noise"
    ),
    Tunable(
        "EST_NSE_HEAVE", (*_EST, "heave_velocity_noise_ft_s"), 1e-4, 1.0, "ft/s", "Heave noise"
    ),
    Tunable(
        "EST_PN_W", (*_EST, "heave_accel_noise"), 1e-7, 1.0, "ft/s^2/rtHz", "Heave model noise"
    ),
    Tunable(
        "EST_PN_Q", (*_EST, "pitch_accel_noise"), 1e-9, 0.1, "rad/s^2/rtHz", "Pitch model noise"
    ),
    Tunable(
        "EST_DIST_W",
        (*_EST, "heave_disturbance_rate"),
        1e-6,
        1.0,
        "ft/s^3/rtHz",
        "Heave load random walk",
    ),
    Tunable(
        "EST_DIST_Q",
        (*_EST, "pitch_disturbance_rate"),
        1e-8,
        0.1,
        "rad/s^3/rtHz",
        "Pitch load random walk",
    ),
    # The core and the runtime.
    Tunable(
        "LOOP_RATE",
        ("core", "rate_hz"),
        1.0,
        500.0,
        "Hz",
        "Control loop rate; takes effect at restart",
        restart=True,
    ),
    Tunable(
        "WATER_DENSITY",
        ("core", "water_density_kg_m3"),
        950.0,
        1090.0,
        "kg/m^3",
        "Water density for depth from pressure",
    ),
    Tunable(
        "BARO_GND_PRESS",
        ("core", "surface_pressure_pa"),
        80000.0,
        120000.0,
        "Pa",
        "Pressure at the surface",
    ),
    Tunable("FS_DEPTH_TMO", (*_TMO, "depth_s"), 0.02, 10.0, "s", "Depth sensor silence: unhealthy"),
    Tunable("FS_ATT_TMO", (*_TMO, "attitude_s"), 0.02, 10.0, "s", "Attitude silence: unhealthy"),
    Tunable("FS_SERVO_TMO", (*_TMO, "servo_s"), 0.02, 5.0, "s", "Servo status silence: unhealthy"),
    Tunable("FS_PUMP_TMO", (*_TMO, "pump_s"), 0.1, 10.0, "s", "Pump status silence: unhealthy"),
)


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

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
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
        ``time_usec`` have arrived, or ``wait_s`` of wall time has passed."""
        due = time_usec // _STATUS_CYCLE_US + 1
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
            self.bus.send(self._encoder.encode(name, values))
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


# -- the runtime --------------------------------------------------------------------------------
def _finite_or_none(value: Any) -> Any:
    """JSON without NaN: non-finite floats become null, recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(v) for v in value]
    return value


class AutopilotRuntime:
    """The autopilot process's vehicle (implements ``autopilot.gcs_link.GcsVehicle``).

    Construction binds the sensor port, opens the GCS link and joins the CAN bus;
    ``run()`` loops until ``stop()``; ``close()`` (or leaving the context) writes
    the status file and releases everything. ``run_once`` is one lockstep step,
    for callers (tests) that drive the loop themselves.
    """

    def __init__(self, config: AutopilotProcessConfig | None = None) -> None:
        self.config = config or AutopilotProcessConfig()
        cfg = self.config
        #: The configuration as the parameters have set it (LOOP_RATE: the next start's).
        self.settings = cfg
        self.core = DepthAutopilot(cfg.core)
        self.modes = ModeMachine(cfg.mission, cfg.initial_mode, cfg.auto_arm)
        self.params = ParameterRegistry()
        self._timeouts = cfg.timeouts
        self._pending: CoreParts | None = None
        self._events: list[tuple[int, str]] = []
        self._register_tunables()

        self._now_s = 0.0
        self._last_sample_usec: int | None = None
        self._output: AutopilotOutput | None = None
        self._depth_hat = 0.0
        self._depth_started = False
        self._last_pressure_pa: float | None = None
        self._last_depth_s: float | None = None
        self._last_attitude_s: float | None = None
        self._planes_sent = np.zeros(2)
        self._engaged = False
        self._fault_flag = False
        self._stop = False
        self._closed = False
        self._scheduler: RealTimeScheduler | None = None
        self._tick_s: deque[float] = deque(maxlen=_TICK_HISTORY)
        self.ticks = 0
        self.tick_errors = 0
        self.stale_samples = 0

        self._tlogs: list[TlogWriter] = []
        self._endpoints: list[MavEndpoint] = []
        self._bus: can.BusABC | None = None
        try:
            self.sensor_endpoint = self._endpoint(cfg.sensor_link, cfg.sensor_tlog)
            self.gcs_endpoint = self._endpoint(cfg.gcs_link, cfg.gcs_tlog)
            self._bus = open_bus(cfg.can)
        except BaseException:
            self.close()
            raise
        self.can = VehicleCan(self._bus)
        self.decoder = SensorDecoder()
        self.gcs = GcsLink(self.gcs_endpoint, self, cfg.gcs, on_gcs_failsafe=self._on_gcs_failsafe)
        if cfg.param_file is not None:
            self._load_param_file(cfg.param_file)

    def _endpoint(self, link: UdpLinkConfig, tlog_path: str | None) -> MavEndpoint:
        tlog = None
        if tlog_path is not None:
            # Lockstep logs carry the simulation clock, so two runs give identical files.
            clock = self._now_usec if self.config.clock == "lockstep" else wall_clock_usec
            tlog = TlogWriter(tlog_path, clock_usec=clock)
            self._tlogs.append(tlog)
        endpoint = MavEndpoint.from_config(link, tlog)
        self._endpoints.append(endpoint)
        return endpoint

    def _now_usec(self) -> int:
        return round(self._now_s * _US_PER_S)

    # -- parameters ---------------------------------------------------------------------------
    def _register_tunables(self) -> None:
        for tunable in TUNABLES:
            try:
                spec = tunable.spec(self.config)
            except ParameterError as exc:
                where = ".".join(str(p) for p in tunable.path)
                raise ParameterError(f"configuration {where}: {exc}") from None
            self.params.register(spec, lambda value, t=tunable: self._on_param(t, value))

    def _load_param_file(self, path: str) -> None:
        """Apply the parameter file ``path`` at start; a line that cannot be applied is a
        start-up error."""
        try:
            problems = self.params.load(path)
        except ParameterError:
            self.close()
            raise
        if problems:
            self.close()
            raise ParameterError(f"{path}: " + "; ".join(str(p) for p in problems))
        # Nothing has run yet: build the core as the parameters say (LOOP_RATE included).
        self.core = DepthAutopilot(self.settings.core)
        self._timeouts = self.settings.timeouts
        self._pending = None
        self._events.clear()  # "takes effect at restart": this is the start

    def _on_param(self, tunable: Tunable, value: float) -> None:
        """Validate a parameter change against the whole configuration and build what it
        changes; the new parts are installed at the next tick. ValueError refuses it."""
        try:
            settings = replace_path(self.settings, tunable.path, tunable.to_config(value))
            parts = None if tunable.restart else self.core.build_parts(settings.core)
        except Exception as exc:  # any failure to build is a refusal with its reason
            raise ValueError(str(exc) or type(exc).__name__) from exc
        self.settings = settings
        if parts is not None:
            # Built against the installed core, so it holds every change since the last tick.
            self._pending = parts
        if tunable.restart:
            self._event(
                WARNING, f"{tunable.name} {value:g} {tunable.unit}: takes effect at restart"
            )

    def _install_pending(self) -> None:
        """Install the parts rebuilt since the last tick (DepthAutopilot.install)."""
        if self._pending is None:
            return
        parts, self._pending = self._pending, None
        self._timeouts = self.settings.timeouts
        if parts.controller is not None:
            self._set_fault_flag(False)
        self.core.install(parts)
        log.info("installed a new configuration")

    # -- GcsVehicle -----------------------------------------------------------------------------
    def arm(self, arm: bool, force: bool) -> CommandResult:
        result = self.modes.arm(arm, force, self._snapshot())
        self._sync()
        return result

    def set_mode(self, custom_mode: int) -> CommandResult:
        result = self.modes.set_mode(custom_mode, self._snapshot())
        self._sync()
        return result

    def set_depth_target(self, depth_ft: float) -> CommandResult:
        """A ground station's depth target (ft): ALT_HOLD and armed only; through the
        guidance's envelope (clipped or refused, GUID_ENVELOPE) and rate limits."""
        allowed = self.modes.depth_target_check()
        if not allowed.accepted:
            return allowed
        try:
            accepted = self.core.set_depth_target(depth_ft)
        except (DepthEnvelopeError, ValueError) as exc:
            return CommandResult.refused(str(exc))
        note = " (clipped to the envelope)" if self.core.guidance.target_clipped else ""
        self._event(INFO, f"Depth target {accepted:.1f} ft{note}")
        return CommandResult.ok()

    def pop_events(self) -> list[tuple[int, str]]:
        events, self._events = self._events, []
        return events

    def status(self) -> VehicleStatus:
        x = self._x_hat()
        health = self._health()
        controlling = self.modes.controlling
        target = self.core.guidance.target_ft if controlling else None
        bow, stern, tank = self._measured()
        named = {}
        if self._output is not None:
            for key, value in self._output.telemetry.items():
                if key in NAMED_VALUES:
                    named[NAMED_VALUES[key]] = float(value)
            named["aw_hat"], named["aq_hat"] = (float(v) for v in self._output.disturbance_hat)
        servos_ok = all(s.reporting and s.fault is None for s in (health.bow, health.stern))
        return VehicleStatus(
            time_boot_ms=max(0, round(self._now_s * 1000.0)),
            armed=self.modes.armed,
            custom_mode=self.modes.mode,
            system_state=self.modes.system_state,
            depth_ft=float(x[vehicle.H]),
            depth_rate_ft_s=vehicle.depth_rate(float(x[vehicle.W]), float(x[vehicle.THETA])),
            target_depth_ft=target,
            pitch_rad=float(x[vehicle.THETA]),
            pitch_rate_rad_s=float(x[vehicle.Q]),
            pressure_pa=self._last_pressure_pa,
            # No water-temperature sensor on this vehicle: SCALED_PRESSURE2 reports 0.
            water_temperature_c=0.0,
            plane_cmd_rad=(float(self._planes_sent[0]), float(self._planes_sent[1])),
            plane_meas_rad=None if bow is None or stern is None else (bow, stern),
            tank_slug=self.core.trim.command if tank is None else tank,
            sensors=VehicleSensors(
                depth=SensorState(healthy=health.depth_ok),
                attitude=SensorState(healthy=health.attitude_ok),
                servos=SensorState(healthy=servos_ok),
            ),
            load_pct=self._load_pct(),
            named_values=named,
            nav_alt_error_ft=0.0 if target is None else float(x[vehicle.H]) - target,
        )

    # -- state the machine sees -----------------------------------------------------------------
    def _x_hat(self) -> np.ndarray:
        if self._output is not None:
            return self._output.x_hat
        return np.array([0.0, 0.0, 0.0, self._depth_hat])

    def _health(self) -> Health:
        now, tmo = self._now_s, self._timeouts

        def fresh(last: float | None, timeout: float) -> bool:
            return last is not None and now - last <= timeout

        return Health(
            depth_ok=fresh(self._last_depth_s, tmo.depth_s),
            attitude_ok=fresh(self._last_attitude_s, tmo.attitude_s),
            bow=self.can.servo_report("bow", now, tmo.servo_s),
            stern=self.can.servo_report("stern", now, tmo.servo_s),
        )

    def _snapshot(self) -> Snapshot:
        return Snapshot(self._now_s, float(self._x_hat()[vehicle.H]), self._health())

    def _measured(self) -> tuple[float | None, float | None, float | None]:
        return self.can.measured(self._now_s, self._timeouts.servo_s, self._timeouts.pump_s)

    def _applied(self) -> np.ndarray:
        """[bow rad, stern rad, tank slug] acting on the boat: measured where fresh, else
        what was commanded (planes as sent, tank as the trim commands it)."""
        commanded = (self._planes_sent[0], self._planes_sent[1], self.core.trim.command)
        return np.array(
            [c if m is None else m for m, c in zip(self._measured(), commanded, strict=True)]
        )

    def _on_gcs_failsafe(self, lost: bool, action: int) -> None:
        self.modes.gcs_failsafe(lost, action, self._snapshot())
        self._sync()

    def _event(self, severity: int, text: str) -> None:
        log.log(logging.WARNING if severity <= WARNING else logging.INFO, "%s", text)
        self._events.append((severity, text))

    def _sync(self) -> None:
        """Apply the machine's decisions to the core: events, engagement, depth targets."""
        for severity, text in self.modes.pop_events():
            self._event(severity, text)
        if self.modes.controlling and not self._engaged:
            # Engaging: the controller has not been flying, so start it afresh (integrators,
            # observer) from the estimate, with the guidance at rest at the present depth.
            self.core.controller.reset()
            self.core.guidance.reset(float(self._x_hat()[vehicle.H]))
            self._engaged = True
        elif not self.modes.controlling:
            self._engaged = False
            self._set_fault_flag(False)
        target = self.modes.take_target()
        if target is not None and self.modes.controlling:
            try:
                accepted = self.core.set_depth_target(target)
            except (DepthEnvelopeError, ValueError) as exc:
                self._event(WARNING, f"Depth target {target:g} ft refused: {exc}")
            else:
                if self.core.guidance.target_clipped:
                    self._event(WARNING, f"Depth target {target:g} ft clipped to {accepted:g} ft")

    # -- one tick -----------------------------------------------------------------------------
    def _note_sample(self, sample: SensorSample) -> None:
        now = self._now_s
        if sample.pressure_pa is not None:
            self._last_pressure_pa = sample.pressure_pa
            self._last_depth_s = now
            if not self._depth_started:
                # Start the estimator at the first measured depth, not at 0 ft.
                depth = self.core.measurement(sample).depth_ft
                if depth is not None and math.isfinite(depth):
                    self.core.reset(depth)
                    self._output = None  # the estimate is the reset state until the tick
                    self._depth_hat = depth
                    self._depth_started = True
        if sample.pitch_rad is not None:
            self._last_attitude_s = now

    def _control_tick(self, now_s: float, sample: SensorSample) -> None:
        started = time.perf_counter()
        self._now_s = now_s
        self._install_pending()
        self._note_sample(sample)
        self.modes.tick(self._snapshot())
        self._sync()
        controlling = self.modes.controlling
        planes = np.zeros(2)
        try:
            out = self.core.tick(sample, self._applied())
        except Exception:
            # A bug in the core must not take the vehicle's commands with it: planes neutral.
            self.tick_errors += 1
            log.exception("control core failed at t = %.3f s", now_s)
        else:
            self._output = out
            if controlling:
                planes = out.planes_rad
            self._set_fault_flag(controlling and out.telemetry.get("fault", 0.0) >= 0.5)
        self.can.send_commands(now_s, planes, self.core.trim.command, controlling)
        self._planes_sent = np.asarray(planes, dtype=float)
        self.ticks += 1
        self._tick_s.append(time.perf_counter() - started)
        self.gcs.service(now_s)

    def _set_fault_flag(self, fault: bool) -> None:
        """The controller's disturbance/fault flag as the ground station hears of it: a
        new controller, or one no longer flying, is back on its nominal gains."""
        if fault != self._fault_flag:
            self._fault_flag = fault
            if fault:
                self._event(WARNING, DISTURBANCE_DETECTED)
            else:
                self._event(INFO, DISTURBANCE_CLEARED)

    def _load_pct(self) -> float:
        if not self._tick_s:
            return 0.0
        return 100.0 * float(np.mean(self._tick_s)) * self.core.config.rate_hz

    # -- loops --------------------------------------------------------------------------------
    def run_once(self, timeout_s: float) -> bool:
        """Lockstep: wait at most ``timeout_s`` (wall) for the next HIL_SENSOR and tick on
        it (True); without one, only the CAN frames and the GCS link are serviced."""
        deadline = time.monotonic() + timeout_s
        while (msg := self.sensor_endpoint.recv(max(0.0, deadline - time.monotonic()))) is not None:
            sample = self.decoder.feed(msg)
            if sample is None:
                continue
            if self._last_sample_usec is not None and sample.time_usec <= self._last_sample_usec:
                self.stale_samples += 1
                continue
            self._last_sample_usec = sample.time_usec
            self.can.await_status(
                sample.time_usec, self.config.lockstep_status_wait_s, sample.time_s
            )
            self.can.drain(sample.time_s)
            self._control_tick(sample.time_s, sample)
            return True
        self.can.drain(self._now_s)
        self.gcs.service(self._now_s)
        return False

    def _latest_sample(self, now_s: float) -> SensorSample:
        """Real time: the latest fresh value of each channel that arrived since the last tick."""
        latest: dict[str, float | None] = dict.fromkeys(
            ("pressure_pa", "pitch_rad", "pitch_rate_rad_s", "heave_velocity_ft_s")
        )
        while (msg := self.sensor_endpoint.recv(0.0)) is not None:
            sample = self.decoder.feed(msg)
            if sample is not None:
                for key in latest:
                    value = getattr(sample, key)
                    if value is not None:
                        latest[key] = value
        return SensorSample(time_usec=round(now_s * _US_PER_S), **latest)

    def run(self) -> None:
        """Run the configured loop until ``stop()``."""
        if self.config.clock == "lockstep":
            while not self._stop:
                self.run_once(0.1)
            return
        scheduler = RealTimeScheduler(self.core.config.rate_hz)
        self._scheduler = scheduler
        while not self._stop:
            tick = scheduler.wait_next()
            now = tick.due - scheduler.t0
            sample = self._latest_sample(now)
            self.can.drain(now)
            self._control_tick(now, sample)

    def stop(self) -> None:
        """Ask ``run()`` to return (safe from a signal handler)."""
        self._stop = True

    # -- reporting and shutdown ---------------------------------------------------------------
    def ready_info(self) -> dict[str, Any]:
        """What the READY line tells the runner."""
        gcs = self.config.gcs_link
        return {
            "sensor_port": self.sensor_endpoint.port,
            "gcs": f"{gcs.host}:{self.gcs_endpoint.port}",
            "clock": self.config.clock,
            "rate_hz": self.core.config.rate_hz,
            "can": {"interface": self.config.can.interface, "channel": self.config.can.channel},
            "params": self.params.count,
        }

    def status_report(self) -> dict[str, Any]:
        """Counters and timing for the status file (JSON-ready)."""
        ticks_ms = np.asarray(self._tick_s) * 1e3
        timing = (
            {
                "tick_p50_ms": float(np.percentile(ticks_ms, 50)),
                "tick_p99_ms": float(np.percentile(ticks_ms, 99)),
                "tick_max_ms": float(ticks_ms.max()),
            }
            if ticks_ms.size
            else {}
        )
        if self._scheduler is not None:
            timing.update(dataclasses.asdict(self._scheduler.stats()))
        link = dataclasses.asdict(self.gcs.stats())
        link["seq_gaps"] = {f"{s}/{c}": n for (s, c), n in self.gcs.stats().seq_gaps.items()}
        report = {
            "clock": self.config.clock,
            "rate_hz": self.core.config.rate_hz,
            "ticks": self.ticks,
            "time_s": self._now_s,
            "tick_errors": self.tick_errors,
            "armed": self.modes.armed,
            "mode": MODES[self.modes.mode],
            "failsafes": sorted(self.modes.failsafes),
            "timing": timing,
            "can": self.can.stats(),
            "sensor_link": {
                "samples": self.decoder.samples,
                "rejected": dict(self.decoder.rejected),
                "orphaned": self.decoder.orphaned,
                "bad_packets": self.sensor_endpoint.bad_packets,
                "stale_samples": self.stale_samples,
            },
            "gcs_link": link,
        }
        return _finite_or_none(report)

    def close(self) -> None:
        """Write the status file, close the links and logs, leave the bus; idempotent."""
        if self._closed:
            return
        self._closed = True
        if self.config.status_path is not None and hasattr(self, "gcs"):
            try:
                Path(self.config.status_path).write_text(
                    json.dumps(self.status_report(), indent=2) + "\n", encoding="utf-8"
                )
            except OSError as exc:
                log.error("cannot write the status file: %s", exc)
        for endpoint in self._endpoints:
            endpoint.close()
        for tlog in self._tlogs:
            tlog.close()
        if self._bus is not None:
            self._bus.shutdown()

    def __enter__(self) -> AutopilotRuntime:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
