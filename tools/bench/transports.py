"""Lockstep HIL speed over the real transports, the transports' own limit, the
in-process speed of the same scenario, and the processes' peak memory.

Lockstep speed is simulated time over the wall time of the plant's loop, from
its first tick to its last (``loop_wall_s`` of the plant's status file), so
process start-up and the summary's computation are not counted; the end-to-end
figure (the whole ``run_scenario`` call) is reported beside it. (The run's
candump log cannot give it: in lockstep its stamps are the run's start plus the
simulation time.)

The transport limit is a ping-pong with no work attached: a CAN frame over the
bus to an echo process, a UDP MAVLink message back, one at a time. A lockstep
tick needs at least that round trip (sensors out, PLANE_CMD back), so ticks per
wall second over round trips per second says how much of the step is transport.
Both run over the default hub (``hil.can_transport.DEFAULT_HUB``) unless told
otherwise; ``bench_ping_pong_by_hub`` measures the ping-pong over every hub
``CanHub`` can run, for comparison.
"""

from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import can
import psutil

from hil.can_transport import DEFAULT_HUB, CanHub, HubInterface, open_bus
from hil.inprocess import simulate
from hil.mavlink import MavEndpoint
from hil.runner import run_scenario
from hil.scenario import Scenario, inprocess_spec
from tools.bench import variant
from tools.bench.peers import STOP

PING_ID = 0x7F0
#: The plant's integration step unless the control period is shorter, s.
DEFAULT_PLANT_STEP_S = 0.02
#: /proc sampling period of the memory monitor, s.
RSS_POLL_S = 0.1


@dataclass(frozen=True)
class LockstepResult:
    simulated_s: float
    loop_wall_s: float
    total_wall_s: float
    ticks: int
    ok: bool

    @property
    def speedup(self) -> float:
        """Simulated seconds per wall second of the plant's loop."""
        return self.simulated_s / self.loop_wall_s

    @property
    def end_to_end_speedup(self) -> float:
        return self.simulated_s / self.total_wall_s

    @property
    def step_rate_hz(self) -> float:
        """Lockstep ticks per wall second."""
        return self.ticks / self.loop_wall_s


def loop_wall_s(summary: dict[str, Any]) -> float:
    """Wall time of the plant's loop in a run's summary (its status file), s; NaN if the
    plant wrote none."""
    status = summary.get("plant_status")
    return float(status["loop_wall_s"]) if isinstance(status, dict) else math.nan


class PeakRss:
    """Peak RSS (VmHWM, MB) of every descendant process, sampled from /proc while
    running; a process's VmHWM is its own high-water mark, so sampling it late is
    enough as long as it is read before the process exits."""

    def __init__(self) -> None:
        self.peak_mb: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def __enter__(self) -> PeakRss:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _poll(self) -> None:
        me = psutil.Process()
        while not self._stop.wait(RSS_POLL_S):
            for child in me.children(recursive=True):
                try:
                    name, hwm = _process_name(child.cmdline()), _vm_hwm_mb(child.pid)
                except (psutil.Error, OSError, ValueError):
                    continue  # it ended between the listing and the read
                self.peak_mb[name] = max(self.peak_mb.get(name, 0.0), hwm)


def _process_name(cmdline: list[str]) -> str:
    if "-m" in cmdline:
        module = cmdline[cmdline.index("-m") + 1]
        return "can_hub" if module == "hil.udp_can" else module
    return "can_hub" if any("can_remote" in part for part in cmdline) else " ".join(cmdline[:2])


def _vm_hwm_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    raise ValueError(f"no VmHWM for pid {pid}")


def bench_lockstep(
    scenario: Scenario, out_dir: Path, hub: HubInterface = DEFAULT_HUB
) -> tuple[LockstepResult, dict[str, float]]:
    """``run_scenario`` in lockstep over ``hub``; its speed and the peak RSS of its processes."""
    with PeakRss() as rss:
        t0 = time.perf_counter()
        with CanHub(interface=hub) as can_hub:
            outcome = run_scenario(scenario, out_dir, can=can_hub.config)
        total = time.perf_counter() - t0
    result = LockstepResult(
        simulated_s=float(outcome.summary.get("simulated_s", float("nan"))),
        loop_wall_s=loop_wall_s(outcome.summary),
        total_wall_s=total,
        ticks=int(outcome.summary.get("ticks", 0)),
        ok=outcome.ok,
    )
    return result, rss.peak_mb


def lockstep_vs_rate(
    scenario: Scenario, rates_hz: tuple[float, ...], duration_s: float
) -> dict[float, LockstepResult | str]:
    """Lockstep speed of the dive, ``duration_s`` long, at each control rate (the plant
    integrates one step per period above 50 Hz: its period must be whole steps). A
    rate the processes cannot run gives the error's text instead."""
    results: dict[float, LockstepResult | str] = {}
    for rate in rates_hz:
        with tempfile.TemporaryDirectory(prefix="bench_rate_") as tmp:
            step_s = min(DEFAULT_PLANT_STEP_S, 1.0 / rate)
            s = variant(scenario, duration_s=duration_s, rate_hz=rate, plant={"dt_s": step_s})
            try:
                results[rate] = bench_lockstep(s, Path(tmp))[0]
            except Exception as exc:  # one rate failing is a result, not the end of the sweep
                results[rate] = f"{type(exc).__name__}: {exc}"
    return results


def bench_inprocess(scenario: Scenario) -> tuple[float, float]:
    """(simulated s, wall s) of ``hil.inprocess.simulate`` on the scenario."""
    spec = inprocess_spec(scenario)
    t0 = time.perf_counter()
    simulate(spec)
    return spec.duration_s, time.perf_counter() - t0


def _round_trip(bus: can.BusABC, link: MavEndpoint, ping: can.Message) -> None:
    bus.send(ping)
    if link.recv(5.0) is None:
        raise RuntimeError("ping-pong: no answer from the echo process within 5 s")


def bench_ping_pong_by_hub(duration_s: float) -> dict[HubInterface, float]:
    """``bench_ping_pong`` over each hub ``CanHub`` can run, round trips per wall second."""
    return {hub: bench_ping_pong(duration_s, hub=hub) for hub in get_args(HubInterface)}


def bench_ping_pong(duration_s: float, warmup: int = 50, hub: HubInterface = DEFAULT_HUB) -> float:
    """Round trips per wall second: CAN frame over a fresh ``hub`` out, UDP MAVLink back."""
    with CanHub(interface=hub) as can_hub:
        link = MavEndpoint("udpin", "127.0.0.1", 0, source_system=255, source_component=190)
        bus = open_bus(can_hub.config)
        command = [sys.executable, "-m", "tools.bench.peers", "echo", str(link.port)]
        command += ["--can-interface", can_hub.interface, "--can-channel", can_hub.url]
        echo = subprocess.Popen(command, stdin=subprocess.DEVNULL)
        try:
            if link.recv(30.0) is None:
                raise RuntimeError("ping-pong: the echo process did not start within 30 s")
            ping = can.Message(arbitration_id=PING_ID, data=b"ping", is_extended_id=False)
            for _ in range(warmup):  # connections and caches settle first
                _round_trip(bus, link, ping)
            count, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < duration_s:
                _round_trip(bus, link, ping)
                count += 1
            rate = count / (time.perf_counter() - t0)
            bus.send(can.Message(arbitration_id=PING_ID, data=STOP, is_extended_id=False))
        finally:
            try:
                echo.wait(5.0)
            except subprocess.TimeoutExpired:
                echo.kill()
                echo.wait()
            bus.shutdown()
            link.close()
    return rate
