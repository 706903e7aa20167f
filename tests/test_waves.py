"""Tests of the sea model (thesis section 2.3): spectrum, wave field, load models, schedule."""

from __future__ import annotations

import dataclasses
import math
import warnings
from decimal import Decimal, localcontext

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.signal import correlate

from hil.config import ConfigError, from_mapping
from plant_sim import waves
from plant_sim.waves import (
    AffineWaveLoads,
    FullWaveLoads,
    GridPhasors,
    SeaConfig,
    SeaConfigError,
    SeaEvent,
    SeaSchedule,
    SeaScheduleConfig,
    WaveField,
)
from vehicles import THESIS_SUBMARINE

#: g in ft/s^2 and m/s^2, written out here rather than taken from the code under test.
G_FT = 9.80665 / 0.3048
G_M = 9.80665
FT_PER_M = 1.0 / 0.3048

hs_values = st.floats(min_value=0.05, max_value=6.0)
sea_states = st.integers(min_value=1, max_value=6)
seeds = st.integers(min_value=0, max_value=2**32 - 1)
forms = st.sampled_from(["printed", "standard"])


def state(h: float = 0.0, theta: float = 0.0) -> np.ndarray:
    return np.array([0.0, 0.0, theta, h])


# --- spectrum ------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(hs=hs_values)
def test_standard_spectrum_has_hs_four_sqrt_m0_and_printed_lacks_g2(hs: float) -> None:
    numeric = {
        form: quad(lambda w, f=form: float(waves.pm_spectrum(w, hs, f)), 0.0, np.inf, limit=200)[0]
        for form in ("printed", "standard")
    }
    for form, m0 in numeric.items():
        assert m0 == pytest.approx(waves.spectral_moment0(hs, form), rel=1e-6)
    # 3.11 / Hs^2 is the rounded ITTC constant, so 4 sqrt(m0) is Hs to 0.1 %.
    assert 4.0 * math.sqrt(numeric["standard"]) == pytest.approx(hs, rel=2e-3)
    assert numeric["standard"] / numeric["printed"] == pytest.approx(G_M**2, rel=1e-6)


@settings(max_examples=20, deadline=None)
@given(hs=hs_values, fraction=st.floats(min_value=1e-4, max_value=0.999))
def test_energy_quantile_inverts_the_numerical_cumulative_energy(
    hs: float, fraction: float
) -> None:
    w = float(waves.pm_energy_quantile(fraction, hs))
    below = quad(lambda x: float(waves.pm_spectrum(x, hs)), 0.0, w, limit=200)[0]
    assert below == pytest.approx(fraction * waves.spectral_moment0(hs), rel=1e-5)
    assert float(waves.pm_cumulative_energy(w, hs)) == pytest.approx(below, rel=1e-5)


def test_spectrum_peaks_at_the_modal_frequency() -> None:
    for hs in (0.1, 1.25, 6.0):
        w = np.linspace(0.05, 20.0, 400_001)
        w_peak = w[np.argmax(waves.pm_spectrum(w, hs))]
        assert w_peak == pytest.approx(waves.pm_peak_frequency(hs), abs=1e-4)


def test_spectrum_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="significant wave height"):
        waves.pm_spectrum(1.0, -1.0)
    with pytest.raises(ValueError, match="omega"):
        waves.pm_spectrum([-0.5, 1.0], 1.0)
    with pytest.raises(ValueError, match="spectrum form"):
        waves.pm_spectrum(1.0, 1.0, "jonswap")  # type: ignore[arg-type]
    assert np.all(waves.pm_spectrum([0.0, 1.0, 5.0], 0.0) == 0.0)


