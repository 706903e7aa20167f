"""python -m tools.bench [--quick | --smoke] [--json PATH] [--out DIR] [--profile]

Runs every benchmark of tools.bench, prints each number beside its target with
PASS/FAIL, then the limits measured in the same run (lockstep with no work per tick,
the in-process floor), and with ``--json`` writes them as one object. ``--quick`` is the
under-a-minute version (shorter runs, no control-rate sweep); ``--smoke`` is
smaller still, for the test suite: its numbers say that the harness works, not
how fast anything is. ``--profile`` prints cProfile tables of the control step and
of the in-process loop. Exit code 0 whatever the verdicts: failing a target is a
result, not an error.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import json
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.can_transport import DEFAULT_HUB
from hil.inprocess import simulate
from hil.scenario import inprocess_spec
from tools.bench import Check, ss6_dive, variant
from tools.bench.floor import bench_floor
from tools.bench.realtime import bench_latency, bench_runner
from tools.bench.step import (
    _top,
    bench_control_step,
    observer_step_vs_order,
    plant_step_vs_components,
    profile_control_step,
)
from tools.bench.transports import (
    PeakRss,
    bench_inprocess,
    bench_lockstep,
    bench_ping_pong_by_hub,
    lockstep_vs_rate,
)

#: The processes whose memory is held to the target.
PROCESSES = ("autopilot", "plant_sim")

#: The targets of the second performance round (issue 18), which replaced the first
#: round's (control step 100 us, lockstep 100x and 0.5 of the limit, in-process 2000x,
#: latency p99 2 ms): key -> (target, "<=" or ">=").
TARGETS: dict[str, tuple[float, str]] = {
    "control_step_us_median": (30.0, "<="),
    "control_step_us_p99": (float("inf"), "<="),
    "lockstep_speedup": (60.0, ">="),
    "transport_limit_ratio": (0.4, ">="),
    "inprocess_speedup": (1000.0, ">="),
    "rt_missed_deadlines": (0.0, "<="),
    "rt_jitter_p99_ms": (1.0, "<="),
    "rt_latency_p99_ms": (1.0, "<="),
    "peak_rss_mb": (150.0, "<="),
}


@dataclass(frozen=True)
class Sizes:
    """How much of each benchmark a mode runs."""

    control_ticks: int
    lockstep_s: float
    inprocess_s: float
    realtime_s: float
    ping_pong_s: float
    scaling_calls: int
    components: tuple[int, ...]
    orders: tuple[int, ...]
    rates_hz: tuple[float, ...]
    rate_sweep_s: float
    #: Run run_scenario(realtime=True) as well as the latency harness.
    runner_realtime: bool
    #: Also run the latency harness with a streaming ground station.
    streaming_gcs: bool


MODES = {
    "full": Sizes(5000, 600.0, 600.0, 60.0, 3.0, 1000, (10, 50, 100, 200, 400, 800),
                  (2, 4, 8, 16, 32, 64), (50.0, 100.0, 200.0), 30.0, True, True),
    "quick": Sizes(1000, 20.0, 30.0, 10.0, 1.0, 300, (10, 100, 400), (4, 16, 64), (),
                   0.0, True, True),
    "smoke": Sizes(100, 2.0, 2.0, 1.0, 0.2, 20, (10, 100), (4, 8), (), 0.0, False, False),
}  # fmt: skip


def run(sizes: Sizes, out: Path, profile: bool) -> tuple[list[Check], dict[str, Any]]:
    """Every benchmark at ``sizes``; run directories go under ``out``."""
    dive = ss6_dive()
    say = _progress
    details: dict[str, Any] = {}

    say("control step")
    step = bench_control_step(dive, sizes.control_ticks)
    details["control_step"] = dataclasses.asdict(step)

    say("transport ping-pong (each CAN hub)")
    ping = bench_ping_pong_by_hub(sizes.ping_pong_s)
    ping_hz = ping[DEFAULT_HUB]  # the hub the lockstep run uses

    say(f"lockstep HIL, {sizes.lockstep_s:g} s simulated")
    lock, rss = bench_lockstep(variant(dive, duration_s=sizes.lockstep_s), out / "lockstep")
    details["lockstep"] = {
        **dataclasses.asdict(lock),
        "speedup": lock.speedup,
        "end_to_end_speedup": lock.end_to_end_speedup,
        "step_rate_hz": lock.step_rate_hz,
        "ping_pong_hz": ping_hz,
        "ping_pong_hz_by_hub": ping,
    }

    say(f"in-process, {sizes.inprocess_s:g} s simulated")
    sim_s, wall_s = bench_inprocess(variant(dive, duration_s=sizes.inprocess_s))
    details["inprocess"] = {"simulated_s": sim_s, "wall_s": wall_s}

    say("in-process floor (the bare closed loop)")
    floor = bench_floor(variant(dive, duration_s=sizes.inprocess_s))
    details["inprocess_floor"] = {**dataclasses.asdict(floor), "speedup": floor.speedup}

    rt_dive = variant(dive, duration_s=sizes.realtime_s)
    realtime: dict[str, Any] = {}
    if sizes.runner_realtime:
        say(f"real time (run_scenario), {sizes.realtime_s:g} s")
        with PeakRss() as rt_rss:
            realtime["runner"] = dataclasses.asdict(bench_runner(rt_dive, out / "rt_runner"))
        rss = {k: max(v, rss.get(k, 0.0)) for k, v in rt_rss.peak_mb.items()}
    for stream in (False, True) if sizes.streaming_gcs else (False,):
        name = "latency_gcs_streaming" if stream else "latency_gcs_heartbeat"
        say(f"real time ({name}), {sizes.realtime_s:g} s")
        realtime[name] = dataclasses.asdict(bench_latency(rt_dive, out / name, stream))
    details["realtime"] = realtime
    details["peak_rss_mb"] = rss

    say("scaling")
    details["scaling"] = {
        "plant_step_us_vs_wave_components": {
            n: dataclasses.asdict(t)
            for n, t in plant_step_vs_components(
                dive, sizes.components, sizes.scaling_calls
            ).items()
        },
        "observer_update_us_vs_order": {
            n: dataclasses.asdict(t)
            for n, t in observer_step_vs_order(sizes.orders, sizes.scaling_calls).items()
        },
        "lockstep_speedup_vs_rate_hz": {
            r: x if isinstance(x, str) else {"speedup": x.speedup, "step_rate_hz": x.step_rate_hz}
            for r, x in lockstep_vs_rate(dive, sizes.rates_hz, sizes.rate_sweep_s).items()
        },
    }
    if profile:
        say("profiles")
        details["profile_control_step"] = profile_control_step(dive, sizes.control_ticks)
        details["profile_inprocess"] = _profile_inprocess(
            variant(dive, duration_s=sizes.inprocess_s)
        )
    details["limits"] = _limits(details, ping_hz, dive.run.rate_hz)
    return _checks(details, ping_hz), details


def _limits(d: dict[str, Any], ping_hz: float, rate_hz: float) -> dict[str, float]:
    """The ceilings the speed targets are held against, measured in this run.

    A lockstep tick needs at least one round trip (the sample one way, the command
    back), so the ping-pong rate over the control rate is the lockstep speed with no
    work at all; the bare closed loop (tools.bench.floor) is the in-process speed
    with no autopilot.
    """
    return {
        "lockstep_ceiling_speedup": ping_hz / rate_hz,
        "inprocess_floor_speedup": d["inprocess_floor"]["speedup"],
    }


def _profile_inprocess(scenario: Any) -> str:
    spec = inprocess_spec(scenario)
    prof = cProfile.Profile()
    prof.runcall(simulate, spec)
    return _top(prof, 20)


def _checks(d: dict[str, Any], ping_hz: float) -> list[Check]:
    lock, rt = d["lockstep"], d["realtime"]
    stats = [r.get("stats", r) for r in rt.values()]
    latencies = [r["latency_p99_ms"] for r in rt.values() if "latency_p99_ms" in r]
    rss = [v for k, v in d["peak_rss_mb"].items() if k in PROCESSES]
    measured = [
        ("control_step_us_median", "control step median (tick + PLANE_CMD)",
         d["control_step"]["best"]["median_us"], "us"),
        ("control_step_us_p99", "control step p99 (no target; reported)",
         d["control_step"]["best"]["p99_us"], "us"),
        ("lockstep_speedup", "lockstep HIL speed, ss6 dive", lock["speedup"], "x RT"),
        ("transport_limit_ratio", "lockstep step rate / CAN+UDP ping-pong rate",
         lock["step_rate_hz"] / ping_hz, ""),
        ("inprocess_speedup", "in-process simulation speed, ss6 dive",
         d["inprocess"]["simulated_s"] / d["inprocess"]["wall_s"], "x RT"),
        ("rt_missed_deadlines", "real time: missed deadlines (all runs)",
         float(sum(s["missed_deadlines"] for s in stats)), "ticks"),
        ("rt_jitter_p99_ms", "real time: loop jitter p99 (worst run)",
         max(s["jitter_p99_ms"] for s in stats), "ms"),
        ("rt_latency_p99_ms", "real time: sensor-to-command latency p99 (worst)",
         max(latencies), "ms"),
        ("peak_rss_mb", "peak RSS, worst of autopilot and plant_sim",
         max(rss) if rss else float("nan"), "MB"),
    ]  # fmt: skip
    return [Check(key, label, value, unit, *TARGETS[key]) for key, label, value, unit in measured]


def _progress(what: str) -> None:
    print(f"... {what}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench", description=__doc__)
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="under a minute")
    size.add_argument("--smoke", action="store_true", help="the test suite's tiny run")
    parser.add_argument("--json", metavar="PATH", type=Path, help="write the results here")
    parser.add_argument("--out", metavar="DIR", type=Path, help="keep the runs' logs here")
    parser.add_argument("--profile", action="store_true", help="print cProfile tables")
    args = parser.parse_args(argv)
    mode = "smoke" if args.smoke else "quick" if args.quick else "full"
    with tempfile.TemporaryDirectory(prefix="bench_") as tmp:
        checks, details = run(MODES[mode], args.out or Path(tmp), args.profile)
    for c in checks:
        print(c.line())
    limits = details["limits"]
    print(
        "\nlimits measured in this run:\n"
        f"  lockstep with no work per tick (ping-pong rate / control rate): "
        f"{limits['lockstep_ceiling_speedup']:.4g} x RT\n"
        f"  in-process bare closed loop (plant + linear feedback, no autopilot): "
        f"{limits['inprocess_floor_speedup']:.4g} x RT"
    )
    for key in ("profile_control_step", "profile_inprocess"):
        if key in details:
            print(f"\n== {key} ==\n{details.pop(key)}")
    if args.json is not None:
        result = {c.key: c.value for c in checks} | limits
        result |= {"mode": mode, "passed": {c.key: c.passed for c in checks}, "details": details}
        args.json.write_text(json.dumps(result, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
