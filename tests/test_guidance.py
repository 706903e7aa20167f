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
    DiveProfile,
    DiveProfileConfig,
    braking_speed,
)
from hil.config import ConfigError, from_mapping

TOL = 1e-9


def test_default_dive_reaches_30_ft_and_stays() -> None:
    p = DiveProfile()
    # Hand calculation: ramps of 2 v / a = 100 s covering 12.5 ft each, then
    # 5 ft of cruise at 0.25 ft/s = 20 s, after the 10 s hold: 230 s.
    assert p.end_time_s == pytest.approx(230.0)
    t_after = np.linspace(p.end_time_s, p.end_time_s + 1000.0, 101)
    h, v, a = p.state(t_after)
    np.testing.assert_allclose(h, 30.0, atol=TOL)
    np.testing.assert_allclose(v, 0.0, atol=TOL)
    np.testing.assert_allclose(a, 0.0, atol=TOL)
    # Still moving shortly before the end, so the end time is not padded.
    assert p.h_d(p.end_time_s - 10.0) < 30.0 - 1e-3
    # Hold at the surface before the start.
    h0, v0, _ = p.state(np.linspace(0.0, 10.0, 11))
    np.testing.assert_allclose(h0, 0.0, atol=TOL)
    np.testing.assert_allclose(v0, 0.0, atol=TOL)


def test_default_dive_uses_but_respects_its_limits() -> None:
    p = DiveProfile()
    t = np.linspace(0.0, 300.0, 300_001)
    _, v, a = p.state(t)
    assert np.max(np.abs(v)) <= 0.25 + TOL
    assert np.max(np.abs(a)) <= 0.005 + TOL
    assert np.max(v) == pytest.approx(0.25, rel=1e-6)
    assert np.max(a) == pytest.approx(0.005, rel=1e-6)
    assert np.min(a) == pytest.approx(-0.005, rel=1e-6)


def test_dive_derivatives_are_consistent_and_continuous() -> None:
    p = DiveProfile()
    dt = 1e-3
    t = np.arange(0.0, 260.0, dt)
    h, v, a = p.state(t)
    # Trapezoidal integration of the reported derivatives reproduces the profile.
    np.testing.assert_allclose(np.diff(h), 0.5 * (v[1:] + v[:-1]) * dt, atol=1e-9)
    np.testing.assert_allclose(np.diff(v), 0.5 * (a[1:] + a[:-1]) * dt, atol=1e-9)
    # Continuous acceleration: no jump larger than the jerk bound allows.
    jerk_bound = math.pi * 0.005 / 100.0  # pi a_max / T of a raised-cosine ramp
    assert np.max(np.abs(np.diff(a))) <= jerk_bound * dt * (1.0 + 1e-6)


def test_reference_is_zero_pitch_heave_dive() -> None:
    p = DiveProfile()
    t = 60.0
    ref = p.reference(t)
    h, v, a = p.state(t)
    np.testing.assert_allclose(ref.x_d, [v, 0.0, 0.0, h])
    np.testing.assert_allclose(ref.xdot_d, [a, 0.0, 0.0, v])
    assert ref.x_d[0] > 0.0  # diving: w_d = h_d' > 0 (5.11)


def test_short_dive_is_acceleration_limited() -> None:
    cfg = DiveProfileConfig(start_depth_ft=20.0, target_depth_ft=22.0, start_time_s=0.0)
    p = DiveProfile(cfg)
    assert p.cruise_time_s == pytest.approx(0.0, abs=1e-9)
    t = np.linspace(0.0, p.end_time_s + 10.0, 50_001)
    h, v, a = p.state(t)
    # 2 ft with ramps covering v^2 / a each: v_peak = sqrt(2 * 0.005 / 2).
    assert np.max(v) == pytest.approx(math.sqrt(0.005), rel=1e-6)
    assert np.max(np.abs(a)) == pytest.approx(0.005, rel=1e-6)
    assert h[-1] == pytest.approx(22.0, abs=TOL)


@settings(max_examples=60, deadline=None)
@given(
    start=st.floats(0.0, 300.0),
    target=st.floats(0.0, 300.0),
    v_max=st.floats(0.01, 2.0),
    a_max=st.floats(1e-4, 0.1),
)
def test_any_dive_is_monotone_bounded_and_arrives(
    start: float, target: float, v_max: float, a_max: float
) -> None:
    cfg = DiveProfileConfig(
        start_depth_ft=start,
        target_depth_ft=target,
        start_time_s=5.0,
        max_speed_ft_s=v_max,
        max_accel_ft_s2=a_max,
    )
    p = DiveProfile(cfg)
    t = np.linspace(0.0, p.end_time_s + 1.0, 20_001)
    h, v, a = p.state(t)
    assert np.max(np.abs(v)) <= v_max * (1 + 1e-9)
    assert np.max(np.abs(a)) <= a_max * (1 + 1e-9)
    direction = math.copysign(1.0, target - start)
    assert np.all(direction * np.diff(h) >= -1e-9)
    assert h[-1] == pytest.approx(target, abs=1e-7 * max(1.0, abs(target - start)))
    assert v[-1] == pytest.approx(0.0, abs=1e-9)


def test_dive_config_rejects_bad_values_and_loads_from_toml_table() -> None:
    with pytest.raises(ValueError, match="max_speed_ft_s"):
        DiveProfileConfig(max_speed_ft_s=0.0)
    with pytest.raises(ValueError, match="surface"):
        DiveProfileConfig(target_depth_ft=-1.0)
    with pytest.raises(ValueError, match="finite"):
        DiveProfileConfig(start_time_s=math.nan)
    cfg = from_mapping(DiveProfileConfig, {"target_depth_ft": 50, "max_speed_ft_s": 0.2})
    assert cfg.target_depth_ft == 50.0
    assert cfg.max_speed_ft_s == 0.2
    with pytest.raises(ConfigError, match="max_speed"):
        from_mapping(DiveProfileConfig, {"max_speed": 0.2})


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
