"""autopilot.health: freshness at the timeouts' edges, the health and the plane reports.

The expectations come from the parameters' meaning (autopilot/tunables.py): FS_DEPTH_TMO,
FS_ATT_TMO, FS_SERVO_TMO and FS_PUMP_TMO are the silence, s, after which a part is
unhealthy, FS_PILOT_TIMEOUT the pilot input's; silent for exactly that long a part is
still healthy, a moment longer it is not. The times are chosen so that the differences
are exact in binary floating point (2.5 - 2.0 is 0.5 exactly), and "a moment longer" is
the next float after the edge.
"""

from __future__ import annotations

import dataclasses
import math
import re

import pytest

from autopilot.health import SensorTimeouts, age_s, fresh, plane_report, vehicle_health
from autopilot.modes import FailsafeConfig, Health, ServoReport
from autopilot.tunables import TUNABLES

#: The timeout parameters and the SensorTimeouts field each sets.
TIMEOUT_PARAMS = {
    "FS_DEPTH_TMO": "depth_s",
    "FS_ATT_TMO": "attitude_s",
    "FS_SERVO_TMO": "servo_s",
    "FS_PUMP_TMO": "pump_s",
}


def after(t: float) -> float:
    """The next float above ``t``."""
    return math.nextafter(t, math.inf)


def test_the_timeout_parameters_set_the_timeouts_fields() -> None:
    paths = {t.name: t.path for t in TUNABLES}
    for name, field_name in TIMEOUT_PARAMS.items():
        assert paths[name] == ("timeouts", field_name)
    assert {f.name for f in dataclasses.fields(SensorTimeouts)} == set(TIMEOUT_PARAMS.values())


def test_default_timeouts_are_the_documented_ones() -> None:
    # 25 ticks at 50 Hz for the sensors; 15 status cycles of 20 ms (servos), 100 ms (pump).
    assert SensorTimeouts() == SensorTimeouts(
        depth_s=25 / 50, attitude_s=25 / 50, servo_s=15 * 0.02, pump_s=15 * 0.1
    )
    t = SensorTimeouts()
    assert (t.depth_s, t.attitude_s, t.servo_s, t.pump_s) == (0.5, 0.5, 0.3, 1.5)


@pytest.mark.parametrize("field_name", list(TIMEOUT_PARAMS.values()))
@pytest.mark.parametrize("value", [0.0, -0.5, math.inf, -math.inf, math.nan])
def test_a_timeout_must_be_a_positive_finite_number(field_name: str, value: float) -> None:
    expected = f"timeouts.{field_name} must be a positive number of s, got {value!r}"
    with pytest.raises(ValueError, match=f"^{re.escape(expected)}$"):
        SensorTimeouts(**{field_name: value})


@pytest.mark.parametrize("field_name", list(TIMEOUT_PARAMS.values()))
def test_the_smallest_positive_timeout_is_accepted(field_name: str) -> None:
    tiny = math.ulp(0.0)
    assert getattr(SensorTimeouts(**{field_name: tiny}), field_name) == tiny


@pytest.mark.parametrize("timeout_s", [0.5, 0.3, 1.5, 3.0])
def test_fresh_up_to_the_timeout_exactly_and_not_a_moment_later(timeout_s: float) -> None:
    last = 2.0
    assert fresh(last, last, timeout_s)
    assert fresh(last, last + timeout_s / 2, timeout_s)
    assert fresh(last, last + timeout_s, timeout_s)
    assert not fresh(last, after(last + timeout_s), timeout_s)
    assert not fresh(last, last + 2 * timeout_s, timeout_s)


def test_never_heard_is_never_fresh() -> None:
    for now in (0.0, 0.25, 1e9):
        assert not fresh(None, now, 0.5)
    assert not fresh(None, 0.0, math.inf)


def test_heard_at_time_zero_is_heard() -> None:
    # 0.0 is a time, not "never": the clock starts at 0.
    assert fresh(0.0, 0.0, 0.5)
    assert fresh(0.0, 0.5, 0.5)
    assert not fresh(0.0, after(0.5), 0.5)


def test_a_reading_stamped_after_now_is_fresh() -> None:
    # The sample's time is the autopilot clock's; a negative age is no silence.
    assert fresh(3.0, 2.0, 0.5)


def test_age() -> None:
    assert age_s(None, 7.0) is None
    assert age_s(1.25, 4.0) == 2.75
    assert age_s(0.0, 4.0) == 4.0
    assert age_s(4.0, 4.0) == 0.0


def test_the_pilot_input_is_fresh_up_to_fs_pilot_timeout() -> None:
    timeout = FailsafeConfig().pilot_timeout_s
    assert timeout == 3.0
    last = 1.0
    assert age_s(last, last + 3.0) == timeout
    assert fresh(last, last + 3.0, timeout)
    assert not fresh(last, after(last + 3.0), timeout)


