"""The stick mapping, deadband, expo and plane mix of autopilot.pilot_input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from autopilot.guidance import braking_speed
from autopilot.pilot_input import (
    AXIS_UNUSED,
    PilotInputConfig,
    PlaneMix,
    Sticks,
    climb_lead_ft,
    shape,
    sticks_from_manual_control,
)
from vehicles import THESIS_SUBMARINE

MIX = PlaneMix(THESIS_SUBMARINE)
HEAVE_ACCEL_FULL = MIX.heave_accel_full
PITCH_ACCEL_FULL = MIX.pitch_accel_full

LINEAR = PilotInputConfig(deadzone=0.0, expo=0.0)


def test_ardusub_axes_and_ranges() -> None:
    assert sticks_from_manual_control(0, 500, 0, 0, LINEAR) == Sticks(0.0, 0.0)
    assert sticks_from_manual_control(0, 1000, 0, 0, LINEAR) == Sticks(1.0, 0.0)
    assert sticks_from_manual_control(0, 0, 0, 0, LINEAR) == Sticks(-1.0, 0.0)
    assert sticks_from_manual_control(1000, 500, 0, 0, LINEAR) == Sticks(0.0, 1.0)
    # The pitch extension (bit 0) takes s instead of x.
    assert sticks_from_manual_control(1000, 500, -500, 1, LINEAR) == Sticks(0.0, -0.5)
    # Out of range: clipped; INT16_MAX: the axis is not in use.
    assert sticks_from_manual_control(-5000, 2000, 0, 0, LINEAR) == Sticks(1.0, -1.0)
    assert sticks_from_manual_control(AXIS_UNUSED, AXIS_UNUSED, 0, 0, LINEAR) == Sticks()


def test_deadband_rescales_and_expo_is_ardupilots_curve() -> None:
    assert shape(0.05, 0.05, 0.0) == 0.0
    assert shape(1.0, 0.05, 0.0) == 1.0
    assert shape(-0.525, 0.05, 0.0) == pytest.approx(-0.5)
    assert shape(0.5, 0.0, 1.0) == pytest.approx(0.125)
    assert shape(0.5, 0.0, 0.3) == pytest.approx(0.7 * 0.5 + 0.3 * 0.125)


@given(st.floats(-1.0, 1.0), st.floats(0.0, 0.5), st.floats(0.0, 1.0))
def test_shape_is_odd_monotone_and_bounded(v: float, dz: float, expo: float) -> None:
    out = shape(v, dz, expo)
    assert -1.0 <= out <= 1.0
    assert shape(-v, dz, expo) == -out
    assert shape(min(1.0, v + 0.01), dz, expo) >= out - 1e-12


def test_plane_mix_decouples_heave_and_pitch() -> None:
    b = THESIS_SUBMARINE.B[:2, :2]
    w_dot, q_dot = b @ MIX.manual(Sticks(heave=1.0))
    assert w_dot == pytest.approx(-HEAVE_ACCEL_FULL) and abs(q_dot) < 1e-12
    w_dot, q_dot = b @ MIX.manual(Sticks(pitch=1.0))
    assert q_dot == pytest.approx(-PITCH_ACCEL_FULL) and abs(w_dot) < 1e-12
    # Full single-axis stick puts one plane at its limit, no further.
    for sticks in (Sticks(heave=1.0), Sticks(pitch=-1.0)):
        assert np.max(np.abs(MIX.manual(sticks))) == pytest.approx(THESIS_SUBMARINE.plane_limit_rad)
    assert np.all(np.abs(MIX.planes(1.0, 1.0)) <= THESIS_SUBMARINE.plane_limit_rad)


@given(st.floats(0.0, 5.0))
def test_climb_lead_inverts_the_braking_law(rate: float) -> None:
    a, braking, gain = 0.005, 0.8, 0.2
    lead = climb_lead_ft(rate, a, braking, gain)
    assert braking_speed(lead, braking * a, gain) == pytest.approx(rate, rel=1e-9, abs=1e-12)


def test_config_is_validated() -> None:
    for bad in ({"deadzone": 1.0}, {"expo": -0.1}, {"pitch_hold_hz": 0.0}, {"expo": math.nan}):
        with pytest.raises(ValueError):
            PilotInputConfig(**bad)


def test_pitch_hold_levels_the_design_model() -> None:
    """STABILIZE on (2.4) from 2 deg nose up, no pilot input: level within 0.05 deg in
    60 s, and the planes never beyond their limit."""
    a, b = THESIS_SUBMARINE.A, THESIS_SUBMARINE.B[:, :2]
    x, dt, config = np.array([0.0, 0.0, math.radians(2.0)]), 0.02, PilotInputConfig()
    for _ in range(round(60.0 / dt)):
        u = MIX.pitch_hold(Sticks(), float(x[2]), float(x[1]), config)
        assert np.all(np.abs(u) <= THESIS_SUBMARINE.plane_limit_rad)
        x = x + dt * (a @ x + b @ u)
    assert abs(math.degrees(x[2])) < 0.05
