"""The vehicle runtime: the control core on real transports (CAN, sensor link, ground station).

One ``AutopilotRuntime`` is the autopilot process: it owns

- the control core (``autopilot.core.DepthAutopilot``), rebuilt in parts when a
  parameter changes;
- the arming/mode/failsafe machine (``autopilot.modes.ModeMachine``);
- the parameter registry with every tunable of the core and the runtime
  (``autopilot.tunables.TUNABLES``), served to ground stations by
  ``autopilot.gcs_link.GcsLink``;
- the vehicle CAN (``autopilot.can_link.VehicleCan``): PLANE_CMD every tick,
  TRIM_CMD at its DBC cycle, the autopilot heartbeat; the servos' and the pump's
  status frames in, through a ``FrameValidator`` (rejections counted);
- the sensor link (udpin; ``hil.sensor_link.SensorDecoder``) and the
  ground-station link (udpout to 127.0.0.1:14550 by default).

Nothing in ``autopilot`` imports the plant simulator: the same runtime drives
real servos on a real bus. Nothing
received can stop the loop: bad frames, packets and values are counted
(``status_report``) and the loop goes on.

Clocks (``AutopilotProcessConfig.clock``):

- ``lockstep``: each HIL_SENSOR is one tick at its ``time_usec`` (the autopilot
  clock). Before the tick the runtime waits (bounded by
  ``lockstep_status_wait_s`` of wall time) for the BOW_STATUS and STERN_STATUS
  frames the plant sent by then (floor(t / 20 ms) + 1 of each from t = 0), so a
  run reads the same values every time. A servo that misses the wait is not
  waited for again until it sends again (counted in ``status_wait_timeouts``).
- ``realtime``: wall-clock time, paced as ``realtime_trigger`` says. Each tick takes
  the latest fresh value of each channel among the samples that arrived since the
  last tick (none: the estimator predicts, and stale sensors fail their health
  timeouts). The tick's time is when it was due, s since the loop started.

  ``realtime_trigger = "sample"`` (the default): a tick follows the arrival of its
  sensor sample, as ArduPilot's loop follows its IMU, so the sample-to-PLANE_CMD
  latency is the transport plus the tick, not the phase between two free-running
  loops. The loop blocks on the sensor socket with the next deadline as timeout
  (``hil.clock.TriggeredScheduler`` at ``core.rate_hz``; P = 1 / rate_hz): each
  HIL_SENSOR makes a tick due at once, but no tick starts sooner than 0.75 P after
  the previous one nor runs more than one tick ahead of a P grid, so samples faster
  than the rate are folded into the next tick instead of raising the tick rate. With
  no sample 1.5 P after the last sampled tick the loop ticks anyway, then every P (the
  estimator predicts; each such tick counts in ``sensor_link.sample_timeouts``), so a
  dead sensor never stops the control loop or the CAN commands. ``timing.late_*``
  is the tick start against the time it was due (when its sample was read or the
  rate limit released it; the deadline for a timed-out tick): the loop's reaction,
  the plant's own jitter being in the plant's status. ``overruns`` counts the ticks
  that started a period late or took two samples that should each have had a tick,
  ``skipped`` what they lost (``TriggeredScheduler`` defines them). From
  ``realtime_spin_s`` before the next sample is expected (a period after the last
  tick) until as long after, the loop polls the socket instead of sleeping: a core
  that slept adds its wake-up and cold caches to the latency (measured here: p50
  1.4 -> 1.1 ms, docs/performance.md), at the cost of up to 2 x spin / P of a core.

  ``realtime_trigger = "schedule"``: ``hil.clock.RealTimeScheduler`` ticks at
  ``core.rate_hz`` on its own deadlines whatever the samples do; ``timing.late_*``
  is the tick start against its deadline, ``overruns``/``skipped`` the ticks that
  started after the next was due and the ticks skipped to catch up.

Per tick: parameter changes are installed, the sample's freshness is noted, the
mode machine ticks (auto-arm, failsafes, mission), its decisions are applied,
the core ticks with the servos' measured angles and tank content, then TRIM_CMD
(when due), PLANE_CMD and the heartbeat go out; only then, off the path from
sample to command, the tick's bookkeeping and the GCS link's servicing (once a
tick, in every clock).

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
from autopilot.can_link import US_PER_S, VehicleCan
from autopilot.core import AutopilotConfig, AutopilotOutput, CoreParts, DepthAutopilot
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
    CRITICAL,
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
from autopilot.params import ParameterError, ParameterRegistry
from autopilot.reconfiguration import PlaneReport
from autopilot.tunables import TUNABLES, Tunable, replace_path
from autopilot.watchdog import LoopWatchdog
from hil.can_transport import CanConfig, close_bus, open_bus
from hil.clock import RealTimeScheduler, TriggeredScheduler
from hil.config import from_mapping, load_toml
from hil.mavlink import MavEndpoint, UdpLinkConfig
from hil.sensor_link import SensorDecoder, SensorSample
from hil.tlog import TlogWriter, wall_clock_usec

log = logging.getLogger(__name__)

ClockKind = Literal["lockstep", "realtime"]
RealtimeTrigger = Literal["sample", "schedule"]

#: The process's control rate; AutopilotConfig's own default stays as it is.
PROCESS_RATE_HZ: Final = 50.0
SENSOR_PORT: Final = 14560
GCS_PORT: Final = 14550

#: Tick durations kept for the load and timing statistics.
_TICK_HISTORY: Final = 10_000
#: Tick age, in control periods, at which the lockup watchdog reports a stall (10: 0.2 s
#: at 50 Hz, after the servos' 0.1 s command timeout has already acted).
_WATCHDOG_PERIODS: Final = 10
#: Sensor-link messages read per wait at most, so a flood cannot stall the real-time loop.
_MAX_SENSOR_READS: Final = 256
#: The SensorSample values a real-time tick folds (the latest fresh one of each).
_SAMPLE_VALUES: Final = ("pressure_pa", "pitch_rad", "pitch_rate_rad_s", "heave_velocity_ft_s")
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
        "residual": "residual",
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
    ``realtime_trigger``: what paces the real-time loop, ``"sample"`` (a tick on each
    sensor sample's arrival, rate-limited to ``core.rate_hz``, with a deadline when
    samples stop) or ``"schedule"`` (fixed-rate deadlines); the module docstring has
    the rules and what the timing statistics mean in each. ``realtime_spin_s``: the
    half-width (s) of the polling window around each expected sample in ``"sample"``
    mode; 0 sleeps until the sample comes.
    ``lockstep_status_wait_s``: wall-clock bound of the wait for the servos'
    status frames before a lockstep tick. ``param_file``: a MAVProxy-style parameter
    file (``NAME VALUE`` lines) applied at start, after the configuration: the way
    to set the parameters that have no configuration field (FS_GCS_ENABLE...).
    Log paths: None = not written.
    """

    core: AutopilotConfig = field(default_factory=_default_core)
    clock: ClockKind = "realtime"
    realtime_trigger: RealtimeTrigger = "sample"
    realtime_spin_s: float = 5e-4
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
        if self.realtime_trigger not in get_args(RealtimeTrigger):
            raise ValueError(
                f"realtime_trigger must be one of {get_args(RealtimeTrigger)}, "
                f"got {self.realtime_trigger!r}"
            )
        period_s = 1.0 / self.core.rate_hz
        if not (math.isfinite(self.realtime_spin_s) and 0.0 <= self.realtime_spin_s < period_s / 4):
            raise ValueError(
                f"realtime_spin_s must be >= 0 s and below a quarter period ({period_s / 4:g} s), "
                f"got {self.realtime_spin_s!r}"
            )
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


