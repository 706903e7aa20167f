"""The MAVLink mission flown in AUTO by the mode machine: items in order, holds, reached
items, resume after a mode change (MIS_RESTART), set current, and the configured timed
mission as the fallback source."""

from __future__ import annotations

import pytest

from autopilot.mission_store import MissionCommand, home_command
from autopilot.modes import (
    MISSION_STATE_ACTIVE,
    MISSION_STATE_COMPLETE,
    MISSION_STATE_NO_MISSION,
    MISSION_STATE_NOT_STARTED,
    MODE_ALT_HOLD,
    MODE_AUTO,
    Health,
    MissionItem,
    MissionRunner,
    ModeMachine,
    ServoReport,
    Snapshot,
)
from autopilot.params import ParameterRegistry
from hil.mavlink import mavlink
from hil.units import M_PER_FT

REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
OK = ServoReport(reporting=True, ever_reported=True)
HEALTHY = Health(depth_ok=True, attitude_ok=True, bow=OK, stern=OK)


def wp(depth_ft: float, hold_s: float = 0.0) -> MissionCommand:
    return MissionCommand(mavlink.MAV_CMD_NAV_WAYPOINT, REL, hold_s, z=-depth_ft * M_PER_FT)


def loiter(depth_ft: float, hold_s: float) -> MissionCommand:
    return MissionCommand(mavlink.MAV_CMD_NAV_LOITER_TIME, REL, hold_s, z=-depth_ft * M_PER_FT)


SURFACE = MissionCommand(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_FRAME_MISSION)
PLAN = (home_command(), wp(30.0), loiter(30.0, 10.0), wp(40.0, 2.0), SURFACE)


class Boat:
    """The machine, and a depth that the test moves."""

    def __init__(self, plan: tuple[MissionCommand, ...] = PLAN, **kw: object) -> None:
        self.m = ModeMachine(**kw)  # type: ignore[arg-type]
        self.m.plan.load(plan)
        self.now = 0.0
        self.depth = 20.0
        self.targets: list[float] = []

    def snap(self) -> Snapshot:
        return Snapshot(self.now, self.depth, HEALTHY)

    def tick(self, dt: float = 0.02, depth: float | None = None) -> None:
        self.now += dt
        if depth is not None:
            self.depth = depth
        self.m.tick(self.snap())
        target = self.m.take_target()
        if target is not None:
            self.targets.append(round(target, 6))

    def arm_auto(self) -> None:
        assert self.m.arm(True, False, self.snap()).accepted
        assert self.m.set_mode(MODE_AUTO, self.snap()).accepted
        target = self.m.take_target()
        if target is not None:
            self.targets.append(round(target, 6))

    def texts(self) -> list[str]:
        return [t for _, t in self.m.pop_events()]


def test_items_fly_in_order_with_their_holds() -> None:
    b = Boat()
    b.arm_auto()
    assert b.targets == [pytest.approx(30.0)]
    assert b.m.mission_current() == (1, MISSION_STATE_ACTIVE, 1)
    b.tick(depth=25.0)
    assert b.m.plan.current == 1  # not there yet
    b.tick(depth=29.5)  # within MIS_ACCEPT_FT (1 ft): WAYPOINT with no hold completes
    assert b.m.plan.pop_reached() == [1]
    assert b.m.plan.current == 2
    texts = b.texts()
    assert "Mission: 1 WAYPOINT" in texts and "Reached command #1" in texts
    assert "Mission: 2 LOITER_TIME" in texts
    b.tick(9.9)
    assert b.m.plan.current == 2  # loitering its 10 s
    b.tick(0.2)
    assert b.m.plan.pop_reached() == [2]
    assert b.targets[-1] == pytest.approx(40.0)
    b.tick(depth=39.2)
    b.tick(1.9)
    assert b.m.plan.current == 3  # holding 2 s at 40 ft
    b.tick(0.2)
    assert b.m.plan.pop_reached() == [3]
    assert b.targets[-1] == 0.0  # RETURN_TO_LAUNCH: the surface
    b.tick(depth=0.5)
    assert b.m.plan.pop_reached() == [4]
    assert b.m.mission_current() == (4, MISSION_STATE_COMPLETE, 1)
    assert "Mission complete" in b.texts()
    assert b.m.mode == MODE_AUTO  # still in AUTO, holding the last target
    b.tick(1.0, depth=3.0)
    assert b.targets[-1] == 0.0 and b.m.plan.pop_reached() == []


def test_a_mode_change_stops_and_auto_resumes_the_item_it_was_flying() -> None:
    b = Boat()
    b.arm_auto()
    b.tick(depth=30.0)  # item 1 done, loitering (item 2)
    b.tick(5.0)
    assert b.m.set_mode(MODE_ALT_HOLD, b.snap()).accepted
    assert b.m.mission_current() == (2, MISSION_STATE_NOT_STARTED, 0)
    b.tick(60.0)
    assert b.m.plan.current == 2
    b.texts()
    b.arm_auto()
    # MIS_RESTART 0 (its default, the runner's before any registry): item 2 again, not 1
    assert b.texts() == ["Mode AUTO", "Mission: 2 LOITER_TIME"]
    b.tick(9.0)
    assert b.m.plan.current == 2  # the loiter restarted from its beginning
    b.tick(1.1)
    assert b.m.plan.current == 3


