"""Fault events: validation, TOML parsing with unit conversion, start/end exactly once."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.config import ConfigError
from plant_sim.actuators import ActuatorSet
from plant_sim.events import EventError, EventSchedule, ScheduledEvent, faults_from_toml
from plant_sim.sensors import SensorSuite

X = np.array([0.0, 0.001, 0.02, 30.0])


def run_schedule(schedule: EventSchedule, t_end: float, dt: float) -> list:
    acts, sensors = ActuatorSet(), SensorSuite()
    log = []
    for k in range(round(t_end / dt) + 1):
        log += schedule.apply(k * dt, acts, sensors)
    return log


def test_each_event_starts_and_ends_exactly_once() -> None:
    events = [
        ScheduledEvent(1.0, 3.0, "bow", "jam", None),
        ScheduledEvent(2.0, None, "depth_sensor", "dropout"),
        ScheduledEvent(0.0, 0.05, "pump", "pump_stuck"),  # shorter than a tick
    ]
    log = run_schedule(EventSchedule(events), 5.0, 0.1)
    assert [(round(tr.time_s, 6), tr.action, tr.event.kind) for tr in log] == [
        (0.0, "start", "pump_stuck"),
        (0.1, "end", "pump_stuck"),
        (1.0, "start", "jam"),
        (2.0, "start", "dropout"),
        (3.0, "end", "jam"),
    ]


def test_start_and_end_in_one_coarse_tick_are_both_applied_in_order() -> None:
    acts, sensors = ActuatorSet(), SensorSuite()
    schedule = EventSchedule([ScheduledEvent(0.2, 0.4, "stern", "effectiveness", 0.3)])
    assert schedule.apply(0.0, acts, sensors) == []
    log = schedule.apply(1.0, acts, sensors)
    assert [tr.action for tr in log] == ["start", "end"]
    assert acts.stern.status.effectiveness == 1.0
    assert schedule.apply(2.0, acts, sensors) == []


def test_events_act_on_devices_and_clear() -> None:
    acts, sensors = ActuatorSet(), SensorSuite()
    schedule = EventSchedule(
        [
            ScheduledEvent(1.0, 2.0, "bow", "jam", math.radians(10.0)),
            ScheduledEvent(1.0, 2.0, "stern", "bias", math.radians(2.0)),
            ScheduledEvent(1.0, 2.0, "pitch_rate_sensor", "bias_step", 0.01),
            ScheduledEvent(1.0, 2.0, "pitch_sensor", "dropout"),
        ]
    )
    schedule.apply(1.0, acts, sensors)
    assert acts.bow.status.jammed
    assert acts.bow.position == pytest.approx(math.radians(10.0))
    assert acts.stern.position == pytest.approx(math.radians(2.0))
    r = sensors.sample(1.0, X)
    assert r.pitch_rad is None
    assert r.pitch_rate_rad_s == pytest.approx(X[1] + 0.01)
    assert len(schedule.active()) == 4
    schedule.apply(2.0, acts, sensors)
    assert schedule.active() == ()
    assert not acts.bow.status.jammed and not acts.stern.status.bias_active
    r = sensors.sample(2.0, X)
    assert r.pitch_rad == X[2] and r.pitch_rate_rad_s == X[1]


@pytest.mark.parametrize(("obeys", "expected"), [(None, True), (True, True), (False, False)])
def test_status_lost_reaches_the_servo_with_obeys(obeys: bool | None, expected: bool) -> None:
    acts, sensors = ActuatorSet(), SensorSuite()
    table = {"start_s": 1.0, "end_s": 2.0, "target": "stern", "kind": "status_lost"}
    (event,) = faults_from_toml([table if obeys is None else {**table, "obeys": obeys}])
    schedule = EventSchedule([event])
    schedule.apply(1.0, acts, sensors)
    assert (acts.stern.status.status_lost, acts.stern.status.obeys) == (True, expected)
    assert not acts.bow.status.status_lost
    schedule.apply(2.0, acts, sensors)
    assert (acts.stern.status.status_lost, acts.stern.status.obeys) == (False, True)


def test_back_to_back_events_on_same_channel() -> None:
    """The first one's end is applied before the second one's start at the same time."""
    acts, sensors = ActuatorSet(), SensorSuite()
    schedule = EventSchedule(
        [
            ScheduledEvent(2.0, None, "bow", "bias", 0.05),
            ScheduledEvent(1.0, 2.0, "bow", "bias", 0.02),
        ]
    )
    schedule.apply(1.0, acts, sensors)
    assert acts.bow.position == pytest.approx(0.02)
    log = schedule.apply(2.0, acts, sensors)
    assert [(tr.action, tr.event.value) for tr in log] == [("end", 0.02), ("start", 0.05)]
    assert acts.bow.status.bias_active
    assert acts.bow.position == pytest.approx(0.05)


def test_reset_replays() -> None:
    schedule = EventSchedule([ScheduledEvent(0.5, 1.0, "pump", "pump_stuck")])
    first = run_schedule(schedule, 2.0, 0.1)
    schedule.reset()
    assert run_schedule(schedule, 2.0, 0.1) == first
    assert len(first) == 2


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((0.0, None, "rudder", "jam"), "unknown fault target"),
        ((0.0, None, "pump", "jam"), "does not apply"),
        ((0.0, None, "depth_sensor", "jam"), "does not apply"),
        ((-1.0, None, "bow", "jam"), "start_s"),
        ((math.nan, None, "bow", "jam"), "start_s"),
        ((2.0, 2.0, "bow", "jam"), "after start_s"),
        ((2.0, 1.0, "bow", "jam"), "after start_s"),
        ((0.0, None, "bow", "bias"), "needs a value"),
        ((0.0, None, "pitch_sensor", "bias_step"), "needs a value"),
        ((0.0, None, "pitch_sensor", "dropout", 1.0), "takes no value"),
        ((0.0, None, "bow", "effectiveness", 1.2), r"\[0, 1\]"),
        ((0.0, None, "bow", "bias", math.inf), "finite"),
        ((0.0, None, "bow", "status_lost", 1.0), "takes no value"),
        ((0.0, None, "bow", "jam", None, False), "status_lost only"),
        ((0.0, None, "depth_sensor", "status_lost"), "does not apply"),
    ],
)
def test_invalid_events_rejected(args: tuple, message: str) -> None:
    with pytest.raises(EventError, match=message):
        ScheduledEvent(*args)


def test_overlapping_events_rejected() -> None:
    with pytest.raises(EventError, match="overlap"):
        EventSchedule(
            [
                ScheduledEvent(1.0, 5.0, "stern", "jam"),
                ScheduledEvent(4.0, 6.0, "stern", "jam"),
            ]
        )
    with pytest.raises(EventError, match="overlap"):
        EventSchedule(
            [ScheduledEvent(1.0, None, "stern", "jam"), ScheduledEvent(9.0, 10.0, "stern", "jam")]
        )
    # different kinds on one device may overlap
    EventSchedule(
        [ScheduledEvent(1.0, 5.0, "stern", "jam"), ScheduledEvent(2.0, 6.0, "stern", "bias", 0.1)]
    )


def test_time_going_back_rejected() -> None:
    schedule = EventSchedule()
    acts, sensors = ActuatorSet(), SensorSuite()
    schedule.apply(1.0, acts, sensors)
    with pytest.raises(EventError, match="went back"):
        schedule.apply(0.9, acts, sensors)


TOML = """
[[faults]]
start_s = 10
end_s = 20.5
target = "bow"
kind = "jam"
value = 10.0

