"""Actuators: hydroplane servo (2.20)-(2.21) with limits and faults, trim pump, the set."""

from __future__ import annotations

import math
from collections.abc import Callable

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
    PumpStatus,
    Servo,
    ServoConfig,
    ServoStatus,
)
from vehicles import load_vehicle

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


# -- status flags, fault set/clear, edges of the accepted ranges, error texts ----------
# (mutation testing, docs/testing.md: each pins a behaviour the tests above leave open)

CLEAN = ServoStatus(jammed=False, over_limit=False, bias_active=False, effectiveness=1.0)


def test_reset_clears_every_fault_and_flag() -> None:
    servo = Servo()
    servo.jam(0.1)
    servo.set_bias(0.05)
    servo.set_effectiveness(0.5)
    servo.set_status_lost(obeys=False)
    servo.step(1.0, 0.1)  # beyond the 30 deg limit: over-limit
    assert servo.status != CLEAN
    servo.reset(0.2)
    assert servo.status == CLEAN
    assert servo.position == 0.2


def test_clearing_each_fault_gives_the_clean_status() -> None:
    servo = Servo()
    servo.jam()
    servo.release_jam()
    servo.set_bias(0.05)
    servo.clear_bias()
    assert servo.status == CLEAN
    servo.set_status_lost(obeys=True)
    assert servo.status == ServoStatus(False, False, False, 1.0, status_lost=True, obeys=True)
    servo.clear_status_lost()
    servo.set_status_lost(obeys=False)
    assert servo.status == ServoStatus(False, False, False, 1.0, status_lost=True, obeys=False)
    servo.clear_status_lost()
    assert servo.status == CLEAN


def test_angles_at_the_limit_and_full_ranges_are_accepted() -> None:
    limit = math.radians(30.0)  # section 2.4
    servo = Servo()
    servo.reset(limit)
    assert servo.position == pytest.approx(limit)
    servo.jam(-limit)
    assert servo.position == pytest.approx(-limit)
    servo.set_effectiveness(0.0)
    assert servo.effective == 0.0
    servo.set_effectiveness(1.0)
    assert servo.effective == pytest.approx(-limit)
    assert ServoConfig(limit_deg=30.0, failsafe_deg=-30.0).failsafe_deg == -30.0


@pytest.mark.parametrize(
    ("call", "text"),
    [
        (lambda s: s.reset(math.nan), "initial angle must be finite"),
        (lambda s: s.reset(1.0), "initial angle 1.0 rad is outside"),
        (lambda s: s.jam(1.0), "jam angle 1.0 rad is outside"),
        (lambda s: s.set_bias(math.inf), "servo bias must be finite"),
        (lambda s: s.step(math.nan, 0.1), "servo command must be finite"),
    ],
)
def test_servo_errors_name_the_quantity(call: Callable[[Servo], object], text: str) -> None:
    with pytest.raises(ActuatorError, match="^" + text):
        call(Servo())


def test_pump_reset_clears_its_flags_and_accepts_the_limit() -> None:
    pump = Pump(PumpConfig(rate_slug_s=3.0, limit_slug=500.0))
    pump.set_stuck()
    pump.step(600.0, 0.1)  # over the 500 slug limit, and stuck: the content stays
    assert pump.status == PumpStatus(stuck=True, over_limit=True)
    pump.reset(500.0)
    assert pump.status == PumpStatus(stuck=False, over_limit=False)
    assert pump.content == 500.0
    pump.set_stuck()
    pump.clear_stuck()
    assert pump.status == PumpStatus(stuck=False, over_limit=False)
    assert pump.step(0.0, 1.0) == pytest.approx(497.0)  # 3 slug/s for 1 s, unstuck


@pytest.mark.parametrize(
    ("call", "text"),
    [
        (lambda p: p.reset(math.nan), "tank content must be finite"),
        (lambda p: p.reset(-501.0), "tank content -501.0 slug is outside"),
        (lambda p: p.step(math.inf, 0.1), "tank command must be finite"),
    ],
)
def test_pump_errors_name_the_quantity(call: Callable[[Pump], object], text: str) -> None:
    with pytest.raises(ActuatorError, match="^" + text):
        call(Pump(PumpConfig(limit_slug=500.0)))


def test_pump_config_takes_any_positive_rate_and_refuses_zero() -> None:
    assert PumpConfig(rate_slug_s=0.5, limit_slug=0.5).rate_slug_s == 0.5
    with pytest.raises(ValueError, match="rate_slug_s"):
        PumpConfig(rate_slug_s=0.0)


def test_set_uses_its_configured_devices() -> None:
    bow = ServoConfig(limit_deg=10.0)
    pump = PumpConfig(rate_slug_s=1.0, limit_slug=5.0)
    acts = ActuatorSet(ActuatorConfig(bow=bow, pump=pump))
    assert acts.bow.config is bow and acts.pump.config is pump
    # 1 rad commanded everywhere: the bow clips at 10 deg, the stern (default) at 30 deg
    acts.bow.reset(math.radians(10.0))
    out = acts.step([1.0, 0.0, 100.0], 1.0)
    assert out[0] == pytest.approx(math.radians(10.0))
    assert out[2] == pytest.approx(1.0)  # 1 slug/s for 1 s


def test_of_vehicle_takes_the_descriptions_planes_and_tank() -> None:
    # vehicles/nps_auv2.toml: pole 0.606531 per 0.1 s (T = -0.1 / ln(pole) = 0.2 s),
    # +-20 deg, 20 deg/s; tank 0.05 slug/s, +-2 slug.
    cfg = ActuatorConfig.of_vehicle(load_vehicle("nps_auv2"))
    for servo in (cfg.bow, cfg.stern):
        assert servo.time_constant_s == pytest.approx(-0.1 / math.log(0.606531))
        assert servo.limit_deg == 20.0
        assert servo.rate_limit_deg_s == 20.0
    assert cfg.pump == PumpConfig(rate_slug_s=0.05, limit_slug=2.0)