def test_mis_restart_starts_over() -> None:
    b = Boat()
    params = ParameterRegistry()
    b.m.plan.register_params(params)
    assert params.set("MIS_RESTART", 1).accepted
    b.arm_auto()
    b.tick(depth=30.0)
    assert b.m.plan.current == 2
    b.m.set_mode(MODE_ALT_HOLD, b.snap())
    b.depth = 45.0
    b.m.set_mode(MODE_AUTO, b.snap())
    assert b.m.plan.current == 1


def test_mis_accept_ft_is_the_depth_acceptance() -> None:
    b = Boat()
    params = ParameterRegistry()
    b.m.plan.register_params(params)
    assert params.set("MIS_ACCEPT_FT", 0.2).accepted
    b.arm_auto()
    b.tick(depth=29.5)
    assert b.m.plan.current == 1
    b.tick(depth=29.9)
    assert b.m.plan.current == 2


def test_a_completed_mission_starts_again_at_the_next_auto() -> None:
    b = Boat((home_command(), wp(30.0)))
    b.arm_auto()
    b.tick(depth=30.0)
    assert b.m.plan.state == "complete"
    assert b.m.mission_current() == (1, MISSION_STATE_COMPLETE, 1)
    b.m.set_mode(MODE_ALT_HOLD, b.snap())
    b.depth = 45.0
    b.m.set_mode(MODE_AUTO, b.snap())
    assert b.m.mission_current() == (1, MISSION_STATE_ACTIVE, 1)


def test_set_current_jumps_while_running_and_sets_the_resume_point_otherwise() -> None:
    b = Boat()
    b.arm_auto()
    assert b.m.set_current_item(3)
    b.tick(depth=25.0)
    assert b.targets[-1] == pytest.approx(40.0)
    b.m.set_mode(MODE_ALT_HOLD, b.snap())
    assert b.m.set_current_item(2)
    assert not b.m.set_current_item(5)
    b.m.set_mode(MODE_AUTO, b.snap())
    assert b.m.plan.current == 2
    assert b.m.take_target() == pytest.approx(30.0)


def test_zero_altitude_holds_the_depth_at_the_item_start() -> None:
    b = Boat((home_command(), wp(0.0, 1.0)))
    b.depth = 17.25
    b.arm_auto()
    assert b.targets == [17.25]


def test_clear_is_refused_while_running() -> None:
    b = Boat()
    b.arm_auto()
    assert not b.m.plan.clear()
    b.m.set_mode(MODE_ALT_HOLD, b.snap())
    assert b.m.plan.clear()
    assert b.m.mission_current()[1] == MISSION_STATE_NO_MISSION


def test_upload_while_running_keeps_the_item_in_flight() -> None:
    b = Boat()
    b.arm_auto()
    b.m.plan.load((home_command(), wp(50.0), wp(60.0)))
    b.tick(depth=29.8)  # item 1 of the old mission (30 ft) is the one in flight
    assert b.m.plan.pop_reached() == [1]
    assert b.targets[-1] == pytest.approx(60.0)  # then item 2 of the new one


def test_the_uploaded_mission_replaces_the_configured_one_until_cleared() -> None:
    timed = (MissionItem(0.0, 12.0),)
    b = Boat(mission=timed)
    b.arm_auto()
    assert b.targets == [pytest.approx(30.0)]
    b.m.set_mode(MODE_ALT_HOLD, b.snap())
    assert b.m.plan.clear()
    b.targets.clear()
    b.m.set_mode(MODE_AUTO, b.snap())
    b.targets.append(b.m.take_target())
    assert b.targets == [12.0]
    assert b.m.mission_current()[1] == MISSION_STATE_NO_MISSION


def test_auto_needs_a_mission_of_one_source() -> None:
    b = Boat(plan=())
    result = b.m.set_mode(MODE_AUTO, b.snap())
    assert not result.accepted and "none uploaded or configured" in result.reason
    b.m.plan.load((home_command(),))  # home alone: nothing to fly
    assert not b.m.set_mode(MODE_AUTO, b.snap()).accepted


def test_no_mission_is_no_items_and_a_loaded_one_waits_at_item_0() -> None:
    runner = MissionRunner()
    assert runner.items == () and runner.mission_state == MISSION_STATE_NO_MISSION
    runner.load(PLAN)
    # current is 0 before the first item; MISSION_CURRENT says NOT_STARTED
    assert (runner.current, runner.mission_state) == (0, MISSION_STATE_NOT_STARTED)
    assert len(runner.items) == len(PLAN) and runner.items[0] == home_command()
    assert runner.clear()
    assert runner.items == ()  # MISSION_COUNT 0 (docs/missions.md), not home alone


