"""Sensors: pressure depth sensor, attitude, presets, sample-and-hold, faults, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.config import ConfigError, from_mapping
from hil.units import G_M_S2, M_PER_FT, P_ATM_PA
from plant_sim.sensors import (
    AttitudeSensorConfig,
    PressureSensorConfig,
    SensorConfig,
    SensorError,
    SensorSuite,
    sensor_preset,
)

X = np.array([0.3, 0.002, 0.05, 40.0])  # w ft/s, Q rad/s, theta rad, h ft


def expected_pressure(depth_ft: float, rho: float = 1025.0) -> float:
    return P_ATM_PA + rho * G_M_S2 * depth_ft * M_PER_FT


def run(suite: SensorSuite, n: int, dt: float, x: np.ndarray = X) -> list:
    return [suite.sample(k * dt, x) for k in range(n)]


def test_ideal_is_exact_full_state_every_tick() -> None:
    suite = SensorSuite(sensor_preset("ideal"))
    for r in run(suite, 5, 0.01):
        assert r.pressure_pa == pytest.approx(expected_pressure(40.0), rel=1e-12)
        assert r.pitch_rad == X[2]
        assert r.pitch_rate_rad_s == X[1]
        assert r.heave_velocity_ft_s == X[0]
        assert r.pressure_fresh and r.pitch_fresh and r.pitch_rate_fresh
        assert r.heave_velocity_fresh


def test_density_is_configurable() -> None:
    suite = SensorSuite(SensorConfig(depth=PressureSensorConfig(density_kg_m3=1000.0)))
    r = suite.sample(0.0, X)
    assert r.pressure_pa == pytest.approx(expected_pressure(40.0, 1000.0), rel=1e-12)


def test_realistic_preset() -> None:
    readings = run(SensorSuite(sensor_preset("realistic")), 2000, 0.01)
    assert all(r.heave_velocity_ft_s is None and not r.heave_velocity_fresh for r in readings)
    fresh = [r for r in readings if r.pressure_fresh]
    assert len(fresh) == 400  # 20 Hz
    p = np.array([r.pressure_pa for r in fresh])
    np.testing.assert_allclose(p / 10.0, np.round(p / 10.0), atol=1e-9)
    # about 5 mm of sea water of noise around a few mm of bias
    depth_err_mm = (p - expected_pressure(40.0)) / (1025.0 * G_M_S2) * 1000.0
    assert 4.0 < depth_err_mm.std() < 6.0
    assert 0.0 < depth_err_mm.mean() < 6.0


def test_unknown_preset() -> None:
    with pytest.raises(SensorError, match="unknown sensor preset 'choppy'"):
        sensor_preset("choppy")


def test_noise_statistics() -> None:
    cfg = SensorConfig(
        depth=PressureSensorConfig(noise_sigma_pa=50.0, bias_pa=30.0),
        attitude=AttitudeSensorConfig(
            pitch_noise_sigma_deg=0.02,
            pitch_bias_deg=0.05,
            pitch_rate_noise_sigma_deg_s=0.01,
            pitch_rate_bias_deg_s=-0.004,
        ),
        seed=7,
    )
    readings = run(SensorSuite(cfg), 20000, 0.01)
    n = len(readings)
    p = np.array([r.pressure_pa for r in readings]) - expected_pressure(40.0)
    th = np.array([r.pitch_rad for r in readings]) - X[2]
    q = np.array([r.pitch_rate_rad_s for r in readings]) - X[1]
    for err, bias, sigma in (
        (p, 30.0, 50.0),
        (th, math.radians(0.05), math.radians(0.02)),
        (q, math.radians(-0.004), math.radians(0.01)),
    ):
        # 5 standard errors of the mean and of the std
        assert abs(err.mean() - bias) < 5 * sigma / math.sqrt(n)
        assert abs(err.std(ddof=1) - sigma) < 5 * sigma / math.sqrt(2 * n)
    # independent channels
    assert abs(np.corrcoef(p, th)[0, 1]) < 0.05


def test_quantisation_step() -> None:
    cfg = SensorConfig(depth=PressureSensorConfig(noise_sigma_pa=50.0, quantum_pa=10.0))
    values = np.array([r.pressure_pa for r in run(SensorSuite(cfg), 2000, 0.01)])
    np.testing.assert_allclose(values / 10.0, np.round(values / 10.0), atol=1e-9)
    assert len(np.unique(values)) > 10  # noise spreads over many levels
    assert abs(values.mean() - expected_pressure(40.0)) < 5 * 50.0 / math.sqrt(2000)


def test_quantisation_without_noise_rounds_to_nearest() -> None:
    cfg = SensorConfig(depth=PressureSensorConfig(quantum_pa=100.0, surface_pressure_pa=0.0))
    # 1 m of 1025 kg/m^3 water = 10051.8 Pa -> 10100
    r = SensorSuite(cfg).sample(0.0, [0.0, 0.0, 0.0, 1.0 / M_PER_FT])
    assert r.pressure_pa == pytest.approx(10100.0)


def test_sample_and_hold_at_output_rate() -> None:
    cfg = SensorConfig(
        depth=PressureSensorConfig(noise_sigma_pa=50.0, rate_hz=20.0),
        attitude=AttitudeSensorConfig(pitch_noise_sigma_deg=0.1, rate_hz=50.0),
    )
    readings = run(SensorSuite(cfg), 100, 0.01)  # 1 s at 100 Hz ticks
    fresh_p = [k for k, r in enumerate(readings) if r.pressure_fresh]
    fresh_th = [k for k, r in enumerate(readings) if r.pitch_fresh]
    assert fresh_p == list(range(0, 100, 5))  # every 50 ms, first at t = 0
    assert fresh_th == list(range(0, 100, 2))
    for k, r in enumerate(readings):
        held = readings[max(i for i in fresh_p if i <= k)]
        assert r.pressure_pa == held.pressure_pa
    assert len({r.pressure_pa for r in readings}) == 20


def test_heave_velocity_config_from_toml() -> None:
    cfg = from_mapping(
        SensorConfig,
        {"depth": {"rate_hz": 10, "noise_sigma_pa": 20}, "heave_velocity_available": False},
    )
    assert cfg.depth.rate_hz == 10.0
    assert not cfg.heave_velocity_available
    with pytest.raises(ConfigError, match="rate_hz"):
        from_mapping(SensorConfig, {"attitude": {"rate_hz": 0.0}})
    with pytest.raises(ConfigError, match="noise_sigma_pa"):
        from_mapping(SensorConfig, {"depth": {"noise_sigma_pa": -1.0}})


def test_dropout_gives_none_then_recovers() -> None:
    suite = SensorSuite(SensorConfig(depth=PressureSensorConfig(rate_hz=10.0)))
    suite.sample(0.0, X)
    suite.pitch.set_dropout()
    suite.depth.set_dropout()
    r = suite.sample(0.01, X)
    assert r.pitch_rad is None and not r.pitch_fresh
    assert r.pressure_pa is None and not r.pressure_fresh
    assert r.pitch_rate_rad_s == X[1]  # other channels unaffected
    suite.pitch.clear_dropout()
    suite.depth.clear_dropout()
    r = suite.sample(0.02, X)
    assert r.pitch_rad == X[2] and r.pitch_fresh
    assert r.pressure_pa is None  # nothing new until the next 10 Hz sample
    r = suite.sample(0.1, X)
    assert r.pressure_fresh and r.pressure_pa == pytest.approx(expected_pressure(40.0))


def test_stuck_repeats_value_at_fault_start() -> None:
    suite = SensorSuite(SensorConfig(attitude=AttitudeSensorConfig(pitch_noise_sigma_deg=0.1)))
    before = suite.sample(0.0, X).pitch_rad
    suite.pitch.set_stuck()
    moved = X.copy()
    moved[2] = 0.2
    for k in range(1, 20):
        r = suite.sample(0.01 * k, moved)
        assert r.pitch_rad == before
        assert r.pitch_rate_rad_s == X[1]
    suite.pitch.clear_stuck()
    r = suite.sample(0.3, moved)
    assert r.pitch_rad == pytest.approx(0.2, abs=0.01)


def test_bias_step_from_a_time_on() -> None:
    suite = SensorSuite()
    assert suite.sample(0.0, X).pressure_pa == pytest.approx(expected_pressure(40.0))
    suite.depth.set_bias_step(500.0)
    suite.pitch_rate.set_bias_step(0.01)
    r = suite.sample(0.1, X)
    assert r.pressure_pa == pytest.approx(expected_pressure(40.0) + 500.0)
    assert r.pitch_rate_rad_s == pytest.approx(X[1] + 0.01)
    suite.depth.clear_bias_step()
    assert suite.sample(0.2, X).pressure_pa == pytest.approx(expected_pressure(40.0))


def test_same_seed_same_readings_and_faults_do_not_shift_noise() -> None:
    cfg = sensor_preset("realistic")
    a = run(SensorSuite(cfg), 300, 0.01)
    b = run(SensorSuite(cfg), 300, 0.01)
    assert a == b
    c = run(SensorSuite(SensorConfig(depth=cfg.depth, attitude=cfg.attitude, seed=1)), 300, 0.01)
    assert [r.pressure_pa for r in a] != [r.pressure_pa for r in c]
    # a dropout of the depth channel leaves the pitch noise stream unchanged
    suite = SensorSuite(cfg)
    suite.depth.set_dropout()
    d = run(suite, 300, 0.01)
    assert [r.pitch_rad for r in d] == [r.pitch_rad for r in a]
    # reset restarts from the seed
    suite.reset()
    assert run(suite, 300, 0.01) == a


def test_bad_sample_calls() -> None:
    suite = SensorSuite()
    suite.sample(1.0, X)
    with pytest.raises(SensorError, match="went back"):
        suite.sample(0.5, X)
    with pytest.raises(SensorError, match=r"\[w, Q, theta, h\]"):
        suite.sample(2.0, X[:3])
    with pytest.raises(SensorError, match="bias step"):
        suite.depth.set_bias_step(math.inf)
