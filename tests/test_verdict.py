"""The run's verdict (hil.verdict) and its events (tools.events): unit tests on made-up
summaries and ground-station logs, and one HIL run whose vehicle does something the
scenario did not script."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from hil.config import ConfigError
from hil.mavlink import mavlink
from hil.runner import GCS_TLOG, SUMMARY, event_counts, summarize
from hil.scenario import load_scenario
from hil.tlog import TlogWriter
from hil.verdict import UNSCRIPTED_COUNTS, Expectation, expectations_from_toml, judge
from tools.events import read_events

REPO = Path(__file__).resolve().parents[1]


# -- expectations ---------------------------------------------------------------------------
def test_expect_table_reads_bounds_and_exact_values() -> None:
    got = expectations_from_toml(
        {"max_depth_error_ft": {"max": 1.2}, "failsafes": 1, "ticks": {"min": 10, "max": 20}}
    )
    assert got == (
        Expectation("max_depth_error_ft", None, 1.2),
        Expectation("failsafes", 1.0, 1.0),
        Expectation("ticks", 10.0, 20.0),
    )


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"x": {"maximum": 1}}, "expect.x: unknown key(s) ['maximum']"),
        ({"x": {"min": 2, "max": 1}}, "min 2.0 > max 1.0"),
        ({"x": "big"}, "expect.x: expected a number"),
        ({"x": {}}, "needs min, max or a value"),
        ({"x": True}, "expected a number"),
        ({"x": float("nan")}, "must be finite"),
    ],
)
def test_bad_expect_tables_are_refused_naming_the_key(table: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        expectations_from_toml(table)


def test_a_scenario_file_carries_its_expectations(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('name = "s"\n[expect]\nmax_pitch_error_deg = { max = 0.5 }\n')
    assert load_scenario(path).expect == (Expectation("max_pitch_error_deg", None, 0.5),)
    path.write_text('name = "s"\n[expect]\nmax_pitch_error_deg = { top = 0.5 }\n')
    with pytest.raises(ConfigError, match=r"s.toml: expect.max_pitch_error_deg"):
        load_scenario(path)


CLEAN = {
    "exit_codes": {"plant_sim": 0, "autopilot": 0},
    "max_depth_error_ft": 0.9,
    **dict.fromkeys(UNSCRIPTED_COUNTS, 0),
}


def test_a_clean_run_within_its_bounds_is_ok() -> None:
    verdict = judge(CLEAN, [Expectation("max_depth_error_ft", None, 1.0)])
    assert verdict.ok and verdict.failures == ()
    assert [c["metric"] for c in verdict.checks] == ["max_depth_error_ft", *UNSCRIPTED_COUNTS]


@pytest.mark.parametrize(
    ("change", "expect", "reason"),
    [
        ({"max_depth_error_ft": 1.5}, [Expectation("max_depth_error_ft", None, 1.0)], "above"),
        ({}, [Expectation("max_depth_error_ft", 1.0, None)], "below its expected minimum 1"),
        ({"exit_codes": {"plant_sim": 2}}, [], "plant_sim exited with code 2"),
        ({"failsafes": 1}, [], "failsafes = 1 above its expected maximum 0"),
        ({"unscripted_disarms": 1}, [], "unscripted_disarms = 1"),
        ({}, [Expectation("no_such_metric", None, 1.0)], "no_such_metric: not a number"),
    ],
)
def test_what_makes_a_run_not_ok(change: dict, expect: list, reason: str) -> None:
    verdict = judge({**CLEAN, **change}, expect)
    assert not verdict.ok
    assert any(reason in f for f in verdict.failures), verdict.failures


def test_an_expected_failsafe_is_no_failure() -> None:
    summary = {**CLEAN, "failsafes": 1}
    assert judge(summary, [Expectation("failsafes", 1, 1)]).ok
    assert not judge({**CLEAN, "failsafes": 2}, [Expectation("failsafes", 1, 1)]).ok


# -- events from a ground-station log ---------------------------------------------------------
def _log(path: Path, records: list[tuple[float, str, Callable[[Any], Any]]]) -> None:
    """A .tlog of ``(stamp_s, sender, build)``: ``build(mav)`` makes a message that the
    vehicle (sender "v", system 1) or the ground station ("g", system 255) sent."""
    senders = {
        "v": mavlink.MAVLink(None, srcSystem=1, srcComponent=1),
        "g": mavlink.MAVLink(None, srcSystem=255, srcComponent=190),
    }
    with TlogWriter(path) as tlog:
        for stamp_s, sender, build in records:
            mav = senders[sender]
            msg = build(mav)
            msg.pack(mav)
            tlog.write(msg, time_usec=round(stamp_s * 1e6))


def _hb(mode: int, armed: bool, state: int = mavlink.MAV_STATE_STANDBY) -> Callable[[Any], Any]:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
        mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    )
    return lambda v: v.heartbeat_encode(
        mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, state
    )


MANUAL, ALT_HOLD, SURFACE = 19, 2, 9
#: Wall-clock stamps of a vehicle that booted at T0.
T0 = 1_700_000_000.0


def test_events_time_commanded_changes_and_failsafes(tmp_path: Path) -> None:
    path = tmp_path / "gcs.tlog"
    arm = lambda g: g.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # noqa: E731
    mode = lambda g: g.command_long_encode(1, 1, 176, 0, 1, ALT_HOLD, 0, 0, 0, 0, 0)  # noqa: E731
    long_text = "Fault detected, isolated: bow plane jammed at +10.0 deg (no trim left)"
    chunks = [long_text[:50].encode(), long_text[50:].encode()]
    _log(
        path,
        [
            (T0 + 0.5, "v", _hb(MANUAL, False)),  # before any clock: timed once it is known
            (T0 + 0.7, "v", lambda v: v.attitude_encode(700, 0, 0, 0, 0, 0, 0)),
            (T0 + 1.0, "g", arm),
            (T0 + 1.5, "v", _hb(MANUAL, True)),
            (T0 + 2.0, "g", mode),
            (T0 + 2.5, "v", _hb(ALT_HOLD, True)),
            (T0 + 3.0, "v", lambda v: v.statustext_encode(2, chunks[0], 7, 0)),
            (T0 + 3.0, "v", lambda v: v.statustext_encode(2, chunks[1], 7, 1)),
            (T0 + 3.5, "v", _hb(SURFACE, True, mavlink.MAV_STATE_CRITICAL)),
            (T0 + 4.5, "v", _hb(SURFACE, False, mavlink.MAV_STATE_STANDBY)),
        ],
    )  # fmt: skip
    events = [(e.time_s, e.kind, e.text, e.commanded) for e in read_events(path)]
    assert events == [
        (1.5, "arm", "arm", True),
        (2.5, "mode", "MANUAL -> ALT_HOLD", True),
        (3.0, "text", long_text, False),
        (3.5, "mode", "ALT_HOLD -> SURFACE", False),
        (3.5, "failsafe", "MAV_STATE_CRITICAL", False),
        (4.5, "disarm", "disarm", False),
        (4.5, "failsafe_cleared", "cleared", False),
    ]
    assert read_events(path)[2].severity == 2
    # What the vehicle did after the simulation's last sample is its shutdown's.
    late = [(e.kind, e.after_end) for e in read_events(path, end_stamp_s=T0 + 4.0)][-3:]
    assert late == [("failsafe", False), ("disarm", True), ("failsafe_cleared", True)]


def test_event_counts_take_a_configured_auto_arm_as_scripted(tmp_path: Path) -> None:
    path = tmp_path / "gcs.tlog"
    clock = lambda v: v.attitude_encode(0, 0, 0, 0, 0, 0, 0)  # noqa: E731
    _log(
        path,
        [(T0, "v", clock), (T0, "v", _hb(ALT_HOLD, False)), (T0 + 1, "v", _hb(ALT_HOLD, True))],
    )
    scenario_path = tmp_path / "s.toml"
    scenario_path.write_text('name = "s"\n[autopilot]\nauto_arm = true\n')
    scenario = load_scenario(scenario_path)
    assert event_counts(scenario, read_events(path))["unscripted_arms"] == 0
    plain = dataclasses.replace(scenario, autopilot={})
    assert event_counts(plain, read_events(path))["unscripted_arms"] == 1


# -- a real run ---------------------------------------------------------------------------------
#: Depth hold; the depth sensor drops out for 3 s: the vehicle leaves ALT_HOLD by itself.
DROPOUT = """
name = "depth_dropout"
description = "The depth sensor drops out in depth hold"
[run]
duration_s = 12.0
rate_hz = 50.0
pretrim = true
[plant]
initial_depth_ft = 30.0
[[plant.faults]]
start_s = 5.0
end_s = 8.0
target = "depth_sensor"
kind = "dropout"
[autopilot]
auto_arm = true
initial_mode = 2
[autopilot.core.trim]
mode = "a_priori"
sea_state = 0
"""


@pytest.mark.untraced
def test_an_unscripted_failsafe_fails_the_run_unless_expected(tmp_path: Path) -> None:
    path = tmp_path / "dropout.toml"
    path.write_text(DROPOUT)
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "hil", "run", str(path), "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 1, done.stderr
    assert "NOT OK: failsafes = 1 above its expected maximum 0" in done.stdout
    assert "NOT OK: unscripted_mode_changes = 1" in done.stdout
    summary = json.loads((out / SUMMARY).read_text())
    assert summary["ok"] is False and summary["exit_codes"] == {"plant_sim": 0, "autopilot": 0}
    texts = [e for e in summary["events"] if e["kind"] == "text"]
    lost = next(e for e in texts if e["text"].startswith("Depth sensor lost"))
    # FS_DEPTH: 0.5 s of silence (SensorTimeouts.depth_s) after the dropout at 5 s.
    assert 5.5 <= lost["time_s"] <= 5.6 and lost["severity"] == mavlink.MAV_SEVERITY_CRITICAL
    mode = next(e for e in summary["events"] if e["kind"] == "mode")
    assert mode["text"] == "ALT_HOLD -> MANUAL" and not mode["commanded"]

    # The same run judged by a scenario that expects what happened.
    expecting = dataclasses.replace(
        load_scenario(path),
        expect=expectations_from_toml({"failsafes": 1, "unscripted_mode_changes": 1}),
    )
    again = summarize(expecting, out, summary["exit_codes"])
    assert again["ok"] is True, again["verdict"]
    assert (out / GCS_TLOG).exists()
