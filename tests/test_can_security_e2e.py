"""End to end, real processes: CAN authentication against a foreign process on the run's
UDP CAN bus (issue 16), and no false alarms at the start and end of a real-time run
(issue 14). The runner makes the run's key; docs/can_security.md."""

from __future__ import annotations

import dataclasses
import json
import math
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hil.can_transport import CanHub
from hil.mavlink import mavlink
from hil.runner import CAN_KEY, CAN_LOG, GCS_TLOG, TRUTH_TLOG, run_scenario
from hil.scenario import Scenario, load_scenario
from hil.sensor_link import decode_truth
from hil.tlog import read_tlog

REPO = Path(__file__).resolve().parents[1]

#: Joins the bus, and after each genuine PLANE_CMD sends one with its counter + 1 that
#: drives the planes to +18.5 / -19.3 deg, and after each BOW_STATUS one with its
#: counter + 1 that says the bow is jammed (the attacks of issue 16). It has the CRC
#: (no secret), not the key. Stops by itself after ``lifetime`` s.
SPOOFER = textwrap.dedent(
    """
    import sys, time
    import can
    from hil import can_db

    bus = can.Bus(interface="udp", channel=sys.argv[1])
    print("JOINED", flush=True)
    forged = {
        can_db.PLANE_CMD_ID: {"BowAngleCmd": 18.5, "SternAngleCmd": -19.3, "Mode": 1},
        can_db.BOW_STATUS_ID: {"MeasuredAngle": 10.0, "Ok": 0, "Jammed": 1},
    }
    end = time.monotonic() + float(sys.argv[2])
    sent = 0
    while time.monotonic() < end:
        frame = bus.recv(0.2)
        if frame is None or frame.arbitration_id not in forged:
            continue
        name, values = can_db.decode(frame)
        msg = can_db.message(name)
        values.update(forged[frame.arbitration_id], Counter=(values["Counter"] + 1) % 16)
        data = bytearray(msg.encode(values, strict=False))
        data[-1] = can_db.e2e_crc(msg.frame_id, data[:-1])
        bus.send(can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False))
        sent += 1
    bus.shutdown()
    print("SENT", sent, flush=True)
    """
)

# Every line these tests reach, their processes' included, other tests reach too
# (tests/coverage_contexts.py; docs/testing.md, "Coverage").
pytestmark = pytest.mark.untraced


@pytest.fixture(scope="module")
def short_hold() -> Scenario:
    full = load_scenario(REPO / "scenarios" / "calm_hold.toml")
    run = dataclasses.replace(full.run, duration_s=20.0, settle_s=5.0)
    return dataclasses.replace(full, run=run)


def _statustexts(out: Path) -> list[tuple[int, str]]:
    return [
        (m.severity, m.text)
        for m in read_tlog(out / GCS_TLOG).messages()
        if m.get_type() == "STATUSTEXT"
    ]


def _max_plane_deg(out: Path) -> float:
    rows = decode_truth(read_tlog(out / TRUTH_TLOG).messages())
    assert rows, "no truth rows"
    return max(math.degrees(max(abs(r.bow_rad), abs(r.stern_rad))) for r in rows)


