"""Auxiliary-tank trim: a priori from the sea state, or adaptive from the disturbance mean."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot import vehicle
from autopilot.trim import Trim, TrimConfig, a_priori_tank
from vehicles import THESIS_SUBMARINE


def test_a_priori_cancels_the_mean_heave_load() -> None:
    for ss in range(1, 7):
        me = a_priori_tank(ss, THESIS_SUBMARINE)
        heave = (
            THESIS_SUBMARINE.R[0] @ vehicle.mean_wave_load(THESIS_SUBMARINE, ss)
            + THESIS_SUBMARINE.B[0, 2] * me
        )
        assert heave == pytest.approx(0.0, abs=1e-12)
    assert a_priori_tank(0, THESIS_SUBMARINE) == 0.0
    # Sea state 6: the mean suction needs about 350 slug (~11,000 lbf of water).
    assert 300.0 < a_priori_tank(6, THESIS_SUBMARINE) < 400.0


def test_none_mode_never_moves() -> None:
    t = Trim(TrimConfig(mode="none", sea_state=6), THESIS_SUBMARINE)
    assert t.command == 0.0
    assert t.update(-0.03, 0.1) == 0.0


def test_adaptive_integrates_the_net_load_away_and_ignores_the_wave_band() -> None:
    # Closed loop with the tank: the net load is the mean suction plus the tank's weight.
    t = Trim(TrimConfig(mode="adaptive", sea_state=0, time_constant_s=300.0), THESIS_SUBMARINE)
    gain = THESIS_SUBMARINE.B[0, 2]
    suction = -0.02  # ft/s^2
    dt = 0.1
    for k in range(int(3000 / dt)):
        wave = 0.05 * math.sin(0.6 * k * dt)
        t.update(suction + gain * t.command + wave, dt)
    assert t.command == pytest.approx(-suction / gain, rel=0.03)


def test_adaptive_ignores_missing_estimates_and_respects_limits() -> None:
    t = Trim(TrimConfig(mode="adaptive", limit_slug=100.0, time_constant_s=1.0), THESIS_SUBMARINE)
    before = t.command
    assert t.update(None, 0.1) == before
    assert t.update(float("nan"), 0.1) == before
    for _ in range(1000):
        t.update(-1.0, 0.1)
    assert t.command == 100.0


@pytest.mark.parametrize(
    "kw", [{"mode": "auto"}, {"sea_state": 7}, {"time_constant_s": 0.0}, {"limit_slug": -1.0}]
)
def test_invalid_config(kw: dict) -> None:
    with pytest.raises(ValueError):
        TrimConfig(**kw)


def test_limit_clips_a_priori() -> None:
    assert Trim(TrimConfig(sea_state=6, limit_slug=100.0), THESIS_SUBMARINE).command == 100.0
    assert np.isfinite(Trim(TrimConfig(sea_state=6), THESIS_SUBMARINE).command)
