"""The plant-simulator process: the simulated vehicle on real transports.

``PlantProcess`` joins the vehicle CAN (hil.can_transport) with the plant's
servo and pump nodes (plant_sim.servo_nodes.NodeBank), sends the sensor link
(UDP MAVLink, hil.sensor_link) to the autopilot's sensor port and writes the
ground truth and the sensor traffic as .tlog files. Every tick k is at
simulation time t_k = k * dt, dt = 1 / rate_hz; the plant integrates each
control period in ``PlantConfig.dt_s`` substeps.

Per tick, in this order (the shared HIL design):

1. the nodes' status and heartbeat frames due at t_k go out on CAN;
2. the sensor messages of t_k go out on UDP (HIL_SENSOR last, time_usec = t_k);
3. the truth sample of t_k goes to the truth tlog;
4. CAN frames are handled at t_k (``NodeBank.handle``):
   lockstep: received until one PLANE_CMD answers the tick, waiting at most
   ``lockstep_timeout_s`` of wall time (else the run ends: "autopilot not
   answering"); real time: at the start of the next wall-clock tick, whatever
   has arrived during the period, without waiting (``serve_bus``);
5. the plant holds ``NodeBank.command()`` = [dB rad, dS rad, M_e slug] of
   (2.4) for one period (real time: also for the periods an overrun skipped,
   so that sim time stays k * dt on the wall clock's tick k).

In real time, steps 4-5 of tick k so run when tick k+1 is due, just before its
steps 1-3: the commands that answer t_k's sample within the period drive the
plant from t_k, as in lockstep (the same discrete loop in both clocks, where
handling the frames right after step 3 would hold each command a period later),
and the integration runs while the autopilot waits for its next sample instead
of while it computes its answer to this one.

Steps 1-2 are what the autopilot waits for; step 3 (encoding and writing ~10
MAVLink messages) comes after them so that, in lockstep, it overlaps the
autopilot's tick on the other core instead of delaying it.

For measurement harnesses (tools.bench.realtime) the class has a small public
surface: ``receive`` and ``handle_frame`` (the bus, as the loops use it),
``arrival_s`` (when the frame received last reached the plant, where the bus
knows), ``sensors_sent_s`` (when the last HIL_SENSOR went out) and the
real-time hook ``serve_bus`` that a subclass may override to watch the frames.

A PLANE_CMD answers a lockstep tick when its length and CRC are right (a
rolling-counter fault still answers: the frame is the autopilot's, only out
of sequence). Damaged frames are counted, never an answer: a garbage frame
on PLANE_CMD's ID must not release a tick early and shift the autopilot's
commands by one tick for the rest of the run.

Bus traffic never raises out of the loop (the nodes count what they reject).
A bus that fails (the hub gone) ends a lockstep run, which cannot go on
without commands; a real-time run counts the errors and goes on, the nodes
falling back to their failsafe as on a vehicle whose bus died.

In lockstep both tlogs and the CAN frames the plant sends are stamped with
``log_start_usec`` (the run's wall-clock start) plus the simulation time, so that
every log of a run shares one time base and two runs of one configuration give
byte-identical files; in real time with wall time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Final, Literal, TypeVar, get_args

import can

from hil.can_db import PLANE_CMD_ID, decode
from hil.can_transport import CanConfig, close_bus, flush_bus, open_bus, send_frames
from hil.clock import (
    REALTIME_NICE,
    ClockError,
    LockstepClock,
    RealTimeScheduler,
    ThreadSchedStat,
    niceness,
    raise_priority,
)
from hil.config import ConfigError, from_mapping, merged
from hil.gcs_sync import GcsSyncConfig, SyncClient, SyncTimeoutError
from hil.mavlink import MavEndpoint, UdpLinkConfig, mavlink
from hil.secoc import load_key
from hil.sensor_link import encode_sensors, encode_truth
from hil.tlog import BATCHED_FLUSH_RECORDS, TlogWriter, wall_clock_usec
from plant_sim.actuators import ActuatorConfig
from plant_sim.events import EventTransition, faults_from_toml
from plant_sim.plant import Plant, PlantConfig
from plant_sim.sensors import SensorConfig, sensor_preset
from plant_sim.servo_nodes import NodeBank, NodeBankConfig
from plant_sim.waves import SeaConfig, SeaEvent, SeaScheduleConfig
from vehicles import DEFAULT_VEHICLE, load_vehicle
from vehicles.model_error import model_error_from_toml

ClockMode = Literal["lockstep", "realtime"]

#: Default destination of the sensor link: the autopilot's udpin sensor port.
DEFAULT_SENSOR_PORT: Final = 14560
#: Longest single blocking receive, s: how soon a stop request is noticed while waiting.
STOP_POLL_S: Final = 0.1
#: Relative tolerance when checking that the control period is whole plant steps.
_STEP_RTOL: Final = 1e-9

_log = logging.getLogger(__name__)
T = TypeVar("T")


class PlantProcessError(ValueError):
    """A plant-process configuration that cannot run."""


def substeps(period_s: float, step_s: float) -> int:
    """Plant integration steps (``step_s``) per control period (``period_s``); whole or error."""
    n = round(period_s / step_s)
    if n < 1 or abs(n * step_s - period_s) > _STEP_RTOL * period_s:
        raise PlantProcessError(
            f"the control period {period_s} s (1 / rate_hz) must be a whole number of "
            f"plant.dt_s = {step_s} s steps"
        )
    return n


def _default_sensor_link() -> UdpLinkConfig:
    return UdpLinkConfig(role="udpout", port=DEFAULT_SENSOR_PORT)


@dataclass(frozen=True)
class PlantProcessConfig:
    """The plant-simulator process (TOML: ``load_plant_process_config``).

    ``rate_hz``: ticks per second of simulation time (the autopilot's control rate);
    1 / rate_hz must be whole microseconds. ``duration_s``: simulation time to
    run, s (None: until stopped). ``lockstep_timeout_s``: wall time a lockstep
    tick waits for its PLANE_CMD, s. ``gcs_sync``: lockstep only, the ground station
    whose barrier the run stops at (``hil.gcs_sync``; None: no ground station on the
    simulated clock). ``realtime_nice``: the niceness the real-time loop asks for
    (``hil.clock.raise_priority``). ``truth_tlog``, ``sensor_tlog``, ``status_path``:
    files to write (None: not written). ``can_key_file``: the SecOC key of the vehicle
    CAN (hil.secoc; None: E2E protection only).
    ``log_start_usec``: in lockstep, the tlog records and the CAN frames sent are
    stamped with this (us since the Unix epoch: the run's wall-clock start) plus the
    simulation time; None: the wall clock when the process starts. Real time stamps
    with the wall clock.
    """

    plant: PlantConfig = field(default_factory=PlantConfig)
    rate_hz: float = 50.0
    duration_s: float | None = None
    clock: ClockMode = "lockstep"
    can: CanConfig = field(default_factory=CanConfig)
    sensor_link: UdpLinkConfig = field(default_factory=_default_sensor_link)
    lockstep_timeout_s: float = 5.0
    realtime_nice: int = REALTIME_NICE
    gcs_sync: GcsSyncConfig | None = None
    truth_tlog: str | None = None
    sensor_tlog: str | None = None
    status_path: str | None = None
    nodes: NodeBankConfig = field(default_factory=NodeBankConfig)
    can_key_file: str | None = None
    log_start_usec: int | None = None

    def __post_init__(self) -> None:
        if self.clock not in get_args(ClockMode):
            raise PlantProcessError(
                f"clock must be one of {list(get_args(ClockMode))}, got {self.clock!r}"
            )
        try:
            LockstepClock(1.0 / _positive("rate_hz", self.rate_hz))
        except ClockError as exc:
            raise PlantProcessError(
                f"rate_hz = {self.rate_hz!r}: the period 1 / rate_hz must be whole microseconds"
            ) from exc
        if self.duration_s is not None:
            _positive("duration_s", self.duration_s)
        _positive("lockstep_timeout_s", self.lockstep_timeout_s)
        if self.log_start_usec is not None and not 0 <= self.log_start_usec < 2**62:
            raise PlantProcessError(f"log_start_usec must be >= 0 us, got {self.log_start_usec!r}")
        if self.sensor_link.role != "udpout":
            raise PlantProcessError(
                "sensor_link.role must be 'udpout' (the plant sends to the autopilot's "
                f"sensor port), got {self.sensor_link.role!r}"
            )

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def tick_limit(self) -> int | None:
        """Ticks in ``duration_s`` (those with t_k < duration_s); None: unlimited."""
        if self.duration_s is None:
            return None
        return math.ceil(self.duration_s * self.rate_hz - _STEP_RTOL)


def _positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0.0):
        raise PlantProcessError(f"{name} must be positive and finite, got {value!r}")
    return value


def _table(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
    return value


def _sensors(value: Any, where: str) -> SensorConfig:
    """A preset name (``"ideal"``, ``"realistic"``), a SensorConfig table, or a table
    with ``preset`` and overrides of it (e.g. ``{preset = "realistic", seed = 3}``)."""
    if isinstance(value, str):
        value = {"preset": value}
    table = dict(_table(value, where))
    name = table.pop("preset", None)
    if name is None:
        return from_mapping(SensorConfig, table, where)
    try:
        base = dataclasses.asdict(sensor_preset(name))
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    return from_mapping(SensorConfig, _merged(base, table), where)


def _merged(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def _sea(value: Any, where: str) -> SeaScheduleConfig:
    """A schedule table (``events``, ``crossfade_s``) or one sea (a SeaConfig table)."""
    table = _table(value, where)
    if {"events", "crossfade_s"} & set(table):
        return from_mapping(SeaScheduleConfig, table, where)
    return SeaScheduleConfig(events=(SeaEvent(0.0, from_mapping(SeaConfig, table, where)),))


#: PlantConfig fields that the TOML gives in another shape than the dataclass.
_PLANT_LOADERS: Final[Mapping[str, Callable[[Any, str], Any]]] = {
    "sensors": _sensors,
    "sea": _sea,
    "faults": faults_from_toml,
    "model_error": model_error_from_toml,
}


def load_plant_config(table: Mapping[str, Any] | None, where: str = "plant") -> PlantConfig:
    """PlantConfig from a TOML table.

    Beyond ``from_mapping``: ``sensors`` may be a preset name; ``sea`` may be
    one sea (a SeaConfig table) instead of a schedule; ``faults`` is an array
    of tables in file units (deg, deg/s, Pa; plant_sim.events.faults_from_toml);
    an ``actuators`` table is laid on the vehicle's actuators (what it leaves out is
    the vehicle description's, not the thesis submarine's).
    """
    rest = dict(_table(table or {}, where))
    if "actuators" in rest:
        try:
            own = ActuatorConfig.of_vehicle(load_vehicle(str(rest.get("vehicle", DEFAULT_VEHICLE))))
        except ValueError as exc:
            raise ConfigError(f"{where}.vehicle: {exc}") from exc
        rest["actuators"] = merged(
            dataclasses.asdict(own), _table(rest["actuators"], f"{where}.actuators")
        )
    special = {
        key: loader(rest.pop(key), f"{where}.{key}")
        for key, loader in _PLANT_LOADERS.items()
        if key in rest
    }
    plant = from_mapping(PlantConfig, rest, where)
    return _replaced(plant, special, where)


def load_plant_process_config(mapping: Mapping[str, Any] | None) -> PlantProcessConfig:
    """PlantProcessConfig from a parsed TOML file (``plant`` via ``load_plant_config``).

    A partial ``sensor_link`` table keeps the plant's defaults for the keys it
    leaves out (role udpout, port DEFAULT_SENSOR_PORT).
    """
    rest = dict(mapping or {})
    plant = load_plant_config(rest.pop("plant", None))
    if "sensor_link" in rest:
        # Keys left out keep the plant's defaults (udpout to 14560), not UdpLinkConfig's.
        given = _table(rest["sensor_link"], "sensor_link")
        rest["sensor_link"] = {**dataclasses.asdict(_default_sensor_link()), **given}
    return _replaced(from_mapping(PlantProcessConfig, rest), {"plant": plant}, "")


def _replaced(obj: T, changes: Mapping[str, Any], where: str) -> T:
    try:
        return dataclasses.replace(obj, **changes)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where or type(obj).__name__}: {exc}") from exc


class Outcome(StrEnum):
    """How a run ended."""

    DURATION = "duration"
    STOPPED = "stopped"
    NOT_ANSWERING = "autopilot not answering"
    GCS_NOT_ANSWERING = "ground station not answering"
    BUS_FAILED = "CAN bus failed"


@dataclass(frozen=True)
class RunResult:
    outcome: Outcome
    ticks: int
    #: One line for stderr (empty for a clean end).
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.outcome in (Outcome.DURATION, Outcome.STOPPED)


@dataclass
class PlantCounters:
    """What the process did; wall times in s."""

    ticks: int = 0
    #: Periods an overrun skipped in real time (the plant still integrated them).
    skipped_periods: int = 0
    can_received: int = 0
    can_sent: int = 0
    can_send_errors: int = 0
    can_recv_errors: int = 0
    #: PLANE_CMD frames with the right length and CRC (each answers a lockstep tick).
    plane_cmds: int = 0
    #: Frames on PLANE_CMD's ID with a wrong length or CRC.
    damaged_plane_cmds: int = 0
    lockstep_waits: int = 0
    lockstep_wait_total_s: float = 0.0
    lockstep_wait_max_s: float = 0.0
    lockstep_timeouts: int = 0
    #: Wall time of the loop (first tick to the end), s: the run's own speed is
    #: ``sim_time_s`` over this; a lockstep log's stamps are simulation time.
    loop_wall_s: float = 0.0
    last_bus_error: str | None = None


def _answers_tick(frame: can.Message) -> bool:
    """A PLANE_CMD with the right length and CRC (rolling counter not checked)."""
    if frame.arbitration_id != PLANE_CMD_ID or frame.is_extended_id:
        return False
    if frame.is_remote_frame or frame.is_error_frame:
        return False
    try:
        decode(frame)
    except Exception:  # any frame the codec cannot read is not an answer
        return False
    return True


def _within(limit: int | None, k: int) -> bool:
    """Tick ``k`` is inside a run of ``limit`` ticks (None: unlimited)."""
    return limit is None or k < limit


def _finite_or_none(value: Any) -> Any:
    # JSON has no NaN (the scheduler's percentiles before the first tick).
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _transition(tr: EventTransition) -> dict[str, Any]:
    e = tr.event
    return {"time_s": tr.time_s, "action": tr.action, "target": e.target, "kind": e.kind}


class PlantProcess:
    """The plant simulator on its transports; build, ``run(stop_event)``, then ``close()``.

    The constructor opens everything (tlogs, CAN bus, sensor link), so once it
    returns the process is ready. ``run`` may be called once.
    """

    def __init__(self, config: PlantProcessConfig | None = None) -> None:
        self.config = cfg = config or PlantProcessConfig()
        substeps(cfg.period_s, cfg.plant.dt_s)  # Plant.advance rounds to whole steps
        self.sim_clock = LockstepClock(cfg.period_s)
        self._log_start_usec = (
            wall_clock_usec() if cfg.log_start_usec is None else cfg.log_start_usec
        )
        self.plant = Plant(cfg.plant)
        key = None if cfg.can_key_file is None else load_key(cfg.can_key_file)
        self.nodes = NodeBank(self.plant.actuators, cfg.nodes, key=key)
        self.counters = PlantCounters()
        self.result: RunResult | None = None
        self._scheduler: RealTimeScheduler | None = None
        self._bus_failed: str | None = None
        #: When the last tick's sensor datagram went to the socket: wall clock
        #: (``time.time()``), s, the clock of the CAN frames' stamps and of ``arrival_s``.
        self.sensors_sent_s = math.nan
        # Truth is logged, never sent: its own sequence numbers, not the link's.
        link = cfg.sensor_link
        self._truth_mav = mavlink.MAVLink(
            None, srcSystem=link.source_system, srcComponent=link.source_component
        )
        self._truth_tlog: TlogWriter | None = None
        self._sensor_tlog: TlogWriter | None = None
        self._bus: can.BusABC | None = None
        self._link: MavEndpoint | None = None
        self._sync: SyncClient | None = None
        self._sync_failure = ""
        #: Why the real-time loop runs without its ``realtime_nice`` (None: it has it).
        self.priority_refused: str | None = None
        try:
            self._truth_tlog = self._open_tlog(cfg.truth_tlog)
            self._sensor_tlog = self._open_tlog(cfg.sensor_tlog)
            self._link = MavEndpoint.from_config(link, self._sensor_tlog)
            self._bus = open_bus(cfg.can)
            if cfg.gcs_sync is not None and cfg.clock == "lockstep":
                self._sync = SyncClient(cfg.gcs_sync)
        except BaseException:
            self.close(write_status=False)
            raise

    def _open_tlog(self, path: str | None) -> TlogWriter | None:
        if path is None:
            return None
        if self.config.clock == "lockstep":
            return TlogWriter(
                path, clock_usec=self._log_usec, flush_every_records=BATCHED_FLUSH_RECORDS
            )
        return TlogWriter(path, clock_usec=wall_clock_usec)

    def _log_usec(self) -> int:
        """Lockstep log stamp: the run's start plus the simulation time (us)."""
        return self._log_start_usec + self.sim_clock.now_usec

    def ready_info(self) -> dict[str, Any]:
        """What the READY line reports."""
        cfg = self.config
        return {
            "pid": os.getpid(),
            "rate_hz": cfg.rate_hz,
            "clock": cfg.clock,
            "sensor_port": cfg.sensor_link.port,
            "gcs_sync_port": None if self._sync is None else self._sync.port,
            "can_interface": cfg.can.interface,
            "can_channel": cfg.can.channel,
        }

    # -- the loops ------------------------------------------------------------------------
    def run(self, stop_event: threading.Event | None = None) -> RunResult:
        """Run until ``duration_s``, ``stop_event``, a lockstep timeout or a failed bus."""
        if self.result is not None:
            raise PlantProcessError("PlantProcess.run may be called only once")
        stop = stop_event or threading.Event()
        cfg = self.config
        _log.info(
            "plant running: %s at %g Hz, %s, sensors to %s:%d",
            cfg.clock,
            cfg.rate_hz,
            "until stopped" if cfg.duration_s is None else f"{cfg.duration_s:g} s",
            cfg.sensor_link.host,
            cfg.sensor_link.port,
        )
        loop = self._run_lockstep if cfg.clock == "lockstep" else self._run_realtime
        start = time.monotonic()
        outcome, message = loop(stop)
        self.counters.loop_wall_s = time.monotonic() - start
        self.result = RunResult(outcome, self.counters.ticks, message)
        _log.info(
            "plant stopped (%s) after %d ticks, t = %.3f s",
            outcome,
            self.counters.ticks,
            self.sim_clock.now_s,
        )
        return self.result

    def _run_lockstep(self, stop: threading.Event) -> tuple[Outcome, str]:
        limit = self.config.tick_limit
        while _within(limit, self.sim_clock.steps):
            if stop.is_set():
                return Outcome.STOPPED, ""
            t = self.sim_clock.now_s
            if self._sync is not None and self._sync.due(self.sim_clock.now_usec):
                outcome = self._await_gcs(stop)
                if outcome is not None:
                    return outcome, self._failure_message(outcome, t)
            self._emit(t)
            outcome = self._await_plane_cmd(t, stop)
            if outcome is not None:
                return outcome, self._failure_message(outcome, t)
            self._advance(1)
        return Outcome.DURATION, ""

    def _failure_message(self, outcome: Outcome, t: float) -> str:
        if outcome is Outcome.NOT_ANSWERING:
            timeout = self.config.lockstep_timeout_s
            return (
                f"autopilot not answering: no PLANE_CMD within {timeout:g} s (wall) "
                f"of tick {self.sim_clock.steps} (t = {t:.3f} s)"
            )
        if outcome is Outcome.BUS_FAILED:
            return f"CAN bus failed at t = {t:.3f} s: {self._bus_failed}"
        if outcome is Outcome.GCS_NOT_ANSWERING:
            return f"ground station not answering: {self._sync_failure}"
        return ""

    def _await_gcs(self, stop: threading.Event) -> Outcome | None:
        """Wait at the ground station's barrier (``hil.gcs_sync``); None when released."""
        assert self._sync is not None
        try:
            released = self._sync.wait(self.sim_clock.now_usec, stop)
        except SyncTimeoutError as exc:
            self._sync_failure = str(exc)
            return Outcome.GCS_NOT_ANSWERING
        return None if released else Outcome.STOPPED

    def _await_plane_cmd(self, t: float, stop: threading.Event) -> Outcome | None:
        """Handle frames at ``t`` until a PLANE_CMD answers the tick; None when one did."""
        c = self.counters
        start = time.monotonic()
        deadline = start + self.config.lockstep_timeout_s
        c.lockstep_waits += 1
        try:
            while True:
                if self._bus_failed is not None:
                    return Outcome.BUS_FAILED
                if stop.is_set():
                    return Outcome.STOPPED
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    c.lockstep_timeouts += 1
                    return Outcome.NOT_ANSWERING
                frame = self.receive(min(remaining, STOP_POLL_S))
                if frame is not None and self.handle_frame(frame, t):
                    return None
        finally:
            waited = time.monotonic() - start
            c.lockstep_wait_total_s += waited
            c.lockstep_wait_max_s = max(c.lockstep_wait_max_s, waited)

    def _run_realtime(self, stop: threading.Event) -> tuple[Outcome, str]:
        limit = self.config.tick_limit
        self.priority_refused = raise_priority(self.config.realtime_nice)
        if self.priority_refused:
            _log.warning("%s", self.priority_refused)
        # This thread's scheduler statistics tell the host's overruns from the loop's.
        with contextlib.closing(ThreadSchedStat()) as sched_stat:
            self._scheduler = scheduler = RealTimeScheduler(
                self.config.rate_hz, sched_stat=sched_stat.read
            )
            while not stop.is_set():
                k = scheduler.wait_next().k
                emitted = self.counters.ticks > 0
                if emitted:  # steps 4-5 of the tick emitted last
                    self.serve_bus(self.sim_clock.now_s)
                # Periods beyond the one since the last tick: an overrun (or a late
                # start), the held command spans the skipped periods.
                periods = k - self.sim_clock.steps
                if periods > 0:
                    self.counters.skipped_periods += periods - emitted
                    self._advance(periods)
                if not _within(limit, k):
                    return Outcome.DURATION, ""
                self._emit(self.sim_clock.now_s)
        return Outcome.STOPPED, ""

    def serve_bus(self, t: float) -> None:
        """Real time, step 4 of the tick at ``t`` s (run when the next tick is due): handle
        the frames that have arrived since, without waiting."""
        while (frame := self.receive(0.0)) is not None:
            self.handle_frame(frame, t)

    # -- one tick's pieces --------------------------------------------------------------
    def _emit(self, t: float) -> None:
        """Steps 1-3 of a tick at ``t`` s: status frames, sensor messages, then (off the
        autopilot's path) the bus's listeners' copy of the frames and the truth."""
        assert self._link is not None
        self._send(self.nodes.due_frames(t), listeners_later=True)
        usec = self.sim_clock.now_usec
        self._link.send_all(encode_sensors(self._link.mav, self.plant.sense(), usec))
        self.sensors_sent_s = self._link.sent_at_s
        self._flush()
        if self._truth_tlog is not None:
            truth = encode_truth(
                self._truth_mav, self.plant.truth(), usec, self.plant.hull.speed_ft_s
            )
            self._truth_tlog.write_messages(self._truth_mav, truth)
        # Nothing is expected back on the sensor link; reading keeps its counters honest.
        self._link.recv_all(0.0)
        self.counters.ticks += 1

    def handle_frame(self, frame: can.Message, t: float) -> bool:
        """Give ``frame`` to the nodes at ``t`` s; True when it answers a lockstep tick."""
        self.counters.can_received += 1
        accepted = self.nodes.handle(frame, t)
        if frame.arbitration_id != PLANE_CMD_ID:
            return False
        # With the CAN key only an authentic command answers: a forged one (right CRC,
        # wrong MAC) must not step the plant.
        if accepted if self.nodes.authenticating else _answers_tick(frame):
            self.counters.plane_cmds += 1
            return True
        self.counters.damaged_plane_cmds += 1
        return False

    def _advance(self, periods: int) -> None:
        """Step 5: hold the nodes' command for ``periods`` control periods."""
        for tr in self.plant.advance(self.nodes.command(), periods * self.config.period_s):
            e = tr.event
            _log.info("fault %s: %s %s at t = %.3f s", tr.action, e.target, e.kind, tr.time_s)
        self.sim_clock.advance(periods)

    def _bus_error(self, what: str, failure: str) -> None:
        self.counters.last_bus_error = f"{what}: {failure}"
        if self._bus_failed is None:
            _log.warning("CAN %s failed: %s", what, failure)
        self._bus_failed = self.counters.last_bus_error

    def _send(self, frames: list[can.Message], listeners_later: bool = False) -> None:
        """Send a tick's ``frames``: one datagram per receiver on the UDP bus, the
        listeners' (the recorder's) held until ``_flush`` with ``listeners_later``."""
        assert self._bus is not None
        if not frames:
            return
        if self.config.clock == "lockstep":
            stamp = self._log_usec() / 1e6  # the logs' time base (udp_can carries it)
            for frame in frames:
                frame.timestamp = stamp
        try:
            send_frames(self._bus, frames, listeners_later)
        # python-can interfaces raise CanError, OSError or their own (can_remote: WebsocketClosed).
        except Exception as exc:
            self.counters.can_send_errors += len(frames)
            self._bus_error("send", f"{type(exc).__name__}: {exc}")
        else:
            self.counters.can_sent += len(frames)

    def _flush(self) -> None:
        """Send what ``_send`` held for the bus's listeners."""
        assert self._bus is not None
        try:
            flush_bus(self._bus)
        except Exception as exc:  # as in _send
            self.counters.can_send_errors += 1
            self._bus_error("send", f"{type(exc).__name__}: {exc}")

    def receive(self, timeout_s: float) -> can.Message | None:
        """The next CAN frame, waiting at most ``timeout_s`` s; None if none came or the
        bus failed (counted, never raised)."""
        assert self._bus is not None
        try:
            return self._bus.recv(timeout=timeout_s)
        except Exception as exc:  # as in _send
            self.counters.can_recv_errors += 1
            self._bus_error("receive", f"{type(exc).__name__}: {exc}")
            return None

    def arrival_s(self) -> float | None:
        """When the frame ``receive`` returned last reached this process (wall clock s,
        the kernel's stamp: ``hil.udp_can.UdpCanBus.arrival_s``); None on a bus that
        does not tell."""
        arrival = getattr(self._bus, "arrival_s", None)
        return arrival if isinstance(arrival, float) else None

    # -- status and shutdown ------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """Counters and statistics (JSON-ready) for the status file."""
        bank = self.nodes.stats()
        link = self._link
        result = self.result
        status: dict[str, Any] = {
            "process": "plant_sim",
            "clock": self.config.clock,
            "rate_hz": self.config.rate_hz,
            "outcome": None if result is None else str(result.outcome),
            "reason": None if result is None else result.message or None,
            "sim_time_s": self.sim_clock.now_s,
            **dataclasses.asdict(self.counters),
            "frames_ignored": bank.ignored,
            "frames_malformed": bank.malformed,
            "nodes_last_error": bank.last_error,
            "nodes": {
                name: {
                    "accepted": s.accepted,
                    "rejected": dict(s.rejected),
                    "rejected_total": s.rejected_total,
                    "timeouts": s.timeouts,
                    "recoveries": s.recoveries,
                    "in_failsafe": s.in_failsafe,
                    "awaiting_command": s.awaiting_command,
                    "intrusions": s.intrusions,
                    "last_intrusion": s.last_intrusion,
                }
                for name, s in bank.nodes.items()
            },
            "sensor_link": None
            if link is None
            else {
                "sent": link.sent,
                "received": link.received,
                "bad_packets": link.bad_packets,
                "last_bad_reason": link.last_bad_reason,
            },
            "faults": [_transition(tr) for tr in self.plant.transitions],
        }
        if self._sync is not None:
            status["gcs_sync"] = {
                "barriers": self._sync.barriers,
                "malformed": self._sync.malformed,
                "wait_total_s": self._sync.wait_total_s,
            }
        if self._scheduler is not None:
            stats = dataclasses.asdict(self._scheduler.stats())
            status["realtime"] = {k: _finite_or_none(v) for k, v in stats.items()}
            status["realtime"]["priority"] = self.priority_refused or f"nice {niceness()}"
        return status

    def write_status(self, path: str | Path) -> None:
        """Write ``status()`` to ``path`` as JSON (atomically: a reader never sees half)."""
        target = Path(path)
        partial = target.with_name(target.name + ".partial")
        partial.write_text(json.dumps(self.status(), indent=2, sort_keys=True) + "\n")
        os.replace(partial, target)

    def close(self, write_status: bool = True) -> None:
        """Close the tlogs and the link, shut the bus down, write the status file; idempotent."""
        if self._bus is not None:
            self._announce_stop()
        bus, self._bus = self._bus, None
        try:
            for tlog in (self._truth_tlog, self._sensor_tlog):
                if tlog is not None:
                    tlog.close()
            if self._link is not None:
                self._link.close()  # its counters stay readable for the status
            if self._sync is not None:
                self._sync.close()
            if bus is not None:
                self._shutdown(bus)
        finally:
            if write_status and self.config.status_path is not None:
                self.write_status(self.config.status_path)

    def _announce_stop(self) -> None:
        """The nodes' STOPPED heartbeats, so the autopilot knows the stop is planned; a run
        that did not end by its duration or a stop request sends none."""
        result = self.result
        if result is None or result.outcome not in (Outcome.DURATION, Outcome.STOPPED):
            return
        self._send(self.nodes.shutdown_frames(self.sim_clock.now_s))

    def _shutdown(self, bus: can.BusABC) -> None:
        """Shut ``bus`` down; one whose peer is gone (the hub died) cannot: counted, no error."""
        failure = close_bus(bus)
        if failure is not None:
            self._bus_error("shutdown", failure)

    def __enter__(self) -> PlantProcess:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