def test_a_spoofer_on_the_bus_moves_nothing_and_is_reported(
    short_hold: Scenario, tmp_path: Path
) -> None:
    start = 1_767_225_600_000_000  # one time base for both runs' logs
    clean = run_scenario(short_hold, tmp_path / "clean", log_start_usec=start)
    assert clean.ok, clean.exit_codes
    with CanHub() as hub:
        spoofer = subprocess.Popen(
            [sys.executable, "-c", SPOOFER, hub.config.channel, "120"],
            stdout=subprocess.PIPE,
            text=True,
            cwd=REPO,
        )
        try:
            assert spoofer.stdout is not None and spoofer.stdout.readline().strip() == "JOINED"
            attacked = run_scenario(
                short_hold, tmp_path / "attacked", can=hub.config, log_start_usec=start
            )
        finally:
            spoofer.terminate()
            spoofer.wait(10)
    # The processes carried on; the verdict fails the run for its intrusion alarms alone.
    assert attacked.exit_codes == {"plant_sim": 0, "autopilot": 0}
    assert not attacked.ok
    assert [r.split(" = ")[0] for r in attacked.summary["verdict"]] == ["critical_texts"]
    out = tmp_path / "attacked"
    # Nothing the spoofer sent reached the control: lockstep gives the clean run's truth.
    assert (out / TRUTH_TLOG).read_bytes() == (tmp_path / "clean" / TRUTH_TLOG).read_bytes()
    assert _max_plane_deg(out) < 5.0  # calm hold: nowhere near the forged 18.5 / -19.3 deg
    plant = attacked.summary["plant_status"]
    for node in ("BOW_SERVO", "STERN_SERVO"):
        stats = plant["nodes"][node]
        assert stats["intrusions"] >= 900, node  # ~one per tick of 1000
        assert stats["rejected"]["mac"] == stats["intrusions"]
        assert stats["accepted"] == 1000 and stats["timeouts"] == 0
    assert plant["damaged_plane_cmds"] >= 900  # forged frames did not step the plant
    autopilot = attacked.summary["autopilot_status"]["can"]
    assert autopilot["authenticated"] is True
    assert autopilot["intrusions"] >= 900 and autopilot["rejected"]["mac"] >= 900
    texts = _statustexts(out)
    critical = [t for s, t in texts if s == mavlink.MAV_SEVERITY_CRITICAL]
    assert "CAN intrusion: 2 PLANE_CMD senders (BOW_SERVO)" in critical
    assert "CAN intrusion: 2 PLANE_CMD senders (STERN_SERVO)" in critical
    assert any(t.startswith("CAN intrusion (") and "BOW_STATUS" in t for t in critical)
    assert not any("jammed" in t for t in critical)  # the forged jam was not believed
    # cantools still decodes the bus log, forged frames included.
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "hil/vehicle.dbc"],
        stdin=(out / CAN_LOG).open("rb"),
        capture_output=True,
        check=True,
        cwd=REPO,
    ).stdout.decode()
    assert "BowAngleCmd: 18.5 deg" in decoded and "Mac:" in decoded


def test_a_real_time_run_raises_no_false_alarm_and_keeps_its_key_secret(
    short_hold: Scenario, tmp_path: Path
) -> None:
    brief = dataclasses.replace(
        short_hold, run=dataclasses.replace(short_hold.run, duration_s=8.0, settle_s=0.0)
    )
    outcome = run_scenario(brief, tmp_path, realtime=True)
    assert outcome.ok, outcome.exit_codes
    texts = _statustexts(tmp_path)
    assert any("Armed (auto-arm)" in t for _, t in texts), texts
    # The start (servos awaiting their first command) and the planned stop (the plant's
    # STOPPED heartbeats) are not faults; nothing else happened in this run.
    critical = [t for s, t in texts if s <= mavlink.MAV_SEVERITY_CRITICAL]
    assert critical == [], critical
    assert not any("not reporting" in t or "fault" in t.lower() for _, t in texts), texts
    can_stats = outcome.summary["autopilot_status"]["can"]
    assert can_stats["authenticated"] is True and can_stats["intrusions"] == 0
    assert sorted(can_stats["nodes_stopped"]) == ["BOW_SERVO", "STERN_SERVO", "TRIM_PUMP"]
    # The key: mode 0600, named by the configurations, in no log, status or summary.
    key_file = tmp_path / CAN_KEY
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    key = key_file.read_text().strip()
    for name in ("autopilot.toml", "plant.toml"):
        assert str(key_file) in (tmp_path / name).read_text()
    for path in tmp_path.iterdir():
        if path != key_file:
            blob = path.read_bytes()
            assert key.encode() not in blob and bytes.fromhex(key) not in blob, path.name
    assert key not in json.dumps(outcome.summary)
