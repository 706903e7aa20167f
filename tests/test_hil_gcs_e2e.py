"""A scripted pymavlink ground station against the real processes (hub, autopilot, plant)
in lockstep: heartbeat, parameters, arming, depth hold and a depth target it sees reached."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from hil.mavlink import MavEndpoint, mavlink
from hil.runner import hil_session
from hil.scenario import load_scenario
from hil.units import M_PER_FT

SCENARIO = """
name = "e2e_gcs"
[run]
duration_s = 400.0
rate_hz = 50.0
seed = 3
pretrim = true
[plant]
initial_depth_ft = 20.0
sensors = "realistic"
[plant.sea]
sea_state = 2
[autopilot]
auto_arm = false
initial_mode = 19
[autopilot.core.control]
kind = "approach2"
[autopilot.core.estimator]
kind = "kalman"
[autopilot.core.trim]
mode = "a_priori"
sea_state = 2
"""
WALL_TIMEOUT_S = 60.0


def _wait(gcs: MavEndpoint, kind: str, cond: Callable[[Any], bool] = lambda m: True) -> Any:
    deadline = time.monotonic() + WALL_TIMEOUT_S
    while time.monotonic() < deadline:
        msg = gcs.recv(0.2)
        if msg is not None and msg.get_type() == kind and cond(msg):
            return msg
    raise AssertionError(f"no {kind} within {WALL_TIMEOUT_S} s")


def _heartbeat(gcs: MavEndpoint) -> None:
    gcs.send(gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))


def _ack(gcs: MavEndpoint, command: int) -> int:
    return int(_wait(gcs, "COMMAND_ACK", lambda m: m.command == command).result)


def test_ground_station_session(tmp_path: Path) -> None:
    path = tmp_path / "gcs.toml"
    path.write_text(SCENARIO)
    scenario = load_scenario(path)
    # The test is the ground station, on wall time: no lockstep barrier to serve.
    with hil_session(scenario, tmp_path / "run", barrier=False) as session:
        gcs = session.gcs
        hb = _wait(gcs, "HEARTBEAT", lambda m: m.type == mavlink.MAV_TYPE_SUBMARINE)
        vehicle = (hb.get_srcSystem(), hb.get_srcComponent())
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        _heartbeat(gcs)

        # The whole parameter list: count and indexes consistent, every index once.
        gcs.send(gcs.mav.param_request_list_encode(*vehicle))
        first = _wait(gcs, "PARAM_VALUE")
        count = first.param_count
        seen = {first.param_index: first.param_id}
        deadline = time.monotonic() + WALL_TIMEOUT_S
        while len(seen) < count and time.monotonic() < deadline:
            msg = gcs.recv(0.2)
            if msg is not None and msg.get_type() == "PARAM_VALUE":
                assert msg.param_count == count
                seen[msg.param_index] = msg.param_id
        assert sorted(seen) == list(range(count))
        assert count > 50 and "GUID_SPD_MAX" in seen.values()

        # Set one and see it echoed; an out-of-range set is refused with the old value.
        gcs.send(
            gcs.mav.param_set_encode(*vehicle, b"GUID_SPD_MAX", 0.3, mavlink.MAV_PARAM_TYPE_REAL32)
        )
        echo = _wait(gcs, "PARAM_VALUE", lambda m: m.param_id == "GUID_SPD_MAX")
        assert echo.param_value == pytest.approx(0.3, rel=1e-6)
        gcs.send(
            gcs.mav.param_set_encode(*vehicle, b"GUID_SPD_MAX", 99.0, mavlink.MAV_PARAM_TYPE_REAL32)
        )
        echo = _wait(gcs, "PARAM_VALUE", lambda m: m.param_id == "GUID_SPD_MAX")
        assert echo.param_value == pytest.approx(0.3, rel=1e-6)

        # Arm, depth hold, and a depth target 5 ft deeper.
        _heartbeat(gcs)
        gcs.send(
            gcs.mav.command_long_encode(
                *vehicle, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
            )
        )
        assert _ack(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED
        gcs.send(
            gcs.mav.command_long_encode(
                *vehicle,
                mavlink.MAV_CMD_DO_SET_MODE,
                0,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                mavlink.SUB_MODE_ALT_HOLD,
                0,
                0,
                0,
                0,
                0,
            )
        )
        assert _ack(gcs, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        _wait(
            gcs,
            "HEARTBEAT",
            lambda m: (
                m.custom_mode == mavlink.SUB_MODE_ALT_HOLD
                and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            ),
        )
        target_ft = 25.0
        gcs.send(
            gcs.mav.set_position_target_global_int_encode(
                0,
                *vehicle,
                mavlink.MAV_FRAME_GLOBAL_INT,
                0b0000_1101_1111_1011,
                0,
                0,
                -target_ft * M_PER_FT,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

        # Keep the link alive (GCS failsafe) and watch the depth reach the target.
        def reached(m: Any) -> bool:
            _heartbeat(gcs)
            return abs(-m.relative_alt / 1000.0 / M_PER_FT - target_ft) < 0.3

        pos = _wait(gcs, "GLOBAL_POSITION_INT", reached)
        assert pos.relative_alt < 0  # under water: negative, as ArduSub reports it
    assert session.exit_codes == {"plant_sim": 0, "autopilot": 0}
