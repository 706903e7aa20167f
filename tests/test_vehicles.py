"""The vehicle description (vehicles/): the file, its loader, and who reads it."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot import vehicle as design
from autopilot.core import AutopilotConfig, DepthAutopilot
from hil.config import ConfigError, load_toml
from plant_sim.actuators import ServoConfig
from plant_sim.plant import Plant, PlantConfig
from plant_sim.submarine import Submarine
from vehicles import THESIS_SUBMARINE, load_vehicle
from vehicles.description import VEHICLE_DIR, vehicle_from_mapping


def test_the_thesis_vehicle_holds_the_printed_numbers_of_2_4() -> None:
    v = THESIS_SUBMARINE
    # (2.4) as printed: w' and Q' rows.
    np.testing.assert_array_equal(
        v.A, [[-2.45313e-2, 1.5174, 1.62e-2], [3.3720e-4, -7.71345e-2, -0.003975], [0, 1, 0]]
    )
    np.testing.assert_array_equal(
        v.B,
        [[4.6192185e-2, -7.9592688e-2, 9.8e-5], [4.79688e-4, -2.184535e-3, -7.14e-8], [0, 0, 0]],
    )
    np.testing.assert_array_equal(v.R, [[3.06e-6, -2.2e-9], [-2.20e-9, 5.42e-10], [0, 0]])
    assert v.speed_ft_s == 8.43
    assert v.planes.time_constant_s == pytest.approx(0.8186, abs=1e-4)
    assert v.sea_loads[6] == (-47000.0, -11000.0, 3.70e6, 2.80e5)
    assert not v.A.flags.writeable


@pytest.mark.parametrize("name", ["thesis_submarine", "nps_auv2"])
def test_both_processes_read_the_same_description(name: str) -> None:
    v = load_vehicle(name)
    plant = Plant(PlantConfig(vehicle=name))
    np.testing.assert_array_equal(plant.hull.A, v.A)
    np.testing.assert_array_equal(plant.hull.B, v.B)
    assert plant.hull.speed_ft_s == v.speed_ft_s
    assert plant.actuators.bow.config.time_constant_s == v.planes.time_constant_s
    assert plant.actuators.stern.limit_rad == pytest.approx(v.plane_limit_rad)
    assert plant.actuators.pump.config.limit_slug == v.tank.limit_slug
    core = DepthAutopilot(AutopilotConfig(vehicle=name))
    assert core.design is v
    np.testing.assert_array_equal(design.full_model(core.design).A, v.A)
    assert core.controller.inner.limits.upper.tolist() == [v.plane_limit_rad] * 2  # type: ignore[attr-defined]


def test_the_defaults_of_the_devices_are_the_thesis_vehicles() -> None:
    assert ServoConfig().time_constant_s == THESIS_SUBMARINE.planes.time_constant_s
    assert np.deg2rad(ServoConfig().limit_deg) == pytest.approx(THESIS_SUBMARINE.plane_limit_rad)
    assert Submarine().speed_ft_s == THESIS_SUBMARINE.speed_ft_s


def test_an_unknown_key_or_vehicle_is_an_error_naming_it() -> None:
    data = load_toml(VEHICLE_DIR / "thesis_submarine.toml")
    with pytest.raises(ConfigError, match=r"coefficients.*\['Z_ww'\]"):
        vehicle_from_mapping({**data, "coefficients": {**data["coefficients"], "Z_ww": 1.0}})
    with pytest.raises(ConfigError, match="sea state '7'"):
        vehicle_from_mapping({**data, "sea_loads": {"7": [0, 0, 0, 0]}})
    with pytest.raises(ConfigError, match=r"unknown vehicle 'nautilus'.*thesis_submarine"):
        load_vehicle("nautilus")
