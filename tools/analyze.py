"""Metrics of a run from its logs, a markdown report with plots, and runs side by side.

    python -m tools.analyze LOG_DIR [--json PATH] [--plots DIR] [--compare OTHER_DIR ...]

Reads what hil.runner writes (truth.tlog, gcs.tlog, can.log, plant.toml,
autopilot.toml, plant_status.json, summary.json), or any ground-station .tlog of
this vehicle (MAVProxy's) and candump -L log (can.logger's). A damaged log is
read up to the damage; ``logs`` in the result says where each one stopped.

Metrics (names as tools.reproduce and hil.runner use them):

- depth and pitch tracking and plane activity: ``tools.metrics.depth_run_metrics``
  on the truth log over the run's window, as hil.runner scored it: from the
  ``settle_s`` and with the ``hf_cutoff_hz`` of the run's summary.json (``--settle-s``
  overrides; without a summary, the whole log and the cutoff of the plant.toml's sea
  state); ``window_source`` says which. The depth reference, in order of
  preference: hil.runner.reference_depth replayed from the run's autopilot.toml
  and the depth targets in summary.json (the guidance exactly as the runner
  scores it); else the vehicle's own ``depth_ref`` NAMED_VALUE_FLOATs held
  between samples (sparse: the named values share 5 Hz round-robin); else the
  initial depth (a hold). ``depth_reference_source`` names the one used.
- loop rate and jitter: the truth log's tick times (the plant's clock) and the
  candump stamps of PLANE_CMD (the autopilot's output, stamped by it: the run's start
  plus simulated time in lockstep, the wall clock in real time);
- MAVLink packet loss from the sequence numbers, per log and system/component;
- CAN frames the hil.can_db.FrameValidator rejects (CRC, counter skip/repeat,
  length), counted per reason over the whole candump log;
- fault detection: the plant's injected faults (plant_status.json ``faults``,
  start/end transitions) against the autopilot's "Fault detected..." /
  "... fault cleared" STATUSTEXTs: ``tools.metrics.detection_delay`` per fault
  and ``tools.metrics.false_alarms`` (``grace_s`` after each fault's end).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np

from hil import runner
from hil.can_db import PLANE_CMD, PLANE_CMD_ID, FrameError, FrameValidator, Rejected, decode
from hil.scenario import GcsAction, RunSettings, Scenario
from tools import telemetry as tm
from tools.metrics import (
    depth_run_metrics,
    detection_delay,
    false_alarms,
    saturation_pct,
    wave_band_cutoff_hz,
)

Metrics = dict[str, Any]

SEQ_MODULO: Final = 256


# -- pieces -----------------------------------------------------------------------------------
def interval_stats(t: np.ndarray, prefix: str) -> Metrics:
    """Rate (1 / median interval, Hz), jitter (standard deviation of the intervals, ms) and
    the longest interval (ms) of the event times ``t`` (s)."""
    dt = np.diff(np.asarray(t, dtype=float))
    if dt.size == 0:
        return {}
    median = float(np.median(dt))
    return {
        f"{prefix}_rate_hz": 1.0 / median if median > 0 else math.nan,
        f"{prefix}_jitter_ms": float(np.std(dt)) * 1e3,
        f"{prefix}_max_interval_ms": float(np.max(dt)) * 1e3,
    }


def packet_loss(messages: Sequence[Any]) -> dict[str, dict[str, float]]:
    """Per "system/component": packets received, lost (sequence gaps) and loss %.

    A gap of g sequence numbers (mod 256) between consecutive packets of a
    sender counts g - 1 lost; a repeated number (g = 0) counts none.
    """
    last: dict[str, int] = {}
    received: Counter[str] = Counter()
    lost: Counter[str] = Counter()
    for msg in messages:
        key = f"{msg.get_srcSystem()}/{msg.get_srcComponent()}"
        seq = int(msg.get_seq())
        if key in last:
            gap = (seq - last[key]) % SEQ_MODULO
            lost[key] += max(gap - 1, 0)
        last[key] = seq
        received[key] += 1
    return {
        key: {
            "received": received[key],
            "lost": lost[key],
            "loss_pct": 100.0 * lost[key] / (received[key] + lost[key]),
        }
        for key in sorted(received)
    }


def can_checks(frames: Sequence[Any]) -> Metrics:
    """FrameValidator over every frame of the log: rejections per reason, frames of IDs
    the DBC does not have, and the first few rejections with their detail."""
    validator = FrameValidator()
    unknown = 0
    first: list[str] = []
    for frame in frames:
        verdict = validator.validate(frame)
        if verdict is None:
            unknown += 1
        elif isinstance(verdict, Rejected) and len(first) < 10:
            first.append(f"{verdict.reason.value}: {verdict.detail}")
    out: Metrics = {f"can_rejected_{r.value}": n for r, n in validator.rejections.items()}
    out.update(
        can_frames=len(frames),
        can_rejected_total=validator.rejected_total,
        can_unknown_frames=unknown,
        can_first_rejections=first,
    )
    return out


def fault_windows(plant_status: dict[str, Any], end_s: float) -> list[dict[str, Any]]:
    """Injected faults from the plant's start/end transitions: kind, target, start_s, end_s
    (``end_s`` of the run if never cleared)."""
    open_: dict[tuple[str, str], float] = {}
    out: list[dict[str, Any]] = []
    for tr in sorted(plant_status.get("faults", []), key=lambda x: float(x["time_s"])):
        key = (str(tr.get("kind")), str(tr.get("target")))
        if tr.get("action") == "start":
            open_[key] = float(tr["time_s"])
        elif tr.get("action") == "end" and key in open_:
            out.append(dict(kind=key[0], target=key[1], start_s=open_.pop(key), end_s=tr["time_s"]))
    out += [dict(kind=k, target=g, start_s=s, end_s=end_s) for (k, g), s in open_.items()]
    return sorted(out, key=lambda f: f["start_s"])


def fault_metrics(run: tm.RunLogs, grace_s: float) -> Metrics:
    texts = [(t, ev[1]) for t, _, m in run.gcs if (ev := tm.statustext(m)) is not None]
    t_flag, flag = tm.fault_edges(texts)
    end_s = run.truth[-1].time_s if run.truth else run.gcs[-1][0]
    faults = fault_windows(run.plant_status, end_s)
    for f in faults:
        f["detection_delay_s"] = detection_delay(t_flag, flag, f["start_s"])
    delays = [f["detection_delay_s"] for f in faults if math.isfinite(f["detection_delay_s"])]
    windows = [(f["start_s"], f["end_s"]) for f in faults]
    return {
        "faults_injected": len(faults),
        "faults_detected": len(delays),
        "fault_detection_delay_s": delays[0] if delays else math.nan,
        "max_fault_detection_delay_s": max(delays) if delays else math.nan,
        "fault_false_alarms": false_alarms(t_flag, flag, windows, grace_s),
        "fault_flag_raises": int(np.count_nonzero(flag)),
        "faults": faults,
    }


def rebuilt_scenario(run: tm.RunLogs, rate_hz: float) -> Scenario:
    """The run's scenario as far as hil.runner's reference and cut-off need it: the
    autopilot.toml and plant.toml the runner wrote, and the depth targets summary.json
    lists (an empty table for what is missing)."""
    path = run.directory / "autopilot.toml"
    summary = run.summary
    actions = tuple(
        GcsAction(float(a["time_s"]), "depth", float(a["value"]))
        for a in summary.get("gcs_actions", [])
        if a.get("action") == "depth"
    )
    end_s = run.truth[-1].time_s if run.truth else 0.0
    return Scenario(
        name=str(summary.get("scenario", run.directory.name)),
        description="",
        run=RunSettings(
            duration_s=float(run.plant.get("duration_s", end_s + 1.0)), rate_hz=rate_hz
        ),
        plant=run.plant.get("plant", {}),
        autopilot=tomllib.loads(path.read_text()) if path.is_file() else {},
        gcs=actions,
    )


def depth_reference(
    run: tm.RunLogs, scenario: Scenario, t: np.ndarray, depth0: float
) -> tuple[np.ndarray, str]:
    """The depth reference over ``t`` and where it came from (module docstring)."""
    if (run.directory / "autopilot.toml").is_file():
        return runner.reference_depth(scenario, t, depth0), "guidance_replay"
    ref = [(tt, v) for tt, _, m in run.gcs for p, v in tm.gcs_points(m) if p == tm.DEPTH_REF]
    if ref:
        t_ref = np.array([r[0] for r in ref])
        v_ref = np.array([r[1] for r in ref])
        held = np.clip(np.searchsorted(t_ref, t, side="right") - 1, 0, None)
        return v_ref[held], "gcs_depth_ref"
    return np.full(t.size, depth0), "initial_depth"


def metrics_window(run: tm.RunLogs, settle_s: float | None) -> tuple[float, float | None, str]:
    """(settle_s, hf cutoff Hz or None for the sea state's, source) of the run's metrics:
    ``settle_s`` if given, else what the run's summary.json says, else the whole log."""
    cutoff = run.summary.get("hf_cutoff_hz")
    cutoff = float(cutoff) if isinstance(cutoff, int | float) and cutoff > 0 else None
    if settle_s is not None:
        return settle_s, cutoff, "--settle-s"
    stored = run.summary.get("settle_s")
    if isinstance(stored, int | float) and math.isfinite(stored) and stored >= 0:
        return float(stored), cutoff, runner.SUMMARY
    return 0.0, cutoff, "whole_log"


def tracking_metrics(run: tm.RunLogs, settle_s: float, cutoff_hz: float | None) -> Metrics:
    if not run.truth:
        return {}
    rows = run.truth
    t = np.array([r.time_s for r in rows])
    depth = np.array([r.depth_ft for r in rows])
    rate = run.rate_hz or (1.0 / float(np.median(np.diff(t))) if t.size > 1 else 1.0)
    scenario = rebuilt_scenario(run, rate)
    ref, source = depth_reference(run, scenario, t, float(depth[0]))
    truth = run.vehicle
    cutoff = cutoff_hz or wave_band_cutoff_hz(
        runner.sea_state_of(scenario), scenario.run.rate_hz, truth.speed_ft_s
    )
    out: Metrics = dict(
        depth_run_metrics(
            t,
            depth,
            ref,
            np.array([r.theta_rad for r in rows]),
            np.array([[r.bow_rad, r.stern_rad] for r in rows]),
            settle_s=settle_s,
            plane_limit_rad=truth.plane_limit_rad,
            hf_cutoff_hz=cutoff,
            at_surface=np.array([bool(r.at_surface) for r in rows]),
        )
    )
    out.update(
        depth_reference_source=source,
        ticks=len(rows),
        simulated_s=float(t[-1] - t[0]),
    )
    out.update(interval_stats(t, "loop"))
    return out


def can_timing(run: tm.RunLogs, settle_s: float) -> Metrics:
    """Command rate/jitter on the log's stamps (the whole log), and commanded-plane
    saturation over the window (CAN PLANE_CMD; frames that fail to decode are left out
    here and counted by ``can_checks``)."""
    index = [i for i, f in enumerate(run.can_frames) if f.arbitration_id == PLANE_CMD_ID]
    if not index:
        return {}
    out = interval_stats(np.array([run.can_frames[i].timestamp for i in index]), "can_cmd")
    frames = [run.can_frames[i] for i in index if run.can_t[i] >= settle_s]
    commands: list[dict[str, float]] = []
    for frame in frames:
        try:
            name, values = decode(frame)
        except FrameError:
            continue
        if name == PLANE_CMD:
            commands.append(values)
    for plane, signal in zip(tm.PLANES, ("BowAngleCmd", "SternAngleCmd"), strict=True):
        cmd = [c[signal] for c in commands]
        out[f"{plane}_cmd_saturation_pct"] = saturation_pct(cmd, run.vehicle.planes.limit_deg)
    out["can_clock"] = run.can_clock
    return out


def analyze_run(run: tm.RunLogs, *, settle_s: float | None = None, grace_s: float = 5.0) -> Metrics:
    """Every metric of the module docstring, as one flat-ish mapping (JSON-ready).
    ``settle_s`` None: the run's own (``metrics_window``)."""
    if settle_s is not None and not (math.isfinite(settle_s) and settle_s >= 0.0):
        raise ValueError(f"settle_s must be a non-negative number of s, got {settle_s!r}")
    out: Metrics = {"run": str(run.directory)}
    out["logs"] = {k: vars(info) for k, info in run.logs.items()}
    settle, cutoff, window_source = metrics_window(run, settle_s)
    out.update(settle_s=settle, window_source=window_source)
    out.update(tracking_metrics(run, settle, cutoff))
    links = packet_loss([m for _, _, m in run.gcs])
    out["mavlink_links"] = links
    lost = sum(v["lost"] for v in links.values())
    got = sum(v["received"] for v in links.values())
    out["mavlink_packets_lost"] = lost
    out["mavlink_loss_pct"] = 100.0 * lost / (got + lost) if got + lost else math.nan
    if run.gcs:
        attitude = [t for t, _, m in run.gcs if m.get_type() == "ATTITUDE"]
        out.update(interval_stats(np.array(attitude), "gcs_attitude"))
        out.update(fault_metrics(run, grace_s))
    if run.can_frames:
        out.update(can_checks(run.can_frames))
        out.update(can_timing(run, settle))
    return out


# -- output -----------------------------------------------------------------------------------
def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def damage_notes(metrics: Metrics) -> list[str]:
    """One line per log that could not be read to its end."""
    return [
        f"{info['name']}: read up to byte {info['stopped_at_byte']} of {info['size_bytes']} "
        "(damaged or truncated after that)"
        for info in metrics.get("logs", {}).values()
        if info["truncated"]
    ]


def _scalar_keys(runs: Sequence[Metrics]) -> list[str]:
    keys: dict[str, None] = {}
    for m in runs:
        keys.update({k: None for k, v in m.items() if isinstance(v, int | float | str | bool)})
    keys.pop("run", None)
    return list(keys)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.4g}"
    return "-" if v is None else str(v)


