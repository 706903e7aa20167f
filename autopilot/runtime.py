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

- ``lockstep``: each HIL_SENSOR the sensor decoder accepts (strictly later than the
  last, within a bounded step: ``hil.sensor_link.SensorLimits``) is one tick at its
  ``time_usec`` (the autopilot clock). Before the tick the runtime waits (bounded by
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
  ``skipped`` what they lost (``TriggeredScheduler`` defines them), ``overruns_host``
  those the loop's own work does not explain (it waited for a CPU, or hardly ran:
  ``SchedulerStats``), ``own_overruns`` the latest of the others, with what the loop's
  thread did in their interval. From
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
the pilot's sticks (MANUAL_CONTROL, ``autopilot.pilot_input``) move ALT_HOLD's
target, the core ticks with the servos' measured angles and tank content (in MANUAL and
STABILIZE the planes are the pilot's, through the plane mix), then TRIM_CMD
(when due), PLANE_CMD and the heartbeat go out; only then, off the path from
sample to command, the tick's bookkeeping and the GCS link's servicing (once a
tick; in lockstep only its sending: what ground stations send is handled between
ticks, as it arrives, in ``run_once``).

Units: internal (ft, slug, rad, s); the DBC's deg convert through hil.units.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import select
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
from autopilot.health import SensorTimeouts, age_s, fresh, plane_report, vehicle_health
from autopilot.mission_protocol import MissionProtocol, MissionProtocolConfig
from autopilot.mission_store import MissionCommand, MissionFile, MissionFileError
from autopilot.modes import (
    CRITICAL,
    INFO,
    MODE_ALT_HOLD,
    MODE_MANUAL,
    MODE_STABILIZE,
    MODES,
    WARNING,
    FailsafeConfig,
    Health,
    MissionItem,
    ModeMachine,
    Snapshot,
    arming_failures,
)
from autopilot.params import ParameterError, ParameterRegistry
from autopilot.pilot_input import (
    NEUTRAL,
    PilotInputConfig,
    PlaneMix,
    Sticks,
    climb_lead_ft,
    sticks_from_manual_control,
)
from autopilot.reconfiguration import PlaneReport
from autopilot.tunables import TUNABLES, Tunable, replace_path
from autopilot.watchdog import LoopWatchdog
from hil.can_transport import CanConfig, close_bus, open_bus
from hil.clock import (
    REALTIME_NICE,
    RealTimeScheduler,
    ThreadSchedStat,
    TriggeredScheduler,
    niceness,
    raise_priority,
)
from hil.config import ConfigError, from_mapping, load_toml, merged
from hil.gcs_endpoints import EndpointGroup, EndpointUrl, check_free, open_endpoint, parse_urls
from hil.mavlink import MavEndpoint, UdpLinkConfig
from hil.secoc import load_key
from hil.sensor_link import SensorDecoder, SensorSample
from hil.tlog import BATCHED_FLUSH_RECORDS, TlogWriter, wall_clock_usec
from vehicles import DEFAULT_VEHICLE, load_vehicle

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
#: at 50 Hz, before the servos' 0.3 s command timeout acts, which stays the last line).
_WATCHDOG_PERIODS: Final = 10
#: Sensor-link messages read per wait at most, and the time reading them may take once the
#: first has come (s), so a flood cannot stall the real-time loop.
_MAX_SENSOR_READS: Final = 256
_SENSOR_READ_BUDGET_S: Final = 4e-3
#: MAVLink packets refused by signing are announced at most this often (autopilot clock, s).
REFUSAL_NOTICE_S: Final = 10.0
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
    mode; 0 sleeps until the sample comes. ``realtime_nice``: the niceness the real-time
    loop asks for (``hil.clock.raise_priority``; refused without CAP_SYS_NICE, noted in the
    status as ``priority``).
    ``lockstep_status_wait_s``: wall-clock bound of the wait for the servos'
    status frames before a lockstep tick. ``param_file``: a MAVProxy-style parameter
    file (``NAME VALUE`` lines) applied at start, after the configuration: the way
    to set the parameters that have no configuration field (FS_GCS_ENABLE...).
    ``mission_file``: where the MAVLink mission is kept across restarts (QGC WPL
    110, the format of MAVProxy's ``wp save``; loaded at start, rewritten at each
    upload and clear); None keeps it in memory only. ``mission_protocol``: its
    limits and timing. AUTO flies the uploaded mission when one is stored, else
    ``mission`` (``autopilot.modes``; docs/missions.md).
    ``can_key_file``: the SecOC key of the vehicle CAN (hil.secoc, a file of mode
    0600; None: E2E protection only, as on a bus without SecOC).
    Log paths: None = not written. ``log_start_usec``: in lockstep, the logs (tlog
    records) and the CAN frames sent are stamped with this (us since the Unix epoch:
    the run's wall-clock start) plus the autopilot clock, so every log of a run has
    one time base and two runs with the same start give identical files; None: the
    wall clock when the process starts. Real time stamps with the wall clock.
    """

    core: AutopilotConfig = field(default_factory=_default_core)
    clock: ClockKind = "realtime"
    realtime_trigger: RealtimeTrigger = "sample"
    realtime_spin_s: float = 5e-4
    realtime_nice: int = REALTIME_NICE
    can: CanConfig = field(default_factory=CanConfig)
    sensor_link: UdpLinkConfig = field(
        default_factory=lambda: UdpLinkConfig(role="udpin", port=SENSOR_PORT)
    )
    gcs_link: UdpLinkConfig = field(
        default_factory=lambda: UdpLinkConfig(role="udpout", port=GCS_PORT)
    )
    gcs: GcsConfig = field(default_factory=GcsConfig)
    #: More ground-station endpoints beside ``gcs_link``, as URLs (hil.gcs_endpoints).
    gcs_extra: tuple[str, ...] = ()
    mission: tuple[MissionItem, ...] = ()
    auto_arm: bool = False
    initial_mode: int = MODE_MANUAL
    timeouts: SensorTimeouts = field(default_factory=SensorTimeouts)
    pilot: PilotInputConfig = field(default_factory=PilotInputConfig)
    failsafes: FailsafeConfig = field(default_factory=FailsafeConfig)
    lockstep_status_wait_s: float = 1.0
    gcs_tlog: str | None = None
    sensor_tlog: str | None = None
    status_path: str | None = None
    param_file: str | None = None
    mission_file: str | None = None
    mission_protocol: MissionProtocolConfig = field(default_factory=MissionProtocolConfig)
    can_key_file: str | None = None
    log_start_usec: int | None = None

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
        parse_urls(self.gcs_extra)
        if self.log_start_usec is not None and not 0 <= self.log_start_usec < 2**62:
            raise ValueError(f"log_start_usec must be >= 0 us, got {self.log_start_usec!r}")


def config_from_mapping(data: Mapping[str, Any]) -> AutopilotProcessConfig:
    """The process configuration from a TOML table; ``core.rate_hz`` defaults to 50 Hz.

    The ``core`` table is laid on the design vehicle's tuning (``core.vehicle``'s
    description, its ``[tuning]``): what the table leaves out is that vehicle's.
    """
    table = dict(data)
    core = table.get("core", {})
    if isinstance(core, Mapping):
        core = dict(core)
        core.setdefault("rate_hz", PROCESS_RATE_HZ)
        name = core.get("vehicle", DEFAULT_VEHICLE)
        if isinstance(name, str):
            try:
                tuning = load_vehicle(name).tuning
            except ValueError as exc:
                raise ConfigError(f"core.vehicle: {exc}") from exc
            core = merged(tuning, core)
        table["core"] = core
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


def _endpoint_counts(endpoint: MavEndpoint) -> dict[str, int]:
    """A MAVLink endpoint's counts of what it dropped or refused, for the status file."""
    return {
        "bad_packets": endpoint.bad_packets,
        "oversized": endpoint.oversized,
        "dropped": endpoint.dropped,
        "unsigned_refused": endpoint.unsigned_refused,
        "bad_signature": endpoint.bad_signature,
        "unsendable": endpoint.unsendable,
    }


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
        self._plane_mix = PlaneMix(self.core.design)
        self.modes = ModeMachine(cfg.mission, cfg.initial_mode, cfg.auto_arm, cfg.failsafes)
        self.params = ParameterRegistry()
        self._timeouts = cfg.timeouts
        #: The last MANUAL_CONTROL's (x, z, s, enabled_extensions) and when it came (s).
        self._pilot_axes: tuple[int, int, int, int] | None = None
        self._pilot_s: float | None = None
        #: ALT_HOLD: the pilot's heave stick was deflected at the last tick.
        self._pilot_climbing = False
        self._pending: CoreParts | None = None
        self._events: list[tuple[int, str]] = []
        self._register_tunables()
        self.modes.plan.register_params(self.params)
        self._mission_file = None if cfg.mission_file is None else MissionFile(cfg.mission_file)

        self._now_s = 0.0
        self._log_start_usec = (
            wall_clock_usec() if cfg.log_start_usec is None else cfg.log_start_usec
        )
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
        self.sample_timeouts = 0
        #: Why the real-time loop runs without its ``realtime_nice`` (None: it has it).
        self.priority_refused: str | None = None
        #: Signing refusals already announced, per link, and when the last notice went out.
        self._refusals_noted: dict[str, int] = {}
        self._refusal_notice_s = -math.inf

        self._tlogs: list[TlogWriter] = []
        self._endpoints: list[MavEndpoint] = []
        self._bus: can.BusABC | None = None
        self._can_key = None if cfg.can_key_file is None else load_key(cfg.can_key_file)
        try:
            self.sensor_endpoint = self._endpoint(cfg.sensor_link, cfg.sensor_tlog)
            self.gcs_endpoint = self._endpoint(cfg.gcs_link, cfg.gcs_tlog)
            gcs_endpoint = self._gcs_endpoints(cfg)
            self._gcs_fds = (
                gcs_endpoint.filenos()
                if isinstance(gcs_endpoint, EndpointGroup)
                else [gcs_endpoint.fileno()]
            )
            self._bus = open_bus(cfg.can)
        except BaseException:
            self.close()
            raise
        lockstep = cfg.clock == "lockstep"
        self.can = VehicleCan(self._bus, self._can_key, self._log_stamp_s if lockstep else None)
        self.decoder = SensorDecoder()
        missions = MissionProtocol(self.gcs_endpoint.mav, self, cfg.mission_protocol)
        # SYSTEM_TIME: the host's clock in real time; in lockstep none (a ground station's
        # SYSTEM_TIME sets it), so the logs of two runs stay identical.
        self.gcs = GcsLink(
            gcs_endpoint,
            self,
            cfg.gcs,
            on_gcs_failsafe=self._on_gcs_failsafe,
            missions=missions,
            unix_clock=time.time if cfg.clock == "realtime" else None,
        )
        if cfg.param_file is not None:
            self._load_param_file(cfg.param_file)
        self._load_mission()

    def _endpoint(self, link: UdpLinkConfig, tlog_path: str | None) -> MavEndpoint:
        tlog = None
        if tlog_path is not None:
            # Lockstep logs: the run's start plus the simulation clock (one time base for
            # every log of the run, and two runs with one start give identical files),
            # flushed in batches (read after the run).
            if self.config.clock == "lockstep":
                tlog = TlogWriter(
                    tlog_path, clock_usec=self._log_usec, flush_every_records=BATCHED_FLUSH_RECORDS
                )
            else:
                tlog = TlogWriter(tlog_path, clock_usec=wall_clock_usec)
            self._tlogs.append(tlog)
        if link.role == "udpin" and link.port:
            # pymavlink binds with SO_REUSEADDR: a port in use would be shared, not refused.
            check_free(EndpointUrl("udpin", link.host, link.port))
        endpoint = MavEndpoint.from_config(link, tlog)
        self._endpoints.append(endpoint)
        return endpoint

    def _gcs_endpoints(self, cfg: AutopilotProcessConfig) -> MavEndpoint | EndpointGroup:
        """``gcs_link``, with the ``gcs_extra`` endpoints as one group when there are any
        (the gcs_tlog holds the ``gcs_link`` endpoint's traffic)."""
        if not cfg.gcs_extra:
            return self.gcs_endpoint
        link = cfg.gcs_link
        extra = []
        for url in parse_urls(cfg.gcs_extra):
            extra.append(open_endpoint(url, link.source_system, link.source_component))
            self._endpoints.append(extra[-1])
        return EndpointGroup([self.gcs_endpoint, *extra])

    def _log_usec(self) -> int:
        return self._log_start_usec + round(self._now_s * US_PER_S)

    def _log_stamp_s(self) -> float:
        return self._log_usec() / US_PER_S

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
        self.modes.failsafes_config = self.settings.failsafes
        warned = self._warn_if_deeper_than_envelope(parts)
        if parts.controller is not None:
            self._set_fault_flag(False)
        target = self.core.guidance.target_ft
        self.core.install(parts)
        moved = self.core.guidance.target_ft
        if moved != target and not warned:  # a new envelope took the target with it
            self._event(WARNING, f"Depth target {target:.1f} -> {moved:.1f} ft: envelope")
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
        except DepthEnvelopeError:
            c = self.core.guidance.config
            # Short: it ends a STATUSTEXT that should fit one 50-character message.
            return CommandResult.refused(f"envelope {c.min_depth_ft:g}..{c.max_depth_ft:g} ft")
        except ValueError as exc:
            return CommandResult.refused(str(exc))
        note = " (clipped to the envelope)" if self.core.guidance.target_clipped else ""
        # A clipped target is not the one asked for: a warning, as a refusal would be.
        self._event(WARNING if note else INFO, f"Depth target {accepted:.1f} ft{note}")
        return CommandResult.ok()

    def manual_control(self, x: int, z: int, s: int, enabled_extensions: int) -> None:
        """The pilot's MANUAL_CONTROL axes (``autopilot.pilot_input`` maps them)."""
        self._pilot_axes = (x, z, s, enabled_extensions)
        self._pilot_s = self._now_s

    def pop_events(self) -> list[tuple[int, str]]:
        events, self._events = self._events, []
        return events

    # -- MissionHost (autopilot.mission_protocol) ---------------------------------------------
    def _load_mission(self) -> None:
        """The kept mission, at start. A file that cannot be read is reported and left as
        it is (until an upload or a clear rewrites it); the vehicle starts with no mission."""
        if self._mission_file is None:
            return
        try:
            items = self._mission_file.load()
        except MissionFileError as exc:
            self._event(WARNING, f"Mission file not loaded: {exc}")
            return
        self.modes.plan.load(items)
        if items:
            self._event(INFO, f"Mission of {len(items) - 1} items loaded")

    def _keep_mission(self, items: tuple[MissionCommand, ...]) -> bool:
        if self._mission_file is None:
            return True
        try:
            self._mission_file.save(items)
        except OSError as exc:
            self._event(WARNING, f"Mission not saved: {exc}")
            return False
        return True

    def mission_items(self) -> tuple[MissionCommand, ...]:
        return self.modes.plan.items

    def replace_mission(self, items: tuple[MissionCommand, ...]) -> bool:
        plan = self.modes.plan
        kept = plan.items
        plan.load(tuple(items))
        if not self._keep_mission(plan.items):
            plan.load(kept)
            return False
        return True

    def clear_mission(self) -> bool:
        plan = self.modes.plan
        if plan.state == "running" or not self._keep_mission(()):
            return False
        return plan.clear()

    def set_current_item(self, seq: int) -> bool:
        return self.modes.set_current_item(seq)

    def mission_current(self) -> tuple[int, int, int]:
        return self.modes.mission_current()

    def pop_reached(self) -> list[int]:
        return self.modes.plan.pop_reached()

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
            depth_rate_ft_s=vehicle.depth_rate(
                float(x[vehicle.W]), float(x[vehicle.THETA]), self.core.design.speed_ft_s
            ),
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
                prearm_ok=not arming_failures(health),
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
        return vehicle_health(
            now,
            self._last_depth_s,
            self._last_attitude_s,
            self.can.servo_report("bow", now, tmo.servo_s),
            self.can.servo_report("stern", now, tmo.servo_s),
            tmo,
        )

    def _snapshot(self) -> Snapshot:
        depth = float(self._x_hat()[vehicle.H])
        return Snapshot(self._now_s, depth, self._health(), age_s(self._pilot_s, self._now_s))

    def _sticks(self) -> Sticks:
        """The pilot's demands now: neutral with no input, stale input (older than
        FS_PILOT_TIMEOUT, as ArduPilot's RC overrides expire) or the failsafe active."""
        timeout_s = self.settings.failsafes.pilot_timeout_s
        if self._pilot_axes is None or self.modes.pilot_lost:
            return NEUTRAL
        if not fresh(self._pilot_s, self._now_s, timeout_s):
            return NEUTRAL
        return sticks_from_manual_control(*self._pilot_axes, self.settings.pilot)

    def _pilot_planes(self, sticks: Sticks) -> np.ndarray:
        """MANUAL: the sticks on the planes; STABILIZE: heave from the pilot, pitch held."""
        if self.modes.mode == MODE_STABILIZE:
            x = self._x_hat()
            return self._plane_mix.pitch_hold(
                sticks, float(x[vehicle.THETA]), float(x[vehicle.Q]), self.settings.pilot
            )
        return self._plane_mix.manual(sticks)

    def _pilot_climb(self, sticks: Sticks) -> None:
        """ALT_HOLD: a deflected heave stick moves the depth target at a rate up to
        GUID_SPD_MAX (full stick), leading the reference by the distance the guidance's
        braking law needs at that rate; when the stick is centred the target becomes
        where the reference can stop from its present rate, and is held. The target
        stays inside the envelope."""
        climbing = sticks.heave != 0.0
        if not (climbing or self._pilot_climbing):
            return
        self._pilot_climbing = climbing
        guidance = self.core.guidance
        c = guidance.config
        ref = guidance.reference()
        # Stick up: shallower. Released: the reference's own rate, to stop from it.
        rate = -sticks.heave * c.max_speed_ft_s if climbing else float(ref.x_d[vehicle.W])
        lead = climb_lead_ft(rate, c.max_accel_ft_s2, c.braking_fraction, c.approach_gain_per_s)
        target = float(ref.x_d[vehicle.H]) + math.copysign(lead, rate)
        guidance.set_target(min(max(target, c.min_depth_ft), c.max_depth_ft))

    def _warn_if_deeper_than_envelope(self, parts: CoreParts) -> bool:
        """A new envelope whose deepest point is above the boat: say so, and (the new
        limits move the target into the envelope) say what the vehicle does about it;
        True when it did."""
        if not parts.guidance:
            return False
        max_ft = parts.config.guidance.max_depth_ft
        depth = float(self._x_hat()[vehicle.H])
        if depth <= max_ft:
            return False
        # Short enough for one STATUSTEXT.
        action = "ascending" if self.modes.controlling else f"{MODES[self.modes.mode]}, not acting"
        self._event(WARNING, f"GUID_DEPTH_MAX {max_ft:g} ft above boat: {action}")
        return True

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
        reconfiguration (``autopilot.health.plane_report``)."""
        health, stopped = self._health(), self.can.vehicle_stopped
        return plane_report(health.bow, stopped), plane_report(health.stern, stopped)

    def _on_gcs_failsafe(self, lost: bool, action: int) -> None:
        self.modes.gcs_failsafe(lost, action, self._snapshot())
        self._sync()

    def _event(self, severity: int, text: str) -> None:
        log.log(logging.WARNING if severity <= WARNING else logging.INFO, "%s", text)
        self._events.append((severity, text))

    def _sync(self) -> None:
        """Apply the machine's decisions to the core: events, engagement, depth targets."""
        for severity, text in (*self.modes.pop_events(), *self.can.pop_events()):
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
        if not self.can.vehicle_stopped:  # a planned shutdown: its silences are no failsafe
            self.modes.tick(self._snapshot())
        self._sync()
        controlling = self.modes.controlling
        planes = np.zeros(2)
        sticks = self._sticks()
        if controlling and self.modes.mode == MODE_ALT_HOLD:
            self._pilot_climb(sticks)
        else:
            self._pilot_climbing = False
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
            elif self.modes.pilot_flies:
                planes = self._pilot_planes(sticks)
            self._set_fault_flag(controlling and out.telemetry.get("fault", 0.0) >= 0.5)
        self.can.send_commands(now_s, planes, self.core.tank_command, controlling)
        # PLANE_CMD is out: what follows is off the path from sample to command.
        self._tick_durations.add(time.perf_counter_ns() - started)
        self.can.flush_listeners()
        if self._watchdog is not None and (stall_s := self._watchdog.kick()) is not None:
            self._event(CRITICAL, f"Control loop stalled {stall_s:.2f} s")
        self._planes_sent = np.asarray(planes, dtype=float)
        self.ticks += 1
        self._note_refusals(now_s)
        if self.config.clock == "lockstep":
            # Lockstep handles ground-station input only between ticks (run_once), so what
            # a ground station sent reaches the same tick whatever the host's timing.
            self.gcs.send_due(now_s)
        else:
            self.gcs.service(now_s)

    def _note_refusals(self, now_s: float) -> None:
        """Announce packets refused by MAVLink signing since the last notice, at most every
        REFUSAL_NOTICE_S (so a flood of forgeries is one STATUSTEXT, not one each)."""
        if now_s - self._refusal_notice_s < REFUSAL_NOTICE_S:
            return
        news = []
        for name, endpoint in (("sensor", self.sensor_endpoint), ("gcs", self.gcs_endpoint)):
            new = endpoint.refused - self._refusals_noted.get(name, 0)
            if new > 0:
                self._refusals_noted[name] = endpoint.refused
                news.append(f"{new} on {name}")
        if news:
            # Unsigned or badly signed packets, per link (a STATUSTEXT holds 50 characters).
            self._refusal_notice_s = now_s
            self._event(WARNING, "Signing: refused " + ", ".join(news))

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
        it (True); without one, only the CAN frames and the GCS link are serviced.

        While it waits, what ground stations send is handled as it arrives, at the last
        tick's time (replies go out at once; events and streams after the next tick):
        everything a ground station sent between two samples takes effect at the next
        tick. A ground station that waits for the answer to a TIMESYNC before letting the
        simulation go on (the runner's, ``hil.runner``) so has its messages reach a known
        tick in every run."""
        deadline = time.monotonic() + timeout_s
        self.gcs.receive(self._now_s)
        gcs_fds = self._gcs_fds
        waiting_on = [self.sensor_endpoint.fileno(), *gcs_fds]
        while True:
            while (msg := self.sensor_endpoint.recv(0.0)) is not None:
                sample = self.decoder.feed(msg)
                if sample is None:
                    continue
                self.can.await_status(
                    sample.time_usec, self.config.lockstep_status_wait_s, sample.time_s
                )
                self.can.drain(sample.time_s)
                self.gcs.receive(self._now_s)  # what came before the sample, before its tick
                self._control_tick(sample.time_s, sample)
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                break
            readable, _, _ = select.select(waiting_on, [], [], remaining)
            if any(fd in readable for fd in gcs_fds):
                self.gcs.receive(self._now_s)
        self.can.drain(self._now_s)
        self.gcs.service(self._now_s)
        return False

    def _receive_samples(self, timeout_s: float) -> int:
        """Real time: read the sensor link, waiting at most ``timeout_s`` s for a first
        message, then what else is queued (for at most _SENSOR_READ_BUDGET_S), folding
        each sample's fresh values into the next tick's; the number of samples
        (HIL_SENSORs) read."""
        samples = 0
        budget_end = math.inf
        for _ in range(_MAX_SENSOR_READS):
            msg = self.sensor_endpoint.recv(timeout_s)
            if msg is None:
                break
            if budget_end == math.inf:
                budget_end = time.monotonic() + _SENSOR_READ_BUDGET_S
            timeout_s = 0.0
            sample = self.decoder.feed(msg)
            if sample is not None:
                samples += 1
                for key in _SAMPLE_VALUES:
                    value = getattr(sample, key)
                    if value is not None:
                        self._folded[key] = value
            if time.monotonic() > budget_end:
                break
        return samples

    def _realtime_tick(self, now_s: float) -> None:
        """A real-time tick at ``now_s`` s on the folded sample (emptied for the next)."""
        sample = SensorSample(time_usec=round(now_s * US_PER_S), **self._folded)
        self._folded = dict.fromkeys(_SAMPLE_VALUES)
        self.can.drain(now_s)
        self._control_tick(now_s, sample)

    def run(self) -> None:
        """Run the configured loop until ``stop()``."""
        if self.config.clock == "realtime":
            self.priority_refused = raise_priority(self.config.realtime_nice)
            if self.priority_refused:
                log.warning("%s", self.priority_refused)
        if self.config.clock == "lockstep":
            while not self._stop:
                self.run_once(0.1)
            return
        # Real time: a lockup watchdog (lockstep waits for the plant by design).
        self._watchdog = LoopWatchdog(_WATCHDOG_PERIODS / self.core.config.rate_hz)
        self._watchdog.start()
        sched_stat = ThreadSchedStat()  # this thread's: the host's overruns told from the loop's
        try:
            if self.config.realtime_trigger == "schedule":
                self._run_on_schedule(sched_stat)
            else:
                self._run_on_samples(sched_stat)
        finally:
            sched_stat.close()
            self._watchdog.stop()

    def _run_on_schedule(self, sched_stat: ThreadSchedStat) -> None:
        scheduler = self._scheduler = RealTimeScheduler(
            self.core.config.rate_hz, sched_stat=sched_stat.read
        )
        while not self._stop:
            tick = scheduler.wait_next()
            self._receive_samples(0.0)
            self._realtime_tick(tick.due - scheduler.t0)

    def _run_on_samples(self, sched_stat: ThreadSchedStat) -> None:
        scheduler = self._scheduler = TriggeredScheduler(
            self.core.config.rate_hz, sched_stat=sched_stat.read
        )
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
            "gcs_extra": list(self.config.gcs_extra),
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
            timing["priority"] = self.priority_refused or f"nice {niceness()}"
            timing.update(dataclasses.asdict(self._scheduler.stats()))
        link = dataclasses.asdict(self.gcs.stats())
        link["seq_gaps"] = {f"{s}/{c}": n for (s, c), n in self.gcs.stats().seq_gaps.items()}
        link.update(_endpoint_counts(self.gcs_endpoint))
        report = {
            "clock": self.config.clock,
            "rate_hz": self.core.config.rate_hz,
            "ticks": self.ticks,
            "time_s": self._now_s,
            "tick_errors": self.tick_errors,
            "armed": self.modes.armed,
            "mode": MODES[self.modes.mode],
            "failsafes": sorted(self.modes.failsafes),
            "mission": {
                "items": max(0, len(self.modes.plan.items) - 1),
                "current": self.modes.plan.current,
                "state": self.modes.plan.state,
            },
            "timing": timing,
            "can": self.can.stats(),
            "sensor_link": {
                "samples": self.decoder.samples,
                "rejected": dict(self.decoder.rejected),
                "orphaned": self.decoder.orphaned,
                "resyncs": self.decoder.resyncs,
                "sample_timeouts": self.sample_timeouts,
                **_endpoint_counts(self.sensor_endpoint),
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