def test_a_mission_loaded_after_completion_waits_to_start_again() -> None:
    b = Boat((home_command(), wp(30.0)))
    b.arm_auto()
    b.tick(depth=30.0)
    assert b.m.plan.state == "complete"
    b.m.set_mode(MODE_ALT_HOLD, b.snap())
    b.m.plan.load((home_command(), wp(40.0), wp(50.0)))
    assert b.m.mission_current() == (0, MISSION_STATE_NOT_STARTED, 0)


def test_the_default_acceptance_is_1_ft_inclusive() -> None:
    b = Boat((home_command(), wp(30.0), wp(40.0)))  # no registry: MIS_ACCEPT_FT's default
    assert b.m.arm(True, False, b.snap()).accepted
    assert b.m.set_mode(MODE_AUTO, b.snap()).accepted
    target = b.m.take_target()  # item 1's depth, as handed to the guidance
    assert target == pytest.approx(30.0)
    b.tick(depth=target - 1.5)
    assert b.m.plan.current == 1
    depth = target - 1.0
    assert target - depth == 1.0  # exactly MIS_ACCEPT_FT away
    b.tick(depth=depth)
    assert b.m.plan.pop_reached() == [1]


def test_a_hold_completes_at_its_time_up_to_the_clocks_rounding() -> None:
    b = Boat((home_command(), wp(30.0, 2.0), wp(40.0)))
    b.now = 10.0
    b.arm_auto()
    b.tick(0.0, depth=30.0)  # reached at 10 s: hold 2 s
    b.tick(2.0 - 2e-9)
    assert b.m.plan.current == 1
    b.now = 12.0 - 1e-9  # within the 1e-9 s slack of 12 s: (12 - 1e-9) - 10 + 1e-9 == 2
    b.tick(0.0)
    assert b.m.plan.pop_reached() == [1]


def test_a_completed_mission_restarts_at_item_1_not_at_its_last() -> None:
    b = Boat((home_command(), wp(30.0), wp(40.0)))
    b.arm_auto()
    b.tick(depth=30.0)
    b.tick(depth=40.0)
    assert b.m.mission_current() == (2, MISSION_STATE_COMPLETE, 1)
    b.m.set_mode(MODE_ALT_HOLD, b.snap())
    b.texts()
    b.depth = 10.0
    b.arm_auto()
    assert b.texts() == ["Mode AUTO", "Mission: 1 WAYPOINT"]


def test_set_current_0_or_1_is_item_1_and_marks_a_completed_mission_not_started() -> None:
    b = Boat((home_command(), wp(30.0), wp(40.0)))
    b.arm_auto()
    b.tick(depth=30.0)
    b.tick(depth=40.0)
    b.m.set_mode(MODE_ALT_HOLD, b.snap())
    assert b.m.set_current_item(1)
    assert b.m.mission_current() == (1, MISSION_STATE_NOT_STARTED, 0)
    assert b.m.set_current_item(0)
    assert b.m.plan.current == 1


def test_a_set_current_item_is_resumed_even_with_mis_restart() -> None:
    b = Boat()
    params = ParameterRegistry()
    b.m.plan.register_params(params)
    assert params.set("MIS_RESTART", 1).accepted
    assert b.m.set_current_item(3)
    b.arm_auto()
    assert b.m.plan.current == 3
    assert b.texts()[-1] == "Mission: 3 WAYPOINT"


def test_a_mission_shortened_in_flight_completes_at_its_new_last_item() -> None:
    b = Boat()
    b.arm_auto()
    assert b.m.set_current_item(3)
    b.tick()
    assert b.m.plan.current == 3
    b.m.plan.load((home_command(), wp(50.0), wp(60.0)))  # item 3 is gone
    b.texts()
    b.tick()
    assert b.m.mission_current() == (2, MISSION_STATE_COMPLETE, 1)
    assert b.texts() == ["Mission complete"]


def test_a_mission_emptied_in_flight_completes_at_item_0() -> None:
    b = Boat()
    b.arm_auto()
    b.m.plan.load(())  # an upload of no items while flying
    b.tick()
    assert (b.m.plan.current, b.m.plan.state) == (0, "complete")


def test_resuming_past_the_end_of_a_shortened_mission_holds_the_depth() -> None:
    b = Boat()
    b.arm_auto()
    assert b.m.set_current_item(3)
    b.tick()
    b.m.plan.load((home_command(), wp(50.0), wp(60.0)))
    b.m.set_mode(MODE_ALT_HOLD, b.snap())  # left before a tick saw the new mission
    b.m.take_target()
    b.texts()
    b.depth = 33.0
    assert b.m.set_mode(MODE_AUTO, b.snap()).accepted
    assert b.texts() == ["Mode AUTO", "Mission complete"]
    assert b.m.take_target() == 33.0  # the stopping point, as ArduSub loiters there