def markdown(runs: Sequence[Metrics], plots: Sequence[str] = ()) -> str:
    names = [Path(m["run"]).name for m in runs]
    lines = ["# Run analysis", "", "| metric | " + " | ".join(names) + " |"]
    lines.append("|---" * (len(runs) + 1) + "|")
    for key in _scalar_keys(runs):
        lines.append(f"| {key} | " + " | ".join(_fmt(m.get(key)) for m in runs) + " |")
    for name, m in zip(names, runs, strict=True):
        notes = damage_notes(m)
        faults = m.get("faults", [])
        lines += ["", f"## {name}", ""]
        if "window_start_s" in m:
            lines.append(
                f"- metrics window {_fmt(m['window_start_s'])}-{_fmt(m['window_end_s'])} s "
                f"({m.get('window_source')})"
            )
        lines += [f"- {n}" for n in notes]
        lines += [
            f"- fault {f['kind']} on {f['target']} {f['start_s']:.2f}-{f['end_s']:.2f} s: "
            f"detected after {_fmt(f['detection_delay_s'])} s"
            for f in faults
        ]
    lines += [""] + [f"![{p}]({p})" for p in plots]
    return "\n".join(lines) + "\n"


#: How the plots mark each kind of event (tools.telemetry.Event): colour, line style.
EVENT_STYLE: Final = {
    "mode": ("tab:blue", ":"),
    "arm": ("k", "-."),
    "disarm": ("k", "-."),
    "fault": ("tab:red", "-"),
    "detected": ("tab:orange", "-"),
    "failsafe": ("tab:red", "--"),
    "cleared": ("tab:green", "-"),
}


