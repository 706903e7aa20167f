"""A run's logs as a rerun recording (.rrd) with its default blueprint in the file.

    python -m tools.rrd LOG_DIR -o run.rrd

Everything is on the timeline ``sim_time`` (the simulation clock, see
tools.telemetry for how each log's stamps are mapped onto it). Scalar series go
in bulk with ``send_columns``; the hull (a box of the thesis's length L = 286 ft
at the true depth and pitch, z up, 0 at the mean surface) and the sea surface (a
line strip of the wave elevation the hull meets, laid out along x at the speed
U of (2.4): x = U (t_i - t), one window of +-L) at ``frame_hz``. No viewer is
started: open the file with ``rerun run.rrd``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from autopilot import vehicle
from hil.can_db import FrameError, decode
from tools import telemetry as tm

APPLICATION_ID: Final = "subsmc_hil"
TIMELINE: Final = "sim_time"
#: Display beam of the hull box, ft (the thesis gives no diameter; display only).
HULL_BEAM_FT: Final = 33.0
HULL_LENGTH_FT: Final = 286.0
#: Points per sea-surface strip.
SURFACE_POINTS: Final = 200
PLANE_LIMIT_DEG: Final = float(np.degrees(vehicle.PLANE_LIMIT_RAD))


@dataclass(frozen=True)
class RecordingSummary:
    """What went into the recording: series per entity path, events, 3D frames."""

    path: Path
    series: dict[str, int]
    events: int
    frames_3d: int
    can_clock: str
    damaged_frames: int


def collect(run: tm.RunLogs) -> tuple[tm.SeriesSet, list[tuple[float, str, str]], int]:
    """Scalar series, STATUSTEXT events (t, level, text) and the count of CAN frames that
    failed to decode (unknown ID, length, CRC), from every log of ``run``."""
    series = tm.SeriesSet()
    for row in run.truth:
        series.add(row.time_s, tm.truth_points(row))
    events: list[tuple[float, str, str]] = []
    for t, _, msg in run.gcs:
        series.add(t, tm.gcs_points(msg))
        if (event := tm.statustext(msg)) is not None:
            events.append((t, *event))
    damaged = 0
    for t, frame in zip(run.can_t, run.can_frames, strict=True):
        try:
            name, values = decode(frame)
        except FrameError:
            damaged += 1
            continue
        series.add(float(t), tm.can_points(name, values))
    return series, events, damaged


def blueprint() -> rrb.Blueprint:
    """The default layout: time series on the left, the 3D scene and the events on the right."""
    plane_axis = rrb.ScalarAxis(range=(-1.2 * PLANE_LIMIT_DEG, 1.2 * PLANE_LIMIT_DEG))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Grid(
                rrb.TimeSeriesView(
                    name="Depth, reference and target (ft)",
                    contents=[tm.DEPTH, tm.DEPTH_REF, tm.DEPTH_TARGET, tm.DEPTH_REPORTED],
                ),
                rrb.TimeSeriesView(name="Depth error (ft)", contents=[tm.DEPTH_ERR]),
                rrb.TimeSeriesView(
                    name="Pitch (deg) and rate (deg/s)",
                    contents=[tm.PITCH, tm.PITCH_REPORTED, tm.PITCH_RATE, tm.PITCH_ERR],
                ),
                rrb.TimeSeriesView(
                    name="Planes commanded vs measured (deg)",
                    origin="/planes",
                    axis_y=plane_axis,
                ),
                rrb.TimeSeriesView(name="Trim tank (slug)", origin="/trim"),
                rrb.TimeSeriesView(name="Sliding variables and gains", origin="/smc"),
                rrb.TimeSeriesView(
                    name="Heave disturbance, estimate vs true (ft/s^2)",
                    contents=[f"{tm.D_EST}/heave", f"{tm.D_TRUE}/heave", f"{tm.D_NET_TRUE}/heave"],
                ),
                rrb.TimeSeriesView(name="FDI: residual and fault flag", origin="/fdi"),
            ),
            rrb.Vertical(
                rrb.Spatial3DView(
                    name="Hull and sea surface", origin="/", contents=[tm.HULL, "/sea/**"]
                ),
                rrb.TextLogView(name="Events", origin=tm.EVENTS),
                row_shares=[3, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _send_scalars(rec: rr.RecordingStream, path: str, t: np.ndarray, v: np.ndarray) -> None:
    rec.send_columns(
        path,
        indexes=[rr.TimeColumn(TIMELINE, duration=t)],
        columns=rr.Scalars.columns(scalars=v),
    )


def frame_ticks(t: np.ndarray, frame_hz: float) -> np.ndarray:
    """Indices of the truth rows that get a 3D frame, about ``frame_hz`` apart."""
    if t.size == 0:
        return np.empty(0, dtype=int)
    slots = np.floor((t - t[0]) * frame_hz)
    return np.nonzero(np.r_[True, np.diff(slots) > 0])[0]


#: Half the sea-surface strip, s of travel at U: one hull length either side.
SURFACE_WINDOW_S: Final = HULL_LENGTH_FT / vehicle.U_THESIS


def send_hull(rec: rr.RecordingStream) -> None:
    """The static parts of the scene: the hull's box and the surface strip's colour."""
    rec.log(
        tm.HULL,
        rr.Boxes3D(
            half_sizes=[[HULL_LENGTH_FT / 2, HULL_BEAM_FT / 2, HULL_BEAM_FT / 2]],
            colors=[[200, 200, 60]],
            fill_mode="solid",
        ),
        static=True,
    )
    rec.log(tm.SURFACE, rr.LineStrips3D.from_fields(colors=[[40, 120, 220]]), static=True)


def send_scene(
    rec: rr.RecordingStream,
    t: np.ndarray,
    depth_ft: np.ndarray,
    theta_rad: np.ndarray,
    elevation_ft: np.ndarray,
    frames: np.ndarray,
) -> None:
    """3D frames at the truth rows ``frames``: the hull at its depth and pitch, and the
    wave elevation it meets within ``SURFACE_WINDOW_S`` of each frame, laid along x."""
    if frames.size == 0:
        return
    # z up: z = -depth. Positive pitch is bow up, a rotation of -theta about +y.
    half = -theta_rad[frames] / 2.0
    zeros = np.zeros(frames.size)
    rec.send_columns(
        tm.HULL,
        indexes=[rr.TimeColumn(TIMELINE, duration=t[frames])],
        columns=rr.Transform3D.columns(
            translation=np.column_stack([zeros, zeros, -depth_ft[frames]]),
            quaternion=np.column_stack([zeros, np.sin(half), zeros, np.cos(half)]),
        ),
    )
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    stride = max(1, round(2.0 * SURFACE_WINDOW_S / dt / SURFACE_POINTS))
    elevation = np.nan_to_num(elevation_ft)
    strips = []
    for i in frames:
        near = np.nonzero(np.abs(t - t[i]) <= SURFACE_WINDOW_S)[0][::stride]
        x = vehicle.U_THESIS * (t[near] - t[i])
        strips.append(np.column_stack([x, np.zeros(near.size), elevation[near]]))
    rec.send_columns(
        tm.SURFACE,
        indexes=[rr.TimeColumn(TIMELINE, duration=t[frames])],
        columns=rr.LineStrips3D.columns(strips=strips),
    )


def _send_scene(rec: rr.RecordingStream, run: tm.RunLogs, frame_hz: float) -> int:
    """Hull box at its depth and pitch, and the wave-elevation strip around it."""
    if not run.truth:
        return 0
    t = np.array([r.time_s for r in run.truth])
    k = frame_ticks(t, frame_hz)
    send_hull(rec)
    send_scene(
        rec,
        t,
        np.array([r.depth_ft for r in run.truth]),
        np.array([r.theta_rad for r in run.truth]),
        np.array([r.elevation_ft for r in run.truth]),
        k,
    )
    return int(k.size)


def write_recording(
    run: tm.RunLogs, path: str | Path, *, frame_hz: float = 5.0
) -> RecordingSummary:
    """Write ``run`` as an .rrd at ``path`` (the default blueprint inside); no viewer."""
    if not frame_hz > 0.0:
        raise ValueError(f"frame_hz must be positive, got {frame_hz!r}")
    out = Path(path)
    series, events, damaged = collect(run)
    rec = rr.RecordingStream(APPLICATION_ID, send_properties=False)
    rec.save(out, default_blueprint=blueprint())
    counts: dict[str, int] = {}
    for p in series.paths():
        t, v = series.get(p)
        _send_scalars(rec, p, t, v)
        counts[p] = int(t.size)
    all_t = np.concatenate([series.get(p)[0] for p in series.paths()] or [np.zeros(1)])
    for name, sign in (("upper", 1.0), ("lower", -1.0)):
        bounds = np.array([all_t.min(), all_t.max()])
        _send_scalars(rec, f"{tm.PLANE_LIMITS}/{name}", bounds, sign * PLANE_LIMIT_DEG * np.ones(2))
    for t_event, level, text in events:
        rec.set_time(TIMELINE, duration=t_event)
        rec.log(tm.EVENTS, rr.TextLog(text, level=level))
    frames = _send_scene(rec, run, frame_hz)
    rec.flush()
    rec.disconnect()
    return RecordingSummary(out, counts, len(events), frames, run.can_clock, damaged)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.rrd", description=__doc__.split("\n")[0])
    parser.add_argument("log_dir", type=Path, help="run directory (or one ground-station .tlog)")
    parser.add_argument("-o", "--output", type=Path, default=Path("run.rrd"))
    parser.add_argument("--frame-hz", type=float, default=5.0, help="3D frames per second")
    args = parser.parse_args(argv)
    try:
        run = tm.load_run(args.log_dir)
        summary = write_recording(run, args.output, frame_hz=args.frame_hz)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for info in run.logs.values():
        if info.truncated:
            print(
                f"{info.name}: damaged after byte {info.stopped_at_byte} of {info.size_bytes}",
                file=sys.stderr,
            )
    print(
        f"wrote {summary.path}: {len(summary.series)} series, {summary.events} events, "
        f"{summary.frames_3d} 3D frames; CAN clock: {summary.can_clock}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
