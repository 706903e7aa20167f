"""Fault-tolerance figures: detection delay, depth error against the fault-free run, false alarms.

    python -m tools.faults scenarios/ss6_bow_jam.toml [more fault scenarios]
        [--false-alarms BASE.toml --sea-states 1 2 3 4 5 6 --hours 0.25] [--jobs 2]

Every run is in process (hil.inprocess: the plant and the autopilot's control core, no
transports). For each fault scenario: the run with its ``[[plant.faults]]`` and the
same run (same seed, same sea) without them; the detection delay is the time from the
fault's start to the first tick the core reports the fault (a plane held or the depth
sensor distrusted: telemetry ``planes_held``, ``depth_degraded``); the depth error
(truth minus reference, ft) is taken over the fault's window in both runs. False alarms:
the base scenario without its faults at each sea state (plant sea and the trim's), the
rising edges of the same flags per simulated hour.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from hil.inprocess import RunRecord, simulate
from hil.scenario import Scenario, inprocess_spec, load_scenario
from tools.metrics import detection_delay, false_alarms

#: Core telemetry that says a fault was detected and the core reconfigured.
FAULT_FLAGS = ("planes_held", "depth_degraded")


def fault_flag(rec: RunRecord) -> np.ndarray:
    """Per tick: the core reports a fault (any of FAULT_FLAGS > 0)."""
    flag = np.zeros(rec.t.size, dtype=bool)
    for key in FAULT_FLAGS:
        if key in rec.telemetry:
            flag |= np.nan_to_num(rec.telemetry[key]) > 0
    return flag


def _without_faults(scenario: Scenario, sea_state: int | None = None) -> Scenario:
    plant = copy.deepcopy(dict(scenario.plant))
    plant.pop("faults", None)
    autopilot = copy.deepcopy(dict(scenario.autopilot))
    if sea_state is not None:
        plant["sea"] = {**plant.get("sea", {}), "sea_state": sea_state}
        core = autopilot.setdefault("core", {})
        core["trim"] = {**core.get("trim", {}), "sea_state": sea_state}
    return dataclasses.replace(scenario, plant=plant, autopilot=autopilot)


def _run(scenario: Scenario, duration_s: float | None = None) -> RunRecord:
    spec = inprocess_spec(scenario)
    if duration_s is not None:
        spec = dataclasses.replace(spec, duration_s=duration_s)
    return simulate(spec)


def _window_errors(rec: RunRecord, start: float, end: float) -> tuple[float, float]:
    m = (rec.t >= start) & (rec.t < end)
    e = rec.state[m, 3] - rec.depth_ref_ft[m]
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2)))


def fault_row(path: str) -> dict[str, object]:
    """One fault scenario against its fault-free twin."""
    scenario = load_scenario(path)
    faults = scenario.plant.get("faults", [])
    if not faults:
        raise SystemExit(f"{path}: no [[plant.faults]] to measure")
    start = min(float(f["start_s"]) for f in faults)
    end = max(float(f.get("end_s", scenario.run.duration_s)) for f in faults)
    with_fault = _run(scenario)
    without = _run(_without_faults(scenario))
    flag = fault_flag(with_fault)
    fmax, frms = _window_errors(with_fault, start, end)
    nmax, nrms = _window_errors(without, start, end)
    return {
        "scenario": scenario.name,
        "fault": ", ".join(f"{f['target']} {f['kind']}" for f in faults),
        "window_s": f"{start:g}-{end:g}",
        "detection_delay_s": detection_delay(with_fault.t, flag, start),
        "alarms_before_fault": false_alarms(with_fault.t, flag, [(start, math.inf)]),
        "max_depth_error_ft": fmax,
        "rms_depth_error_ft": frms,
        "no_fault_max_ft": nmax,
        "no_fault_rms_ft": nrms,
        "max_ratio": fmax / nmax,
        "rms_ratio": frms / nrms,
    }


def false_alarm_row(path: str, sea_state: int, hours: float) -> dict[str, object]:
    """The base scenario without faults at ``sea_state`` for ``hours`` simulated."""
    scenario = _without_faults(load_scenario(path), sea_state)
    rec = _run(scenario, hours * 3600.0)
    alarms = false_alarms(rec.t, fault_flag(rec), [])
    return {
        "sea_state": sea_state,
        "simulated_h": hours,
        "false_alarms": alarms,
        "per_hour": alarms / hours,
    }


def _table(rows: Sequence[dict[str, object]]) -> str:
    if not rows:
        return ""
    keys = list(rows[0])

    def cell(v: object) -> str:
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.3g}"
        return str(v)

    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(cell(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.faults", description=__doc__)
    parser.add_argument("scenarios", nargs="*", type=Path, help="fault scenarios to measure")
    parser.add_argument("--false-alarms", type=Path, help="base scenario for the false alarms")
    parser.add_argument("--sea-states", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    parser.add_argument("--hours", type=float, default=0.25, help="simulated per sea state")
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel")
    args = parser.parse_args(argv)
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        faults = [pool.submit(fault_row, str(p)) for p in args.scenarios]
        base = args.false_alarms
        alarms = [
            pool.submit(false_alarm_row, str(base), s, args.hours)
            for s in (args.sea_states if base else [])
        ]
        fault_rows = [f.result() for f in faults]
        alarm_rows = [f.result() for f in alarms]
    if fault_rows:
        print(_table(fault_rows))
    if alarm_rows:
        print()
        print(_table(alarm_rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
