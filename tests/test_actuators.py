"""Actuators: hydroplane servo (2.20)-(2.21) with limits and faults, trim pump, the set."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.config import ConfigError, from_mapping
from plant_sim.actuators import (
    THESIS_TIME_CONSTANT_S,
    ActuatorConfig,
    ActuatorError,
    ActuatorSet,
    Pump,
    PumpConfig,
    Servo,
    ServoConfig,
)

DEG = math.pi / 180.0
#: A servo whose rate limit never binds, to see the lag alone.
FAST = ServoConfig(rate_limit_deg_s=1e6)


def test_time_constant_reproduces_printed_pole() -> None:
    assert abs(THESIS_TIME_CONSTANT_S - 0.8186) < 1e-4
    assert math.exp(-0.1 / THESIS_TIME_CONSTANT_S) == pytest.approx(0.885, abs=1e-15)


def test_lag_at_0p1_s_is_the_printed_recursion() -> None:
    rng = np.random.default_rng(1)
    commands = rng.uniform(-0.5, 0.5, size=60)
    servo = Servo(FAST)
    printed = 0.0
    for c in commands:
        got = servo.step(c, 0.1)
        printed = 0.885 * printed + 0.115 * c  # (2.20)
        assert got == pytest.approx(printed, abs=1e-12)


def test_lag_does_not_depend_on_step_size() -> None:
    rng = np.random.default_rng(2)
    commands = rng.uniform(-0.5, 0.5, size=40)  # held for 0.1 s each
    coarse, fine = Servo(FAST), Servo(FAST)
    for c in commands:
        a = coarse.step(c, 0.1)
        for _ in range(10):
            b = fine.step(c, 0.01)
        assert a == pytest.approx(b, abs=1e-12)
    assert abs(coarse.position) > 1e-3  # the comparison was not between two zeros


def test_default_rate_limit_does_not_bind_for_small_steps() -> None:
    """A 4 deg step moves at most 0.115*4/0.1 = 4.6 deg/s < 10 deg/s: pure (2.20)."""
    servo = Servo()
    printed = 0.0
    for _ in range(30):
        printed = 0.885 * printed + 0.115 * 4 * DEG
        assert servo.step(4 * DEG, 0.1) == pytest.approx(printed, abs=1e-12)


def test_rate_limit_binds_for_large_step() -> None:
    servo = Servo()  # 10 deg/s
    for k in range(1, 11):
        servo.step(30 * DEG, 0.1)
        # 0.115 * remaining error exceeds 1 deg per step for the first steps
        assert servo.position == pytest.approx(k * 1.0 * DEG, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    steps=st.lists(
        st.tuples(
            st.floats(-3.0, 3.0, allow_nan=False),
            st.floats(1e-3, 0.5, allow_nan=False),
        ),
        min_size=1,
        max_size=80,
    ),
    rate=st.floats(0.5, 100.0),
    limit=st.floats(1.0, 45.0),
)
def test_servo_limits_never_exceeded(
    steps: list[tuple[float, float]], rate: float, limit: float
) -> None:
    servo = Servo(ServoConfig(limit_deg=limit, rate_limit_deg_s=rate))
    prev = servo.position
    for command, dt in steps:
        servo.step(command, dt)
        assert abs(servo.position) <= limit * DEG + 1e-12
        assert abs(servo.position - prev) <= rate * DEG * dt + 1e-12
        assert servo.status.over_limit == (abs(command) > limit * DEG)
        prev = servo.position


@settings(max_examples=60, deadline=None)
@given(
    steps=st.lists(
        st.tuples(st.floats(-2000.0, 2000.0), st.floats(1e-3, 2.0)), min_size=1, max_size=80
    )
)
def test_pump_limits_never_exceeded(steps: list[tuple[float, float]]) -> None:
    pump = Pump()
    prev = pump.content
    for command, dt in steps:
        pump.step(command, dt)
        assert abs(pump.content) <= 500.0
        assert abs(pump.content - prev) <= 3.0 * dt + 1e-9
        assert pump.status.over_limit == (abs(command) > 500.0)
        prev = pump.content


def test_over_limit_command_is_clipped_and_reported() -> None:
    servo = Servo(FAST)
    for _ in range(200):
        servo.step(1.0, 0.1)
    assert servo.status.over_limit
    assert servo.position == pytest.approx(30 * DEG, abs=1e-9)
    servo.step(0.2, 0.1)
    assert not servo.status.over_limit


def test_jam_where_it_is_then_release() -> None:
    servo = Servo()
    for _ in range(20):
        servo.step(5 * DEG, 0.1)
    stuck_at = servo.position
    servo.jam()
    assert servo.status.jammed
    for _ in range(20):
        servo.step(-20 * DEG, 0.1)
        assert servo.position == stuck_at
    servo.release_jam()
    assert not servo.status.jammed
    servo.step(-20 * DEG, 0.1)
    assert servo.position == pytest.approx(stuck_at - 1 * DEG, abs=1e-12)  # rate-limited


def test_jam_at_given_angle_and_reject_outside_limit() -> None:
    servo = Servo()
    servo.jam(12 * DEG)
    servo.step(0.0, 0.1)
    assert servo.position == pytest.approx(12 * DEG)
    with pytest.raises(ActuatorError, match="mechanical limit"):
        servo.jam(40 * DEG)


def test_bias_offsets_position_within_limit_and_clears() -> None:
    servo = Servo(FAST)
    for _ in range(300):
        servo.step(20 * DEG, 0.1)
    servo.set_bias(5 * DEG)
    assert servo.status.bias_active
    assert servo.position == pytest.approx(25 * DEG, abs=1e-9)
    assert servo.effective == pytest.approx(25 * DEG, abs=1e-9)
    servo.set_bias(15 * DEG)
    assert servo.position == pytest.approx(30 * DEG)  # mechanical stop
    servo.clear_bias()
    assert not servo.status.bias_active
    assert servo.position == pytest.approx(20 * DEG, abs=1e-9)


def test_loss_of_effectiveness_scales_only_the_hull_effect() -> None:
    servo = Servo(FAST)
    for _ in range(300):
        servo.step(10 * DEG, 0.1)
    servo.set_effectiveness(0.4)
    servo.step(10 * DEG, 0.1)
    assert servo.position == pytest.approx(10 * DEG, abs=1e-9)
    assert servo.effective == pytest.approx(4 * DEG, abs=1e-9)
    assert servo.status.effectiveness == 0.4
    servo.clear_effectiveness()
    assert servo.effective == pytest.approx(10 * DEG, abs=1e-9)
    with pytest.raises(ActuatorError, match=r"\[0, 1\]"):
        servo.set_effectiveness(1.5)


def test_pump_rate_limit_and_stuck() -> None:
    pump = Pump(PumpConfig(rate_slug_s=3.0, limit_slug=500.0))
    for _ in range(10):
        pump.step(100.0, 1.0)
    assert pump.content == pytest.approx(30.0)
    pump.set_stuck()
    for _ in range(10):
        pump.step(-100.0, 1.0)
    assert pump.content == pytest.approx(30.0)
    assert pump.status.stuck
    pump.clear_stuck()
    pump.step(-100.0, 1.0)
    assert pump.content == pytest.approx(27.0)
    for _ in range(400):
        pump.step(1e4, 1.0)
    assert pump.content == 500.0


def test_actuator_set_returns_effective_and_measured() -> None:
    acts = ActuatorSet(ActuatorConfig(bow=FAST, stern=FAST))
    acts.stern.set_effectiveness(0.5)
    u = acts.step([0.1, 0.2, 50.0], 0.1)
    assert u.shape == (3,)
    assert u[0] == pytest.approx(0.0115)
    assert u[1] == pytest.approx(0.5 * 0.023)
    assert u[2] == pytest.approx(0.3)
    np.testing.assert_allclose(acts.measured(), [0.0115, 0.023, 0.3])


def test_bad_inputs_are_rejected() -> None:
    acts = ActuatorSet()
    with pytest.raises(ActuatorError, match="shape"):
        acts.step([0.1, 0.2], 0.1)
    with pytest.raises(ActuatorError, match="step size"):
        acts.step([0.1, 0.2, 0.0], 0.0)
    with pytest.raises(ActuatorError, match="finite"):
        acts.step([math.nan, 0.2, 0.0], 0.1)
    with pytest.raises(ValueError, match="time_constant_s"):
        ServoConfig(time_constant_s=0.0)
    with pytest.raises(ValueError, match="failsafe"):
        ServoConfig(failsafe_deg=31.0)
    with pytest.raises(ValueError, match="rate_slug_s"):
        PumpConfig(rate_slug_s=-1.0)


def test_config_loads_from_toml_table() -> None:
    cfg = from_mapping(
        ActuatorConfig, {"bow": {"rate_limit_deg_s": 5}, "pump": {"limit_slug": 300}}
    )
    assert cfg.bow.rate_limit_deg_s == 5.0
    assert cfg.stern == ServoConfig()
    assert cfg.pump.limit_slug == 300.0
    with pytest.raises(ConfigError, match="limit_deg"):
        from_mapping(ActuatorConfig, {"bow": {"limit_deg": -3.0}})
