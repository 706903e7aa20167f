"""Lockstep is bit-for-bit repeatable whatever the host's load: the runner's ground station
(heartbeats and scripted actions) is on the simulated clock through the plant's barrier
(hil.gcs_sync), so a run on a busy machine sees the same commands at the same ticks.

Real processes (python -m hil run) over real sockets on 127.0.0.1."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.runner import CAN_LOG, SENSOR_TLOG, SUMMARY, TRUTH_TLOG
from tests.candump import can_content

REPO = Path(__file__).resolve().parents[1]

#: A short ground-station session: arm, ALT_HOLD, two depth targets, one of them off the
#: heartbeat grid, so the actions' timing (not only the heartbeats') is exercised.
SCENARIO = """
name = "gcs_lockstep"
description = "Ground-station actions in lockstep"
[run]
duration_s = 16.0
rate_hz = 50.0
seed = 3
pretrim = true
[plant]
initial_depth_ft = 20.0
sensors = "realistic"
[plant.sea]
sea_state = 4
load_model = "full"
spectrum = "printed"
[autopilot]
auto_arm = false
initial_mode = 19
[autopilot.core.control]
kind = "approach2"
[autopilot.core.trim]
mode = "adaptive"
sea_state = 4
[[gcs]]
time_s = 1.0
action = "arm"
[[gcs]]
time_s = 2.0
action = "mode"
value = 2
[[gcs]]
time_s = 3.37
action = "depth"
value = 24.0
[[gcs]]
time_s = 9.0
action = "depth"
value = 21.0
"""

#: The logs' start stamp (2026-01-01), the same for both runs: their time base.
LOG_START_USEC = 1_767_225_600_000_000
#: Summary entries that measure the host, not the run.
HOST_KEYS = ("autopilot_status", "plant_status", "exit_codes")


@pytest.fixture
def busy_cores() -> Iterator[None]:
    """Both cores kept busy by other processes for the duration of a run."""
    hogs = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
        for _ in range(2)
    ]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def _run(scenario: Path, out: Path) -> dict:
    subprocess.run(
        [
            *(sys.executable, "-m", "hil", "run", str(scenario), "--out", str(out)),
            *("--log-start-usec", str(LOG_START_USEC)),
        ],
        cwd=REPO,
        check=True,
        capture_output=True,
        timeout=300,
    )
    summary = json.loads((out / SUMMARY).read_text())
    return {k: v for k, v in summary.items() if k not in HOST_KEYS}


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "gcs_lockstep.toml"
    path.write_text(SCENARIO)
    return path


@pytest.fixture(scope="module")
def quiet_run(scenario_file: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("quiet")
    return out, _run(scenario_file, out)


# Lockstep dives whose code the other HIL tests cover (the runner's ground-station
# messages: tests/test_runner_gcs.py): untraced under coverage (tests/conftest.py).
@pytest.mark.untraced
def test_a_busy_host_changes_nothing(
    scenario_file: Path, quiet_run: tuple[Path, dict], tmp_path: Path, busy_cores: None
) -> None:
    quiet_dir, quiet = quiet_run
    busy = _run(scenario_file, tmp_path)
    for name in (TRUTH_TLOG, SENSOR_TLOG):
        assert (quiet_dir / name).read_bytes() == (tmp_path / name).read_bytes(), name
    assert can_content(quiet_dir / CAN_LOG) == can_content(tmp_path / CAN_LOG)
    assert busy == quiet
    # The actions were played at their own times, on the simulated clock.
    sent = {a["time_s"]: a["sent_at_vehicle_time_s"] for a in busy["gcs_actions"]}
    assert sent == {1.0: 1.0, 2.0: 2.0, 3.37: pytest.approx(3.38), 9.0: 9.0}
