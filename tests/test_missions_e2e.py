"""Missions against the live vehicle: a scripted pymavlink ground station and the real
processes (hub, autopilot, plant) in lockstep.

It loads a waypoint file with pymavlink's MAVWPLoader (as MAVProxy's ``wp load``),
uploads the 3-item depth mission item by item as the vehicle requests them, arms,
switches to AUTO and sees MISSION_CURRENT advance and MISSION_ITEM_REACHED for each
item while the boat dives, downloads the mission back equal, then restarts the
autopilot (a second session on the same mission file) and finds it kept, sets the
current item with MAV_CMD_DO_SET_MISSION_CURRENT (MAVProxy's ``wp set``), flies from
that item, leaves AUTO in the middle of it and comes back to see the mission resume
there, then clears it and finds it gone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pymavlink import mavwp

from hil.mavlink import mavlink
from hil.runner import hil_session
from hil.scenario import load_scenario
from hil.units import M_PER_FT
from tests.ground_station import Station

SCENARIO = """
name = "e2e_missions"
[run]
duration_s = 600.0
rate_hz = 50.0
seed = 5
pretrim = true
[plant]
initial_depth_ft = 20.0
sensors = "realistic"
[plant.sea]
sea_state = 1
[autopilot]
auto_arm = false
initial_mode = 19
mission_file = "{mission_file}"
[autopilot.core.guidance]
max_accel_ft_s2 = 0.02
[autopilot.core.control]
kind = "approach2"
[autopilot.core.estimator]
kind = "kalman"
[autopilot.core.trim]
mode = "a_priori"
sea_state = 1
"""
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
#: Home, then a waypoint at 22 ft, a 5 s loiter there, a waypoint at 24 ft (alt m, negative).
WAYPOINTS = f"""QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t0.000000\t0.000000\t0.000000\t1
1\t0\t{REL}\t16\t0\t0\t0\t0\t0.000000\t0.000000\t{-22 * M_PER_FT:.6f}\t1
2\t0\t{REL}\t19\t5\t0\t0\t0\t0.000000\t0.000000\t{-22 * M_PER_FT:.6f}\t1
3\t0\t{REL}\t16\t0\t0\t0\t0\t0.000000\t0.000000\t{-24 * M_PER_FT:.6f}\t1
"""


class MissionStation(Station):
    """The ground station with MAVProxy's ``wp`` transfers."""

    def upload(self, loader: mavwp.MAVWPLoader) -> int:
        self.send(self.mav.mission_count_encode(*self.vehicle, loader.count(), 0))
        while True:
            msg = self.wait(None, lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"))
            if msg.get_type() == "MISSION_ACK":
                return int(msg.type)
            w = loader.wp(msg.seq)
            self.send(
                self.mav.mission_item_int_encode(
                    *self.vehicle, w.seq, w.frame, w.command, w.current, w.autocontinue,
                    w.param1, w.param2, w.param3, w.param4,
                    round(w.x * 1e7), round(w.y * 1e7), w.z, 0,
                )
            )  # fmt: skip

    def download(self) -> list[Any]:
        self.send(self.mav.mission_request_list_encode(*self.vehicle, 0))
        count = self.wait("MISSION_COUNT").count
        items = []
        for seq in range(count):
            self.send(self.mav.mission_request_int_encode(*self.vehicle, seq, 0))
            items.append(self.wait("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s))
        self.send(self.mav.mission_ack_encode(*self.vehicle, 0, 0))
        return items


def fields(m: Any) -> tuple[Any, ...]:
    return (m.seq, m.frame, m.command, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)


def as_received(msg: Any) -> Any:
    """``msg`` as it arrives after a trip over the wire (floats become float32)."""
    mav = mavlink.MAVLink(None, 255, 190)
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(mav)))


def test_mission_upload_fly_download_restart_clear(tmp_path: Path) -> None:
    mission_file = tmp_path / "vehicle.waypoints"
    scenario_path = tmp_path / "missions.toml"
    scenario_path.write_text(SCENARIO.format(mission_file=mission_file))
    scenario = load_scenario(scenario_path)
    wp_file = tmp_path / "dive.waypoints"
    wp_file.write_text(WAYPOINTS)
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(wp_file)) == 4

    # The test is the ground station, on wall time: no lockstep barrier to serve.
    with hil_session(scenario, tmp_path / "run1", barrier=False) as session:
        gcs = MissionStation(session.gcs)
        assert gcs.download() == []  # no mission yet
        assert gcs.upload(loader) == mavlink.MAV_MISSION_ACCEPTED
        assert mission_file.read_text().startswith("QGC WPL 110")

        assert gcs.arm() == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.set_mode(mavlink.SUB_MODE_AUTO) == mavlink.MAV_RESULT_ACCEPTED
        flight_start = len(gcs.seen)
        for seq in (1, 2, 3):
            gcs.wait("MISSION_ITEM_REACHED", lambda m, s=seq: m.seq == s)
        done = gcs.wait("MISSION_CURRENT")
        assert (done.seq, done.mission_state) == (3, mavlink.MISSION_STATE_COMPLETE)
        pos = gcs.wait("GLOBAL_POSITION_INT")
        assert abs(-pos.relative_alt / 1000.0 / M_PER_FT - 24.0) < 1.5  # at the last depth

        flight = gcs.seen[flight_start:]
        reached = [m.seq for m in flight if m.get_type() == "MISSION_ITEM_REACHED"]
        assert reached == [1, 2, 3]
        currents = [m for m in flight if m.get_type() == "MISSION_CURRENT"]
        seqs = [m.seq for m in currents]
        assert [s for i, s in enumerate(seqs) if i == 0 or s != seqs[i - 1]] == [1, 2, 3]
        assert {(m.total, m.mission_mode) for m in currents} == {(3, 1)}
        texts = [m.text for m in gcs.seen if m.get_type() == "STATUSTEXT"]
        for text in ("Flight plan received", "Mission: 1 WAYPOINT", "Mission: 2 LOITER_TIME",
                     "Reached command #3", "Mission complete"):  # fmt: skip
            assert text in texts

        got = gcs.download()
        expected = [as_received(mavlink.MAVLink_mission_item_int_message(*w_int(loader, i)))
                    for i in (1, 2, 3)]  # fmt: skip
        assert [fields(m) for m in got[1:]] == [fields(m) for m in expected]
        assert (got[0].command, got[0].frame, got[0].z) == (16, mavlink.MAV_FRAME_GLOBAL, 0.0)
        assert [m.current for m in got] == [0, 0, 0, 1]  # the last item stays current
    assert session.exit_codes == {"plant_sim": 0, "autopilot": 0}

    # A restart of the autopilot: the mission was kept.
    with hil_session(scenario, tmp_path / "run2", barrier=False) as session:
        gcs = MissionStation(session.gcs)
        kept = gcs.download()
        assert [fields(m) for m in kept] == [fields(m) for m in got]
        # MAVProxy's "wp set": the command form of MISSION_SET_CURRENT.
        set_current = mavlink.MAV_CMD_DO_SET_MISSION_CURRENT
        assert gcs.command(set_current, 2) == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.wait("MISSION_CURRENT", lambda m: m.seq == 2).mission_state == (
            mavlink.MISSION_STATE_NOT_STARTED
        )
        assert gcs.command(set_current, 9) == mavlink.MAV_RESULT_FAILED

        # AUTO starts at the item set; leaving AUTO stops the mission where it is and
        # AUTO again resumes it, restarting the item in flight (AP_Mission's resume).
        assert gcs.arm() == mavlink.MAV_RESULT_ACCEPTED
        resume_start = len(gcs.seen)
        assert gcs.set_mode(mavlink.SUB_MODE_AUTO) == mavlink.MAV_RESULT_ACCEPTED
        active = mavlink.MISSION_STATE_ACTIVE
        gcs.wait("MISSION_CURRENT", lambda m: m.seq == 2 and m.mission_state == active)
        # The item needs a 2 ft dive and a 5 s hold: far more than the command's round trip.
        assert gcs.set_mode(mavlink.SUB_MODE_ALT_HOLD) == mavlink.MAV_RESULT_ACCEPTED
        stopped = gcs.wait("MISSION_CURRENT", lambda m: m.mission_mode == 0)
        assert (stopped.seq, stopped.mission_state) == (2, mavlink.MISSION_STATE_NOT_STARTED)
        assert gcs.set_mode(mavlink.SUB_MODE_AUTO) == mavlink.MAV_RESULT_ACCEPTED
        for seq in (2, 3):
            gcs.wait("MISSION_ITEM_REACHED", lambda m, s=seq: m.seq == s)
        resumed = gcs.seen[resume_start:]
        assert [m.seq for m in resumed if m.get_type() == "MISSION_ITEM_REACHED"] == [2, 3]
        starts = [m.text for m in resumed if m.get_type() == "STATUSTEXT" and "Mission:" in m.text]
        assert starts == ["Mission: 2 LOITER_TIME"] * 2 + ["Mission: 3 WAYPOINT"]
        assert gcs.set_mode(mavlink.SUB_MODE_ALT_HOLD) == mavlink.MAV_RESULT_ACCEPTED

        gcs.send(gcs.mav.mission_clear_all_encode(*gcs.vehicle, 0))
        assert gcs.wait("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
        assert gcs.download() == []
        result = gcs.set_mode(mavlink.SUB_MODE_AUTO)
        # No mission from either source: refused, FAILED as ArduPilot answers a mode change.
        assert result == mavlink.MAV_RESULT_FAILED
    assert session.exit_codes == {"plant_sim": 0, "autopilot": 0}
    assert mission_file.read_text() == "QGC WPL 110\n"  # the clear was kept too


def w_int(loader: mavwp.MAVWPLoader, seq: int) -> tuple[Any, ...]:
    """MISSION_ITEM_INT's fields of the loaded file's item ``seq``."""
    w = loader.wp(seq)
    return (
        1, 1, w.seq, w.frame, w.command, 0, w.autocontinue, w.param1, w.param2, w.param3,
        w.param4, round(w.x * 1e7), round(w.y * 1e7), w.z, 0,
    )  # fmt: skip
