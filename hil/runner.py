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

Ctrl-C stops everything in order with the logs complete.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import subprocess
import sys
import threading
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
from hil.mavlink import MavEndpoint, mavlink
from hil.net import free_port
from hil.scenario import GcsAction, Scenario
from hil.sensor_link import decode_truth
from hil.tlog import read_tlog, wall_clock_usec
from hil.units import ft_to_m
from tools.metrics import depth_run_metrics, wave_band_cutoff_hz

READY_TIMEOUT_S = 30.0
#: Ground-station heartbeat period, s of the vehicle's clock.
HEARTBEAT_PERIOD_S = 0.5
STOP_TIMEOUT_S = 10.0
#: Names of the files a run writes into its output directory.
GCS_TLOG = "gcs.tlog"
SENSOR_TLOG = "sensors.tlog"
TRUTH_TLOG = "truth.tlog"
CAN_LOG = "can.log"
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
    """The runner's own ground station: heartbeats, and the scenario's actions played at
    the simulation time the vehicle reports (SYSTEM_TIME / ATTITUDE time_boot_ms).
    Every message received is also handed to ``tap`` when there is one."""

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

    def service(self) -> None:
        mav = self.endpoint.mav
        for msg in self.endpoint.recv_all(0.02):
            if self.tap is not None:
                self.tap.on_mavlink(msg)
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_SUBMARINE:
                self._target = (msg.get_srcSystem(), msg.get_srcComponent())
            elif kind in ("ATTITUDE", "SYSTEM_TIME", "NAMED_VALUE_FLOAT", "VFR_HUD"):
                boot_ms = getattr(msg, "time_boot_ms", None)
                if boot_ms is not None:
                    self.vehicle_time_s = max(self.vehicle_time_s, boot_ms / 1000.0)
        # Heartbeats on the vehicle's clock: in lockstep it runs faster than the wall
        # clock, and the vehicle's GCS failsafe counts its own time.
        now = self.vehicle_time_s
        if self._target is not None and now - self._last_heartbeat >= HEARTBEAT_PERIOD_S:
            self.endpoint.send(
                mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            )
            self._last_heartbeat = now
        while self._target and self.pending and self.pending[0].time_s <= self.vehicle_time_s:
            action = self.pending.pop(0)
            self.endpoint.send(self._message(action, *self._target))
            self.sent.append({**asdict(action), "sent_at_vehicle_time_s": self.vehicle_time_s})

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

    @property
    def ok(self) -> bool:
        return all(code == 0 for code in self.exit_codes.values())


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

    def running(self) -> bool:
        return self.plant.proc.poll() is None and self.autopilot.proc.poll() is None


