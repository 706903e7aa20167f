"""Fault-tolerance figures: detection delay, depth error against the fault-free run, false alarms.

    python -m tools.faults scenarios/ss6_bow_jam.toml [more fault scenarios]
        [--false-alarms BASE.toml --sea-states 1 2 3 4 5 6 --hours 0.25] [--jobs 2]
        [--hil [--hil-out DIR]]

Every run is in process (hil.inprocess: the plant and the autopilot's control core, no
transports), or with ``--hil`` a lockstep HIL run (hil.runner: the real processes, CAN
and MAVLink; the fault scenarios only, since a fault of the servos' CAN nodes, such as
``status_lost``, exists only there). For each fault scenario: the run with its
``[[plant.faults]]`` and the same run (same seed, same sea) without them; the detection
delay is the time from the fault's start to the first tick the core reports the fault (a
plane held or the depth sensor distrusted: telemetry ``planes_held``, ``depth_degraded``;
in HIL the first of the vehicle's STATUSTEXTs that say so, HIL_FAULT_TEXTS); the depth
error (truth minus reference, ft) is taken over the fault's window in both runs. False
alarms: the base scenario without its faults at each sea state (plant sea and the
trim's), the rising edges of the same flags per simulated hour.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
import tempfile
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from autopilot.core import DEPTH_DEGRADED, STERN_INEFFECTIVE
from hil.inprocess import RunRecord, simulate
from hil.runner import GCS_TLOG, TRUTH_TLOG, reference_depth, run_scenario
from hil.scenario import Scenario, inprocess_spec, load_scenario
from hil.sensor_link import decode_truth
from hil.tlog import read_tlog
from tools.events import read_events
from tools.metrics import detection_delay, false_alarms

#: Core telemetry that says a fault was detected and the core reconfigured.
FAULT_FLAGS = ("planes_held", "depth_degraded", "stern_ineffective")
#: What the vehicle says, in HIL, when the core reconfigures for a fault (a plane held,
#: autopilot.reconfiguration; the depth degraded, the stern ineffective, autopilot.core).
HIL_FAULT_TEXTS = ("reconfigured without it", DEPTH_DEGRADED, STERN_INEFFECTIVE)
#: The lockstep logs' start stamp of the HIL runs (us since the epoch), fixed so that a
#: run repeats byte for byte.
HIL_LOG_START_USEC = 1_800_000_000_000_000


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


def _window_errors(
    t: np.ndarray, error: np.ndarray, start: float, end: float
) -> tuple[float, float]:
    """Max |error| and rms error over [start, end), ft."""
    e = error[(t >= start) & (t < end)]
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2)))


@dataclasses.dataclass(frozen=True)
class FaultRun:
    """One run's depth error (truth minus reference, ft) per tick, and when it flagged a
    fault: ``flag_t`` with ``flag`` raised or not from then on."""

    t: np.ndarray
    depth_error_ft: np.ndarray
    flag_t: np.ndarray
    flag: np.ndarray


def _inprocess_run(scenario: Scenario, _out: Path | None) -> FaultRun:
    rec = _run(scenario)
    error = rec.state[:, 3] - rec.depth_ref_ft
    return FaultRun(rec.t, error, rec.t, fault_flag(rec))


def hil_run(scenario: Scenario, out_dir: Path | None) -> FaultRun:
    """``scenario`` in lockstep HIL (logs to ``out_dir``, a temporary one if None)."""
    with tempfile.TemporaryDirectory(prefix="faults-") as tmp:
        out = Path(tmp) if out_dir is None else out_dir
        run_scenario(scenario, out, log_start_usec=HIL_LOG_START_USEC)
        rows = decode_truth(r.message for r in read_tlog(out / TRUTH_TLOG))
        if not rows:
            raise SystemExit(f"{scenario.name}: the HIL run left no truth (see {out})")
        t = np.array([r.time_s for r in rows])
        depth = np.array([r.depth_ft for r in rows])
        error = depth - reference_depth(scenario, t, float(depth[0]))
        flag_t, flag = hil_fault_flag(out)
    return FaultRun(t, error, flag_t, flag)


def hil_fault_flag(out_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """The fault flag of a HIL run from its ground-station log: (times s, values), raised
    at each of the vehicle's HIL_FAULT_TEXTS and lowered just after, so that each text is
    one rising edge (tools.metrics.detection_delay, false_alarms)."""
    texts = [e for e in read_events(out_dir / GCS_TLOG) if e.kind == "text"]
    hits = [e.time_s for e in texts if any(k in e.text for k in HIL_FAULT_TEXTS)]
    flag_t = np.repeat(np.asarray(hits, dtype=float), 2) + np.tile([0.0, 1e-6], len(hits))
    return flag_t, np.tile([True, False], len(hits))


def fault_row(path: str, hil: bool = False, out_dir: str | None = None) -> dict[str, object]:
    """One fault scenario against its fault-free twin (``hil``: lockstep HIL runs, their
    logs in ``out_dir``/{fault,no_fault} when given)."""
    scenario = load_scenario(path)
    faults = scenario.plant.get("faults", [])
    if not faults:
        raise SystemExit(f"{path}: no [[plant.faults]] to measure")
    start = min(float(f["start_s"]) for f in faults)
    end = max(float(f.get("end_s", scenario.run.duration_s)) for f in faults)
    run = hil_run if hil else _inprocess_run
    keep = None if out_dir is None else Path(out_dir) / scenario.name
    with_fault = run(scenario, None if keep is None else keep / "fault")
    without = run(_without_faults(scenario), None if keep is None else keep / "no_fault")
    fmax, frms = _window_errors(with_fault.t, with_fault.depth_error_ft, start, end)
    nmax, nrms = _window_errors(without.t, without.depth_error_ft, start, end)
    flag_t, flag = with_fault.flag_t, with_fault.flag
    return {
        "scenario": scenario.name,
        "fault": ", ".join(f"{f['target']} {f['kind']}" for f in faults),
        "window_s": f"{start:g}-{end:g}",
        "detection_delay_s": detection_delay(flag_t, flag, start),
        "alarms_before_fault": false_alarms(flag_t, flag, [(start, math.inf)]),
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
    parser.add_argument("--hil", action="store_true", help="the fault scenarios in HIL")
    parser.add_argument("--hil-out", type=Path, help="keep the HIL runs' logs here")
    args = parser.parse_args(argv)
    if args.hil_out is not None and not args.hil:
        parser.error("--hil-out needs --hil")
    out = None if args.hil_out is None else str(args.hil_out)
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        faults = [pool.submit(fault_row, str(p), args.hil, out) for p in args.scenarios]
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
