"""Real-time mode at the control rate: missed deadlines, loop jitter, and the
sensor-to-servo-command latency, with and without a ground station streaming.

Two measurements:

- ``bench_runner``: ``hil.runner.run_scenario(..., realtime=True)``, the processes'
  status files read afterwards (their schedulers' statistics: overruns, skipped
  ticks, lateness of the tick start against when it was due = the jitter; the
  plant's ``RealTimeScheduler`` and the autopilot's ``TriggeredScheduler`` define
  them, hil.clock).
- ``bench_latency``: the status files do not hold the latency, so this harness
  runs the real autopilot process (``python -m autopilot``, real time, its
  configured ``realtime_trigger``: by default a tick on each sample's arrival)
  against a plant in this process, ``LatencyPlant``: the project's PlantProcess,
  running as it does in a HIL run (its real-time loop reads the bus once a period
  without waiting and sleeps in between), that stamps each PLANE_CMD with the
  kernel's arrival time of its datagram (``PlantProcess.arrival_s``, the UDP CAN
  bus's SO_TIMESTAMPNS). Latency = that arrival minus the latest HIL_SENSOR send
  before it (``PlantProcess.sensors_sent_s``; both wall clock, one machine). With
  sample-triggered ticking it is the sensor link's transit, the autopilot's wake-up
  and tick, and PLANE_CMD's send up to its delivery to the plant's socket: when the
  command has reached the servos' emulation, as a CAN controller would stamp it,
  however late the plant's loop reads it. (A harness that waited on the bus for the
  command instead would change what it measures: every PLANE_CMD would then wake a
  sleeping receiver, which costs the autopilot's send ~0.1 ms here,
  docs/performance.md.) With ``realtime_trigger = "schedule"`` it would also hold
  the phase between the two free-running 50 Hz loops (anything in [0, period)). A
  ground station in a third process either only sends heartbeats or requests every
  stream at the link's maximum rate (REQUEST_DATA_STREAM ALL).
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np
import tomli_w

from hil.can_transport import CanHub
from hil.net import free_port
from hil.runner import ManagedProcess, run_scenario
from hil.scenario import Scenario
from plant_sim.runtime import PlantProcess, load_plant_process_config


@dataclass(frozen=True)
class RealtimeStats:
    """Of the autopilot and the plant together: the worse of the two, ms."""

    missed_deadlines: int
    jitter_p99_ms: float
    jitter_max_ms: float
    tick_p99_ms: float


def realtime_stats(autopilot_status: dict[str, Any], plant_status: dict[str, Any]) -> RealtimeStats:
    """Missed deadlines (overruns + skipped ticks) and start lateness of both loops."""
    ap = autopilot_status.get("timing", {})
    pl = plant_status.get("realtime", {})

    def worst(key: str) -> float:
        values = [float(v) for v in (ap.get(key), pl.get(key)) if v is not None]
        return max(values) if values else float("nan")

    missed = sum(int(s.get(k) or 0) for s in (ap, pl) for k in ("overruns", "skipped"))
    return RealtimeStats(
        missed_deadlines=missed,
        jitter_p99_ms=worst("late_p99_ms"),
        jitter_max_ms=worst("late_max_ms"),
        tick_p99_ms=float(ap.get("tick_p99_ms", float("nan"))),
    )


def bench_runner(scenario: Scenario, out_dir: Path) -> RealtimeStats:
    """``run_scenario`` in real time; the statistics of its status files."""
    outcome = run_scenario(scenario, out_dir, realtime=True)
    if not outcome.ok:
        raise RuntimeError(f"real-time run failed: exit codes {outcome.exit_codes}")
    s = outcome.summary
    return realtime_stats(s.get("autopilot_status", {}), s.get("plant_status", {}))


class Answers:
    """Latencies of answers to requests: an answer at t answers the latest request at or
    before t that is still open, and closes it and the ones before it (``keep``: the
    open requests kept, at most)."""

    def __init__(self, keep: int = 8) -> None:
        self._open: deque[float] = deque(maxlen=keep)
        self.latencies_s: list[float] = []

    def request(self, at_s: float) -> None:
        self._open.append(at_s)

    def answer(self, at_s: float) -> None:
        before = [r for r in self._open if r <= at_s]
        if not before:
            return  # nothing open: a second answer to the same request
        self.latencies_s.append(at_s - before[-1])
        while self._open and self._open[0] <= before[-1]:
            self._open.popleft()


class LatencyPlant(PlantProcess):
    """PlantProcess that stamps each PLANE_CMD with its arrival: ``answers.latencies_s``
    (s) holds, for each HIL_SENSOR answered, its first PLANE_CMD's arrival minus its send."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.answers = Answers()

    def serve_bus(self, t: float) -> None:
        """The plant's own step 4; the last sensor send waits for its answer."""
        self.answers.request(self.sensors_sent_s)
        super().serve_bus(t)

    def handle_frame(self, frame: can.Message, t: float) -> bool:
        """The plant's own handling; a PLANE_CMD that answers is stamped on arrival."""
        answers = super().handle_frame(frame, t)
        if answers and (arrival := self.arrival_s()) is not None:
            self.answers.answer(arrival)
        return answers


