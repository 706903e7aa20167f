"""End to end: the runner, the CAN hub, the autopilot and the plant simulator as real
processes over real sockets on 127.0.0.1 (python -m hil run)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.can_transport import socketcan_unavailable_reason
from hil.inprocess import simulate
from hil.runner import CAN_LOG, GCS_TLOG, SENSOR_TLOG, TRUTH_TLOG, run_scenario
from hil.scenario import Scenario, inprocess_spec, load_scenario
from hil.tlog import read_tlog

REPO = Path(__file__).resolve().parents[1]
#: The thesis's dive at sea state 1 (scenarios/ss1_dive.toml), cut short once it has
#: settled (it reaches 30 ft at ~193 s) to keep the suite fast.
DURATION_S = 260.0
SETTLE_S = 220.0
#: The run's start stamp (us since the epoch), against which its logs are checked.
START_US = 1_766_000_000_000_000


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    import dataclasses

    full = load_scenario(REPO / "scenarios" / "ss1_dive.toml")
    run = dataclasses.replace(full.run, duration_s=DURATION_S, settle_s=SETTLE_S)
    # The scenario's [expect] bounds are for its full length and window, not this cut.
    return dataclasses.replace(full, run=run, expect=())


@pytest.fixture(scope="module")
def run_dir(scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The scenario in lockstep over the embedded hub (its repeatability, byte for byte
    and under load: tests/test_lockstep_determinism.py)."""
    out = tmp_path_factory.mktemp("run")
    # A given start stamp: the logs' time base (docs/metrics.md, "Time base").
    outcome = run_scenario(scenario, out, log_start_usec=START_US)
    assert outcome.ok, f"the run failed: {outcome.exit_codes}"
    return out


# The first test of the module's run: its setup untraced under coverage (tests/conftest.py).
@pytest.mark.untraced
def test_lockstep_dive_meets_its_depth_tolerance(run_dir: Path) -> None:
    import json

    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["ok"] is True
    assert summary["ticks"] == DURATION_S * 50
    # The thesis reports < 0.025 ft for approach 2 at sea state 1.
    assert summary["max_depth_error_ft"] < 0.025
    assert summary["submerged_after_settle"] is True
    assert summary["plane_saturation_pct"] == 0.0


# The tracer doubled these two tests, which read the dive's logs (180,000 messages) in
# full, some of them twice; tests/test_tlog.py, test_analyze.py and the other log readers
# reach every line of hil/tlog.py and tools/telemetry.py they reach (checked, both
# coverage sets).
@pytest.mark.untraced
def test_every_log_is_on_the_runs_time_base(run_dir: Path) -> None:
    """Lockstep: every log stamped at the run's start plus simulation time, so that they line
    up (tools.telemetry maps the CAN frames through the truth's stamps)."""
    from hil.can_db import BOW_STATUS_ID
    from tools import telemetry as tm

    out = run_dir
    for name in (TRUTH_TLOG, SENSOR_TLOG, GCS_TLOG):
        stamps = [round(r.timestamp_s * 1e6) - START_US for r in read_tlog(out / name)]
        assert min(stamps) >= 0 and max(stamps) <= DURATION_S * 1e6, name
    run = tm.load_run(out)
    assert run.can_clock == "truth_stamps"
    frames = zip(run.can_t, run.can_frames, strict=True)
    status = [t for t, f in frames if f.arbitration_id == BOW_STATUS_ID]
    # One BOW_STATUS per tick, each at its tick's time.
    assert len(status) >= DURATION_S * 50 - 1
    np.testing.assert_allclose(status, np.arange(len(status)) / 50.0, atol=1e-9)


@pytest.mark.untraced
def test_logs_open_with_standard_tools(run_dir: Path) -> None:
    out = run_dir
    for name in (TRUTH_TLOG, SENSOR_TLOG, GCS_TLOG):
        log = read_tlog(out / name)
        kinds = {m.get_type() for m in log.messages()}
        assert kinds, name
        assert not log.truncated, name
    assert "HEARTBEAT" in {m.get_type() for m in read_tlog(out / GCS_TLOG).messages()}
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "hil/vehicle.dbc"],
        stdin=(out / CAN_LOG).open("rb"),
        capture_output=True,
        check=True,
        cwd=REPO,
    ).stdout.decode()
    assert "PLANE_CMD" in decoded and "BOW_STATUS" in decoded and "STERN_STATUS" in decoded
    assert "BowAngleCmd" in decoded


@pytest.mark.untraced
def test_hil_metrics_agree_with_the_in_process_run(scenario: Scenario, run_dir: Path) -> None:
    import json

    hil = json.loads((run_dir / "summary.json").read_text())
    rec = simulate(inprocess_spec(scenario))
    m = rec.metrics(settle_s=scenario.run.settle_s, hf_cutoff_hz=3.9)  # hf not compared
    # Stated tolerance: the HIL path quantises plane angles to 0.01 deg (CAN) and
    # sensor values to float32 (MAVLink); depth metrics agree to 0.02 ft.
    for key in ("max_depth_error_ft", "rms_depth_error_ft", "mean_depth_offset_ft"):
        assert hil[key] == pytest.approx(m[key], abs=0.02), key
    assert hil["max_pitch_error_deg"] == pytest.approx(m["max_pitch_error_deg"], abs=0.05)


@pytest.mark.skipif(
    socketcan_unavailable_reason("vcan0") is not None,
    reason=f"no vcan0 here: {socketcan_unavailable_reason('vcan0')}",
)
def test_same_run_over_socketcan(scenario: Scenario, tmp_path: Path) -> None:
    from hil.can_transport import CanConfig

    outcome = run_scenario(
        scenario, tmp_path, can=CanConfig(interface="socketcan", channel="vcan0")
    )
    assert outcome.ok
    assert outcome.summary["max_depth_error_ft"] < 0.025


@pytest.mark.untraced
def test_real_time_run_keeps_the_wall_clock(scenario: Scenario, tmp_path: Path) -> None:
    import dataclasses

    short = dataclasses.replace(
        scenario, run=dataclasses.replace(scenario.run, duration_s=6.0, settle_s=0.0)
    )
    outcome = run_scenario(short, tmp_path, realtime=True)
    assert outcome.ok, outcome.exit_codes
    # 6 s at 50 Hz in real time: the plant ticks on the wall clock (tolerant bounds).
    assert 250 <= outcome.summary["ticks"] <= 300
    assert outcome.summary["plant_status"]["clock"] == "realtime"


def test_ctrl_c_stops_everything_with_complete_logs(scenario: Scenario, tmp_path: Path) -> None:
    import signal
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "run", "scenarios/ss6_dive.toml", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=REPO,
    )
    deadline = time.monotonic() + 60.0
    while not (out / TRUTH_TLOG).exists() or (out / TRUTH_TLOG).stat().st_size < 20000:
        assert time.monotonic() < deadline, "the run did not start"
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    for name in (TRUTH_TLOG, SENSOR_TLOG, GCS_TLOG):
        log = read_tlog(out / name)
        assert list(log.messages()), name
        assert not log.truncated, name
    assert (out / CAN_LOG).stat().st_size > 0