BOW = ServoReport(reporting=True, ever_reported=True)
STERN = ServoReport(reporting=True, jammed=True, ever_reported=True)


def test_health_with_every_part_heard_now() -> None:
    health = vehicle_health(10.0, 10.0, 10.0, BOW, STERN, SensorTimeouts())
    assert health == Health(depth_ok=True, attitude_ok=True, bow=BOW, stern=STERN)
    assert health.bow is BOW
    assert health.stern is STERN


def test_health_before_any_reading() -> None:
    empty = ServoReport()
    assert vehicle_health(0.0, None, None, empty, empty, SensorTimeouts()) == Health()


def test_depth_and_attitude_each_age_against_their_own_parameter() -> None:
    # FS_DEPTH_TMO 1.0 s and FS_ATT_TMO 0.25 s, both last heard at 4.0 s.
    tmo = SensorTimeouts(depth_s=1.0, attitude_s=0.25)
    cases = {
        4.0: (True, True),
        4.25: (True, True),
        after(4.25): (True, False),
        5.0: (True, False),
        after(5.0): (False, False),
    }
    for now, (depth_ok, attitude_ok) in cases.items():
        health = vehicle_health(now, 4.0, 4.0, BOW, STERN, tmo)
        assert (health.depth_ok, health.attitude_ok) == (depth_ok, attitude_ok), now
    # The other way round: FS_ATT_TMO the longer.
    tmo = SensorTimeouts(depth_s=0.25, attitude_s=1.0)
    health = vehicle_health(after(4.25), 4.0, 4.0, BOW, STERN, tmo)
    assert (health.depth_ok, health.attitude_ok) == (False, True)


def test_depth_and_attitude_each_age_from_their_own_reading() -> None:
    tmo = SensorTimeouts(depth_s=0.5, attitude_s=0.5)
    health = vehicle_health(2.5, 2.0, 1.5, BOW, STERN, tmo)
    assert (health.depth_ok, health.attitude_ok) == (True, False)
    health = vehicle_health(2.5, 1.5, 2.0, BOW, STERN, tmo)
    assert (health.depth_ok, health.attitude_ok) == (False, True)
    health = vehicle_health(2.5, None, 2.5, BOW, STERN, tmo)
    assert (health.depth_ok, health.attitude_ok) == (False, True)


def test_the_servo_timeouts_do_not_touch_the_sensors() -> None:
    # FS_SERVO_TMO and FS_PUMP_TMO act through the servo reports, not on depth or attitude.
    tmo = SensorTimeouts(depth_s=0.5, attitude_s=0.5, servo_s=4.0, pump_s=4.0)
    health = vehicle_health(after(2.5), 2.0, 2.0, BOW, STERN, tmo)
    assert (health.depth_ok, health.attitude_ok) == (False, False)


def _report(jammed: bool, reporting: bool, ever_reported: bool) -> ServoReport:
    return ServoReport(reporting=reporting, jammed=jammed, ever_reported=ever_reported)


@pytest.mark.parametrize("stopped", [False, True])
@pytest.mark.parametrize("ever_reported", [False, True])
@pytest.mark.parametrize("reporting", [False, True])
def test_a_jammed_plane_is_jammed_whatever_else(
    reporting: bool, ever_reported: bool, stopped: bool
) -> None:
    assert plane_report(_report(True, reporting, ever_reported), stopped) == "jammed"


def test_a_plane_that_reported_then_fell_silent_is_lost() -> None:
    assert plane_report(_report(False, False, True), False) == "lost"


def test_a_plane_silent_in_a_planned_shutdown_is_not_lost() -> None:
    assert plane_report(_report(False, False, True), True) == "ok"


@pytest.mark.parametrize("stopped", [False, True])
def test_a_reporting_plane_is_ok(stopped: bool) -> None:
    assert plane_report(_report(False, True, True), stopped) == "ok"


@pytest.mark.parametrize("stopped", [False, True])
def test_a_plane_never_heard_is_not_lost(stopped: bool) -> None:
    # Before its first status frame a servo is not yet lost (it may still be starting).
    assert plane_report(_report(False, False, False), stopped) == "ok"


def test_the_timed_out_and_stopped_flags_alone_do_not_change_the_report() -> None:
    # CmdTimeoutFailsafe and the node's own STOPPED are the failsafes' concern (modes).
    flagged = ServoReport(reporting=True, timed_out=True, ever_reported=True, stopped=True)
    assert plane_report(flagged, False) == "ok"
    silent = ServoReport(reporting=False, ever_reported=True, stopped=True)
    assert plane_report(silent, False) == "lost"