@dataclass(frozen=True)
class LatencyResult:
    #: The fastest answer: the transports and the tick at their best.
    latency_min_ms: float
    latency_p50_ms: float
    latency_p99_ms: float
    answered: int
    ticks: int
    stats: RealtimeStats
    gcs_packets_sent: int


def bench_latency(scenario: Scenario, out_dir: Path, stream: bool) -> LatencyResult:
    """The real autopilot process against ``LatencyPlant`` in real time for the
    scenario's duration, a ground station streaming at full rate or not."""
    out_dir.mkdir(parents=True, exist_ok=True)
    gcs_port = free_port()
    gcs_argv = [sys.executable, "-m", "tools.bench.peers", "gcs", str(gcs_port)]
    gcs = subprocess.Popen(
        [*gcs_argv, "--stream"] if stream else gcs_argv, stdin=subprocess.DEVNULL
    )
    try:
        with CanHub() as hub:
            sensor_port = free_port()
            ap_table = scenario.autopilot_table()
            ap_table.update(
                clock="realtime",
                can=asdict(hub.config),
                sensor_link={"role": "udpin", "host": "127.0.0.1", "port": sensor_port},
                gcs_link={"role": "udpout", "host": "127.0.0.1", "port": gcs_port},
                status_path=str(out_dir / "autopilot_status.json"),
            )
            (out_dir / "autopilot.toml").write_text(tomli_w.dumps(ap_table))
            autopilot = ManagedProcess(
                "autopilot",
                [sys.executable, "-m", "autopilot", "--config", str(out_dir / "autopilot.toml")],
                out_dir / "autopilot.stderr.log",
            )
            try:
                autopilot.wait_ready()
                plant = LatencyPlant(
                    load_plant_process_config(
                        {
                            "plant": scenario.plant_table(),
                            "rate_hz": scenario.run.rate_hz,
                            "duration_s": scenario.run.duration_s,
                            "clock": "realtime",
                            "can": asdict(hub.config),
                            "sensor_link": {
                                "role": "udpout",
                                "host": "127.0.0.1",
                                "port": sensor_port,
                            },
                            "status_path": str(out_dir / "plant_status.json"),
                        }
                    )
                )
                with plant:
                    plant.run()
                plant_status = plant.status()
            finally:
                autopilot.stop()
    finally:
        gcs.terminate()
        gcs.wait(5.0)
    ap_status = json.loads((out_dir / "autopilot_status.json").read_text())
    lat_ms = np.asarray(plant.answers.latencies_s) * 1e3
    return LatencyResult(
        latency_min_ms=float(lat_ms.min()) if lat_ms.size else float("nan"),
        latency_p50_ms=float(np.percentile(lat_ms, 50)) if lat_ms.size else float("nan"),
        latency_p99_ms=float(np.percentile(lat_ms, 99)) if lat_ms.size else float("nan"),
        answered=int(lat_ms.size),
        ticks=plant.counters.ticks,
        stats=realtime_stats(ap_status, plant_status),
        gcs_packets_sent=int(ap_status.get("gcs_link", {}).get("packets_sent", 0)),
    )
