"""tools.scene: the drawn boat and the sea surface along it."""

from __future__ import annotations

import numpy as np
import pytest

from plant_sim.plant import Plant
from plant_sim.runtime import load_plant_config
from tools import scene

SEA6 = {"initial_depth_ft": 30.0, "sea": {"sea_state": 6, "seed": 3, "load_model": "affine"}}


def test_the_surface_at_the_hull_is_the_elevation_the_plant_meets() -> None:
    eta = scene.sea_along_hull(SEA6)
    assert eta is not None
    plant = Plant(load_plant_config(SEA6))
    for t in (0.0, 3.7, 125.0):
        assert eta(t, np.array([0.0]))[0] == pytest.approx(
            float(plant.sea.elevation_ft(t)), abs=1e-9
        )


def test_head_seas_travel_aft_along_the_hull() -> None:
    """What the bow meets now, the mid-length meets later (each component at its own
    encounter phase speed): the field ahead leads the field at 0, not a frozen line."""
    eta = scene.sea_along_hull(SEA6)
    assert eta is not None
    x = scene.surface_x_ft()
    profile = eta(50.0, x)
    assert np.ptp(profile) > 1.0  # sea state 6: feet of relief along the hull
    # One component alone: its crest moves aft at w_e / k.
    plant = Plant(load_plant_config(SEA6))
    field = plant.sea.loads[0].field  # type: ignore[attr-defined]
    k, we = field.wavenumber_per_ft, field.omega_e
    dx = 10.0
    arg_ahead = we * 50.0 + field.phase + k * dx
    arg_later = we * (50.0 + dx * k / we) + field.phase
    np.testing.assert_allclose(np.sin(arg_ahead), np.sin(arg_later), atol=1e-9)
    shifted = eta(50.0, np.array([dx]))[0]
    assert shifted == pytest.approx(float(np.sin(arg_ahead) @ field.amplitude_ft), abs=1e-9)


def test_beam_seas_are_level_along_the_hull() -> None:
    beam = {"sea": {"sea_state": 4, "seed": 1, "heading_deg": 90.0}}
    eta = scene.sea_along_hull(beam)
    assert eta is not None
    values = eta(10.0, scene.surface_x_ft())
    np.testing.assert_allclose(values, values[0], atol=1e-9)


def test_no_sea_configured_is_none() -> None:
    assert scene.sea_along_hull(None) is None
    assert scene.sea_along_hull({}) is None


def test_the_hull_has_the_thesis_volume() -> None:
    v, f = scene.hull_mesh(scene.HullShape())
    volume = abs(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum()) / 6
    assert volume == pytest.approx(scene.DISPLACEMENT_FT3, rel=0.02)
    assert scene.hull_radius_ft() == pytest.approx(10.22, abs=0.01)


def test_planes_lean_the_way_they_push() -> None:
    # Bow: positive angle pushes the hull down (B[w, bow] > 0): leading edge down (+y turn).
    q = scene.plane_quaternions("bow", np.radians([10.0]))[0]
    assert q[1] > 0
    q = scene.plane_quaternions("stern", np.radians([10.0]))[0]
    assert q[1] < 0