@contextlib.contextmanager
def hil_session(
    scenario: Scenario,
    out_dir: Path,
    *,
    realtime: bool = False,
    can: CanConfig | None = None,
    python: str = sys.executable,
    tap: Tap | None = None,
    log_start_usec: int | None = None,
) -> Iterator[HilSession]:
    """Start the bus (unless ``can`` names one), its recorder, the autopilot and the plant
    simulator for ``scenario``; on exit stop them (plant first) and record exit codes.
    ``tap`` joins the bus before the processes start and is closed after they stopped
    (before the bus goes away), even when starting fails. ``log_start_usec``: the start
    stamp both processes put on their lockstep logs (None: the wall clock now)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    clock = "realtime" if realtime else "lockstep"
    # One time base for the run's logs, read once and handed to both processes.
    start_usec = wall_clock_usec() if log_start_usec is None else log_start_usec
    sensor_port = free_port()
    started: list[ManagedProcess] = []
    exit_codes: dict[str, int] = {}
    with contextlib.ExitStack() as stack:
        if can is None:
            can = stack.enter_context(CanHub()).config
        recorder = BusRecorder(can, out_dir / CAN_LOG)
        stack.callback(recorder.stop)
        if tap is not None:
            stack.callback(tap.close)
            tap.listen_can(can)
        gcs = MavEndpoint("udpin", "127.0.0.1", 0, source_system=255, source_component=190)
        stack.callback(gcs.close)

        autopilot_table = scenario.autopilot_table()
        autopilot_table.update(
            clock=clock,
            can=asdict(can),
            sensor_link={"role": "udpin", "host": "127.0.0.1", "port": sensor_port},
            gcs_link={"role": "udpout", "host": "127.0.0.1", "port": gcs.port},
            gcs_tlog=str(out_dir / GCS_TLOG),
            status_path=str(out_dir / "autopilot_status.json"),
            log_start_usec=start_usec,
        )
        plant_table = {
            "plant": scenario.plant_table(),
            "rate_hz": scenario.run.rate_hz,
            "duration_s": scenario.run.duration_s,
            "clock": clock,
            "can": asdict(can),
            "sensor_link": {"role": "udpout", "host": "127.0.0.1", "port": sensor_port},
            "truth_tlog": str(out_dir / TRUTH_TLOG),
            "sensor_tlog": str(out_dir / SENSOR_TLOG),
            "status_path": str(out_dir / "plant_status.json"),
            "log_start_usec": start_usec,
        }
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
            plant.wait_ready()
            yield HilSession(gcs=gcs, autopilot=autopilot, plant=plant, exit_codes=exit_codes)
        finally:
            # Normal end, Ctrl-C or an error: stop what runs, plant first.
            for p in sorted(started, key=lambda p: p.name != "plant_sim"):
                exit_codes[p.name] = p.stop()


def run_scenario(
    scenario: Scenario,
    out_dir: Path,
    *,
    realtime: bool = False,
    can: CanConfig | None = None,
    python: str = sys.executable,
    tap: Tap | None = None,
    log_start_usec: int | None = None,
) -> RunOutcome:
    """Carry out ``scenario``; logs and summary.json go to ``out_dir``; ``tap`` (if any)
    sees the run live and is closed at its end. ``log_start_usec``: the lockstep logs'
    start stamp (us since the epoch; None: the wall clock at the start); two lockstep
    runs with the same one give byte-identical logs."""
    sent: list[dict[str, Any]] = []
    with hil_session(
        scenario,
        out_dir,
        realtime=realtime,
        can=can,
        python=python,
        tap=tap,
        log_start_usec=log_start_usec,
    ) as session:
        station = GroundStation(session.gcs, scenario.gcs, tap)
        while session.running():
            station.service()
            if tap is not None:
                tap.poll_truth(out_dir / TRUTH_TLOG)
        sent = station.sent
        exit_codes = session.exit_codes
    summary = summarize(scenario, out_dir, exit_codes, sent)
    (out_dir / SUMMARY).write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    return RunOutcome(summary=summary, exit_codes=exit_codes)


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
    """The run's metrics from the truth log, with the processes' own counters."""
    summary: dict[str, Any] = {
        "scenario": scenario.name,
        "exit_codes": exit_codes,
        "ok": all(c == 0 for c in exit_codes.values()),
    }
    truth_path = out_dir / TRUTH_TLOG
    if truth_path.exists():
        log = read_tlog(truth_path)
        rows = decode_truth(log.messages())
        summary["truth_log_truncated"] = log.truncated
        if rows:
            t = np.array([r.time_s for r in rows])
            depth = np.array([r.depth_ft for r in rows])
            ref = reference_depth(scenario, t, depth[0])
            metrics = depth_run_metrics(
                t,
                depth,
                ref,
                np.array([r.theta_rad for r in rows]),
                np.array([[r.bow_rad, r.stern_rad] for r in rows]),
                settle_s=scenario.run.settle_s,
                plane_limit_rad=vehicle.PLANE_LIMIT_RAD,
                hf_cutoff_hz=wave_band_cutoff_hz(sea_state_of(scenario), scenario.run.rate_hz),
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
    return summary


def sea_state_of(scenario: Scenario) -> int:
    """The sea state of the scenario's plant (the operator's, for a schedule of seas)."""
    sea = scenario.plant.get("sea", {})
    return int(sea.get("sea_state", 0)) if "events" not in sea else scenario.trim_sea_state()


def print_summary(summary: dict[str, Any], stream: IO[str] = sys.stdout) -> None:
    keys = [
        "scenario", "ok", "ticks", "simulated_s", "max_depth_error_ft", "rms_depth_error_ft",
        "mean_depth_offset_ft", "max_pitch_error_deg", "submerged_after_settle",
        "plane_saturation_pct", "plane_tv_deg_per_min", "hf_power_ratio",
    ]  # fmt: skip
    if "window_start_s" in summary:
        window = f"{summary['window_start_s']:.6g}-{summary['window_end_s']:.6g} s"
        stream.write(f"{'metrics over':>24}: {window} (simulation time)\n")
    for k in keys:
        if k in summary:
            v = summary[k]
            stream.write(f"{k:>24}: {v:.4g}\n" if isinstance(v, float) else f"{k:>24}: {v}\n")
    stream.write(f"{'exit_codes':>24}: {summary.get('exit_codes')}\n")
    stream.flush()