def mark_run(ax: Any, window: tuple[float, float] | None, events: Sequence[tm.Event]) -> None:
    """Shade the metrics window and draw each event (mode, arming, fault, disturbance,
    failsafe, cleared) as a labelled vertical line; other STATUSTEXTs are not drawn
    (the rerun recording's Events view lists every one)."""
    if window is not None:
        ax.axvspan(*window, color="0.85", alpha=0.5, lw=0, label="metrics window")
    top = ax.get_xaxis_transform()  # x in data, y in axes fractions
    for event in events:
        if event.kind not in EVENT_STYLE:
            continue
        color, style = EVENT_STYLE[event.kind]
        ax.axvline(event.time_s, color=color, ls=style, lw=0.8)
        ax.text(event.time_s, 0.98, f" {event.text}", transform=top, rotation=90,
                va="top", ha="right", fontsize=6, color=color)  # fmt: skip


def write_plots(
    runs: Sequence[tm.RunLogs], out_dir: Path, metrics: Sequence[Metrics] = ()
) -> list[str]:
    """Depth vs reference, planes and pitch, every run overlaid, each with its metrics
    window shaded (from ``metrics``, analyze_run's) and its events marked; the PNG names.
    Legends go beside the plot, off the data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[str] = []
    panels = (
        ("depth.png", "depth (ft)", [tm.DEPTH, tm.DEPTH_REF]),
        ("planes.png", "plane angle (deg)", [tm.plane_path(p, "true") for p in tm.PLANES]),
        ("pitch.png", "pitch (deg)", [tm.PITCH]),
    )
    collected = []
    for k, run in enumerate(runs):
        series = tm.SeriesSet()
        for row in run.truth:
            series.add(row.time_s, tm.truth_points(row, run.vehicle))
        for t, _, m in run.gcs:
            series.add(t, tm.gcs_points(m))
        m = metrics[k] if k < len(metrics) else {}
        start, end = m.get("window_start_s"), m.get("window_end_s")
        window = (start, end) if start is not None and end is not None else None
        collected.append((run.directory.name, series, window, tm.run_events(run.gcs)))
    for filename, ylabel, paths in panels:
        fig, ax = plt.subplots(figsize=(11, 3.8))
        for name, series, _, _ in collected:
            for p in paths:
                t, v = series.get(p)
                if t.size:
                    ax.plot(t, v, label=f"{name} {p}", lw=0.8)
        if filename == "planes.png":
            for limit in sorted({run.vehicle.planes.limit_deg for run in runs}):
                for sign in (1, -1):
                    ax.axhline(sign * limit, color="k", ls="--", lw=0.6)
        if filename == "depth.png":
            ax.invert_yaxis()
        for _, _, window, events in collected:
            mark_run(ax, window, events)
        ax.set_xlabel("simulation time (s)")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out_dir / filename, dpi=100)
        plt.close(fig)
        written.append(filename)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tools.analyze", description=__doc__.split("\n")[0]
    )
    parser.add_argument("log_dir", type=Path)
    parser.add_argument("--json", type=Path, help="write the metrics as one JSON object here")
    parser.add_argument("--plots", type=Path, help="write report.md and PNG plots here")
    parser.add_argument("--compare", type=Path, nargs="+", default=[], metavar="OTHER_DIR")
    parser.add_argument(
        "--settle-s",
        type=float,
        default=None,
        help="metrics after this time (default: the run's, from its summary.json; else 0)",
    )
    parser.add_argument(
        "--grace-s", type=float, default=5.0, help="false-alarm grace after a fault"
    )
    args = parser.parse_args(argv)
    try:
        runs = [tm.load_run(d) for d in [args.log_dir, *args.compare]]
        metrics = [analyze_run(r, settle_s=args.settle_s, grace_s=args.grace_s) for r in runs]
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json is not None:
        value = metrics[0] if len(metrics) == 1 else {m["run"]: m for m in metrics}
        args.json.write_text(json.dumps(_jsonable(value), indent=2) + "\n")
    plots = write_plots(runs, args.plots, metrics) if args.plots is not None else []
    report = markdown(metrics, plots)
    if args.plots is not None:
        (args.plots / "report.md").write_text(report)
    sys.stdout.write(report)
    for m in metrics:
        for note in damage_notes(m):
            print(note, file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
