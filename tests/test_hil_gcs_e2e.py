"""A scripted pymavlink ground station against the real processes (hub, autopilot, plant)
in lockstep: heartbeat, parameters, arming, depth hold and a depth target it sees reached."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from hil.mavlink import mavlink
from hil.runner import hil_session
from hil.scenario import load_scenario
from hil.units import M_PER_FT
from tests.ground_station import Station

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


@pytest.mark.untraced
def test_ground_station_session(tmp_path: Path) -> None:
    path = tmp_path / "gcs.toml"
    path.write_text(SCENARIO)
    scenario = load_scenario(path)
    # The test is the ground station, on wall time: no lockstep barrier to serve.
    with hil_session(scenario, tmp_path / "run", barrier=False) as session:
        gcs = Station(session.gcs, timeout_s=60.0)
        vehicle = gcs.vehicle
        assert gcs.heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

        # The whole parameter list: count and indexes consistent, every index once.
        gcs.send(gcs.mav.param_request_list_encode(*vehicle))
        first = gcs.wait("PARAM_VALUE")
        count = first.param_count
        seen = {first.param_index: first.param_id}
        deadline = time.monotonic() + gcs.timeout_s
        while len(seen) < count and time.monotonic() < deadline:
            msg = gcs.wait("PARAM_VALUE")
            assert msg.param_count == count
            seen[msg.param_index] = msg.param_id
        assert sorted(seen) == list(range(count))
        assert count > 50 and "GUID_SPD_MAX" in seen.values()

        # Set one and see it echoed; an out-of-range set is refused with the old value.
        for value in (0.3, 99.0):
            gcs.send(
                gcs.mav.param_set_encode(
                    *vehicle, b"GUID_SPD_MAX", value, mavlink.MAV_PARAM_TYPE_REAL32
                )
            )
            echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_SPD_MAX")
            assert echo.param_value == pytest.approx(0.3, rel=1e-6)

        # Arm, depth hold, and a depth target 5 ft deeper.
        assert gcs.arm() == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.set_mode(mavlink.SUB_MODE_ALT_HOLD) == mavlink.MAV_RESULT_ACCEPTED
        gcs.wait(
            "HEARTBEAT",
            lambda m: (
                m.custom_mode == mavlink.SUB_MODE_ALT_HOLD
                and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            ),
        )
        target_ft = 25.0
        gcs.send(
            gcs.mav.set_position_target_global_int_encode(
                0, *vehicle, mavlink.MAV_FRAME_GLOBAL_INT, 0b0000_1101_1111_1011,
                0, 0, -target_ft * M_PER_FT, 0, 0, 0, 0, 0, 0, 0, 0,
            )
        )  # fmt: skip

        # The station's waits keep the link alive (GCS failsafe); the depth reaches the target.
        pos = gcs.wait(
            "GLOBAL_POSITION_INT",
            lambda m: abs(-m.relative_alt / 1000.0 / M_PER_FT - target_ft) < 0.3,
        )
        assert pos.relative_alt < 0  # under water: negative, as ArduSub reports it
    assert session.exit_codes == {"plant_sim": 0, "autopilot": 0}
