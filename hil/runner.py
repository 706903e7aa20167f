"""The HIL runner: bus, plant simulator and autopilot as separate processes, one scenario.

    python -m hil run SCENARIO.toml [--out DIR] [--realtime] [--can CONFIG]
        [--rerun | --rerun-connect URL | --rerun-save FILE.rrd]

1. starts the embedded CAN hub (loopback UDP, ``hil.udp_can``) unless ``--can``
   names another bus (socketcan on vcan0, say), and records the bus as a
   candump .log;
2. writes each process's configuration next to the logs and starts the
   autopilot (``python -m autopilot``), then the plant simulator
   (``python -m plant_sim``), each waited for until it prints READY;
3. plays the scenario's ground-station actions over MAVLink (a ground station
   of its own on 127.0.0.1), at the simulation time the vehicle reports;
4. waits for the plant to finish the scenario's duration, stops the autopilot
   (SIGINT: it closes its logs), the recorder and the hub;
5. with a live tap (``Tap``, tools.live), streams the ground-station messages, the
   bus and the truth log to rerun as they come, and closes the tap at the end;
6. computes the run's metrics from the truth log (the names tools.reproduce
   uses), writes summary.json, prints it, and exits non-zero if a process failed.

SIGINT (Ctrl-C), SIGTERM and SIGHUP (``hil.lifecycle.StopSignals``, installed by
``hil.__main__``) stop everything in order with the logs complete and summary.json
marked ``interrupted``; the children end by themselves if the runner dies
(``hil.lifecycle.die_with_parent``). The output directory is locked for the run.
"""

from __future__ import annotations

import contextlib
import json
import math
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np
import tomli_w

from autopilot import vehicle
from autopilot.core import AutopilotConfig
from autopilot.guidance import DepthTargetFilter
from hil.can_transport import BusRecorder, CanConfig, CanHub
from hil.config import ConfigError
from hil.gcs_endpoints import EndpointUrl, check_free, parse_urls
from hil.gcs_sync import SyncServer
from hil.lifecycle import DirLock, Interrupted, PortLock, child_env, prepare_out_dir, shutdown_block
from hil.mavlink import MavEndpoint, mavlink, write_signing_key
from hil.net import free_port
from hil.progress import Progress
from hil.scenario import GcsAction, Scenario
from hil.secoc import write_key_file
from hil.sensor_link import MAX_TICK_DATAGRAM, decode_truth
from hil.tlog import read_tlog, wall_clock_usec
from hil.units import ft_to_m
from hil.verdict import judge
from tools.events import RunEvent, read_events
from tools.metrics import depth_run_metrics, wave_band_cutoff_hz
from vehicles import load_vehicle

CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
READY_TIMEOUT_S = 30.0
#: Ground-station heartbeat period, s of the vehicle's clock.
HEARTBEAT_PERIOD_S = 0.5
#: Wall time the runner's ground station waits for the vehicle at a lockstep barrier, s.
BARRIER_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 10.0
#: Names of the files a run writes into its output directory.
GCS_TLOG = "gcs.tlog"
SENSOR_TLOG = "sensors.tlog"
TRUTH_TLOG = "truth.tlog"
#: The sensor link's signing key file (a new passphrase per run, mode 0600).
SENSOR_KEY = "sensor_link.key"
CAN_LOG = "can.log"
#: The run's SecOC key for the vehicle CAN (mode 0600; docs/can_security.md).
CAN_KEY = "can.key"
SUMMARY = "summary.json"


class RunnerError(RuntimeError):
    """A process would not start, or a run could not be carried out."""


class Tap(Protocol):
    """A live view of a run (tools.live.LiveTap): the runner feeds it and closes it."""

    def listen_can(self, cfg: CanConfig) -> None: ...

    def on_mavlink(self, msg: Any) -> None: ...

    def poll_truth(self, path: Path) -> int: ...

    def close(self) -> None: ...


