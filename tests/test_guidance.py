"""Depth guidance: limits, continuity, arrival and envelope of both generators."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.guidance import (
    DepthEnvelopeError,
    DepthFilterConfig,
    DepthTargetFilter,
    braking_speed,
    depth_reference,
)
from hil.config import ConfigError, from_mapping

TOL = 1e-9


def test_reference_is_zero_pitch_heave_dive() -> None:
    ref = depth_reference(12.0, 0.2, 0.003)
    np.testing.assert_allclose(ref.x_d, [0.2, 0.0, 0.0, 12.0])
    np.testing.assert_allclose(ref.xdot_d, [0.003, 0.0, 0.0, 0.2])
    assert ref.x_d[0] > 0.0  # diving: w_d = h_d' > 0 (5.11)


def test_braking_speed_is_continuous_and_stops_within_distance() -> None:
    a, k = 0.004, 0.2
    d = np.linspace(0.0, 20.0, 200_001)
    v = np.array([braking_speed(x, a, k) for x in d])
    assert np.max(np.abs(np.diff(v))) < 1e-4  # continuous across the linear zone
    # Following v(d) needs v dv/dd <= a everywhere.
    need = v[1:] * np.diff(v) / np.diff(d)
    assert np.max(need) <= a * (1 + 1e-3)
    # Stopping from v(d) at the constant deceleration a takes no more than d.
    assert np.all(v**2 / (2 * a) <= d + 1e-12)


def run_filter(
    f: DepthTargetFilter, dt: float, seconds: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = [f.step(dt) for _ in range(round(seconds / dt))]
    h = np.array([r.x_d[3] for r in rows])
    v = np.array([r.x_d[0] for r in rows])
    a = np.array([r.xdot_d[0] for r in rows])
    return h, v, a


def test_filter_step_target_arrives_without_overshoot() -> None:
    f = DepthTargetFilter()
    f.set_target(30.0)
    h, v, a = run_filter(f, 0.1, 400.0)
    assert np.max(h) <= 30.0 + TOL
    assert np.all(np.diff(h) >= -TOL)
    # Time-optimal trapezoid: 30 / 0.25 + 0.25 / 0.005 = 170 s; the braking margin
    # and the exponential final approach may add a little.
    t_in = (np.argmax(np.abs(h - 30.0) < 0.01) + 1) * 0.1
    assert 170.0 <= t_in <= 200.0
    assert abs(v[-1]) < 1e-6
    assert np.max(v) == pytest.approx(0.25)
    assert np.max(np.abs(a)) == pytest.approx(0.005)


@settings(max_examples=25, deadline=None)
@given(
    v_max=st.floats(0.1, 1.0),
    a_max=st.floats(2e-3, 0.05),
    dt=st.floats(0.05, 0.5),
    start=st.floats(0.0, 300.0),
    distance=st.floats(-100.0, 100.0),
)
def test_filter_from_rest_never_overshoots_and_settles(
    v_max: float, a_max: float, dt: float, start: float, distance: float
) -> None:
    target = min(max(start + distance, 0.0), 300.0)
    f = DepthTargetFilter(
        DepthFilterConfig(max_speed_ft_s=v_max, max_accel_ft_s2=a_max), initial_depth_ft=start
    )
    f.set_target(target)
    # Time-optimal transit plus 60 s for the exponential tail (gain 0.2/s).
    h, v, _ = run_filter(f, dt, abs(target - start) / v_max + 2 * v_max / a_max + 60.0)
    direction = math.copysign(1.0, target - start)
    assert np.all(direction * np.diff(h) >= -TOL)
    assert np.all(direction * (target - h) >= -TOL)
    assert h[-1] == pytest.approx(target, abs=1e-3)
    assert abs(v[-1]) < 1e-3


def test_filter_acceleration_is_the_derivative_of_its_rate() -> None:
    f = DepthTargetFilter(DepthFilterConfig(max_substep_s=0.1))
    f.set_target(12.0)
    dt = 0.1
    h, v, a = run_filter(f, dt, 150.0)
    # One sub-step per tick: constant acceleration over each tick.
    np.testing.assert_allclose(np.diff(v), a[1:] * dt, atol=1e-12)
    np.testing.assert_allclose(np.diff(h), 0.5 * (v[1:] + v[:-1]) * dt, atol=1e-12)


def test_retarget_while_braking_never_leaves_the_envelope() -> None:
    f = DepthTargetFilter()
    h, v = [0.0], [0.0]

    def run_until(target: float, remaining_ft: float) -> None:
        f.set_target(target)
        while abs(target - h[-1]) > remaining_ft:
            ref = f.step(0.1)
            h.append(ref.x_d[3])
            v.append(ref.x_d[0])

    # Braking from 0.25 ft/s at 0.8 * 0.005 ft/s^2 starts ~7.8 ft before the target:
    # turn back 5 ft short of the bottom, then 5 ft short of the surface.
    run_until(300.0, 5.0)
    assert abs(v[-1]) < 0.25 and abs(v[-1]) > 0.1  # really mid-braking
    run_until(0.0, 5.0)
    assert abs(v[-1]) < 0.25 and abs(v[-1]) > 0.1
    run_until(300.0, 250.0)
    ha, va = np.array(h), np.array(v)
    assert np.min(ha) >= -TOL and np.max(ha) <= 300.0 + TOL
    assert np.max(ha) > 298.0 and np.min(ha[np.argmax(ha) :]) < 2.0  # got close to both
    assert np.max(np.abs(np.diff(ha))) <= 0.25 * 0.1 + TOL
    assert np.max(np.abs(np.diff(va))) <= 0.005 * 0.1 + TOL


@settings(max_examples=40, deadline=None)
@given(
    v_max=st.floats(0.05, 1.0),
    a_max=st.floats(1e-3, 0.05),
    dt=st.floats(0.01, 0.5),
    start=st.floats(0.0, 300.0),
    plan=st.lists(
        st.tuples(st.floats(-50.0, 350.0), st.floats(0.5, 120.0)), min_size=1, max_size=5
    ),
)
def test_filter_limits_continuity_and_envelope_under_retargets(
    v_max: float,
    a_max: float,
    dt: float,
    start: float,
    plan: list[tuple[float, float]],
) -> None:
    cfg = DepthFilterConfig(max_speed_ft_s=v_max, max_accel_ft_s2=a_max)
    f = DepthTargetFilter(cfg, initial_depth_ft=start)
    h_prev, v_prev = start, 0.0
    for target, duration in plan:
        accepted = f.set_target(target)
        assert 0.0 <= accepted <= 300.0
        assert f.target_clipped == (accepted != target)
        for _ in range(max(1, round(duration / dt))):
            ref = f.step(dt)
            h, v, a = ref.x_d[3], ref.x_d[0], ref.xdot_d[0]
            assert abs(v) <= v_max * (1 + 1e-9)
            assert abs(a) <= a_max * (1 + 1e-9)
            assert abs(h - h_prev) <= v_max * dt * (1 + 1e-9)  # no step in h_d
            assert abs(v - v_prev) <= a_max * dt * (1 + 1e-9)  # no step in h_d'
            assert -1e-9 <= h <= 300.0 + 1e-9
            h_prev, v_prev = h, v


def test_target_envelope_clip_and_raise() -> None:
    f = DepthTargetFilter()
    assert f.set_target(500.0) == 300.0 and f.target_clipped
    assert f.set_target(-5.0) == 0.0 and f.target_clipped
    assert f.set_target(42.0) == 42.0 and not f.target_clipped
    assert f.target_ft == 42.0
    strict = DepthTargetFilter(DepthFilterConfig(max_depth_ft=100.0, out_of_envelope="raise"))
    with pytest.raises(DepthEnvelopeError, match="outside the envelope"):
        strict.set_target(120.0)
    assert strict.target_ft == 0.0  # a rejected target changes nothing
    with pytest.raises(ValueError, match="finite"):
        f.set_target(math.nan)


def test_filter_config_validation_and_toml() -> None:
    with pytest.raises(ValueError, match="empty depth envelope"):
        DepthFilterConfig(min_depth_ft=10.0, max_depth_ft=5.0)
    with pytest.raises(ValueError, match="braking_fraction"):
        DepthFilterConfig(braking_fraction=1.5)
    with pytest.raises(ValueError, match="out_of_envelope"):
        DepthFilterConfig(out_of_envelope="wrap")  # type: ignore[arg-type]
    cfg = from_mapping(DepthFilterConfig, {"max_depth_ft": 150, "out_of_envelope": "raise"})
    assert cfg.max_depth_ft == 150.0 and cfg.out_of_envelope == "raise"
    with pytest.raises(ConfigError, match="out_of_envelope"):
        from_mapping(DepthFilterConfig, {"out_of_envelope": "wrap"})


@pytest.mark.parametrize(
    "name", ["max_speed_ft_s", "max_accel_ft_s2", "approach_gain_per_s", "max_substep_s"]
)
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf])
def test_a_limit_that_is_not_positive_and_finite_is_refused_by_name(
    name: str, value: float
) -> None:
    with pytest.raises(ValueError, match=f"^{name} must be "):
        DepthFilterConfig(**{name: value})


def test_the_envelope_and_the_braking_fraction_are_checked_at_their_edges() -> None:
    for name in ("min_depth_ft", "max_depth_ft"):
        with pytest.raises(ValueError, match=f"^{name} must be finite"):
            DepthFilterConfig(**{name: math.nan})
    with pytest.raises(ValueError, match="braking_fraction"):
        DepthFilterConfig(braking_fraction=0.0)
    assert DepthFilterConfig(braking_fraction=1.0).braking_fraction == 1.0
    with pytest.raises(ValueError, match="empty depth envelope"):
        DepthFilterConfig(min_depth_ft=10.0, max_depth_ft=10.0)


def test_set_limits_keeps_the_motion_and_moves_the_target_into_the_new_envelope() -> None:
    f = DepthTargetFilter(initial_depth_ft=50.0)
    f.set_target(80.0)
    before = f.step(20.0)
    narrow = DepthFilterConfig(max_depth_ft=60.0)
    f.set_limits(narrow)
    assert f.config is narrow
    assert f.target_ft == 60.0
    after = f.reference()  # no jump in the reference
    np.testing.assert_array_equal(after.x_d, before.x_d)
    f.set_limits(DepthFilterConfig(min_depth_ft=70.0, max_depth_ft=100.0))
    assert f.target_ft == 70.0


def test_reset_rests_at_the_depth_with_no_rate_acceleration_or_clip_flag() -> None:
    f = DepthTargetFilter()
    f.set_target(500.0)  # clipped to 300 ft
    f.step(30.0)
    assert f.target_clipped and f.reference().xdot_d[0] != 0.0
    f.reset(20.0)
    ref = f.reference()
    np.testing.assert_array_equal(ref.x_d, [0.0, 0.0, 0.0, 20.0])
    np.testing.assert_array_equal(ref.xdot_d, [0.0, 0.0, 0.0, 0.0])
    assert f.target_ft == 20.0 and f.target_clipped is False


def test_reference_is_the_last_step_s_depth_rate_and_acceleration() -> None:
    f = DepthTargetFilter()
    f.set_target(30.0)
    stepped = f.step(12.3)
    ref = f.reference()
    np.testing.assert_array_equal(ref.x_d, stepped.x_d)
    np.testing.assert_array_equal(ref.xdot_d, stepped.xdot_d)
    h, v, a = ref.x_d[3], ref.x_d[0], ref.xdot_d[0]
    assert 0.0 < h < 30.0 and 0.0 < v <= 0.25 and abs(a) <= 0.005
    np.testing.assert_array_equal(ref.x_d, depth_reference(h, v, a).x_d)


@pytest.mark.parametrize("dt", [0.0, -0.1, math.nan, math.inf])
def test_step_refuses_a_dt_that_is_not_positive_and_finite(dt: float) -> None:
    f = DepthTargetFilter()
    with pytest.raises(ValueError, match=r"^dt must be "):
        f.step(dt)


def test_a_long_step_is_its_equal_substeps() -> None:
    cfg = DepthFilterConfig(max_substep_s=0.25)
    one, four = DepthTargetFilter(cfg), DepthTargetFilter(cfg)
    one.set_target(30.0)
    four.set_target(30.0)
    for _ in range(40):  # past the start, where the command changes every substep
        long = one.step(1.0)
        for _ in range(4):
            short = four.step(0.25)
    np.testing.assert_array_equal(long.x_d, short.x_d)
    # 0.5 s with 0.05 s substeps is ten of them, not one.
    coarse, fine = DepthTargetFilter(), DepthTargetFilter()
    coarse.set_target(30.0)
    fine.set_target(30.0)
    for _ in range(10):
        fine.step(0.05)
    np.testing.assert_array_equal(coarse.step(0.5).x_d, fine.reference().x_d)


def test_the_rate_never_exceeds_the_braking_curve_ahead() -> None:
    # Each substep aims at the rate the braking law allows where it ends: following it,
    # the rate stays on or under the curve of the remaining distance.
    f = DepthTargetFilter()
    f.set_target(30.0)
    c = f.config
    a_brake = c.braking_fraction * c.max_accel_ft_s2
    worst = -math.inf
    for _ in range(4000):
        r = f.step(0.1)
        h, v = r.x_d[3], r.x_d[0]
        worst = max(worst, v - braking_speed(abs(30.0 - h), a_brake, c.approach_gain_per_s))
    assert worst <= 1e-12
