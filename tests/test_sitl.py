"""``python -m hil sitl`` flown by three scripted pymavlink ground stations on real sockets:
one on a udpin endpoint arms, selects depth hold, tunes the guidance and sends a depth
target, and sees the dive begin; the others, on a udpout and a tcpin endpoint, see the
same vehicle at the same time. A second run into the same --out is refused while it flies,
and SIGTERM stops it in order (summary marked interrupted, no process left), long after
the scenario's duration."""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from hil.mavlink import DIALECT, MavEndpoint, mavlink, mavutil
from hil.net import free_port
from hil.units import M_PER_FT
from tests.processes import REPO, alive, kill_all, start_runner, wait_children, wait_for

WALL_TIMEOUT_S = 60.0
START_DEPTH_FT = 10.0
#: The scenario's duration: hil sitl runs past it, until stopped (the test flies for longer).
DURATION_S = 2.0
#: A 5 ft step, with the quicker guidance set below.
TARGET_FT = 15.0
#: This much deeper than the start, the commanded dive is under way: some 7 s after the
#: command for the slow hull (in process, scenario below; a 1 ft step took 24 s to half
#: its depth, a test of the controller, not of the links). Without a command the
#: vehicle holds its start depth exactly (calm water, trimmed, ideal sensors).
DIVING_FT = 0.25
#: Calm water and ideal sensors: the quickest settling; no mode or arming keys, so the
#: vehicle starts as hil sitl starts it by default; a duration that does not end it.
SCENARIO = f"""
name = "sitl_test"
[run]
duration_s = {DURATION_S}
rate_hz = 50.0
pretrim = true
[plant]
initial_depth_ft = {START_DEPTH_FT}
sensors = "ideal"
[plant.sea]
sea_state = 0
[autopilot.core.control]
kind = "approach2"
[autopilot.core.estimator]
kind = "pass_through"
[autopilot.core.trim]
mode = "a_priori"
sea_state = 0
"""
#: Z only: every ignore bit of SET_POSITION_TARGET_GLOBAL_INT's type_mask but Z's.
Z_ONLY = 0b0000_1101_1111_1011


def _recv_until(
    gcs: MavEndpoint, kind: str, cond: Callable[[Any], bool], listen: Callable[[], None]
) -> Any:
    """The first ``kind`` message on ``gcs`` that satisfies ``cond``; the other stations
    are read meanwhile (``listen()``)."""
    deadline = time.monotonic() + WALL_TIMEOUT_S
    while time.monotonic() < deadline:
        listen()
        msg = gcs.recv(0.1)
        if msg is not None and msg.get_type() == kind and cond(msg):
            return msg
    raise AssertionError(f"no {kind} within {WALL_TIMEOUT_S} s")


def _heartbeat(gcs: MavEndpoint) -> None:
    gcs.send(gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))


def _command(gcs: MavEndpoint, vehicle: tuple[int, int], command: int, *params: float) -> None:
    padded = [*params, *[0.0] * (7 - len(params))]
    gcs.send(gcs.mav.command_long_encode(*vehicle, command, 0, *padded))


def _depth_ft(msg: Any) -> float:
    return -msg.relative_alt / 1000.0 / M_PER_FT


def _tcp_messages(conn: Any) -> list[Any]:
    """Every message a pymavlink TCP client has received so far."""
    got = []
    while (msg := conn.recv_match(blocking=False)) is not None:
        if msg.get_type() != "BAD_DATA":
            got.append(msg)
    return got