class _TickDurations:
    """The last ``size`` tick durations (ns) with their sum kept as they come and go
    (integers: exact), so the load a status message reports costs O(1), not O(size)."""

    def __init__(self, size: int) -> None:
        self._ns: deque[int] = deque(maxlen=size)
        self._sum_ns = 0

    def add(self, duration_ns: int) -> None:
        if len(self._ns) == self._ns.maxlen:
            self._sum_ns -= self._ns[0]
        self._ns.append(duration_ns)
        self._sum_ns += duration_ns

    def mean_s(self) -> float:
        """Mean duration, s (0 before the first)."""
        return self._sum_ns / len(self._ns) / 1e9 if self._ns else 0.0

    def ms(self) -> np.ndarray:
        """The durations, ms."""
        return np.asarray(self._ns, dtype=float) / 1e6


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
        self._scheduler: RealTimeScheduler | TriggeredScheduler | None = None
        self._watchdog: LoopWatchdog | None = None
        self._tick_durations = _TickDurations(_TICK_HISTORY)
        #: Real time: the latest fresh value of each channel since the last tick.
        self._folded: dict[str, float | None] = dict.fromkeys(_SAMPLE_VALUES)
        self.ticks = 0
        self.tick_errors = 0
        self.stale_samples = 0
        self.sample_timeouts = 0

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
        return round(self._now_s * US_PER_S)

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
            tank_slug=self.core.tank_command if tank is None else tank,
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
        commanded = (self._planes_sent[0], self._planes_sent[1], self.core.tank_command)
        return np.array(
            [c if m is None else m for m, c in zip(self._measured(), commanded, strict=True)]
        )

    def _plane_reports(self) -> tuple[PlaneReport, PlaneReport]:
        """What the servos' status frames say of each plane, for the core's
        reconfiguration: jammed, lost (it reported, then stopped) or ok."""
        health = self._health()

        def report(servo: ServoReport) -> PlaneReport:
            if servo.jammed:
                return "jammed"
            return "lost" if servo.ever_reported and not servo.reporting else "ok"

        return report(health.bow), report(health.stern)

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
            self.core.planes.reset()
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
        started = time.perf_counter_ns()
        self._now_s = now_s
        self._install_pending()
        self._note_sample(sample)
        self.modes.tick(self._snapshot())
        self._sync()
        controlling = self.modes.controlling
        planes = np.zeros(2)
        try:
            out = self.core.tick(
                sample, self._applied(), self._plane_reports(), commanded=self._planes_sent
            )
        except Exception:
            # A bug in the core must not take the vehicle's commands with it: planes neutral.
            self.tick_errors += 1
            log.exception("control core failed at t = %.3f s", now_s)
        else:
            self._output = out
            for severity, text in out.events:
                self._event(severity, text)
            if controlling:
                planes = out.planes_rad
            self._set_fault_flag(controlling and out.telemetry.get("fault", 0.0) >= 0.5)
        self.can.send_commands(now_s, planes, self.core.tank_command, controlling)
        # PLANE_CMD is out: what follows is off the path from sample to command.
        self._tick_durations.add(time.perf_counter_ns() - started)
        if self._watchdog is not None and (stall_s := self._watchdog.kick()) is not None:
            self._event(CRITICAL, f"Control loop stalled {stall_s:.2f} s")
        self._planes_sent = np.asarray(planes, dtype=float)
        self.ticks += 1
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
        return 100.0 * self._tick_durations.mean_s() * self.core.config.rate_hz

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

    def _receive_samples(self, timeout_s: float) -> int:
        """Real time: read the sensor link, waiting at most ``timeout_s`` s for a first
        message, then what else is queued, folding each sample's fresh values into the
        next tick's; the number of samples (HIL_SENSORs) read."""
        samples = 0
        for _ in range(_MAX_SENSOR_READS):
            msg = self.sensor_endpoint.recv(timeout_s)
            if msg is None:
                break
            timeout_s = 0.0
            sample = self.decoder.feed(msg)
            if sample is not None:
                samples += 1
                for key in _SAMPLE_VALUES:
                    value = getattr(sample, key)
                    if value is not None:
                        self._folded[key] = value
        return samples

    def _realtime_tick(self, now_s: float) -> None:
        """A real-time tick at ``now_s`` s on the folded sample (emptied for the next)."""
        sample = SensorSample(time_usec=round(now_s * US_PER_S), **self._folded)
        self._folded = dict.fromkeys(_SAMPLE_VALUES)
        self.can.drain(now_s)
        self._control_tick(now_s, sample)

    def run(self) -> None:
        """Run the configured loop until ``stop()``."""
        if self.config.clock == "lockstep":
            while not self._stop:
                self.run_once(0.1)
            return
        # Real time: a lockup watchdog (lockstep waits for the plant by design).
        self._watchdog = LoopWatchdog(_WATCHDOG_PERIODS / self.core.config.rate_hz)
        self._watchdog.start()
        try:
            if self.config.realtime_trigger == "schedule":
                self._run_on_schedule()
            else:
                self._run_on_samples()
        finally:
            self._watchdog.stop()

    def _run_on_schedule(self) -> None:
        scheduler = self._scheduler = RealTimeScheduler(self.core.config.rate_hz)
        while not self._stop:
            tick = scheduler.wait_next()
            self._receive_samples(0.0)
            self._realtime_tick(tick.due - scheduler.t0)

    def _run_on_samples(self) -> None:
        scheduler = self._scheduler = TriggeredScheduler(self.core.config.rate_hz)
        while not self._stop:
            tick = scheduler.take()
            if tick is None:
                scheduler.trigger(self._await_samples(scheduler))
                continue
            self.sample_timeouts += tick.timed_out
            self._realtime_tick(tick.due - scheduler.t0)

    def _await_samples(self, scheduler: TriggeredScheduler) -> int:
        """Wait on the sensor socket until a sample comes or the next tick is due; the
        samples read. Around the time the next sample is expected (a period after the
        last tick) the wait polls instead of sleeping, so the sample does not also wait
        for this core to wake up and its caches to warm."""
        spin = self.config.realtime_spin_s
        expected = scheduler.last_tick_s + scheduler.period_s
        asleep = min(scheduler.wait_s(), expected - spin - time.monotonic())
        if asleep > 0.0 and (samples := self._receive_samples(asleep)):
            return samples
        until = min(scheduler.next_due(), expected + spin)
        while time.monotonic() < until:
            if samples := self._receive_samples(0.0):
                return samples
        return self._receive_samples(scheduler.wait_s())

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
            "realtime_trigger": self.config.realtime_trigger,
            "rate_hz": self.core.config.rate_hz,
            "can": {"interface": self.config.can.interface, "channel": self.config.can.channel},
            "params": self.params.count,
        }

    def status_report(self) -> dict[str, Any]:
        """Counters and timing for the status file (JSON-ready)."""
        ticks_ms = self._tick_durations.ms()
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
            timing["trigger"] = self.config.realtime_trigger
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
                "sample_timeouts": self.sample_timeouts,
            },
            "gcs_link": link,
            **({"watchdog": self._watchdog.stats()} if self._watchdog is not None else {}),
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
        if self._bus is not None and (failure := close_bus(self._bus)) is not None:
            log.warning("CAN shutdown failed: %s", failure)

    def __enter__(self) -> AutopilotRuntime:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
