"""tools.faults on HIL runs: a servo node whose status stops (plant fault status_lost), in
the real processes, is found and held, and the tool measures it against the run without
the fault."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hil.runner import TRUTH_TLOG
from hil.sensor_link import decode_truth
from hil.tlog import read_tlog
from tools.events import read_events
from tools.faults import fault_row

#: A short sea state 4 hold whose stern stops reporting (and still obeys) from 4 s to 8 s.
SCENARIO = """
name = "stern_status_lost_short"
description = "test"

[run]
duration_s = 10.0
rate_hz = 50.0
seed = 3

[plant]
initial_depth_ft = 30.0
sensors = "ideal"
[plant.sea]
sea_state = 4
[[plant.faults]]
start_s = 4.0
end_s = 8.0
target = "stern"
kind = "status_lost"
obeys = true

[autopilot]
auto_arm = true
initial_mode = 2
[autopilot.core.control]
kind = "approach2"
[autopilot.core.estimator]
kind = "pass_through"
[autopilot.core.trim]
mode = "a_priori"
sea_state = 4
"""


def test_status_lost_in_hil_is_held_announced_and_measured(tmp_path: Path) -> None:
    path = tmp_path / "scenario.toml"
    path.write_text(SCENARIO)
    row = fault_row(str(path), hil=True, out_dir=str(tmp_path / "runs"))
    # Found once its status is older than the servo timeout, not before the fault.
    delay = float(row["detection_delay_s"])  # type: ignore[arg-type]
    assert 0.1 <= delay <= 0.5, row
    assert row["alarms_before_fault"] == 0
    assert row["fault"] == "stern status_lost"
    for key in ("max_depth_error_ft", "rms_depth_error_ft", "no_fault_max_ft"):
        assert math.isfinite(float(row[key])), row  # type: ignore[arg-type]
    run = tmp_path / "runs" / "stern_status_lost_short"
    texts = [(e.time_s, e.text) for e in read_events(run / "fault" / "gcs.tlog")]
    assert any("Stern plane lost: held" in text for _, text in texts), texts
    assert any("Stern plane back in use" in text and t >= 8.0 for t, text in texts), texts
    assert not any("intrusion" in text.lower() for _, text in texts), texts
    # Held: commanded to one angle (its mean before the loss), which it obeys, so it moves
    # there on its lag, one way, without the control's swings.
    rows = decode_truth(r.message for r in read_tlog(run / "fault" / TRUTH_TLOG))
    t = np.array([r.time_s for r in rows])
    stern = np.array([r.stern_rad for r in rows])
    steps = np.diff(stern[(t >= 4.0 + delay + 0.1) & (t < 8.0)])
    assert np.all(steps >= -1e-12) or np.all(steps <= 1e-12), np.degrees(steps)
    # Without the fault the stern swings with the control.
    rows = decode_truth(r.message for r in read_tlog(run / "no_fault" / TRUTH_TLOG))
    steps = np.diff(np.array([r.stern_rad for r in rows])[(t >= 4.5) & (t < 8.0)])
    assert np.any(steps > 1e-6) and np.any(steps < -1e-6)