[[faults]]
start_s = 5
target = "stern"
kind = "effectiveness"
value = 0.5

[[faults]]
start_s = 30
target = "pitch_rate_sensor"
kind = "bias_step"
value = 0.5

[[faults]]
start_s = 30
target = "depth_sensor"
kind = "bias_step"
value = 200.0

[[faults]]
start_s = 40
end_s = 41
target = "pitch_sensor"
kind = "stuck"
"""


def test_toml_parsing_converts_angles_once() -> None:
    events = faults_from_toml(tomllib.loads(TOML)["faults"])
    jam, eff, rate_bias, depth_bias, stuck = events
    assert jam == ScheduledEvent(10.0, 20.5, "bow", "jam", math.radians(10.0))
    assert eff.value == 0.5 and eff.end_s is None
    assert rate_bias.value == pytest.approx(math.radians(0.5))
    assert depth_bias.value == 200.0
    assert stuck.value is None and stuck.end_s == 41.0
    EventSchedule(events)  # a valid schedule


@pytest.mark.parametrize(
    ("tables", "message"),
    [
        ({"start_s": 1.0}, "array of tables"),
        (["jam"], r"faults\[0\]: expected a table"),
        ([{"start_s": 1.0, "target": "bow"}], r"missing key\(s\) \['kind'\]"),
        ([{"start_s": 1, "target": "bow", "kind": "jam", "colour": 1}], "unknown key"),
        ([{"start_s": "soon", "target": "bow", "kind": "jam"}], "expected a number"),
        ([{"start_s": 1, "target": "bow", "kind": "bias"}], "needs a value"),
        ([{"start_s": 1, "target": "bow", "kind": "status_lost", "obeys": 0}], "true or false"),
    ],
)
def test_toml_errors_name_the_table(tables: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        faults_from_toml(tables)


@settings(max_examples=50, deadline=None)
@given(
    spans=st.lists(
        st.tuples(st.floats(0.0, 20.0), st.one_of(st.none(), st.floats(0.01, 10.0))),
        min_size=1,
        max_size=6,
    ),
    dt=st.sampled_from([0.01, 0.02, 0.1, 0.7]),
)
def test_each_transition_happens_at_the_first_tick_at_or_after_its_time(
    spans: list[tuple[float, float | None]], dt: float
) -> None:
    """Events on distinct channels, checked against a direct scan of the tick times."""
    channels = [(target, "stuck") for target in ("depth_sensor", "pitch_sensor")] + [
        (target, "bias") for target in ("bow", "stern")
    ]
    channels += [("pump", "pump_stuck"), ("pitch_rate_sensor", "dropout")]
    events = [
        ScheduledEvent(
            start,
            None if length is None else start + length,
            target,
            kind,
            0.01 if kind == "bias" else None,
        )
        for (start, length), (target, kind) in zip(spans, channels, strict=False)
    ]
    ticks = [k * dt for k in range(round(32.0 / dt))]
    log = run_schedule(EventSchedule(events), ticks[-1], dt)

    def first_tick(when: float) -> float:
        return next(t for t in ticks if when <= t + 1e-9)

    expected = sorted(
        [(first_tick(e.start_s), "start", e.target) for e in events]
        + [(first_tick(e.end_s), "end", e.target) for e in events if e.end_s is not None]
    )
    assert sorted((tr.time_s, tr.action, tr.event.target) for tr in log) == expected
