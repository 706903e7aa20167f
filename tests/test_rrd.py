"""tools.rrd: a synthetic run's logs to an .rrd, read back with rerun's RrdReader.

Rerun's usage analytics are turned off the way rerun documents it (``rerun
analytics disable``), in a throw-away config directory set before rerun loads.
No viewer is started and nothing listens on a socket: the recording goes to a file.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

_CONFIG = tempfile.mkdtemp(prefix="rerun-config-")
os.environ["XDG_CONFIG_HOME"] = _CONFIG
os.environ["TELEMETRY_ENABLED"] = "false"
subprocess.run(
    [sys.executable, "-m", "rerun_cli", "analytics", "disable"],
    check=True,
    capture_output=True,
    env={**os.environ, "HOME": _CONFIG},
)

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402

from tests.test_analyze import RATE_HZ, TICKS, truth_depth, write_run  # noqa: E402
from tools import rrd  # noqa: E402
from tools import telemetry as tm  # noqa: E402


def test_analytics_are_off() -> None:
    assert '"analytics_enabled":false' in (Path(_CONFIG) / "rerun" / "analytics.json").read_text()


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, rrd.RecordingSummary]:
    base = tmp_path_factory.mktemp("rrd")
    run = write_run(base / "run")
    out = base / "run.rrd"
    return out, rrd.write_recording(tm.load_run(run), out)


@pytest.fixture(scope="module")
def chunks(recording: tuple[Path, rrd.RecordingSummary]) -> list:
    return rr.chunk.RrdReader(recording[0]).stream().to_chunks()


def series(chunks: list, path: str) -> tuple[np.ndarray, np.ndarray]:
    """(sim_time s, scalar) of every temporal Scalars row at ``path``, in time order."""
    t: list[float] = []
    v: list[float] = []
    for chunk in chunks:
        if chunk.entity_path != path or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        t += [x.value / 1e9 for x in batch.column("sim_time")]
        v += [row[0] for row in batch.column("Scalars:scalars").to_pylist()]
    order = np.argsort(t, kind="stable")
    return np.asarray(t)[order], np.asarray(v)[order]


def test_entity_paths(chunks: list) -> None:
    paths = {c.entity_path for c in chunks}
    expected = {
        "/vehicle/depth_ft", "/vehicle/depth_ref_ft", "/vehicle/pitch_deg",
        "/planes/bow/cmd_deg", "/planes/bow/meas_deg", "/planes/stern/cmd_deg",
        "/planes/limits/upper", "/planes/limits/lower", "/trim/tank_slug",
        "/disturbance/true/heave", "/events", "/vehicle/3d", "/sea/surface",
    }  # fmt: skip
    assert expected <= paths
    depth_chunks = [c for c in chunks if c.entity_path == "/vehicle/depth_ft"]
    assert all(c.timeline_names == ["sim_time"] for c in depth_chunks)


def test_truth_series_on_the_sim_clock(chunks: list) -> None:
    t, depth = series(chunks, "/vehicle/depth_ft")
    assert t.size == TICKS
    np.testing.assert_allclose(t, np.arange(TICKS) / RATE_HZ, atol=1e-9)
    np.testing.assert_allclose(depth, truth_depth(t), atol=1e-5)  # float32 in the log
    _, tank = series(chunks, "/trim/tank_slug")
    np.testing.assert_allclose(tank, 10.0, rtol=1e-6)


def test_true_disturbance_through_r_of_2_4(chunks: list) -> None:
    # Z = 1000 lbf, M = -2000 lbf ft: R[0] . d = 3.06e-6 * 1000 + (-2.2e-9) * (-2000).
    _, heave = series(chunks, "/disturbance/true/heave")
    np.testing.assert_allclose(heave, 3.0644e-3, rtol=1e-5)


def test_can_series_mapped_onto_plant_ticks(chunks: list) -> None:
    t, meas = series(chunks, "/planes/bow/meas_deg")
    # 100 status frames, the last one's CRC broken: 99 decoded, tick k at k / 50 s = k/10 deg.
    assert t.size == 99
    np.testing.assert_allclose(t, np.arange(99) / RATE_HZ, atol=1e-9)
    np.testing.assert_allclose(meas, np.arange(99) / 10.0, atol=1e-9)
    t_cmd, _ = series(chunks, "/planes/bow/cmd_deg")
    assert t_cmd[0] == pytest.approx(0.5 / RATE_HZ)


def test_named_values_and_events(chunks: list) -> None:
    t, ref = series(chunks, "/vehicle/depth_ref_ft")
    np.testing.assert_allclose(t, np.arange(20.0))
    np.testing.assert_allclose(ref, 30.0)
    texts = []
    for chunk in chunks:
        if chunk.entity_path == "/events":
            batch = chunk.to_record_batch()
            texts += list(
                zip(
                    [x.value / 1e9 for x in batch.column("sim_time")],
                    [r[0] for r in batch.column("TextLog:text").to_pylist()],
                    strict=True,
                )
            )
    assert [round(t, 6) for t, _ in sorted(texts)] == [3.0, 3.5, 12.3, 15.0]
    assert sorted(texts)[2][1].startswith("Fault detected")


def test_hull_follows_the_true_depth(chunks: list) -> None:
    rows = []
    for chunk in chunks:
        if chunk.entity_path == "/vehicle/3d" and not chunk.is_static:
            batch = chunk.to_record_batch()
            names = batch.schema.names
            column = next(n for n in names if n.endswith("translation"))
            rows += list(
                zip(
                    [x.value / 1e9 for x in batch.column("sim_time")],
                    [r[0][2] for r in batch.column(column).to_pylist()],
                    strict=True,
                )
            )
    t, z = np.array(sorted(rows)).T
    assert t.size == 100  # 5 frames per second over 20 s
    np.testing.assert_allclose(z, -truth_depth(t), atol=1e-5)


def test_blueprint_is_in_the_file(recording: tuple[Path, rrd.RecordingSummary]) -> None:
    reader = rr.chunk.RrdReader(recording[0])
    (blueprint,) = reader.blueprints()
    views = {
        c.entity_path.split("/")[2]
        for c in reader.stream(store=blueprint).to_chunks()
        if c.entity_path.startswith("/view/")
    }
    # 8 time series, the 3D view and the text log.
    assert len(views) == 10


def test_cli(tmp_path: Path) -> None:
    run = write_run(tmp_path / "run")
    assert rrd.main([str(run), "-o", str(tmp_path / "x.rrd")]) == 0
    assert rr.chunk.RrdReader(tmp_path / "x.rrd").recordings()
    assert rrd.main([str(tmp_path / "missing"), "-o", str(tmp_path / "y.rrd")]) == 2
    with pytest.raises(ValueError, match="frame_hz"):
        rrd.write_recording(tm.load_run(run), tmp_path / "z.rrd", frame_hz=0.0)


def _component(chunks: list, path: str, component: str, static: bool) -> list:
    """(sim_time s or None, value) rows of ``component`` at ``path``."""
    rows: list = []
    for chunk in chunks:
        if chunk.entity_path != path or chunk.is_static != static:
            continue
        batch = chunk.to_record_batch()
        name = next(n for n in batch.schema.names if n.endswith(f":{component}"))
        times = [x.value / 1e9 for x in batch.column("sim_time")] if not static else None
        values = batch.column(name).to_pylist()
        rows += list(zip(times or [None] * len(values), values, strict=True))
    return sorted(rows, key=lambda r: r[0] or 0.0)


def test_hull_is_the_boats_length_and_displacement(chunks: list) -> None:
    ((_, vertices),) = _component(chunks, rrd.HULL_BODY, "vertex_positions", static=True)
    ((_, triangles),) = _component(chunks, rrd.HULL_BODY, "triangle_indices", static=True)
    v, f = np.array(vertices), np.array(triangles)
    assert v[:, 0].max() - v[:, 0].min() == pytest.approx(286.0)  # L of the thesis
    # The closed surface's volume (divergence theorem) is the thesis's 7.6e4 ft^3.
    volume = abs(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum()) / 6
    assert volume == pytest.approx(7.6e4, rel=0.02)
    assert 2 * np.hypot(v[:, 1], v[:, 2]).max() == pytest.approx(20.44, abs=0.01)


def test_planes_turn_with_their_true_angles(chunks: list) -> None:
    rows = _component(chunks, rrd.plane_entity("bow"), "quaternion", static=False)
    t = np.array([r[0] for r in rows])
    q = np.array([r[1][0] for r in rows])
    # About +y, leading edge down for a positive bow angle (it pushes the hull down).
    np.testing.assert_allclose(q[:, [0, 2]], 0.0, atol=1e-7)
    angle = np.degrees(2 * np.arctan2(q[:, 1], q[:, 3]))
    from tests.test_analyze import bow_deg

    np.testing.assert_allclose(angle, bow_deg(t), atol=1e-4)
    (_, offset), *_ = _component(chunks, rrd.plane_entity("bow"), "translation", static=False)
    assert offset[0][0] > 0  # forward of mid-length


def test_sea_surface_is_a_mesh_at_the_hulls_elevation(chunks: list) -> None:
    """The synthetic run has no sea configured: a flat surface at the elevation the truth
    says the hull meets (0.5 sin t ft)."""
    rows = _component(chunks, tm.SURFACE, "vertex_positions", static=False)
    assert len(rows) == 100
    for t, vertices in rows[::10]:
        z = np.array(vertices)[:, 2]
        np.testing.assert_allclose(z, 0.5 * np.sin(t), atol=1e-5)


def _blueprint_rows(path: Path, archetype_field: str) -> list:
    reader = rr.chunk.RrdReader(path)
    (blueprint,) = reader.blueprints()
    out = []
    for chunk in reader.stream(store=blueprint).to_chunks():
        batch = chunk.to_record_batch()
        if archetype_field in batch.schema.names:
            out += [(chunk.entity_path, v) for v in batch.column(archetype_field).to_pylist()]
    return out


def test_the_recording_opens_on_the_whole_run(
    recording: tuple[Path, rrd.RecordingSummary],
) -> None:
    reader = rr.chunk.RrdReader(recording[0])
    (blueprint,) = reader.blueprints()
    axes = 0
    for chunk in reader.stream(store=blueprint).to_chunks():
        batch = chunk.to_record_batch()
        if "TimeAxis:view_range" in batch.schema.names:
            axes += 1
            ranges = batch.column("TimeAxis:view_range").values
            # Both ends of every plot's time axis are the union's "Infinite" arm: the whole run.
            for end in ("start", "end"):
                union = ranges.field(end)
                assert union.type.field(union.type_codes[0].as_py()).name == "Infinite"
    assert axes == len(rrd.SERIES_VIEWS)
    (state,) = _blueprint_rows(recording[0], "TimePanelBlueprint:play_state")
    timeline = _blueprint_rows(recording[0], "TimePanelBlueprint:timeline")
    assert state[1] == [rrb.components.PlayState.Paused.value]  # not following the end
    assert timeline[0][1] == [rrd.TIMELINE]


def test_legends_sit_in_a_corner_the_data_leave_free(
    recording: tuple[Path, rrd.RecordingSummary],
) -> None:
    series_set = rrd.collect(tm.load_run(recording[0].parent / "run"))[0]
    paths = series_set.paths()
    legends = dict(_blueprint_rows(recording[0], "PlotLegend:visible"))
    axes = dict(_blueprint_rows(recording[0], "ScalarAxis:range"))
    assert len(legends) == len(rrd.SERIES_VIEWS)
    for name, origin, contents in rrd.SERIES_VIEWS:
        shown = rrd._view_paths(origin, contents, paths)
        lines = len(shown) + (2 if origin == "/planes" else 0)
        if not shown:
            continue
        lo, hi = rrd.y_range([series_set.get(p)[1] for p in shown], lines)  # type: ignore[misc]
        top = max(float(series_set.get(p)[1].max()) for p in shown)
        free = min(0.5, rrd.LEGEND_LINE_SHARE * (lines + 1))
        assert top <= hi - free * (hi - lo) + 1e-9, name
    # Views of one series have no legend; the others do (top right, above the data).
    assert [False] in legends.values() and [True] in legends.values()
    assert axes  # every view with data got its range
