"""A run's logs as a rerun recording (.rrd) with its default blueprint in the file.

    python -m tools.rrd LOG_DIR -o run.rrd

Everything is on the timeline ``sim_time`` (the simulation clock, see
tools.telemetry for how each log's stamps are mapped onto it). Scalar series go
in bulk with ``send_columns``; the 3D scene (tools.scene: the hull, shaped from
the thesis's length and displacement, at the true depth and pitch, its planes at
their true angles, under the sea surface the run's wave field makes along it; z
up, 0 at the mean surface) at ``frame_hz``. The default blueprint opens on the
whole run (every plot's time axis spans all of it, the time panel paused), with
each plot's legend in a corner its data leaves free or, for one series, none.
No viewer is started: open the file with ``rerun run.rrd``.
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

from hil.can_db import FrameError, decode
from hil.sensor_link import TruthRow
from tools import scene
from tools import telemetry as tm

APPLICATION_ID: Final = "subsmc_hil"
TIMELINE: Final = "sim_time"
HULL_RGB: Final = (90, 95, 105)
PLANE_RGB: Final = (230, 140, 40)
#: The sea, half transparent so that the hull under it shows.
SEA_RGBA: Final = (40, 120, 220, 110)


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
    """Scalar series, events (t, level, text: STATUSTEXTs, mode and arming changes) and the
    count of CAN frames that failed to decode (unknown ID, length, CRC), from every log of
    ``run``."""
    series = tm.SeriesSet()
    design = run.vehicle
    for row in run.truth:
        series.add(row.time_s, tm.truth_points(row, design))
    for t, _, msg in run.gcs:
        series.add(t, tm.gcs_points(msg))
    events = [(e.time_s, e.level, e.text) for e in tm.run_events(run.gcs)]
    damaged = 0
    for t, frame in zip(run.can_t, run.can_frames, strict=True):
        try:
            name, values = decode(frame)
        except FrameError:
            damaged += 1
            continue
        series.add(float(t), tm.can_points(name, values))
    return series, events, damaged


#: The time-series views: (name, origin, contents: None = everything under the origin).
SERIES_VIEWS: Final = (
    ("Depth, reference and target (ft)", "/", (tm.DEPTH, tm.DEPTH_REF, tm.DEPTH_TARGET,
                                                tm.DEPTH_REPORTED)),
    ("Depth error (ft)", "/", (tm.DEPTH_ERR,)),
    ("Pitch (deg) and rate (deg/s)", "/", (tm.PITCH, tm.PITCH_REPORTED, tm.PITCH_RATE,
                                           tm.PITCH_ERR)),
    ("Planes commanded vs measured (deg)", "/planes", None),
    ("Trim tank (slug)", "/trim", None),
    ("Sliding variables and gains", "/smc", None),
    ("Heave disturbance, estimate vs true (ft/s^2)", "/", (f"{tm.D_EST}/heave",
                                                           f"{tm.D_TRUE}/heave",
                                                           f"{tm.D_NET_TRUE}/heave")),
    ("FDI: residual and fault flag", "/fdi", None),
)  # fmt: skip
#: Share of a plot's height kept free above the data for its legend, per legend line.
LEGEND_LINE_SHARE: Final = 0.09


def _view_paths(origin: str, contents: tuple[str, ...] | None, paths: Sequence[str]) -> list[str]:
    if contents is not None:
        return [p for p in contents if p in paths]
    return [p for p in paths if p.startswith(origin.rstrip("/") + "/")]


def y_range(values: Sequence[np.ndarray], legend_lines: int) -> tuple[float, float] | None:
    """A y axis that holds every value with the top ``LEGEND_LINE_SHARE`` per legend line
    (up to half the plot) free for the legend; None without finite data."""
    finite = [v[np.isfinite(v)] for v in values]
    finite = [v for v in finite if v.size]
    if not finite:
        return None
    lo = min(float(v.min()) for v in finite)
    hi = max(float(v.max()) for v in finite)
    span = hi - lo or max(abs(hi), 1.0)
    free = min(0.5, LEGEND_LINE_SHARE * (legend_lines + 1))
    lo -= 0.05 * span
    return lo, lo + (hi - lo + 0.05 * span) / (1.0 - free)


def blueprint(
    series: tm.SeriesSet | None = None, plane_limit_deg: float | None = None
) -> rrb.Blueprint:
    """The default layout: time series on the left, the 3D scene and the events on the right.

    The recording opens on the whole run: each plot's time axis spans all of it and the
    time panel is paused on ``sim_time``. Legends sit in the top right corner; with the
    run's ``series`` (the offline recording knows them all) each plot's y axis leaves
    that corner free of data, and a plot of one series has no legend (its name says it);
    the planes' y axis then spans their limit, ``plane_limit_deg``, too.
    """
    whole_run = rrb.TimeAxis(
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
        )
    )
    paths = series.paths() if series is not None else []
    views = []
    for name, origin, contents in SERIES_VIEWS:
        shown = _view_paths(origin, contents, paths)
        # The planes' view also holds the two limit lines (sent apart from the series).
        limit_lines = 2 if origin == "/planes" else 0
        if series is not None:
            lines = len(shown) + limit_lines
        else:  # a live recording: a legend for every view but a one-series one
            lines = len(contents) if contents is not None else 2
        axis = None
        if series is not None:
            values = [series.get(p)[1] for p in shown]
            if limit_lines and plane_limit_deg is not None:
                values.append(np.array([-plane_limit_deg, plane_limit_deg]))
            limits = y_range(values, lines)
            axis = rrb.ScalarAxis(range=limits) if limits is not None else None
        views.append(
            rrb.TimeSeriesView(
                name=name,
                origin=origin,
                contents=list(contents) if contents is not None else "$origin/**",
                axis_x=whole_run,
                axis_y=axis,
                plot_legend=rrb.PlotLegend(corner="RightTop", visible=lines > 1),
            )
        )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Grid(*views),
            rrb.Vertical(
                rrb.Spatial3DView(
                    name="Hull and sea surface", origin="/", contents=[f"{tm.HULL}/**", "/sea/**"]
                ),
                rrb.TextLogView(name="Events", origin=tm.EVENTS),
                row_shares=[3, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE, play_state="paused"),
        collapse_panels=True,
    )


def _send_scalars(rec: rr.RecordingStream, path: str, t: np.ndarray, v: np.ndarray) -> None:
    rec.send_columns(
        path,
        indexes=[rr.TimeColumn(TIMELINE, duration=t)],
        columns=rr.Scalars.columns(scalars=v),
    )


def frame_ticks(t: np.ndarray, frame_hz: float, t0_s: float | None = None) -> np.ndarray:
    """Indices of the truth rows that get a 3D frame, about ``frame_hz`` apart: the first
    row of each 1 / frame_hz slot counted from ``t0_s`` (None: ``t[0]``). With ``t0_s``,
    ``t[0]`` is a row already looked at (it is a frame only if it is at ``t0_s``)."""
    if t.size == 0:
        return np.empty(0, dtype=int)
    slots = np.floor((t - (t[0] if t0_s is None else t0_s)) * frame_hz)
    first = t0_s is None or t[0] == t0_s
    return np.nonzero(np.r_[first, np.diff(slots) > 0])[0]


HULL_BODY: Final = f"{tm.HULL}/hull"
SAIL: Final = f"{tm.HULL}/sail"


def plane_entity(plane: str) -> str:
    return f"{tm.HULL}/{plane}_plane"


def send_hull(rec: rr.RecordingStream, shape: scene.HullShape | None = None) -> None:
    """The static parts of the scene: the hull's mesh, the sail, the plates of the planes,
    and the sea surface's triangles and colour (tools.scene)."""
    shape = shape or scene.HullShape()
    vertices, triangles = scene.hull_mesh(shape)
    rec.log(
        HULL_BODY,
        rr.Mesh3D(vertex_positions=vertices, triangle_indices=triangles, albedo_factor=HULL_RGB),
        static=True,
    )
    centre, half = scene.sail_box(shape)
    rec.log(
        SAIL,
        rr.Boxes3D(centers=[centre], half_sizes=[half], colors=[HULL_RGB], fill_mode="solid"),
        static=True,
    )
    for plane, x in (("bow", shape.bow_plane_x_ft), ("stern", shape.stern_plane_x_ft)):
        half_sizes = [
            shape.plane_chord_ft / 2,
            shape.plane_span_ft(x) / 2,
            shape.plane_thickness_ft / 2,
        ]
        rec.log(
            plane_entity(plane),
            rr.Boxes3D(half_sizes=[half_sizes], colors=[PLANE_RGB], fill_mode="solid"),
            static=True,
        )
    rec.log(
        tm.SURFACE,
        rr.Mesh3D.from_fields(triangle_indices=scene.surface_triangles(), albedo_factor=SEA_RGBA),
        static=True,
    )