class ManagedProcess:
    """A child process that announces itself with one ``READY {json}`` line on stdout."""

    def __init__(self, name: str, argv: list[str], stderr_path: Path) -> None:
        self.name = name
        self._stderr: IO[bytes] = stderr_path.open("wb")
        self.stderr_path = stderr_path
        self.proc = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            stdin=subprocess.DEVNULL,
            text=True,
            start_new_session=True,  # the runner decides the order things stop in
            env=child_env(),  # it ends by itself if the runner dies (hil.lifecycle)
        )
        self.ready: dict[str, Any] | None = None
        self._ready_event = threading.Event()
        threading.Thread(target=self._read_stdout, daemon=True).start()

    def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith("READY ") and self.ready is None:
                try:
                    self.ready = json.loads(line[6:])
                except json.JSONDecodeError:
                    self.ready = {}
                self._ready_event.set()
        self._ready_event.set()

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> dict[str, Any]:
        self._ready_event.wait(timeout_s)
        if self.ready is None:
            code = self.stop()
            raise RunnerError(
                f"{self.name} did not become ready (exit code {code}); its stderr: {self.tail()}"
            )
        return self.ready

    def tail(self, lines: int = 8) -> str:
        if not self._stderr.closed:
            self._stderr.flush()
        text = self.stderr_path.read_text(errors="replace").strip().splitlines()
        return " | ".join(text[-lines:])

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """SIGINT, then SIGKILL if it has not ended after ``timeout_s``; the exit code."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._stderr.close()
        return int(self.proc.returncode)


class GroundStation:
    """The runner's own ground station: heartbeats, and the scenario's actions at their
    simulation time. Every message received is also handed to ``tap`` when there is one.

    Lockstep: on the simulated clock, through the plant's barrier (``hil.gcs_sync``).
    ``at_barrier(t)`` sends what is due by ``t`` in one datagram, followed by a TIMESYNC,
    and returns once the vehicle has answered it (so has handled the rest), with the next
    time it needs the simulation to stop at: the vehicle sees the same heartbeats and
    commands at the same ticks in every run, whatever the host's load.

    Real time: ``service()`` follows the simulation time the vehicle reports
    (SYSTEM_TIME / ATTITUDE time_boot_ms)."""

    def __init__(
        self, endpoint: MavEndpoint, actions: tuple[GcsAction, ...], tap: Tap | None = None
    ) -> None:
        self.endpoint = endpoint
        self.tap = tap
        self.pending = sorted(actions, key=lambda a: a.time_s)
        self.vehicle_time_s = 0.0
        self.sent: list[dict[str, Any]] = []
        self._last_heartbeat = -math.inf
        self._target: tuple[int, int] | None = None
        self._timesync_token = 0
        self._timesync_answered = 0

    def receive(self, timeout_s: float = 0.0) -> None:
        """Take what the vehicle sent, waiting at most ``timeout_s`` s for a first message."""
        for msg in self.endpoint.recv_all(timeout_s):
            if self.tap is not None:
                self.tap.on_mavlink(msg)
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_SUBMARINE:
                self._target = (msg.get_srcSystem(), msg.get_srcComponent())
            elif kind == "TIMESYNC" and msg.tc1 != 0:
                self._timesync_answered = max(self._timesync_answered, msg.ts1)
            elif kind in ("ATTITUDE", "SYSTEM_TIME", "NAMED_VALUE_FLOAT", "VFR_HUD"):
                boot_ms = getattr(msg, "time_boot_ms", None)
                if boot_ms is not None:
                    self.vehicle_time_s = max(self.vehicle_time_s, boot_ms / 1000.0)

    def service(self) -> None:
        """Real time: receive, then send what is due at the vehicle's reported time."""
        self.receive(0.02)
        if self._target is not None:
            self.endpoint.send_all(self._due(self.vehicle_time_s))

    def at_barrier(self, t_s: float) -> float:
        """Lockstep: send what is due at ``t_s`` (s of simulation time) and wait until the
        vehicle has handled it; the time of the next barrier, s. Raises
        RunnerError when the vehicle does not answer within ``BARRIER_TIMEOUT_S``."""
        deadline = time.monotonic() + BARRIER_TIMEOUT_S
        while self._target is None:  # the vehicle's first heartbeat: whom to talk to
            self._check(deadline, "sent no heartbeat")
            self.receive(0.05)
        self.vehicle_time_s = t_s
        self._timesync_token += 1
        token = self._timesync_token
        batch = self._due(t_s)
        batch.append(self.endpoint.mav.timesync_encode(0, token))
        self.endpoint.send_all(batch)
        while self._timesync_answered < token:
            self._check(deadline, f"did not answer TIMESYNC at t = {t_s:.3f} s")
            self.receive(0.05)
        upcoming = [self._last_heartbeat + HEARTBEAT_PERIOD_S]
        if self.pending:
            upcoming.append(self.pending[0].time_s)
        return min(upcoming)

    @staticmethod
    def _check(deadline: float, what: str) -> None:
        if time.monotonic() > deadline:
            raise RunnerError(f"the autopilot {what} within {BARRIER_TIMEOUT_S:g} s (wall)")

    def _due(self, now: float) -> list[Any]:
        """The heartbeat (on the vehicle's clock: its GCS failsafe counts its own time) and
        the actions due at ``now`` s; the actions are recorded as sent."""
        assert self._target is not None
        due = []
        if now - self._last_heartbeat >= HEARTBEAT_PERIOD_S - 1e-9:
            mav = self.endpoint.mav
            due.append(
                mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            )
            self._last_heartbeat = now
        while self.pending and self.pending[0].time_s <= now + 1e-9:
            action = self.pending.pop(0)
            due.append(self._message(action, *self._target))
            self.sent.append({**asdict(action), "sent_at_vehicle_time_s": now})
        return due

    def _message(self, action: GcsAction, system: int, component: int) -> Any:
        mav = self.endpoint.mav
        if action.action in ("arm", "disarm"):
            return mav.command_long_encode(
                system, component, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                1.0 if action.action == "arm" else 0.0, 0, 0, 0, 0, 0, 0,
            )  # fmt: skip
        if action.action == "mode":
            return mav.command_long_encode(
                system, component, mavlink.MAV_CMD_DO_SET_MODE, 0,
                float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(action.value or 0),
                0, 0, 0, 0, 0,
            )  # fmt: skip
        # Depth target as ArduSub takes it: alt in m, negative below the surface.
        ignore_all_but_z = (
            mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        )
        return mav.set_position_target_global_int_encode(
            0, system, component, mavlink.MAV_FRAME_GLOBAL_INT, ignore_all_but_z,
            0, 0, -ft_to_m(float(action.value or 0.0)), 0, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip


@dataclass
class RunOutcome:
    summary: dict[str, Any]
    exit_codes: dict[str, int] = field(default_factory=dict)
    #: The stop signal that ended the run early, if one did.
    interrupted: int | None = None

    @property
    def ok(self) -> bool:
        """The run's verdict (``hil.verdict``: processes, unscripted events, expectations);
        an interrupted run is not ok."""
        return self.interrupted is None and bool(self.summary.get("ok"))


def _write_toml(path: Path, table: dict[str, Any]) -> None:
    path.write_bytes(tomli_w.dumps(_without_none(table)).encode())


def _without_none(value: Any) -> Any:
    # TOML has no null: a missing key means the default (None) to the loaders.
    if isinstance(value, dict):
        return {k: _without_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list | tuple):
        return [_without_none(v) for v in value]
    return value


@dataclass
class HilSession:
    """The running processes of one scenario, and the runner's ground-station endpoint."""

    gcs: MavEndpoint
    autopilot: ManagedProcess
    plant: ManagedProcess
    exit_codes: dict[str, int] = field(default_factory=dict)
    #: Lockstep: the plant's barrier, which puts ``gcs`` on the simulated clock.
    sync: SyncServer | None = None

    def running(self) -> bool:
        return self.plant.proc.poll() is None and self.autopilot.proc.poll() is None


#: The autopilot settings the runner sets itself, and where a user sets them instead.
RUNNER_OWNED_AUTOPILOT: dict[str, str] = {
    "clock": "hil run --realtime or hil sitl choose the clock",
    "can": "use --can or --can-interface/--can-channel",
    "sensor_link": "the runner joins the plant to the autopilot on a free port",
    "gcs_link": "the runner's own ground station uses it; add ground stations with --gcs URL "
    "or [autopilot] gcs_extra",
    "gcs_tlog": "the run writes gcs.tlog into --out",
    "status_path": "the run writes autopilot_status.json into --out",
    "can_key_file": "the run writes a new can.key into --out",
    "log_start_usec": "use hil run --log-start-usec",
}


#: The plant process's settings the runner sets itself, and where a user sets them instead.
RUNNER_OWNED_PLANT: dict[str, str] = {
    "plant": "the plant's physics are the scenario's [plant] table",
    "rate_hz": "set [run] rate_hz",
    "duration_s": "set [run] duration_s",
    "clock": "hil run --realtime or hil sitl choose the clock",
    "can": "use --can or --can-interface/--can-channel",
    "sensor_link": "the runner joins the plant to the autopilot on a free port",
    "gcs_sync": "the runner's ground station sets the lockstep barrier",
    "truth_tlog": "the run writes truth.tlog into --out",
    "sensor_tlog": "the run writes sensors.tlog into --out",
    "status_path": "the run writes plant_status.json into --out",
    "can_key_file": "the run writes a new can.key into --out",
    "log_start_usec": "use hil run --log-start-usec",
}


def check_runner_settings(scenario: Scenario) -> None:
    """Refuse (ConfigError, one line naming the key) a scenario value for a process
    setting the runner sets itself, rather than replace it without a word."""
    where = scenario.source or scenario.name
    for key, hint in RUNNER_OWNED_AUTOPILOT.items():
        if key in scenario.autopilot:
            raise ConfigError(f"{where}: [autopilot] {key} is set by the runner ({hint})")
    for key, hint in RUNNER_OWNED_PLANT.items():
        if key in scenario.plant_sim:
            raise ConfigError(f"{where}: [plant_sim] {key} is set by the runner ({hint})")
    rate = scenario.autopilot.get("core", {}).get("rate_hz")
    if rate is not None and rate != scenario.run.rate_hz:
        raise ConfigError(
            f"{where}: [autopilot.core] rate_hz = {rate} differs from [run] rate_hz = "
            f"{scenario.run.rate_hz}, which both processes run at (set it in [run])"
        )
    sea = scenario.plant.get("sea")
    events = sea.get("events", []) if isinstance(sea, dict) else []
    seeded = [("sensors", scenario.plant.get("sensors")), ("sea", sea)]
    seeded += [(f"sea.events[{i}].sea", e.get("sea")) for i, e in enumerate(events)]
    for table, sub in seeded:
        if isinstance(sub, dict) and sub.get("seed", scenario.run.seed) != scenario.run.seed:
            raise ConfigError(
                f"{where}: [plant.{table}] seed = {sub['seed']} differs from [run] seed = "
                f"{scenario.run.seed}, which seeds the sea and the sensors (set it in [run])"
            )
    if scenario.run.pretrim and "initial_tank_slug" in scenario.plant:
        raise ConfigError(
            f"{where}: [plant] initial_tank_slug is set by [run] pretrim = true (the a priori "
            "trim tank); set pretrim = false to give it yourself"
        )
    # The processes' own checks of their tables, before anything starts: a bad key is
    # one line naming the file here, not a process that dies once the hub and the
    # autopilot are up.
    from autopilot.runtime import config_from_mapping
    from plant_sim.runtime import load_plant_process_config

    try:
        config_from_mapping(scenario.autopilot_table())
        load_plant_process_config({**scenario.plant_sim, "plant": scenario.plant_table()})
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


@contextlib.contextmanager
def hil_session(
    scenario: Scenario,
    out_dir: Path,
    *,
    realtime: bool = False,
    can: CanConfig | None = None,
    python: str = sys.executable,
    tap: Tap | None = None,
    barrier: bool = True,
    gcs_urls: tuple[EndpointUrl, ...] = (),
    until_stopped: bool = False,
    exit_codes: dict[str, int] | None = None,
    log_start_usec: int | None = None,
) -> Iterator[HilSession]:
    """Start the bus (unless ``can`` names one), its recorder, the autopilot and the plant
    simulator for ``scenario``; on exit stop them (plant first) and record exit codes.
    ``tap`` joins the bus before the processes start and is closed after they stopped
    (before the bus goes away), even when starting fails. In lockstep, ``barrier`` puts
    ``session.gcs`` on the simulated clock (``session.sync``, served by a
    ``GroundStation``); False lets the simulation run free of whatever drives
    ``session.gcs`` (an interactive ground station in a test). ``gcs_urls``: more ground
    stations the autopilot serves, after the scenario's ``[autopilot] gcs_extra`` (real
    time only; each held for this run host-wide);
    ``until_stopped``: the plant runs past the scenario's duration until it is stopped;
    ``exit_codes`` (if given) is filled with the processes' exit codes as they stop.

    ``out_dir`` is locked for the run (another live run into it is refused), and a
    scenario value for a setting the runner owns is refused (``check_runner_settings``).
    ``log_start_usec``: the start stamp both processes put on their lockstep logs (None:
    the wall clock now)."""
    check_runner_settings(scenario)
    # The scenario's own extra ground stations are held and checked as --gcs ones are.
    gcs_urls = (*parse_urls(scenario.autopilot.get("gcs_extra", ())), *gcs_urls)
    parse_urls([str(u) for u in gcs_urls])  # no port twice
    if gcs_urls and not realtime:
        raise ConfigError("--gcs needs --realtime: in lockstep the vehicle outruns the clock")
    if log_start_usec is not None and realtime:
        raise ConfigError(
            "--log-start-usec is for lockstep runs: in real time the logs carry the wall clock"
        )
    prepare_out_dir(out_dir)
    clock = "realtime" if realtime else "lockstep"
    # One time base for the run's logs, read once and handed to both processes.
    start_usec = wall_clock_usec() if log_start_usec is None else log_start_usec
    sensor_port = free_port()
    can_key = str(write_key_file(out_dir / CAN_KEY))  # a new key per run: fresh FVs from 0
    started: list[ManagedProcess] = []
    exit_codes = {} if exit_codes is None else exit_codes
    with contextlib.ExitStack() as stack:
        # Closed last: from the processes' stop on, the whole shutdown is one block.
        shutdown = stack.enter_context(contextlib.ExitStack())
        stack.enter_context(DirLock(out_dir))
        for url in gcs_urls:
            stack.enter_context(PortLock(str(url)))
            check_free(url)
        if can is None:
            can = stack.enter_context(CanHub()).config
        recorder = BusRecorder(can, out_dir / CAN_LOG)
        stack.callback(recorder.stop)
        if tap is not None:
            stack.callback(tap.close)
            tap.listen_can(can)
        gcs = MavEndpoint("udpin", "127.0.0.1", 0, source_system=255, source_component=190)
        stack.callback(gcs.close)
        sync = SyncServer() if barrier and not realtime else None
        if sync is not None:
            stack.callback(sync.close)
        # The sensor link is signed with a key of this run's own: forged sensor data is refused.
        key_file = str(write_signing_key(out_dir / SENSOR_KEY))
        sensor_link = {"host": "127.0.0.1", "port": sensor_port, "signing_key_file": key_file}

        autopilot_table = scenario.autopilot_table()
        autopilot_table.update(
            clock=clock,
            can=asdict(can),
            sensor_link={**sensor_link, "role": "udpin", "max_datagram": MAX_TICK_DATAGRAM},
            gcs_link={"role": "udpout", "host": "127.0.0.1", "port": gcs.port},
            gcs_tlog=str(out_dir / GCS_TLOG),
            status_path=str(out_dir / "autopilot_status.json"),
            can_key_file=can_key,
            log_start_usec=start_usec,
        )
        if gcs_urls:
            autopilot_table["gcs_extra"] = [str(u) for u in gcs_urls]
        plant_table = {
            **scenario.plant_sim,
            "plant": scenario.plant_table(),
            "rate_hz": scenario.run.rate_hz,
            "duration_s": None if until_stopped else scenario.run.duration_s,
            "clock": clock,
            "can": asdict(can),
            "sensor_link": {**sensor_link, "role": "udpout"},
            "truth_tlog": str(out_dir / TRUTH_TLOG),
            "sensor_tlog": str(out_dir / SENSOR_TLOG),
            "status_path": str(out_dir / "plant_status.json"),
            "can_key_file": can_key,
            "log_start_usec": start_usec,
        }
        if sync is not None:
            plant_table["gcs_sync"] = {"port": sync.port}
        _write_toml(out_dir / "autopilot.toml", autopilot_table)
        _write_toml(out_dir / "plant.toml", plant_table)
        try:
            # The autopilot first: the plant's first sensor tick needs its bound port.
            autopilot = ManagedProcess(
                "autopilot",
                [python, "-m", "autopilot", "--config", str(out_dir / "autopilot.toml")],
                out_dir / "autopilot.stderr.log",
            )
            started.append(autopilot)
            autopilot.wait_ready()
            plant = ManagedProcess(
                "plant_sim",
                [python, "-m", "plant_sim", "--config", str(out_dir / "plant.toml")],
                out_dir / "plant_sim.stderr.log",
            )
            started.append(plant)
            ready = plant.wait_ready()
            if sync is not None:
                sync.connect(int(ready["gcs_sync_port"]))
            yield HilSession(
                gcs=gcs, autopilot=autopilot, plant=plant, exit_codes=exit_codes, sync=sync
            )
        finally:
            # Normal end, a stop signal or an error: stop what runs, plant first, and let
            # no further signal cut that short (the context's own closing too).
            shutdown.enter_context(shutdown_block())
            for p in sorted(started, key=lambda p: p.name != "plant_sim"):
                exit_codes[p.name] = p.stop()


class _Listeners:
    """What hears the runner's ground station: the live tap and the progress display."""

    def __init__(self, tap: Tap | None, progress: Progress | None) -> None:
        self._targets = [t for t in (tap, progress) if t is not None]

    def on_mavlink(self, msg: Any) -> None:
        for target in self._targets:
            target.on_mavlink(msg)


def run_scenario(
    scenario: Scenario,
    out_dir: Path,
    *,
    realtime: bool = False,
    can: CanConfig | None = None,
    python: str = sys.executable,
    tap: Tap | None = None,
    gcs_urls: tuple[EndpointUrl, ...] = (),
    until_stopped: bool = False,
    progress: Progress | None = None,
    log_start_usec: int | None = None,
) -> RunOutcome:
    """Carry out ``scenario``; logs and summary.json go to ``out_dir``; ``tap`` (if any)
    sees the run live and is closed at its end; ``progress`` (if any) is kept up to date.

    A stop signal (``hil.lifecycle.Interrupted``) ends the run early: the processes stop,
    the logs close, and summary.json holds the metrics so far with ``interrupted`` set.
    ``log_start_usec``: the lockstep logs' start stamp (us since the epoch; None: the
    wall clock at the start); two lockstep runs with the same one give byte-identical
    logs."""
    sent: list[dict[str, Any]] = []
    exit_codes: dict[str, int] = {}
    interrupted: Interrupted | None = None
    station: GroundStation | None = None
    try:
        with hil_session(
            scenario,
            out_dir,
            realtime=realtime,
            can=can,
            python=python,
            tap=tap,
            gcs_urls=gcs_urls,
            until_stopped=until_stopped,
            exit_codes=exit_codes,
            log_start_usec=log_start_usec,
        ) as session:
            listeners = _Listeners(tap, progress)
            station = GroundStation(session.gcs, scenario.gcs, listeners)  # type: ignore[arg-type]
            while session.running():
                if session.sync is None:
                    station.service()
                else:
                    _lockstep_service(session.sync, station)
                if tap is not None:
                    tap.poll_truth(out_dir / TRUTH_TLOG)
                if progress is not None:
                    progress.update()
    except Interrupted as exc:
        interrupted = exc
    finally:
        if progress is not None:
            progress.close()
    with shutdown_block():
        if station is not None:
            sent = station.sent
        summary = summarize(scenario, out_dir, exit_codes, sent)
        if interrupted is not None:
            summary["interrupted"] = {
                "signal": signal.Signals(interrupted.signum).name,
                "vehicle_time_s": station.vehicle_time_s if station is not None else 0.0,
            }
            if not until_stopped:  # the scenario did not run to its end
                summary["ok"] = False
                summary["verdict"].append(f"interrupted by {summary['interrupted']['signal']}")
        (out_dir / SUMMARY).write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    return RunOutcome(
        summary=summary,
        exit_codes=exit_codes,
        interrupted=None if interrupted is None else interrupted.signum,
    )


def _lockstep_service(sync: SyncServer, station: GroundStation) -> None:
    """Wait a little for the plant's next barrier and serve it; take the vehicle's traffic."""
    readable, _, _ = select.select([sync.fileno(), station.endpoint.fileno()], [], [], 0.05)
    if sync.fileno() in readable and (usec := sync.poll(0.0)) is not None:
        next_s = station.at_barrier(usec / 1e6)
        sync.release(usec, max(round(next_s * 1e6), usec + 1))
    station.receive(0.0)


def _json_default(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "tolist"):
        return v.tolist()
    return str(v)


def reference_depth(scenario: Scenario, t: np.ndarray, initial_depth_ft: float) -> np.ndarray:
    """The guidance's depth reference over ``t`` for the scenario's depth targets, replayed
    through the autopilot's own rate/acceleration-limited filter (autopilot.guidance)."""
    from autopilot.runtime import config_from_mapping

    core: AutopilotConfig = config_from_mapping(scenario.autopilot_table()).core
    guidance = DepthTargetFilter(core.guidance)
    guidance.reset(initial_depth_ft)
    targets = scenario.depth_targets()
    out = np.empty(t.size)
    dt = 1.0 / scenario.run.rate_hz
    for k, tk in enumerate(t):
        while targets and targets[0][0] <= tk + 1e-9:
            guidance.set_target(targets.pop(0)[1])
        out[k] = guidance.step(dt).x_d[vehicle.H]
    return out


def summarize(
    scenario: Scenario,
    out_dir: Path,
    exit_codes: dict[str, int],
    gcs_actions: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The run's metrics from the truth log, its events from the ground-station log, the
    processes' own counters, and the verdict (``ok``, ``verdict``: why not)."""
    summary: dict[str, Any] = {
        "scenario": scenario.name,
        "exit_codes": exit_codes,
        # The truth the plant simulated, against the autopilot's nominal model.
        "vehicle": scenario.plant_vehicle(),
        "model_error": scenario.model_error().as_table(),
    }
    truth_path = out_dir / TRUTH_TLOG
    end_stamp_s = None
    if truth_path.exists():
        log = read_tlog(truth_path)
        records = list(log)
        rows = decode_truth(r.message for r in records)
        end_stamp_s = records[-1].timestamp_s if records else None
        summary["truth_log_truncated"] = log.truncated
        if rows:
            t = np.array([r.time_s for r in rows])
            depth = np.array([r.depth_ft for r in rows])
            ref = reference_depth(scenario, t, depth[0])
            truth = load_vehicle(scenario.plant_vehicle())
            metrics = depth_run_metrics(
                t,
                depth,
                ref,
                np.array([r.theta_rad for r in rows]),
                np.array([[r.bow_rad, r.stern_rad] for r in rows]),
                settle_s=scenario.run.settle_s,
                plane_limit_rad=truth.plane_limit_rad,
                hf_cutoff_hz=wave_band_cutoff_hz(
                    sea_state_of(scenario), scenario.run.rate_hz, truth.speed_ft_s
                ),
                at_surface=np.array([bool(r.at_surface) for r in rows]),
            )
            summary["settle_s"] = scenario.run.settle_s
            summary.update(metrics)
            summary["ticks"] = len(rows)
            summary["simulated_s"] = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    for name in ("autopilot_status.json", "plant_status.json"):
        path = out_dir / name
        if path.exists():
            with contextlib.suppress(json.JSONDecodeError):
                summary[name.removesuffix(".json")] = json.loads(path.read_text())
    if gcs_actions:
        summary["gcs_actions"] = gcs_actions
    if (out_dir / GCS_TLOG).exists():
        events = read_events(out_dir / GCS_TLOG, end_stamp_s=end_stamp_s)
        summary.update(event_counts(scenario, events))
    verdict = judge(summary, scenario.expect)
    summary["ok"] = verdict.ok
    summary["verdict"] = list(verdict.failures)
    summary["expectations"] = list(verdict.checks)
    return summary


def event_counts(scenario: Scenario, events: list[RunEvent]) -> dict[str, Any]:
    """The events as the summary lists them, and the counts the verdict reads (of the events
    until the simulation's end, not its shutdown's): changes no ground station asked for
    (an auto-arm the scenario configures is asked for), failsafes, and texts of severity
    CRITICAL or worse."""
    listed = events
    events = [e for e in events if not e.after_end]
    auto_arm = bool(scenario.autopilot.get("auto_arm", False))
    unscripted = {"mode": 0, "arm": 0, "disarm": 0}
    for e in events:
        if e.kind in unscripted and not e.commanded:
            if e.kind == "arm" and auto_arm:
                auto_arm = False  # the first arm only
                continue
            unscripted[e.kind] += 1
    return {
        "events": [e.as_dict() for e in listed],
        "unscripted_mode_changes": unscripted["mode"],
        "unscripted_arms": unscripted["arm"],
        "unscripted_disarms": unscripted["disarm"],
        "failsafes": sum(e.kind == "failsafe" for e in events),
        "critical_texts": sum(
            e.kind == "text" and e.severity is not None and e.severity <= CRITICAL for e in events
        ),
    }


def sea_state_of(scenario: Scenario) -> int:
    """The sea state of the scenario's plant (the operator's, for a schedule of seas)."""
    sea = scenario.plant.get("sea", {})
    return int(sea.get("sea_state", 0)) if "events" not in sea else scenario.trim_sea_state()


#: Events printed at most (summary.json has them all).
PRINTED_EVENTS = 20


def print_summary(summary: dict[str, Any], stream: IO[str] = sys.stdout) -> None:
    keys = [
        "scenario", "ok", "ticks", "simulated_s", "max_depth_error_ft", "rms_depth_error_ft",
        "mean_depth_offset_ft", "max_pitch_error_deg", "submerged_after_settle",
        "plane_saturation_pct", "plane_tv_deg_per_min", "hf_power_ratio", "failsafes",
        "unscripted_mode_changes", "unscripted_disarms", "critical_texts",
    ]  # fmt: skip
    if "window_start_s" in summary:
        window = f"{summary['window_start_s']:.6g}-{summary['window_end_s']:.6g} s"
        stream.write(f"{'metrics over':>24}: {window} (simulation time)\n")
    for k in keys:
        if k in summary:
            v = summary[k]
            stream.write(f"{k:>24}: {v:.4g}\n" if isinstance(v, float) else f"{k:>24}: {v}\n")
    stream.write(f"{'exit_codes':>24}: {summary.get('exit_codes')}\n")
    events = summary.get("events", [])
    if events:
        stream.write(f"events ({len(events)}):\n")
        for e in events[:PRINTED_EVENTS]:
            how = " (commanded)" if e.get("commanded") else ""
            how += " (after the end)" if e.get("after_end") else ""
            stream.write(f"  {e['time_s']:10.2f} s  {e['kind']:<16} {e['text']}{how}\n")
        if len(events) > PRINTED_EVENTS:
            stream.write(f"  ... {len(events) - PRINTED_EVENTS} more in summary.json\n")
    for reason in summary.get("verdict", []):
        stream.write(f"NOT OK: {reason}\n")
    stream.flush()
