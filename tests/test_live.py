"""tools.live: a 20 s HIL run recorded live to an .rrd (--rerun-save), read back with rerun's
RrdReader and compared with the offline recording of the same run's logs (tools.rrd).

Rerun's usage analytics are off as in tests/test_rrd.py (imported first: it sets the
environment before rerun loads). No viewer is spawned and nothing listens on a socket
for rerun: the recording goes to a file.
"""

from __future__ import annotations

from tests import test_rrd  # noqa: F401  (analytics off before rerun is imported)

# isort: split

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from hil.runner import TRUTH_TLOG, run_scenario
from hil.scenario import load_scenario
from hil.sensor_link import decode_truth
from hil.tlog import read_tlog
from tests.test_rrd import series
from tools import rrd
from tools import telemetry as tm
from tools.live import (
    SCENE_HZ,
    LiveSinkError,
    LiveTap,
    TlogTail,
    check_connect_url,
    open_stream,
)
from vehicles import THESIS_SUBMARINE

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 20.0
RATE_HZ = 50.0
SCENARIO = f"""
name = "live_calm"
[run]
duration_s = {DURATION_S}
rate_hz = {RATE_HZ}
seed = 1
settle_s = 5.0
[plant]
initial_depth_ft = 30.0
sensors = "ideal"
[plant.sea]
sea_state = 0
[autopilot]
auto_arm = true
initial_mode = 2
[autopilot.core.control]
kind = "approach2"
[autopilot.core.estimator]
kind = "pass_through"
[autopilot.core.trim]
mode = "a_priori"
sea_state = 0
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, LiveTap]:
    base = tmp_path_factory.mktemp("live")
    (base / "scenario.toml").write_text(SCENARIO)
    scenario = load_scenario(base / "scenario.toml")
    rrd_path = base / "live.rrd"
    tap = LiveTap(open_stream("save", rrd_path))
    outcome = run_scenario(scenario, base / "out", tap=tap)
    assert outcome.ok, outcome.exit_codes
    return base / "out", rrd_path, tap


@pytest.fixture(scope="module")
def chunks(run: tuple[Path, Path, LiveTap]) -> list:
    return rr.chunk.RrdReader(run[1]).stream().to_chunks()


@pytest.fixture(scope="module")
def offline(run: tuple[Path, Path, LiveTap]) -> tm.SeriesSet:
    return rrd.collect(tm.load_run(run[0]))[0]


def test_live_entities_on_the_sim_timeline(chunks: list) -> None:
    paths = {c.entity_path for c in chunks}
    expected = {
        tm.DEPTH, tm.DEPTH_REPORTED, tm.PITCH, tm.DEPTH_REF,
        tm.plane_path("bow", "cmd"), tm.plane_path("stern", "cmd"), tm.plane_path("bow", "meas"),
        tm.plane_path("bow", "servo"), tm.plane_path("bow", "true"),
        tm.HULL, tm.SURFACE,
    }  # fmt: skip
    assert expected <= paths
    scene = {tm.HULL, tm.SURFACE}
    for c in chunks:
        if c.entity_path in expected and not (c.entity_path in scene and not c.timeline_names):
            assert c.timeline_names == ["sim_time"]  # the scene's static parts have none
    assert any(c.entity_path == tm.HULL and c.timeline_names == ["sim_time"] for c in chunks)


def test_truth_depth_is_every_tick(chunks: list) -> None:
    t, depth = series(chunks, tm.DEPTH)
    ticks = round(DURATION_S * RATE_HZ)
    # The plant's first tick is t = 0; it runs duration_s (one more or less at the ends).
    assert abs(t.size - ticks) <= 1
    np.testing.assert_allclose(np.diff(t), 1.0 / RATE_HZ, atol=1e-6)
    # Calm water, holding 30 ft from 30 ft.
    assert np.all(np.abs(depth - 30.0) < 0.5)


def test_gcs_depth_is_what_the_vehicle_reports(chunks: list) -> None:
    t, depth = series(chunks, tm.DEPTH_REPORTED)
    assert t.size >= 4 * DURATION_S  # GLOBAL_POSITION_INT streams at 5 Hz
    assert t[0] >= 0.0 and t[-1] <= DURATION_S + 1.0
    # The first message can go out before the first sensor sample (it reports 0 ft).
    t, depth = t[t > 0.5], depth[t > 0.5]
    assert np.all(np.abs(depth - 30.0) < 0.5)
    t_true, d_true = series(chunks, tm.DEPTH)
    # Ideal sensors: the reported depth is the true depth of its tick (mm resolution).
    np.testing.assert_allclose(depth, np.interp(t, t_true, d_true), atol=0.02)


def test_live_series_match_the_offline_recording(chunks: list, offline: tm.SeriesSet) -> None:
    # Every frame carries its sender's stamp (the run's start plus simulation time), the
    # same for the tap and the recorder: the times agree to the microsecond they are kept to.
    for path, atol_s in (
        (tm.DEPTH, 1e-6),
        (tm.plane_path("bow", "meas"), 1e-6),
        (tm.plane_path("stern", "cmd"), 1e-6),
    ):
        t_live, v_live = series(chunks, path)
        t_off, v_off = offline.get(path)
        assert t_live.size == t_off.size, path
        np.testing.assert_allclose(t_live, t_off, atol=atol_s, err_msg=path)
        # Values are float32 in the file.
        np.testing.assert_allclose(v_live, v_off, rtol=1e-5, atol=1e-6, err_msg=path)


def test_plane_commands_stay_in_their_limits(chunks: list) -> None:
    t, cmd = series(chunks, tm.plane_path("bow", "cmd"))
    assert t.size > DURATION_S * RATE_HZ / 2
    assert np.all(np.abs(cmd) <= THESIS_SUBMARINE.planes.limit_deg + 1e-3)  # the run's vehicle


def test_blueprint_is_in_the_file(run: tuple[Path, Path, LiveTap]) -> None:
    reader = rr.chunk.RrdReader(run[1])
    (blueprint,) = reader.blueprints()
    views = {
        c.entity_path.split("/")[2]
        for c in reader.stream(store=blueprint).to_chunks()
        if c.entity_path.startswith("/view/")
    }
    assert len(views) == 10  # the offline recording's layout (tools.rrd.blueprint)


def test_tail_reads_only_complete_records(run: tuple[Path, Path, LiveTap], tmp_path: Path) -> None:
    data = (run[0] / TRUTH_TLOG).read_bytes()
    grown = tmp_path / "growing.tlog"
    grown.write_bytes(b"")
    tail = TlogTail(grown)
    messages = []
    # Append in odd-sized pieces that cut records anywhere.
    with grown.open("ab") as f:
        for start in range(0, len(data), 997):
            f.write(data[start : start + 997])
            f.flush()
            messages += tail.read()
    tail.close()
    assert not tail.damaged and tail.bad_records == 0
    whole = decode_truth(read_tlog(run[0] / TRUTH_TLOG).messages())
    assert decode_truth(messages) == whole


def test_tail_stops_at_a_bad_start_byte(tmp_path: Path) -> None:
    path = tmp_path / "bad.tlog"
    path.write_bytes(b"\x00" * 8 + b"\x42" * 20)
    tail = TlogTail(path)
    assert tail.read() == []
    assert tail.damaged


@pytest.mark.parametrize(
    "url",
    [
        "rerun+http://10.0.0.5:9876/proxy",
        "rerun+http://example.com:9876/proxy",
        "http://127.0.0.1:9876/proxy",
        "rerun+http://127.0.0.1/proxy",
    ],
)
def test_connect_refuses_anything_but_loopback(url: str) -> None:
    with pytest.raises(LiveSinkError):
        check_connect_url(url)


def test_connect_accepts_loopback() -> None:
    url = "rerun+http://127.0.0.1:9876/proxy"
    assert check_connect_url(url) == url
    assert check_connect_url("rerun+http://localhost:1234/proxy")


def test_save_needs_an_rrd(tmp_path: Path) -> None:
    with pytest.raises(LiveSinkError, match=r"\.rrd"):
        open_stream("save", tmp_path / "x.txt")


@pytest.mark.untraced
def test_cli_refuses_a_remote_viewer(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text(SCENARIO)
    proc = subprocess.run(
        [
            sys.executable, "-m", "hil", "run", str(tmp_path / "s.toml"),
            "--out", str(tmp_path / "out"), "--rerun-connect", "rerun+http://192.0.2.1:9876/proxy",
        ],
        capture_output=True, text=True, cwd=REPO, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 1
    assert "only loopback" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_3d_frames_are_the_offline_recordings(
    run: tuple[Path, Path, LiveTap], chunks: list
) -> None:
    """Polled a few ticks at a time, the live scene gets the frames tools.rrd draws."""
    times = sorted(
        x.value / 1e9
        for c in chunks
        if c.entity_path == tm.HULL and not c.is_static
        for x in c.to_record_batch().column("sim_time")
    )
    truth = decode_truth(read_tlog(run[0] / TRUTH_TLOG).messages())
    t = np.array([r.time_s for r in truth])
    np.testing.assert_allclose(times, t[rrd.frame_ticks(t, SCENE_HZ)], atol=1e-9)
