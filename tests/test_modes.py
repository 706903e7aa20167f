"""The arming/mode/failsafe machine as pure unit tests: checks, reasons, failsafes, missions."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from autopilot.gcs_link import (
    FS_GCS_DEPTH_HOLD,
    FS_GCS_DISARM,
    FS_GCS_SURFACE,
    FS_GCS_WARN_ONLY,
    MODE_ALT_HOLD,
    MODE_MANUAL,
    MODE_STABILIZE,
    MODE_SURFACE,
)
from autopilot.modes import (
    CRITICAL,
    INFO,
    MODE_AUTO,
    WARNING,
    FailsafeConfig,
    Health,
    MissionItem,
    ModeMachine,
    ServoReport,
    Snapshot,
    arming_failures,
)
from hil.mavlink import mavlink

SERVO_OK = ServoReport(reporting=True, ever_reported=True)
HEALTHY = Health(depth_ok=True, attitude_ok=True, bow=SERVO_OK, stern=SERVO_OK)
NO_DEPTH = Health(depth_ok=False, attitude_ok=True, bow=SERVO_OK, stern=SERVO_OK)


def snap(now_s: float = 0.0, depth_ft: float = 30.0, health: Health = HEALTHY) -> Snapshot:
    return Snapshot(now_s, depth_ft, health)


def armed_in(
    mode: int, depth_ft: float = 30.0, mission: tuple[MissionItem, ...] = ()
) -> ModeMachine:
    m = ModeMachine(mission, initial_mode=mode)
    assert m.arm(True, False, snap(depth_ft=depth_ft)).accepted
    return m


def texts(m: ModeMachine) -> list[str]:
    return [text for _, text in m.pop_events()]


# -- arming ----------------------------------------------------------------------------------
def test_arming_refused_with_every_failing_check_named() -> None:
    m = ModeMachine()
    result = m.arm(True, False, snap(health=Health()))
    assert not result.accepted
    assert result.result == mavlink.MAV_RESULT_DENIED
    for reason in (
        "depth sensor unhealthy",
        "attitude unhealthy",
        "bow servo not reporting",
        "stern servo not reporting",
    ):
        assert reason in result.reason
    assert not m.armed
    assert m.system_state == mavlink.MAV_STATE_STANDBY
    assert m.pop_events() == []  # the link reports the refusal, not the machine


@pytest.mark.parametrize(
    ("health", "reason"),
    [
        (Health(False, True, SERVO_OK, SERVO_OK), "depth sensor unhealthy"),
        (Health(True, False, SERVO_OK, SERVO_OK), "attitude unhealthy"),
        (Health(True, True, ServoReport(), SERVO_OK), "bow servo not reporting"),
        (
            Health(True, True, SERVO_OK, ServoReport(True, jammed=True, ever_reported=True)),
            "stern plane jammed",
        ),
    ],
)
def test_each_check_alone_refuses_with_its_reason(health: Health, reason: str) -> None:
    assert arming_failures(health) == [reason]
    result = ModeMachine().arm(True, False, snap(health=health))
    assert not result.accepted
    assert result.reason == f"Arm: {reason}"


def test_healthy_vehicle_arms_and_reports_active() -> None:
    m = ModeMachine()
    assert m.arm(True, False, snap()).accepted
    assert m.armed
    assert m.system_state == mavlink.MAV_STATE_ACTIVE
    assert m.pop_events() == [(INFO, "Armed")]
    assert not m.controlling  # MANUAL: planes neutral, the core does not fly


def test_force_arm_bypasses_the_checks_and_says_which() -> None:
    m = ModeMachine()
    assert m.arm(True, True, snap(health=NO_DEPTH)).accepted
    assert m.armed
    [(severity, text)] = m.pop_events()
    assert severity == WARNING
    assert "forced" in text and "depth sensor unhealthy" in text


def test_disarm_is_always_accepted() -> None:
    m = armed_in(MODE_MANUAL)
    m.pop_events()
    assert m.arm(False, False, snap(health=Health())).accepted
    assert not m.armed
    assert texts(m) == ["Disarmed"]


# -- modes and depth targets -------------------------------------------------------------------
def test_alt_hold_targets_the_depth_at_engagement() -> None:
    m = ModeMachine(initial_mode=MODE_MANUAL)
    assert m.arm(True, False, snap(depth_ft=12.5)).accepted
    assert m.take_target() is None  # MANUAL: no target
    assert m.set_mode(MODE_ALT_HOLD, snap(depth_ft=17.25)).accepted
    assert m.controlling
    assert m.take_target() == 17.25
    assert m.take_target() is None  # taken once


def test_arming_in_alt_hold_holds_the_depth_at_arming() -> None:
    m = ModeMachine(initial_mode=MODE_ALT_HOLD)
    assert m.take_target() is None  # disarmed: not flying
    assert m.arm(True, False, snap(depth_ft=42.0)).accepted
    assert m.take_target() == 42.0


def test_surface_targets_zero() -> None:
    m = armed_in(MODE_ALT_HOLD, depth_ft=50.0)
    m.take_target()
    assert m.set_mode(MODE_SURFACE, snap(depth_ft=50.0)).accepted
    assert m.take_target() == 0.0


def test_depth_targets_only_armed_in_alt_hold() -> None:
    m = ModeMachine(initial_mode=MODE_ALT_HOLD)
    assert m.depth_target_check().reason == "disarmed"
    m.arm(True, False, snap())
    assert m.depth_target_check().accepted
    m.set_mode(MODE_SURFACE, snap())
    refused = m.depth_target_check()
    assert not refused.accepted and "ALT_HOLD" in refused.reason and "SURFACE" in refused.reason


def test_depth_modes_need_the_depth_sensor() -> None:
    m = ModeMachine()
    for mode in (MODE_ALT_HOLD, MODE_SURFACE):
        result = m.set_mode(mode, snap(health=NO_DEPTH))
        assert not result.accepted and "depth sensor" in result.reason
    assert m.mode == MODE_MANUAL


def test_unsupported_and_impossible_modes_are_refused_by_name() -> None:
    m = ModeMachine()
    acro = m.set_mode(mavlink.SUB_MODE_ACRO, snap())
    assert not acro.accepted and "ACRO not supported" in acro.reason
    auto = m.set_mode(MODE_AUTO, snap())
    assert not auto.accepted and "mission" in auto.reason
    assert m.mode == MODE_MANUAL


def test_mode_changes_are_events_and_allowed_disarmed() -> None:
    m = ModeMachine()
    assert m.set_mode(MODE_ALT_HOLD, snap()).accepted
    assert texts(m) == ["Mode ALT_HOLD"]
    assert not m.controlling and m.take_target() is None
    assert m.set_mode(MODE_ALT_HOLD, snap()).accepted  # already there: nothing happens
    assert m.pop_events() == []


def test_bad_initial_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="initial mode 1"):
        ModeMachine(initial_mode=mavlink.SUB_MODE_ACRO)


# -- failsafes -------------------------------------------------------------------------------
def test_depth_loss_in_a_depth_mode_falls_back_to_manual_and_is_critical() -> None:
    m = armed_in(MODE_ALT_HOLD)
    m.pop_events()
    m.tick(snap(1.0, health=NO_DEPTH))
    assert m.mode == MODE_MANUAL and m.armed and not m.controlling
    assert m.pop_events() == [(CRITICAL, "Depth sensor lost: mode MANUAL")]
    assert m.system_state == mavlink.MAV_STATE_CRITICAL
    m.tick(snap(1.02, health=NO_DEPTH))
    assert m.pop_events() == []  # reported once
    m.tick(snap(2.0))
    assert texts(m) == ["Depth sensor recovered"]
    assert m.system_state == mavlink.MAV_STATE_ACTIVE
    assert m.mode == MODE_MANUAL  # not re-entered by itself


def test_depth_loss_disarmed_is_no_failsafe() -> None:
    m = ModeMachine(initial_mode=MODE_ALT_HOLD)
    m.tick(snap(health=NO_DEPTH))
    assert m.mode == MODE_ALT_HOLD
    assert m.system_state == mavlink.MAV_STATE_STANDBY


@pytest.mark.parametrize(
    ("action", "start", "armed", "mode", "target", "text"),
    [
        (FS_GCS_WARN_ONLY, MODE_ALT_HOLD, True, MODE_ALT_HOLD, None, None),
        (FS_GCS_DISARM, MODE_ALT_HOLD, False, MODE_ALT_HOLD, None, "GCS failsafe: disarmed"),
        (FS_GCS_DEPTH_HOLD, MODE_MANUAL, True, MODE_ALT_HOLD, 30.0, "GCS failsafe: mode ALT_HOLD"),
        (FS_GCS_SURFACE, MODE_ALT_HOLD, True, MODE_SURFACE, 0.0, "GCS failsafe: mode SURFACE"),
    ],
)
def test_gcs_failsafe_actions(
    action: int, start: int, armed: bool, mode: int, target: float | None, text: str | None
) -> None:
    m = armed_in(start)
    m.take_target()
    m.pop_events()
    m.gcs_failsafe(True, action, snap(5.0))
    assert (m.armed, m.mode, m.take_target()) == (armed, mode, target)
    assert texts(m) == ([] if text is None else [text])
    assert m.system_state == mavlink.MAV_STATE_CRITICAL
    m.gcs_failsafe(False, action, snap(6.0))
    assert m.failsafes == frozenset()
    assert m.system_state == (mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY)


def test_gcs_failsafe_without_depth_sensor_disarms_instead_of_holding() -> None:
    m = armed_in(MODE_MANUAL)
    m.pop_events()
    m.gcs_failsafe(True, FS_GCS_DEPTH_HOLD, snap(health=NO_DEPTH))
    assert not m.armed and m.mode == MODE_MANUAL
    [(severity, text)] = m.pop_events()
    assert severity == CRITICAL and "no depth sensor" in text


def test_servo_faults_name_the_plane_and_clear() -> None:
    m = ModeMachine()
    jammed = ServoReport(reporting=True, jammed=True, ever_reported=True)
    m.tick(snap(health=Health(True, True, jammed, SERVO_OK)))
    assert m.pop_events() == [(CRITICAL, "Fault detected, isolated: bow plane jammed")]
    assert m.failsafes == {"bow_servo"}
    assert m.system_state == mavlink.MAV_STATE_CRITICAL
    timeout = ServoReport(reporting=True, timed_out=True, ever_reported=True)
    m.tick(snap(health=Health(True, True, SERVO_OK, timeout)))
    assert texts(m) == [
        "Bow plane fault cleared",
        "Fault detected, isolated: stern plane in command-timeout failsafe",
    ]
    silent = ServoReport(reporting=False, ever_reported=True)
    m.tick(snap(health=Health(True, True, SERVO_OK, silent)))
    assert texts(m) == ["Fault detected, isolated: stern plane not reporting"]


def test_a_servo_that_announced_its_stop_is_not_a_fault_when_silent() -> None:
    m = ModeMachine()
    m.tick(snap(health=Health(True, True, SERVO_OK, SERVO_OK)))
    stopped = ServoReport(reporting=False, ever_reported=True, stopped=True)
    m.tick(snap(health=Health(True, True, stopped, stopped)))
    assert m.pop_events() == [] and m.failsafes == frozenset()


def test_a_servo_that_never_reported_is_not_a_fault() -> None:
    m = ModeMachine()
    m.tick(snap(health=Health(True, True, ServoReport(), ServoReport())))
    assert m.pop_events() == []
    assert m.system_state == mavlink.MAV_STATE_STANDBY


# -- auto-arm and missions -------------------------------------------------------------------
def test_auto_arm_waits_for_the_checks_then_engages() -> None:
    m = ModeMachine(initial_mode=MODE_ALT_HOLD, auto_arm=True)
    m.tick(snap(0.0, health=NO_DEPTH))
    assert not m.armed
    m.tick(snap(0.02, depth_ft=8.0))
    assert m.armed and m.controlling
    assert m.take_target() == 8.0
    assert texts(m) == ["Armed (auto-arm)"]


def test_explicit_disarm_cancels_the_auto_arm() -> None:
    m = ModeMachine(auto_arm=True)
    m.arm(False, False, snap())
    m.tick(snap())
    assert not m.armed


MISSION = (MissionItem(10.0, 30.0), MissionItem(20.0, 50.0), MissionItem(30.0, 5.0))


def test_mission_targets_at_their_times() -> None:
    m = armed_in(MODE_MANUAL, mission=MISSION)
    assert m.set_mode(MODE_AUTO, snap(5.0, depth_ft=2.0)).accepted
    assert m.take_target() == 2.0  # before the first item: hold
    issued = {}
    for k in range(251, 1600):  # 5.02 s .. 31.98 s at 50 Hz
        t = k * 0.02
        m.tick(snap(t))
        target = m.take_target()
        if target is not None:
            issued[round(t, 6)] = target
    assert issued == {10.0: 30.0, 20.0: 50.0, 30.0: 5.0}
    assert "Mission item 3/3: 5 ft" in texts(m)


def test_entering_auto_late_takes_the_latest_due_item() -> None:
    m = armed_in(MODE_MANUAL, mission=MISSION)
    m.set_mode(MODE_AUTO, snap(25.0))
    assert m.take_target() == 50.0
    m.tick(snap(25.02))
    assert m.take_target() is None


def test_mission_is_not_flown_outside_auto() -> None:
    m = armed_in(MODE_ALT_HOLD, mission=MISSION)
    m.take_target()
    m.tick(snap(10.0))
    assert m.take_target() is None


@pytest.mark.parametrize(
    ("items", "match"),
    [
        ((MissionItem(5.0, 1.0), MissionItem(5.0, 2.0)), "strictly increasing"),
        ((MissionItem(5.0, 1.0), MissionItem(4.0, 2.0)), "strictly increasing"),
    ],
)
def test_bad_missions_are_refused(items: tuple[MissionItem, ...], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ModeMachine(items)


def test_bad_mission_items_are_refused() -> None:
    with pytest.raises(ValueError, match="depth_ft"):
        MissionItem(1.0, -3.0)
    with pytest.raises(ValueError, match="time_s"):
        MissionItem(float("nan"), 3.0)


@given(
    times=st.lists(st.integers(0, 500), min_size=1, max_size=8, unique=True),
    entry=st.integers(0, 500),
)
def test_auto_always_flies_the_latest_due_item(times: list[int], entry: int) -> None:
    """Whenever AUTO is entered, after each tick the last target handed out is the
    depth of the latest item due (or the depth at entry before the first)."""
    mission = tuple(MissionItem(t * 0.02, float(i + 1)) for i, t in enumerate(sorted(times)))
    m = armed_in(MODE_MANUAL, depth_ft=0.5, mission=mission)
    m.set_mode(MODE_AUTO, snap(entry * 0.02, depth_ft=0.5))
    current = m.take_target()
    for k in range(entry, 502):
        m.tick(snap(k * 0.02, depth_ft=0.5))
        target = m.take_target()
        current = current if target is None else target
        due = [item.depth_ft for item in mission if item.time_s <= k * 0.02 + 1e-9]
        assert current == (due[-1] if due else 0.5)


# -- STABILIZE, pilot input and max depth -----------------------------------------------------
def test_stabilize_needs_attitude_and_is_flown_by_the_pilot() -> None:
    m = ModeMachine()
    no_attitude = Health(depth_ok=True, attitude_ok=False, bow=SERVO_OK, stern=SERVO_OK)
    result = m.set_mode(MODE_STABILIZE, snap(health=no_attitude))
    assert not result.accepted and "attitude" in result.reason
    assert m.set_mode(MODE_STABILIZE, snap()).accepted
    assert not m.pilot_flies  # disarmed
    assert m.arm(True, False, snap()).accepted
    assert m.pilot_flies and not m.controlling and m.take_target() is None
    # No depth sensor needed: losing it in STABILIZE keeps the mode.
    m.tick(snap(health=NO_DEPTH))
    assert m.mode == MODE_STABILIZE


def _pilot(now_s: float, age_s: float | None, depth_ft: float = 30.0) -> Snapshot:
    return Snapshot(now_s, depth_ft, HEALTHY, age_s)


def test_pilot_input_failsafe_as_ardusub() -> None:
    m = armed_in(MODE_MANUAL)
    texts(m)
    m.tick(_pilot(100.0, None))  # never had pilot input: nothing
    assert not m.pilot_lost
    m.tick(_pilot(100.0, 2.9))
    assert not m.pilot_lost
    m.tick(_pilot(100.0, 3.1))
    assert m.pilot_lost and texts(m) == ["Lost manual control"]
    assert m.system_state == mavlink.MAV_STATE_CRITICAL and m.armed  # warn only
    m.tick(_pilot(100.0, 4.0))
    assert texts(m) == []  # once per loss
    m.tick(_pilot(100.0, 0.0))
    assert not m.pilot_lost
    m.failsafes_config = FailsafeConfig(pilot_input="disarm")
    m.tick(_pilot(100.0, 3.5))
    assert not m.armed and texts(m) == ["Lost manual control", "Pilot input failsafe: disarmed"]
    m.failsafes_config = FailsafeConfig(pilot_input="disabled")
    m.tick(_pilot(100.0, 60.0))
    assert not m.pilot_lost


def test_max_depth_failsafe_surfaces_warns_or_disarms() -> None:
    m = armed_in(MODE_ALT_HOLD)
    m.failsafes_config = FailsafeConfig(max_depth_ft=50.0)
    texts(m)
    m.tick(snap(depth_ft=49.0))
    assert "max_depth" not in m.failsafes
    m.tick(snap(depth_ft=51.0))
    assert m.mode == MODE_SURFACE and m.take_target() == 0.0
    assert texts(m) == ["Max depth failsafe: 51.0 ft > 50 ft", "Max depth failsafe: mode SURFACE"]
    m.tick(snap(depth_ft=49.5))  # within the 1 ft hysteresis: still active
    assert "max_depth" in m.failsafes
    m.tick(snap(depth_ft=48.9))
    assert "max_depth" not in m.failsafes and texts(m) == ["Max depth failsafe cleared"]
    warn = armed_in(MODE_ALT_HOLD)
    warn.failsafes_config = FailsafeConfig(max_depth="warn", max_depth_ft=10.0)
    warn.tick(snap())
    assert warn.mode == MODE_ALT_HOLD and warn.armed and "max_depth" in warn.failsafes
    disarm = armed_in(MODE_ALT_HOLD)
    disarm.failsafes_config = FailsafeConfig(max_depth="disarm", max_depth_ft=10.0)
    disarm.tick(snap())
    assert not disarm.armed
    with pytest.raises(ValueError):
        FailsafeConfig(max_depth="explode")  # type: ignore[arg-type]


# -- exact texts, severities and the edges of the comparisons ---------------------------------
# ArduSub's mode numbers (SUB_MODE), written out so that the messages are checked against them.
ARDUSUB_MODES = "19 MANUAL, 0 STABILIZE, 2 ALT_HOLD, 9 SURFACE, 3 AUTO"
SUPPORTED = "MANUAL, STABILIZE, ALT_HOLD, SURFACE, AUTO"


def test_mission_items_at_the_surface_and_at_time_zero_are_valid() -> None:
    assert MissionItem(0.0, 0.0) == MissionItem(0.0, 0.0)  # the surface, at the start
    assert MissionItem(0.0, 0.5).depth_ft == 0.5  # half a foot down
    for bad_time in (float("inf"), -0.01):
        with pytest.raises(ValueError, match=r"mission time_s must be finite and >= 0 s"):
            MissionItem(bad_time, 1.0)
    with pytest.raises(ValueError, match=r"mission depth_ft must be finite and >= 0 ft"):
        MissionItem(1.0, float("inf"))


def test_failsafe_config_names_the_allowed_values_and_the_bad_one() -> None:
    with pytest.raises(ValueError) as pilot:
        FailsafeConfig(pilot_input="surface")  # type: ignore[arg-type]
    assert str(pilot.value) == "pilot_input must be one of ('disabled', 'warn', 'disarm')"
    with pytest.raises(ValueError) as depth:
        FailsafeConfig(max_depth="explode")  # type: ignore[arg-type]
    assert str(depth.value) == "max_depth must be one of ('disabled', 'warn', 'disarm', 'surface')"
    for bad in (0.0, float("inf")):
        with pytest.raises(ValueError) as timeout:
            FailsafeConfig(pilot_timeout_s=bad)
        assert str(timeout.value) == f"pilot_timeout_s must be positive, got {bad!r}"
        with pytest.raises(ValueError) as max_depth:
            FailsafeConfig(max_depth_ft=bad)
        assert str(max_depth.value) == f"max_depth_ft must be positive, got {bad!r}"
    small = FailsafeConfig(pilot_timeout_s=0.5, max_depth_ft=0.5)  # positive, under 1
    assert (small.pilot_timeout_s, small.max_depth_ft) == (0.5, 0.5)


def test_a_bad_initial_mode_lists_the_modes_by_number() -> None:
    with pytest.raises(ValueError) as bad:
        ModeMachine(initial_mode=mavlink.SUB_MODE_ACRO)
    assert str(bad.value) == f"initial mode 1 is not one of {ARDUSUB_MODES}"


def test_a_new_machine_is_disarmed_and_flies_nothing() -> None:
    m = ModeMachine(initial_mode=MODE_ALT_HOLD)
    # booleans, not merely falsy: the runtime reports them (the status report's "armed")
    assert m.armed is False
    assert m.controlling is False and m.pilot_flies is False
    assert m.failsafes == frozenset() and m.pop_events() == []


def test_refusals_name_every_reason_in_full() -> None:
    m = ModeMachine()
    assert m.arm(True, False, snap(health=Health())).reason == (
        "Arm: depth sensor unhealthy, attitude unhealthy, "
        "bow servo not reporting, stern servo not reporting"
    )
    assert m.set_mode(mavlink.SUB_MODE_ACRO, snap()).reason == (
        f"ACRO not supported (modes: {SUPPORTED})"
    )
    assert m.set_mode(42, snap()).reason == f"mode 42 not supported (modes: {SUPPORTED})"
    no_attitude = Health(depth_ok=True, attitude_ok=False, bow=SERVO_OK, stern=SERVO_OK)
    assert m.set_mode(MODE_STABILIZE, snap(health=no_attitude)).reason == (
        "STABILIZE needs a healthy attitude sensor"
    )
    assert m.set_mode(MODE_ALT_HOLD, snap(health=NO_DEPTH)).reason == (
        "ALT_HOLD needs a healthy depth sensor"
    )
    assert m.set_mode(MODE_AUTO, snap()).reason == (
        "AUTO needs a mission (none uploaded or configured)"
    )
    assert m.mode == MODE_MANUAL and m.pop_events() == []


def test_a_forced_arm_lists_every_bypassed_check() -> None:
    m = ModeMachine()
    no_sensors = Health(depth_ok=False, attitude_ok=False, bow=SERVO_OK, stern=SERVO_OK)
    assert m.arm(True, True, snap(health=no_sensors)).accepted
    assert m.pop_events() == [
        (WARNING, "Armed (forced, checks bypassed: depth sensor unhealthy, attitude unhealthy)")
    ]


def test_requested_changes_are_info_and_failsafe_actions_critical() -> None:
    m = ModeMachine()
    m.arm(True, False, snap())
    m.set_mode(MODE_ALT_HOLD, snap())
    m.arm(False, False, snap())
    assert m.pop_events() == [(INFO, "Armed"), (INFO, "Mode ALT_HOLD"), (INFO, "Disarmed")]
    assert m.arm(False, False, snap()).accepted  # disarming disarmed: nothing to say
    assert m.pop_events() == []
    m.arm(True, False, snap())
    m.pop_events()
    m.gcs_failsafe(True, FS_GCS_SURFACE, snap())
    assert m.pop_events() == [(CRITICAL, "GCS failsafe: mode SURFACE")]
    m.gcs_failsafe(True, FS_GCS_SURFACE, snap())  # already surfacing: nothing more
    m.gcs_failsafe(True, FS_GCS_DISARM, snap())
    assert m.pop_events() == [(CRITICAL, "GCS failsafe: disarmed")]
    m.arm(True, False, snap())
    m.pop_events()
    m.gcs_failsafe(True, FS_GCS_DEPTH_HOLD, snap(health=NO_DEPTH))
    assert m.pop_events() == [(CRITICAL, "GCS failsafe: no depth sensor for ALT_HOLD, disarmed")]


def test_the_gcs_failsafe_disarmed_is_recorded_but_not_acted_on() -> None:
    m = ModeMachine(initial_mode=MODE_ALT_HOLD)
    m.gcs_failsafe(True, FS_GCS_SURFACE, snap())
    assert m.mode == MODE_ALT_HOLD and m.failsafes == {"gcs"} and m.pop_events() == []
    assert m.system_state == mavlink.MAV_STATE_CRITICAL


def test_auto_arm_arms_once() -> None:
    m = ModeMachine(initial_mode=MODE_ALT_HOLD, auto_arm=True)
    m.tick(snap(0.0))
    assert m.pop_events() == [(INFO, "Armed (auto-arm)")]
    m.tick(snap(0.02))
    assert m.pop_events() == []  # armed already: no second arming
    m.gcs_failsafe(True, FS_GCS_DISARM, snap(0.04))
    m.pop_events()
    m.tick(snap(0.06))
    assert not m.armed and m.pop_events() == []  # a failsafe's disarm is not undone


def test_depth_loss_outside_a_depth_mode_is_reported_once_and_keeps_the_mode() -> None:
    m = armed_in(MODE_MANUAL)
    m.pop_events()
    m.tick(snap(1.0, health=NO_DEPTH))
    assert m.pop_events() == [(CRITICAL, "Depth sensor lost")]
    assert m.mode == MODE_MANUAL and m.armed and m.failsafes == {"depth"}
    m.tick(snap(1.02, health=NO_DEPTH))
    assert m.pop_events() == []
    m.tick(snap(1.04))
    assert m.pop_events() == [(INFO, "Depth sensor recovered")]
    assert m.failsafes == frozenset()


def test_a_cleared_servo_fault_is_info() -> None:
    m = ModeMachine()
    jammed = ServoReport(reporting=True, jammed=True, ever_reported=True)
    m.tick(snap(health=Health(True, True, SERVO_OK, jammed)))
    m.pop_events()
    m.tick(snap())
    assert m.pop_events() == [(INFO, "Stern plane fault cleared")]


def test_pilot_input_is_lost_only_after_more_than_the_timeout() -> None:
    m = armed_in(MODE_MANUAL)
    m.failsafes_config = FailsafeConfig(pilot_input="disarm", pilot_timeout_s=1.5)
    m.pop_events()
    m.tick(_pilot(10.0, 1.5))  # FS_PILOT_TIMEOUT itself: not yet lost
    assert not m.pilot_lost and m.armed
    m.tick(_pilot(10.0, 1.52))
    assert m.pilot_lost
    assert m.pop_events() == [
        (CRITICAL, "Lost manual control"),
        (CRITICAL, "Pilot input failsafe: disarmed"),
    ]
    m.tick(_pilot(10.0, 0.0))
    m.tick(_pilot(10.0, 2.0))  # disarmed already: the loss is reported, nothing to disarm
    assert m.pop_events() == [(CRITICAL, "Lost manual control")]


def test_max_depth_trips_deeper_than_the_maximum_and_clears_shallower_than_1_ft_above() -> None:
    m = armed_in(MODE_ALT_HOLD)
    m.failsafes_config = FailsafeConfig(max_depth_ft=50.0)
    m.pop_events()
    m.tick(snap(depth_ft=50.0))  # at the maximum, not deeper
    assert m.failsafes == frozenset() and m.mode == MODE_ALT_HOLD
    m.tick(snap(depth_ft=50.3))
    assert m.pop_events() == [
        (CRITICAL, "Max depth failsafe: 50.3 ft > 50 ft"),
        (CRITICAL, "Max depth failsafe: mode SURFACE"),
    ]
    m.tick(snap(depth_ft=49.0))  # 1 ft above it: not yet shallower than that
    assert m.failsafes == {"max_depth"}
    m.tick(snap(depth_ft=48.96))
    assert m.pop_events() == [(INFO, "Max depth failsafe cleared")]
    m.tick(snap(depth_ft=55.0))  # in SURFACE already: the event, no mode change
    assert m.pop_events() == [(CRITICAL, "Max depth failsafe: 55.0 ft > 50 ft")]


def test_max_depth_disarm_is_critical_and_disarmed_it_is_only_reported() -> None:
    m = armed_in(MODE_ALT_HOLD)
    m.failsafes_config = FailsafeConfig(max_depth="disarm", max_depth_ft=20.0)
    m.pop_events()
    m.tick(snap(depth_ft=25.0))
    assert m.pop_events() == [
        (CRITICAL, "Max depth failsafe: 25.0 ft > 20 ft"),
        (CRITICAL, "Max depth failsafe: disarmed"),
    ]
    idle = ModeMachine(initial_mode=MODE_ALT_HOLD)
    idle.failsafes_config = FailsafeConfig(max_depth_ft=20.0)  # surface, but disarmed
    idle.tick(snap(depth_ft=25.0))
    assert idle.failsafes == {"max_depth"} and idle.mode == MODE_ALT_HOLD
    assert idle.pop_events() == [(CRITICAL, "Max depth failsafe: 25.0 ft > 20 ft")]


def test_max_depth_ignores_an_unhealthy_depth_sensor_and_clears_when_disabled() -> None:
    m = ModeMachine(initial_mode=MODE_ALT_HOLD)  # disarmed: no depth failsafe either
    m.failsafes_config = FailsafeConfig(max_depth_ft=20.0)
    m.tick(snap(depth_ft=400.0, health=NO_DEPTH))  # the estimate of a failed sensor
    assert m.failsafes == frozenset() and m.pop_events() == []
    m.tick(snap(depth_ft=400.0))
    assert m.failsafes == {"max_depth"}
    m.pop_events()
    m.failsafes_config = FailsafeConfig(max_depth="disabled", max_depth_ft=20.0)
    m.tick(snap(depth_ft=400.0))  # still deep, but FS_DEPTH_ENABLE 0 ends it
    assert m.failsafes == frozenset()
    assert m.pop_events() == [(INFO, "Max depth failsafe cleared")]
    m.tick(snap(depth_ft=400.0))  # and does not trip it again
    assert m.failsafes == frozenset() and m.pop_events() == []


def test_timed_mission_items_are_info_events() -> None:
    m = armed_in(MODE_MANUAL, mission=MISSION)
    m.pop_events()
    m.set_mode(MODE_AUTO, snap(25.0))  # late: only the latest item due is flown
    assert m.pop_events() == [(INFO, "Mode AUTO"), (INFO, "Mission item 2/3: 50 ft")]
    m.tick(snap(30.0))
    assert m.pop_events() == [(INFO, "Mission item 3/3: 5 ft")]


def test_mission_items_are_due_at_their_time_up_to_the_clocks_rounding() -> None:
    # Entering AUTO at an item's time takes that item, and only it.
    m = armed_in(MODE_MANUAL, mission=MISSION)
    m.pop_events()
    m.set_mode(MODE_AUTO, snap(20.0))
    assert m.take_target() == 50.0
    assert m.pop_events() == [(INFO, "Mode AUTO"), (INFO, "Mission item 2/3: 50 ft")]
    # A clock summed from 0.02 s ticks is 0.19999999999999998 at the 10th: the item of
    # 0.2 s is due then, entering AUTO there or ticking there.
    items = (MissionItem(0.1, 3.0), MissionItem(0.2, 7.0))
    now = 0.0
    for _ in range(10):
        now += 0.02
    assert now < 0.2
    entered = armed_in(MODE_MANUAL, mission=items)
    entered.pop_events()
    entered.set_mode(MODE_AUTO, snap(now))
    assert entered.take_target() == 7.0
    assert entered.pop_events() == [(INFO, "Mode AUTO"), (INFO, "Mission item 2/2: 7 ft")]
    ticked = armed_in(MODE_MANUAL, mission=items)
    ticked.set_mode(MODE_AUTO, snap(0.1))
    ticked.take_target()
    ticked.tick(snap(now))
    assert ticked.take_target() == 7.0
    # The slack is 1e-9 s: a clock 1e-9 s early still takes the item (1.0 - 1e-9 + 1e-9
    # is 1.0 in floating point), entering AUTO or ticking.
    edge_items = (MissionItem(0.5, 4.0), MissionItem(1.0, 9.0))
    edge = armed_in(MODE_MANUAL, mission=edge_items)
    edge.set_mode(MODE_AUTO, snap(0.5))
    edge.take_target()
    edge.tick(snap(1.0 - 1e-9))
    assert edge.take_target() == 9.0
    late = armed_in(MODE_MANUAL, mission=edge_items)
    late.pop_events()
    late.set_mode(MODE_AUTO, snap(1.0 - 1e-9))
    assert late.pop_events() == [(INFO, "Mode AUTO"), (INFO, "Mission item 2/2: 9 ft")]