def send_scene(
    rec: rr.RecordingStream,
    rows: Sequence[TruthRow],
    frames: np.ndarray,
    sea: scene.SurfaceField | None,
    shape: scene.HullShape | None = None,
) -> None:
    """3D frames at the truth rows ``frames``: the hull at its depth and pitch, the planes
    at their true angles, and the sea surface along the hull at that time (tools.scene)."""
    if frames.size == 0:
        return
    shape = shape or scene.HullShape()
    picked = [rows[i] for i in frames]
    t = np.array([r.time_s for r in picked])
    times = [rr.TimeColumn(TIMELINE, duration=t)]
    zeros = np.zeros(t.size)
    # z up: z = -depth.
    rec.send_columns(
        tm.HULL,
        indexes=times,
        columns=rr.Transform3D.columns(
            translation=np.column_stack([zeros, zeros, [-r.depth_ft for r in picked]]),
            quaternion=scene.pitch_quaternions(np.array([r.theta_rad for r in picked])),
        ),
    )
    for plane, x in (("bow", shape.bow_plane_x_ft), ("stern", shape.stern_plane_x_ft)):
        angle = np.array([r.bow_rad if plane == "bow" else r.stern_rad for r in picked])
        rec.send_columns(
            plane_entity(plane),
            indexes=times,
            columns=rr.Transform3D.columns(
                translation=np.column_stack([np.full(t.size, x), zeros, zeros]),
                quaternion=scene.plane_quaternions(plane, angle),
            ),
        )
    x = scene.surface_x_ft()
    half_width = scene.SURFACE_HALF_WIDTH_RADII * shape.radius
    surfaces = [
        scene.surface_vertices(
            sea(r.time_s, x) if sea is not None else np.full(x.size, r.elevation_ft), half_width
        )
        for r in picked
    ]
    rec.send_columns(
        tm.SURFACE,
        indexes=times,
        columns=rr.Mesh3D.columns(vertex_positions=np.concatenate(surfaces)).partition(
            [len(v) for v in surfaces]
        ),
    )


def _send_scene(rec: rr.RecordingStream, run: tm.RunLogs, frame_hz: float) -> int:
    """The hull, its planes and the sea surface along it, at ``frame_hz``."""
    if not run.truth:
        return 0
    t = np.array([r.time_s for r in run.truth])
    k = frame_ticks(t, frame_hz)
    send_hull(rec)
    send_scene(rec, run.truth, k, scene.sea_along_hull(run.plant.get("plant")))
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
    limit_deg = run.vehicle.planes.limit_deg
    rec.save(out, default_blueprint=blueprint(series, limit_deg))
    counts: dict[str, int] = {}
    for p in series.paths():
        t, v = series.get(p)
        _send_scalars(rec, p, t, v)
        counts[p] = int(t.size)
    all_t = np.concatenate([series.get(p)[0] for p in series.paths()] or [np.zeros(1)])
    for name, sign in (("upper", 1.0), ("lower", -1.0)):
        bounds = np.array([all_t.min(), all_t.max()])
        _send_scalars(rec, f"{tm.PLANE_LIMITS}/{name}", bounds, sign * limit_deg * np.ones(2))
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