def test_sitl_three_ground_stations_fly_and_stop(tmp_path: Path) -> None:
    udpin_port, udpout_port = free_port(), free_port()
    tcp_port = free_port(socket.SOCK_STREAM)
    out = tmp_path / "run"
    # B listens before the vehicle starts sending to it.
    station_b = MavEndpoint("udpin", "127.0.0.1", udpout_port, 254, 190)
    station_a = MavEndpoint("udpout", "127.0.0.1", udpin_port, 255, 190)
    seen_b: list[Any] = []
    station_c: Any = None  # a TCP client, once the vehicle's server listens
    seen_c: list[Any] = []
    scenario = tmp_path / "sitl_test.toml"
    scenario.write_text(SCENARIO)
    runner = start_runner(
        [
            "sitl",
            str(scenario),
            "--gcs",
            f"udpin:127.0.0.1:{udpin_port}",
            "--gcs",
            f"udpout:127.0.0.1:{udpout_port}",
            "--gcs",
            f"tcpin:127.0.0.1:{tcp_port}",
            "--out",
            str(out),
        ],
        tmp_path,
    )
    pids: dict[str, int] = {}
    try:
        pids = wait_children(runner)
        # The plant starts once the autopilot is ready: its TCP server listens by now.
        station_c = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{tcp_port}", source_system=253, source_component=190, dialect=DIALECT
        )

        last_beat = -math.inf

        def others() -> None:
            """Reads B and C; A heartbeats once a second meanwhile, as a ground station does
            (FS_GCS_TIMEOUT, 5 s, of silence from A would disarm the vehicle)."""
            nonlocal last_beat
            if time.monotonic() - last_beat >= 1.0:
                _heartbeat(station_a)
                last_beat = time.monotonic()
            seen_b.extend(station_b.recv_all(0.0))
            seen_c.extend(_tcp_messages(station_c))

        # A udpin endpoint answers who spoke first: heartbeats until the vehicle answers.
        deadline = time.monotonic() + WALL_TIMEOUT_S
        hb = None
        while hb is None and time.monotonic() < deadline:
            _heartbeat(station_a)
            msg = station_a.recv(0.5)
            if msg is not None and msg.get_type() == "HEARTBEAT":
                hb = msg
        assert hb is not None, "no vehicle heartbeat on the udpin endpoint"
        assert hb.type == mavlink.MAV_TYPE_SUBMARINE
        # Disarmed in MANUAL, as ArduSub's SITL starts.
        assert hb.custom_mode == mavlink.SUB_MODE_MANUAL
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        vehicle = (hb.get_srcSystem(), hb.get_srcComponent())

        # Parameters: a quicker guidance, echoed.
        for name, value in ((b"GUID_ACC_MAX", 0.1), (b"GUID_SPD_MAX", 1.0)):
            station_a.send(
                station_a.mav.param_set_encode(*vehicle, name, value, mavlink.MAV_PARAM_TYPE_REAL32)
            )
            echo = _recv_until(
                station_a, "PARAM_VALUE", lambda m, n=name: m.param_id == n.decode(), others
            )
            assert echo.param_value == pytest.approx(value, rel=1e-6)

        # Arming is refused until the plant's sensors and servos report: retry, as a pilot does.
        deadline = time.monotonic() + WALL_TIMEOUT_S
        while True:
            _heartbeat(station_a)
            _command(station_a, vehicle, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            ack = _recv_until(
                station_a,
                "COMMAND_ACK",
                lambda m: m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                others,
            )
            if ack.result == mavlink.MAV_RESULT_ACCEPTED or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        _command(
            station_a,
            vehicle,
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            mavlink.SUB_MODE_ALT_HOLD,
        )
        ack = _recv_until(
            station_a, "COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE, others
        )
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        station_a.send(
            station_a.mav.set_position_target_global_int_encode(
                0, *vehicle, mavlink.MAV_FRAME_GLOBAL_INT, Z_ONLY,
                0, 0, -TARGET_FT * M_PER_FT, 0, 0, 0, 0, 0, 0, 0, 0,
            )
        )  # fmt: skip

        # The same --out while this run flies: refused in one line, nothing started. Its
        # start-up overlaps the dive; both stations keep reading (a full socket buffer
        # would drop the replies).
        second = subprocess.Popen(
            [sys.executable, "-m", "hil", "run", "scenarios/calm_hold.toml", "--out", str(out)],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )

        def diving(m: Any) -> bool:
            return _depth_ft(m) > START_DEPTH_FT + DIVING_FT

        reached = _recv_until(station_a, "GLOBAL_POSITION_INT", diving, others)

        def both_have_it() -> bool:
            others()
            return all(
                any(
                    m.get_type() == "GLOBAL_POSITION_INT" and m.time_boot_ms == reached.time_boot_ms
                    for m in seen
                )
                for seen in (seen_b, seen_c)
            )

        wait_for(both_have_it, 10.0, "the other stations to see the same sample")

        # B (udpout) and C (tcpin) saw the same vehicle: its heartbeats armed in ALT_HOLD,
        # and the dive itself.
        for seen in (seen_b, seen_c):
            beats = [m for m in seen if m.get_type() == "HEARTBEAT"]
            assert {(m.get_srcSystem(), m.get_srcComponent()) for m in beats} == {vehicle}
            assert any(
                m.custom_mode == mavlink.SUB_MODE_ALT_HOLD
                and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                for m in beats
            )
            depths = {
                m.time_boot_ms: _depth_ft(m) for m in seen if m.get_type() == "GLOBAL_POSITION_INT"
            }
            assert any(abs(d - START_DEPTH_FT) < 0.1 for d in depths.values())  # the start
            assert max(depths.values()) > START_DEPTH_FT + DIVING_FT
            # The vehicle's one telemetry: the sample A saw diving, the others have, the same.
            assert depths[reached.time_boot_ms] == _depth_ft(reached)
            # A's parameter changes reached every station, as ArduPilot sends them to all
            # links; the answers to A's commands went to A alone.
            values = {m.param_id: m.param_value for m in seen if m.get_type() == "PARAM_VALUE"}
            assert values["GUID_SPD_MAX"] == pytest.approx(1.0, rel=1e-6)
            assert values["GUID_ACC_MAX"] == pytest.approx(0.1, rel=1e-6)
            assert not [m for m in seen if m.get_type() == "COMMAND_ACK"]

        while second.poll() is None:
            others()
            time.sleep(0.05)
        assert second.stderr is not None
        refusal = second.stderr.read()
        assert second.returncode == 1
        assert refusal.strip().count("\n") == 0
        assert f"{out} is in use by a live run (pid {runner.pid})" in refusal

        # Not a terminal: a progress line every 10 s of wall time, the mode as it was flown.
        def armed_line() -> bool:
            others()
            lines = (tmp_path / "runner.stderr").read_text().splitlines()
            return any(ln.startswith("hil: t = ") and ln.endswith("ALT_HOLD armed") for ln in lines)

        wait_for(armed_line, WALL_TIMEOUT_S, "a progress line of the armed vehicle")
        runner.send_signal(signal.SIGTERM)
        assert runner.wait(60) == 128 + signal.SIGTERM
        for name, pid in pids.items():
            assert not alive(pid), f"{name} (pid {pid}) outlived the runner"
        summary = json.loads((out / "summary.json").read_text())
        assert summary["interrupted"]["signal"] == "SIGTERM"
        assert summary["exit_codes"] == {"plant_sim": 0, "autopilot": 0}
        assert summary["failsafes"] == 0  # A kept its heartbeat: armed to the end
        # The metrics so far (the plant stops first: the autopilot then reports its loss).
        assert summary["ticks"] > 0 and "rms_depth_error_ft" in summary
        assert summary["simulated_s"] > 2 * DURATION_S  # the scenario's duration did not end it
        assert summary["autopilot_status"]["ticks"] > 0
        assert (out / "gcs.tlog").stat().st_size > 0
        lines = (tmp_path / "runner.stderr").read_text().splitlines()
        progress = [line for line in lines if line.startswith("hil: t = ")]
        assert progress and all(" depth " in line and " err " in line for line in progress)
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
        kill_all(list(pids.values()))
        wait_for(lambda: not any(alive(p) for p in pids.values()), 5.0, "clean-up")
        station_a.close()
        station_b.close()
        if station_c is not None:
            station_c.close()