@pytest.mark.parametrize("form", ["printed", "standard"])
@pytest.mark.parametrize("hs", [1.0, 2.5])
def test_cumulative_energy_closed_form(form: str, hs: float) -> None:
    a = 8.1e-3 * (G_M**2 if form == "standard" else 1.0)
    b = 3.11 / hs**2
    w = np.array([0.3, 0.8, 1.0, 2.0])
    expected = a / (4.0 * b) * np.exp(-b * w**-4)
    got = waves.pm_cumulative_energy(w, hs, form)  # type: ignore[arg-type]
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_cumulative_energy_of_a_calm_sea_and_below_zero_frequency_is_zero() -> None:
    calm = waves.pm_cumulative_energy([0.5, 2.0], 0.0)
    assert calm.shape == (2,)
    np.testing.assert_array_equal(calm, [0.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # w = 0: w^-4 is inf, exp(-inf) = 0, and no warning
        np.testing.assert_array_equal(waves.pm_cumulative_energy([0.0], 1.0), [0.0])


def test_spectrum_at_zero_and_at_integer_frequencies() -> None:
    hs = 2.0
    b = 3.11 / hs**2
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = waves.pm_spectrum([0, 1, 2], hs)  # S(0) = 0, the limit, without a warning
    w = np.array([1.0, 2.0])
    np.testing.assert_allclose(s, [0.0, *(8.1e-3 * w**-5 * np.exp(-b * w**-4))], rtol=1e-12)


@pytest.mark.parametrize("omega", [[math.nan], [1.0, math.inf], [-0.5]])
def test_spectrum_refuses_frequencies_that_are_not_finite_and_non_negative(omega: list) -> None:
    with pytest.raises(ValueError, match=r"^omega must be finite and >= 0 rad/s$"):
        waves.pm_spectrum(omega, 1.0)


def test_energy_quantile_closed_form_and_edges() -> None:
    # fraction = exp(-B w^-4): w = (B / -ln fraction)^(1/4), B = 3.11 / H_s^2.
    assert float(waves.pm_energy_quantile(0.5, 1.0)) == pytest.approx(
        (3.11 / math.log(2.0)) ** 0.25, rel=1e-12
    )
    with pytest.raises(
        ValueError, match=r"^a sea with H_s = 0 has no energy to take quantiles of$"
    ):
        waves.pm_energy_quantile(0.5, 0.0)
    for bad in (0.0, 1.0, 1.5, -0.1):
        with pytest.raises(ValueError, match=r"^energy fractions must lie in \(0, 1\), got"):
            waves.pm_energy_quantile([0.5, bad], 1.0)


def test_bands_need_one_band() -> None:
    with pytest.raises(ValueError, match=r"^need at least one frequency band, got 0$"):
        waves.frequency_bands(1.0, 0)


# --- wave field ------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(ss=sea_states, form=forms, seed=seeds)
def test_component_variance_matches_m0(ss: int, form: str, seed: int) -> None:
    cfg = SeaConfig(sea_state=ss, spectrum=form, seed=seed)  # type: ignore[arg-type]
    field = WaveField.from_config(cfg)
    amplitude_m = field.amplitude_ft / FT_PER_M
    m0 = waves.spectral_moment0(cfg.significant_height_m, cfg.spectrum)
    assert np.sum(amplitude_m**2) / 2.0 == pytest.approx(m0, rel=0.03)


@settings(max_examples=30, deadline=None)
@given(ss=sea_states, seed=seeds, n=st.integers(min_value=1, max_value=300))
def test_each_random_frequency_lies_in_its_band(ss: int, seed: int, n: int) -> None:
    cfg = SeaConfig(sea_state=ss, seed=seed, n_components=n)
    field = WaveField.from_config(cfg)
    edges = waves.frequency_bands(cfg.significant_height_m, n)
    assert field.omega.shape == (n,)
    assert np.all(field.omega >= edges[:-1])
    assert np.all(field.omega <= edges[1:])
    assert np.allclose(np.diff(edges), np.diff(edges)[0])
    assert np.all((field.phase >= 0.0) & (field.phase < 2.0 * np.pi))


def test_band_range_holds_the_bulk_of_the_energy() -> None:
    hs = 2.5
    edges = waves.frequency_bands(hs, 100)
    inside = quad(lambda w: float(waves.pm_spectrum(w, hs)), edges[0], edges[-1], limit=200)[0]
    assert inside / waves.spectral_moment0(hs) == pytest.approx(0.995 - 0.001, abs=1e-6)


def test_same_seed_same_sea_and_different_seed_different_sea() -> None:
    x = state(h=20.0, theta=0.02)
    base = SeaConfig(sea_state=4, load_model="full", seed=7)
    a, b = WaveField.from_config(base), WaveField.from_config(base)
    c = WaveField.from_config(SeaConfig(sea_state=4, load_model="full", seed=8))
    for name in ("omega", "omega_e", "amplitude_ft", "phase"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert not np.allclose(a.omega, c.omega)
    assert not np.allclose(a.phase, c.phase)
    la, lb = waves.make_wave_loads(base), waves.make_wave_loads(base)
    lc = waves.make_wave_loads(SeaConfig(sea_state=4, load_model="full", seed=8))
    times = np.linspace(0.0, 60.0, 61)
    za = np.array([la(t, x) for t in times])
    assert np.array_equal(za, np.array([lb(t, x) for t in times]))
    assert np.max(np.abs(za - np.array([lc(t, x) for t in times]))) > 0.1 * np.std(za[:, 0])


def test_field_arrays_are_read_only_and_validated() -> None:
    field = WaveField.from_config(SeaConfig())
    with pytest.raises(ValueError):
        field.omega[0] = 1.0
    with pytest.raises(ValueError, match="1-D of one length"):
        WaveField(np.ones(3), np.ones(3), np.ones(2), np.ones(3))


def test_encounter_frequency_head_and_following_seas() -> None:
    w = np.linspace(0.2, 3.0, 50)
    u = 8.43
    head = waves.encounter_frequency(w, math.pi, u)
    assert np.all(head > w)
    assert np.allclose(head, w + w**2 * u / G_FT, rtol=1e-9)
    following = waves.encounter_frequency(w, 0.0, u)
    assert np.allclose(following, np.abs(w - w**2 * u / G_FT), rtol=1e-9)
    # Following seas overtake the hull at low w and are overtaken at high w: w_e dips to 0.
    assert following.min() < 0.1 * w.max()
    assert np.allclose(waves.encounter_frequency(w, math.pi / 2, u), w)


def test_field_uses_the_configured_heading_and_speed() -> None:
    cfg = SeaConfig(sea_state=5, heading_deg=0.0, speed_ft_s=5.0)
    field = WaveField.from_config(cfg)
    w = field.omega
    assert np.allclose(field.omega_e, np.abs(w - w**2 * 5.0 / G_FT), rtol=1e-9)


def _max_autocorrelation(v: np.ndarray, min_lag: int, max_lag: int) -> float:
    """Largest normalised autocorrelation of v over lags [min_lag, max_lag] (samples)."""
    n = v.size
    products = correlate(v, v, mode="full", method="fft")[n - 1 :]
    energy = np.cumsum(v**2)
    lags = np.arange(min_lag, max_lag + 1)
    head = energy[n - 1 - lags]  # sum of v[: n - lag]^2
    tail = energy[-1] - np.concatenate(([0.0], energy))[lags]  # sum of v[lag:]^2
    return float(np.max(products[lags] / np.sqrt(head * tail)))


DT_S, HORIZON_S = 0.1, 600.0


@pytest.mark.parametrize("speed", [0.0, 8.43])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_frequencies_do_not_repeat_but_an_even_grid_does(speed: float, seed: int) -> None:
    cfg = SeaConfig(sea_state=6, seed=seed, speed_ft_s=speed)
    field = WaveField.from_config(cfg)
    t = np.arange(0.0, HORIZON_S, DT_S)
    peak_period = 2.0 * np.pi / waves.pm_peak_frequency(cfg.significant_height_m)
    min_lag, max_lag = round(5 * peak_period / DT_S), round(400.0 / DT_S)
    assert _max_autocorrelation(field.elevation_ft(t), min_lag, max_lag) < 0.9

    # The thesis's grid: band centres with the same amplitudes and phases. Its
    # period 2 pi / dw (about 370 s here) lies inside the lags searched.
    edges = waves.frequency_bands(cfg.significant_height_m, cfg.n_components)
    centres = 0.5 * (edges[:-1] + edges[1:])
    assert 2.0 * np.pi / np.diff(edges)[0] < max_lag * DT_S
    even = WaveField(centres, centres, field.amplitude_ft, field.phase)
    assert _max_autocorrelation(even.elevation_ft(t), min_lag, max_lag) > 0.9


def test_elevation_scalar_and_array_agree() -> None:
    field = WaveField.from_config(SeaConfig(sea_state=3))
    t = np.array([0.0, 1.3, 47.2])
    manual = [np.sum(field.amplitude_ft * np.sin(field.omega_e * ti + field.phase)) for ti in t]
    assert np.allclose(field.elevation_ft(t), manual)
    assert float(field.elevation_ft(1.3)) == pytest.approx(manual[1])


def test_elevation_std_matches_the_spectrum_in_feet() -> None:
    cfg = SeaConfig(sea_state=6, spectrum="standard")
    v = WaveField.from_config(cfg).elevation_ft(np.arange(0.0, 3600.0, 0.2))
    # Standard spectrum: std of elevation = sqrt(m0) = Hs / 4 = 1.5 m = 4.92 ft.
    assert np.std(v) == pytest.approx(1.5 * FT_PER_M, rel=0.1)


@pytest.mark.parametrize(
    ("omega", "omega_e"), [([-1.0, 1.0], [1.0, 1.0]), ([1.0, 1.0], [1.0, -1.0])]
)
def test_a_field_refuses_negative_frequencies(omega: list, omega_e: list) -> None:
    with pytest.raises(ValueError, match=r"^wave and encounter frequencies must be >= 0$"):
        WaveField(np.array(omega), np.array(omega_e), np.ones(2), np.zeros(2))


def test_a_field_accepts_zero_frequencies() -> None:
    # Following seas can meet a component at w_e = 0 (tests of the encounter frequency).
    field = WaveField(np.zeros(1), np.zeros(1), np.ones(1), np.array([0.5]))
    assert float(field.elevation_ft(3.0)) == pytest.approx(math.sin(0.5))


def test_calm_water_has_no_components() -> None:
    field = WaveField.from_config(SeaConfig(sea_state=0))
    assert field.omega.shape == field.phase.shape == field.amplitude_ft.shape == (0,)


def test_phases_fill_zero_to_two_pi() -> None:
    # 1000 uniform phases on [0, 2 pi): the extremes lie within 1 % of both ends.
    phase = WaveField.from_config(SeaConfig(sea_state=3, n_components=1000, seed=3)).phase
    assert phase.min() < 0.01 * 2.0 * np.pi
    assert phase.max() > 0.99 * 2.0 * np.pi
    assert np.mean(phase) == pytest.approx(np.pi, rel=0.05)


# --- phasors on the plant's grid ------------------------------------------------

#: pi to 60 digits, for arguments reduced exactly in decimal arithmetic.
PI_60 = Decimal("3.14159265358979323846264338327950288419716939937510582097494459")


def exact_phasors(field: WaveField, step_s: float, m: int) -> np.ndarray:
    """exp(i (w_e,i m s + phase_i)) with the argument formed and reduced mod 2 pi in
    60-digit decimal arithmetic (exact for the floats given), then one float sin/cos."""
    with localcontext() as ctx:
        ctx.prec = 60
        args = [
            float((Decimal(float(we)) * Decimal(step_s) * m + Decimal(float(ph))) % (2 * PI_60))
            for we, ph in zip(field.omega_e, field.phase, strict=True)
        ]
    return np.exp(1j * np.array(args))


def test_phasor_recurrence_stays_within_1e_12_of_the_exact_sum_over_an_hour() -> None:
    # Sea state 1 head seas: encounter frequencies up to ~80 rad/s, the fastest rotation.
    field = WaveField.from_config(SeaConfig(sea_state=1, seed=1))
    step = 0.01  # the RK4 grid of the plant's default dt = 0.02 s
    grid = GridPhasors(field, step)
    last = round(3600.0 / step)
    # The worst points: just before an anchor, after the most products.
    checks = set(range(waves.ANCHOR_STEPS - 1, last + 1, 37 * waves.ANCHOR_STEPS)) | {last}
    worst = worst_elevation = 0.0
    amplitude = float(np.sum(field.amplitude_ft))
    for m in range(last + 1):
        z = grid.at(m)
        if m in checks:
            exact = exact_phasors(field, step, m)
            worst = max(worst, float(np.max(np.abs(z - exact))))
            v = float(z.imag @ field.amplitude_ft)
            worst_elevation = max(worst_elevation, abs(v - float(exact.imag @ field.amplitude_ft)))
    assert worst < 1e-12
    assert worst_elevation < 1e-12 * amplitude
    # The float64 direct sum at the hour is further off than that (its argument's rounding).
    direct = np.exp(1j * (field.omega_e * (last * step) + field.phase))
    assert np.max(np.abs(direct - exact_phasors(field, step, last))) > 1e-12


def test_phasors_are_a_function_of_the_grid_point_alone() -> None:
    field = WaveField.from_config(SeaConfig(sea_state=6, seed=4))
    walked = GridPhasors(field, 0.01)
    for m in range(2 * waves.ANCHOR_STEPS + 7):
        z = walked.at(m)
    jumped = GridPhasors(field, 0.01)
    jumped.at(5)
    np.testing.assert_array_equal(jumped.at(2 * waves.ANCHOR_STEPS + 6), z)


def test_grid_times_take_the_phasors_and_other_times_the_direct_sum() -> None:
    cfg = SeaConfig(sea_state=6, seed=2, load_model="full")
    field = WaveField.from_config(cfg)
    on_grid = waves.make_wave_loads(cfg, grid_step_s=0.01)
    direct = waves.make_wave_loads(cfg)
    x = [0.1, 0.0, 0.02, 25.0]
    for t in (0.0, 0.01, 12.34, 12.35, 599.99, 600.0):
        assert on_grid.elevation_at(t) == pytest.approx(direct.elevation_at(t), abs=1e-11)
        np.testing.assert_allclose(on_grid.load(t, x), direct.load(t, x), rtol=1e-11, atol=1e-9)
    off = 12.345  # not a multiple of 0.01 s: the direct sum itself
    assert on_grid.elevation_at(off) == float(field.elevation_ft(off))
    assert on_grid.load(off, x) == direct.load(off, x)


@pytest.mark.parametrize("step", [0.0, -0.01, math.inf, math.nan])
def test_a_grid_step_must_be_positive_and_finite(step: float) -> None:
    field = WaveField.from_config(SeaConfig(sea_state=3))
    with pytest.raises(ValueError, match="grid step must be positive, got"):
        GridPhasors(field, step)


def test_grid_index_of_times_on_and_off_the_grid() -> None:
    grid = GridPhasors(WaveField.from_config(SeaConfig(sea_state=3)), 0.01)
    assert grid.index(12.34) == 1234
    assert grid.index(0.0) == 0
    assert grid.index(1e-20) == 0  # within the tolerance of a step at t = 0
    assert grid.index(12.345) is None
    assert grid.index(12.34 + 1e-9) is None
    # GRID_ULPS = 16 ulps of t: a time 8 ulps off is on the grid, 32 ulps off is not.
    ulp = math.ulp(1000.0)
    assert grid.index(1000.0 + 8 * ulp) == 100_000
    assert grid.index(1000.0 - 8 * ulp) == 100_000
    assert grid.index(1000.0 + 32 * ulp) is None
    # The tolerance is relative to |t| on either side of 0.
    assert grid.index(-1000.0 + 1e-13) == -100_000


def grid_and_direct(loads: waves.WaveLoads) -> tuple[float, float]:
    """Worst phasor error at the hour (3600 s) against the exact argument, on the loads'
    grid of 0.01 s and by the direct float64 sum."""
    field = loads.field  # type: ignore[attr-defined]
    exact = exact_phasors(field, 0.01, 360_000)
    on_grid = loads.phasors(3600.0)  # type: ignore[attr-defined]
    direct = np.exp(1j * (field.omega_e * 3600.0 + field.phase))
    return float(np.max(np.abs(on_grid - exact))), float(np.max(np.abs(direct - exact)))


@pytest.mark.parametrize("model", ["affine", "full"])
def test_loads_on_a_grid_take_its_exact_phasors(model: str) -> None:
    cfg = SeaConfig(sea_state=1, seed=1, load_model=model)  # type: ignore[arg-type]
    grid_error, direct_error = grid_and_direct(waves.make_wave_loads(cfg, grid_step_s=0.01))
    assert grid_error < 1e-12 < direct_error


def test_a_schedule_passes_its_grid_to_every_sea() -> None:
    seas = (SeaConfig(sea_state=1, seed=1), SeaConfig(sea_state=1, seed=1, load_model="full"))
    built = [
        SeaSchedule([(0.0, seas[0]), (10.0, seas[1])], 5.0, grid_step_s=0.01),
        SeaSchedule.from_config(
            SeaScheduleConfig(events=(SeaEvent(0.0, seas[0]), SeaEvent(10.0, seas[1]))),
            grid_step_s=0.01,
        ),
    ]
    for schedule in built:
        for loads in schedule.loads:
            grid_error, direct_error = grid_and_direct(loads)
            assert grid_error < 1e-12 < direct_error


def test_a_time_exactly_grid_ulps_from_zero_is_on_the_grid() -> None:
    # "Within GRID_ULPS ulps" includes the edge: at t < step the tolerance is of the step.
    grid = GridPhasors(WaveField.from_config(SeaConfig(sea_state=3)), 0.01)
    assert grid.index(16 * 2.0**-52 * 0.01) == 0
    assert grid.index(17 * 2.0**-52 * 0.01) is None


def test_the_elevation_on_a_grid_is_the_exact_phasors_sum() -> None:
    # (2.9) with the exactly reduced arguments at the hour: the grid's value is within
    # 1e-14 of sum A_i, the float64 direct sum is not (its argument's rounding).
    cfg = SeaConfig(sea_state=1, seed=2)
    loads = waves.make_wave_loads(cfg, grid_step_s=0.01)
    field = loads.field  # type: ignore[attr-defined]
    exact = float(exact_phasors(field, 0.01, 360_000).imag @ field.amplitude_ft)
    tolerance = 1e-14 * float(np.sum(field.amplitude_ft))
    assert loads.elevation_at(3600.0) == pytest.approx(exact, abs=tolerance)
    assert float(loads.elevation_ft(3600.0)) == pytest.approx(exact, abs=tolerance)
    assert abs(float(field.elevation_ft(3600.0)) - exact) > tolerance


# --- load models ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("ss", "a", "b", "c", "d"),
    [
        (1, -2000, -5, 1.65e5, 230),
        (4, -48000, -4000, 3.90e6, 1.65e5),
        (6, -47000, -11000, 3.70e6, 2.80e5),
    ],
)
def test_affine_loads_follow_table_2_3(ss: int, a: float, b: float, c: float, d: float) -> None:
    loads = waves.make_wave_loads(SeaConfig(sea_state=ss))
    assert isinstance(loads, AffineWaveLoads)
    t = np.arange(0.0, 7200.0, 0.5)
    v = loads.elevation_ft(t)
    zm = np.array([loads(ti, state(h=ti % 50.0)) for ti in t])  # depth must not matter
    assert np.allclose(zm[:, 0], a * v + b)
    assert np.allclose(zm[:, 1], c * v + d)
    # Over two hours the oscillating part averages out and leaves Table 2.3's (b, d).
    assert np.mean(zm[:, 0]) == pytest.approx(b, abs=0.02 * abs(a) * np.std(v))
    assert np.mean(zm[:, 1]) == pytest.approx(d, abs=0.02 * abs(c) * np.std(v))


def test_gains_reproduce_2_18() -> None:
    gains = waves.load_gains(math.pi, 8.43)
    assert gains.z1 == pytest.approx(2.2772e5, rel=5e-3)
    assert gains.z2 == pytest.approx(1.4552e4, rel=5e-3)
    assert abs(gains.m1) == pytest.approx(1.7780e7, rel=5e-3)
    assert gains.m1 < 0.0  # sgn(cos 180 deg) = -1
    assert waves.load_gains(math.pi / 2, 8.43).m1 == 0.0  # beam seas: sgn(cos phi) = 0


@settings(max_examples=40, deadline=None)
@given(
    seed=seeds,
    h=st.floats(min_value=0.0, max_value=80.0),
    t=st.floats(min_value=0.0, max_value=1e4),
)
def test_single_component_decays_exp_kh_first_and_exp_2kh_second_order(
    seed: int, h: float, t: float
) -> None:
    cfg = SeaConfig(sea_state=3, load_model="full", n_components=1, seed=seed)
    loads = FullWaveLoads(
        WaveField.from_config(cfg), cfg.at_speed(THESIS_SUBMARINE), THESIS_SUBMARINE
    )
    k = loads.field.omega[0] ** 2 / G_FT
    surface, deep = loads.parts(t, state(h=0.0)), loads.parts(t, state(h=h))
    assert deep.z1 == pytest.approx(surface.z1 * math.exp(-k * h), rel=1e-9, abs=1e-12)
    assert deep.m1 == pytest.approx(surface.m1 * math.exp(-k * h), rel=1e-9, abs=1e-12)
    assert deep.z2 == pytest.approx(surface.z2 * math.exp(-2 * k * h), rel=1e-9, abs=1e-12)


def test_full_loads_at_the_surface_from_the_components() -> None:
    cfg = SeaConfig(sea_state=4, load_model="full", heading_deg=180.0, speed_ft_s=8.43)
    loads = waves.make_wave_loads(cfg)
    field = WaveField.from_config(cfg)
    t = 12.5
    arg = field.omega_e * t + field.phase
    f = field.amplitude_ft * field.omega**2
    s, c = np.sum(f * np.sin(arg)), np.sum(f * np.cos(arg))
    z, m = loads(t, state(h=-3.0))  # above the surface counts as the surface
    assert z == pytest.approx((2.2772e5 - 1.4552e4 * s) * s, rel=5e-3)
    assert m == pytest.approx(-1.7780e7 * c, rel=5e-3)


@settings(max_examples=40, deadline=None)
@given(
    ss=sea_states,
    seed=seeds,
    h=st.floats(min_value=-5.0, max_value=100.0),
    t=st.floats(min_value=0.0, max_value=1e4),
    theta=st.floats(min_value=-0.5, max_value=0.5),
)
def test_suction_never_pushes_down(ss: int, seed: int, h: float, t: float, theta: float) -> None:
    cfg = SeaConfig(sea_state=ss, load_model="full", seed=seed, n_components=30)
    loads = waves.make_wave_loads(cfg)
    assert isinstance(loads, FullWaveLoads)
    assert loads.parts(t, state(h=h, theta=theta)).z2 <= 0.0


def test_mean_suction_grows_with_sea_state_and_fades_with_depth() -> None:
    t = np.arange(0.0, 600.0, 0.25)

    def mean_z2(ss: int, h: float) -> float:
        loads = waves.make_wave_loads(SeaConfig(sea_state=ss, load_model="full"))
        assert isinstance(loads, FullWaveLoads)
        return float(np.mean([loads.parts(ti, state(h=h)).z2 for ti in t]))

    assert mean_z2(6, 30.0) < mean_z2(3, 30.0) < 0.0
    assert mean_z2(6, 60.0) > mean_z2(6, 30.0)


def test_m2_is_minus_c_m2_l_theta_z2() -> None:
    cfg = SeaConfig(sea_state=5, load_model="full", c_m2=0.2)
    loads = waves.make_wave_loads(cfg)
    assert isinstance(loads, FullWaveLoads)
    p = loads.parts(3.0, state(h=10.0, theta=0.05))
    assert p.z2 < 0.0
    assert p.m2 == pytest.approx(-0.2 * 286.0 * 0.05 * p.z2)
    no_m2 = waves.make_wave_loads(SeaConfig(sea_state=5, load_model="full"))
    assert no_m2(3.0, state(h=10.0, theta=0.05))[1] == pytest.approx(p.m1)


@pytest.mark.parametrize("model", ["affine", "full"])
def test_sea_state_zero_is_calm(model: str) -> None:
    loads = waves.make_wave_loads(SeaConfig(sea_state=0, load_model=model))  # type: ignore[arg-type]
    for t in (0.0, 5.0, 100.0):
        assert np.array_equal(loads(t, state(h=0.0)), np.zeros(2))
        assert float(loads.elevation_ft(t)) == 0.0


@pytest.mark.parametrize("phi_deg", [0.0, 45.0, 60.0, 120.0, 150.0])
@pytest.mark.parametrize("speed", [0.0, 8.43])
def test_gains_follow_2_12_2_13_2_16_in_heading_and_speed(phi_deg: float, speed: float) -> None:
    # Ratios to the head-sea, zero-speed gains leave only (2.12), (2.13), (2.16)'s
    # heading and speed factors (the hull constants cancel).
    phi = math.radians(phi_deg)
    s, c = math.sin(phi), math.cos(phi)
    ref = waves.load_gains(math.pi, 0.0)
    g = waves.load_gains(phi, speed)
    assert g.z1 / ref.z1 == pytest.approx((1.5 * s * s + 1.0) * (1.0 - 0.02 * speed * c))
    assert g.z2 / ref.z2 == pytest.approx(
        (3.0 + s * s) / (3.0 * 10.0 ** abs(s)) * (1.0 - 0.04 * speed * c)
    )
    assert g.m1 / ref.m1 == pytest.approx(-math.copysign(1.0, c) * (1.0 - 0.02 * speed * c))


def test_gains_scale_with_the_vehicles_displacement_and_length() -> None:
    bigger = dataclasses.replace(
        THESIS_SUBMARINE,
        displacement_ft3=2.0 * THESIS_SUBMARINE.displacement_ft3,
        hull_length_ft=3.0 * THESIS_SUBMARINE.hull_length_ft,
    )
    base, big = waves.load_gains(math.pi, 8.43), waves.load_gains(math.pi, 8.43, bigger)
    assert big.z1 == pytest.approx(2.0 * base.z1)
    assert big.z2 == pytest.approx(2.0 * base.z2)
    assert big.m1 == pytest.approx(6.0 * base.m1)  # mass and length
    cfg = SeaConfig(sea_state=4, load_model="full", speed_ft_s=8.43)
    field = WaveField.from_config(cfg)
    assert FullWaveLoads(field, cfg, bigger).gains.z1 == pytest.approx(2.0 * base.z1)


def test_a_vehicle_without_the_sea_states_loads_is_refused() -> None:
    bare = dataclasses.replace(THESIS_SUBMARINE, sea_loads={})
    with pytest.raises(SeaConfigError, match=r"has no sea_loads for sea state 3$"):
        waves.affine_constants(bare, 3)
    assert waves.affine_constants(bare, 0) == waves.CALM


# --- schedule --------------------------------------------------------------------


def _schedule(fade: float = 10.0) -> tuple[SeaSchedule, list[SeaConfig]]:
    cfgs = [SeaConfig(sea_state=1), SeaConfig(sea_state=6, seed=3), SeaConfig(sea_state=3)]
    return SeaSchedule([(0.0, cfgs[0]), (100.0, cfgs[1]), (200.0, cfgs[2])], fade), cfgs


def test_schedule_switches_between_seas() -> None:
    schedule, cfgs = _schedule()
    singles = [waves.make_wave_loads(c) for c in cfgs]
    x = state(h=15.0)
    for t, k in ((50.0, 0), (-5.0, 0), (150.0, 1), (110.0, 1), (500.0, 2)):
        assert schedule.active(t) == (k if t >= 0.0 else 0)
        assert np.array_equal(schedule(t, x), singles[k](t, x))
        assert float(schedule.elevation_ft(t)) == pytest.approx(float(singles[k].elevation_ft(t)))
    mid = schedule(105.0, x)
    assert np.allclose(mid, 0.5 * (singles[0](105.0, x) + singles[1](105.0, x)))


def test_schedule_crossfade_is_continuous_and_a_zero_fade_steps() -> None:
    schedule, _ = _schedule()
    x = state(h=15.0)
    eps = 1e-6
    for switch in (100.0, 200.0):
        before, after = schedule(switch - eps, x), schedule(switch + eps, x)
        scale = np.abs(schedule(switch + 10.0, x)) + np.abs(before)
        assert np.all(np.abs(after - before) < 1e-3 * scale)
        v0, v1 = schedule.elevation_ft(np.array([switch - eps, switch + eps]))
        assert v1 == pytest.approx(v0, abs=1e-4)
    stepped, _ = _schedule(fade=0.0)
    jump = stepped(100.0 + eps, x) - stepped(100.0 - eps, x)
    assert abs(jump[0]) > 1000.0  # sea state 1 -> 6: b alone moves by 10995 lbf


def test_schedule_from_toml_table() -> None:
    table = {
        "crossfade_s": 5.0,
        "events": [
            {"start_s": 0.0, "sea": {"sea_state": 2}},
            {"start_s": 60.0, "sea": {"sea_state": 5, "load_model": "full", "hs_m": 3.0}},
        ],
    }
    schedule = SeaSchedule.from_config(from_mapping(SeaScheduleConfig, table))
    assert schedule.crossfade_s == 5.0
    assert isinstance(schedule.loads[1], FullWaveLoads)
    assert schedule.active(61.0) == 1


@pytest.mark.parametrize(
    ("events", "fade", "match"),
    [
        ([], 10.0, "at least one event"),
        ([(10.0, SeaConfig()), (5.0, SeaConfig())], 1.0, "increase strictly"),
        ([(0.0, SeaConfig()), (5.0, SeaConfig())], 10.0, "shortest gap"),
        ([(0.0, SeaConfig())], -1.0, "crossfade_s"),
    ],
)
def test_schedule_rejects_bad_events(events: list, fade: float, match: str) -> None:
    with pytest.raises(SeaConfigError, match=match):
        SeaSchedule(events, fade)


def test_a_schedule_fades_over_10_s_unless_told() -> None:
    schedule = SeaSchedule([(0.0, SeaConfig(sea_state=1)), (100.0, SeaConfig(sea_state=3))])
    assert schedule.crossfade_s == 10.0
    _, alpha = schedule.weights(np.array([102.5, 110.0]))
    np.testing.assert_allclose(alpha, [0.25, 1.0])


@pytest.mark.parametrize(
    ("events", "fade", "match"),
    [
        ([], 10.0, r"^a sea schedule needs at least one event$"),
        ([(0.0, SeaConfig()), (math.nan, SeaConfig())], 1.0, r"^event start times must be finite"),
        ([(0.0, SeaConfig()), (0.0, SeaConfig())], 0.0, r"^event start times must increase"),
        ([(0.0, SeaConfig())], math.inf, r"^crossfade_s must be finite and >= 0"),
    ],
)
def test_schedule_errors_say_what_is_wrong(events: list, fade: float, match: str) -> None:
    with pytest.raises(SeaConfigError, match=match):
        SeaSchedule(events, fade)


def test_close_events_and_a_fade_as_long_as_the_gap_are_accepted() -> None:
    schedule = SeaSchedule([(0.0, SeaConfig()), (0.5, SeaConfig(sea_state=2))], 0.5)
    assert schedule.active(0.6) == 1
    SeaSchedule([(0.0, SeaConfig()), (10.0, SeaConfig())], 10.0)


def full_pair() -> tuple[SeaSchedule, list[waves.WaveLoads]]:
    """Two full-model seas (the loads depend on x), switched at 100 s with a 10 s fade."""
    cfgs = [
        SeaConfig(sea_state=3, load_model="full", c_m2=0.2),
        SeaConfig(sea_state=5, load_model="full", seed=2, c_m2=0.2),
    ]
    singles = [waves.make_wave_loads(c) for c in cfgs]
    return SeaSchedule([(0.0, cfgs[0]), (100.0, cfgs[1])], 10.0), singles


def test_a_single_sea_schedule_is_that_sea() -> None:
    cfg = SeaConfig(sea_state=4, load_model="full", seed=5, c_m2=0.2)
    schedule, single = SeaSchedule([(30.0, cfg)]), waves.make_wave_loads(cfg)
    x = state(h=12.0, theta=0.03)
    for t in (0.0, 31.7, 500.25):
        assert schedule.load(t, x) == single.load(t, x)
        np.testing.assert_array_equal(schedule(t, x), single(t, x))
        assert schedule.elevation_at(t) == single.elevation_at(t)


@pytest.mark.parametrize("t", [50.0, 100.0, 102.5, 107.5, 110.0, 150.0])
def test_two_full_seas_blend_by_the_fade_weight(t: float) -> None:
    schedule, singles = full_pair()
    x = state(h=8.0, theta=0.04)
    # From 100 s on the second sea, its weight (t - 100) / 10 within [0, 1].
    alpha = 1.0 if t < 100.0 else min((t - 100.0) / 10.0, 1.0)
    k = 0 if t < 100.0 else 1
    expected = alpha * np.array(singles[k].load(t, x))
    v = alpha * singles[k].elevation_at(t)
    if k == 1:
        expected = expected + (1.0 - alpha) * np.array(singles[0].load(t, x))
        v = v + (1.0 - alpha) * singles[0].elevation_at(t)
    np.testing.assert_allclose(schedule.load(t, x), expected, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(schedule(t, x), expected, rtol=1e-12, atol=1e-9)
    assert schedule.elevation_at(t) == pytest.approx(v, rel=1e-12, abs=1e-12)
    assert schedule.active(t) == k


def test_a_one_second_fade_is_a_fade() -> None:
    schedule = SeaSchedule([(0.0, SeaConfig(sea_state=1)), (100.0, SeaConfig(sea_state=6))], 1.0)
    singles = [waves.make_wave_loads(c) for c in (SeaConfig(sea_state=1), SeaConfig(sea_state=6))]
    x = state()
    mid = 0.5 * (np.array(singles[0].load(100.5, x)) + np.array(singles[1].load(100.5, x)))
    np.testing.assert_allclose(schedule.load(100.5, x), mid, rtol=1e-12)
    _, alpha = schedule.weights(np.array([100.5]))
    assert alpha[0] == pytest.approx(0.5)


def test_scalar_and_array_elevations_have_float_types() -> None:
    schedule, _ = full_pair()
    assert isinstance(schedule.elevation_ft(105.0), float)
    assert schedule.elevation_ft(np.array([5.0, 105.0])).dtype == np.float64
    single = waves.make_wave_loads(SeaConfig(sea_state=3))
    assert isinstance(single.elevation_ft(105.0), float)


# --- configuration ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sea_state": 7}, "sea state must be one of"),
        ({"sea_state": -1}, "sea state must be one of"),
        ({"hs_m": -1.0}, "hs_m must be finite and >= 0"),
        ({"sea_state": 3, "hs_m": 2.0}, r"outside sea state 3's band \(0.5, 1.25\]"),
        ({"sea_state": 0, "hs_m": 0.5}, "outside sea state 0"),
        ({"n_components": 0}, "n_components must be >= 1"),
        ({"seed": -3}, "seed"),
        ({"speed_ft_s": -1.0}, "speed_ft_s"),
        ({"heading_deg": float("nan")}, "heading_deg"),
        ({"spectrum": "jonswap"}, "spectrum"),
        ({"load_model": "cfd"}, "load_model"),
    ],
)
def test_bad_config_raises_a_clear_error(kwargs: dict, match: str) -> None:
    with pytest.raises(SeaConfigError, match=match):
        SeaConfig(**kwargs)


def test_config_defaults_and_toml_loading() -> None:
    assert SeaConfig(sea_state=5).significant_height_m == 4.0  # corrected band 2.5-4 m
    assert SeaConfig(sea_state=4, hs_m=2.0).significant_height_m == 2.0
    assert waves.sea_state_band(6) == (4.0, 6.0)
    cfg = from_mapping(SeaConfig, {"sea_state": 6, "spectrum": "standard", "seed": 4})
    assert cfg == SeaConfig(sea_state=6, spectrum="standard", seed=4)
    with pytest.raises(ConfigError, match="sea state must be one of"):
        from_mapping(SeaConfig, {"sea_state": 9})


def test_the_band_edges_of_hs() -> None:
    # Table 2.2's bands are (lo, hi]; sea state 0 is H_s = 0 exactly.
    assert SeaConfig(sea_state=0, hs_m=0.0).significant_height_m == 0.0
    assert SeaConfig(sea_state=1, hs_m=0.05).significant_height_m == 0.05
    assert SeaConfig(sea_state=4, hs_m=2.5).significant_height_m == 2.5
    with pytest.raises(SeaConfigError, match=r"outside sea state 4's band \(1.25, 2.5\]"):
        SeaConfig(sea_state=4, hs_m=1.25)
    with pytest.raises(SeaConfigError, match=r"^c_m2 must be finite, got nan$"):
        SeaConfig(c_m2=math.nan)


# --- scalar paths and memoised values ---------------------------------------------


@settings(max_examples=30, deadline=None)
@given(
    seed=seeds,
    times=st.lists(st.floats(min_value=0.0, max_value=1e4), min_size=1, max_size=12),
    model=st.sampled_from(["affine", "full"]),
)
def test_scalar_elevation_and_loads_equal_a_fresh_numpy_evaluation(
    seed: int, times: list[float], model: str
) -> None:
    """Repeated and interleaved times (RK4's pattern) give what a fresh evaluation gives."""
    cfg = SeaConfig(sea_state=5, seed=seed, load_model=model, c_m2=0.1)  # type: ignore[arg-type]
    loads = waves.make_wave_loads(cfg)
    field = WaveField.from_config(cfg)
    f = field.amplitude_ft * field.omega**2
    k = field.omega**2 / G_FT
    for i, t in enumerate(times + times[::-1]):  # every time asked at least twice
        h, theta = 7.0 * (i % 5), 0.01 * (i % 3)
        arg = field.omega_e * t + field.phase
        v = float(np.sum(field.amplitude_ft * np.sin(arg)))
        assert float(loads.elevation_ft(t)) == pytest.approx(v, rel=1e-12, abs=1e-12)
        assert float(loads.elevation_ft(t)) == float(field.elevation_ft(np.array([t]))[0])
        z, m = loads(t, state(h=h, theta=theta))
        if model == "affine":
            a, b, c, d = THESIS_SUBMARINE.sea_loads[5]
            expected = (a * v + b, c * v + d)
        else:
            fh = f * np.exp(-k * h)
            s, co = float(np.sum(fh * np.sin(arg))), float(np.sum(fh * np.cos(arg)))
            gains = waves.load_gains(cfg.heading_rad, THESIS_SUBMARINE.speed_ft_s)
            z2 = -gains.z2 * s**2
            expected = (gains.z1 * s + z2, gains.m1 * co - 0.1 * 286.0 * theta * z2)
        scale = 1e-9 * (abs(expected[0]) + abs(expected[1]) + 1.0)
        assert z == pytest.approx(expected[0], abs=scale)
        assert m == pytest.approx(expected[1], abs=scale)


@settings(max_examples=30, deadline=None)
@given(t=st.floats(min_value=-20.0, max_value=300.0), fade=st.sampled_from([0.0, 10.0]))
def test_schedule_scalar_elevation_is_the_vectorised_one(t: float, fade: float) -> None:
    schedule, cfgs = _schedule(fade)
    assert float(schedule.elevation_ft(t)) == float(schedule.elevation_ft(np.array([t]))[0])
    # The events start at 0, 100 and 200 s; each fades in linearly over ``fade`` s.
    k = 0 if t < 100.0 else (1 if t < 200.0 else 2)
    alpha = 1.0 if k == 0 or fade == 0.0 else min(max((t - 100.0 * k) / fade, 0.0), 1.0)
    assert schedule.active(t) == k
    x = state(h=5.0)
    singles = [waves.make_wave_loads(c) for c in cfgs]
    blended = alpha * singles[k](t, x)
    if k > 0:
        blended = blended + (1.0 - alpha) * singles[k - 1](t, x)
    np.testing.assert_allclose(schedule(t, x), blended, rtol=1e-12, atol=1e-12)
    vk, valpha = schedule.weights(np.array([t]))
    assert (int(vk[0]), float(valpha[0])) == (k, pytest.approx(alpha, abs=1e-12))
