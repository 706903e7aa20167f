"""The assembled plant: hull + sea + actuators + sensors + scheduled faults."""

from __future__ import annotations

import numpy as np
import pytest

from plant_sim.events import ScheduledEvent
from plant_sim.plant import Plant, PlantConfig
from plant_sim.sensors import sensor_preset
from plant_sim.submarine import H
from plant_sim.waves import SeaConfig, SeaEvent, SeaScheduleConfig
from vehicles import THESIS_SUBMARINE


def _sea(state: int, seed: int = 0) -> SeaScheduleConfig:
    return SeaScheduleConfig(events=(SeaEvent(0.0, SeaConfig(sea_state=state, seed=seed)),))


def test_same_config_same_run() -> None:
    cfg = PlantConfig(sea=_sea(6, seed=3), sensors=sensor_preset("realistic"))
    a, b = Plant(cfg), Plant(cfg)
    for _ in range(200):
        a.advance([0.1, -0.05, 0.0], 0.1)
        b.advance([0.1, -0.05, 0.0], 0.1)
    np.testing.assert_array_equal(a.truth().state, b.truth().state)
    assert a.sense() == b.sense()


def test_time_advances_in_whole_steps() -> None:
    p = Plant(PlantConfig(dt_s=0.02))
    for _ in range(500):
        p.advance([0, 0, 0], 0.1)
    assert p.t == pytest.approx(50.0, abs=1e-12)


def test_sea_state_6_suction_pulls_an_untrimmed_hull_to_the_surface() -> None:
    p = Plant(PlantConfig(initial_depth_ft=10.0, sea=_sea(6)))
    for _ in range(3000):
        p.advance([0, 0, 0], 0.1)
    assert p.truth().at_surface


def test_a_priori_tank_holds_the_hull_against_mean_suction() -> None:
    # M_e cancelling Table 2.3's b at sea state 6: -R[0] d_mean / B[0, 2].
    from autopilot import vehicle

    d = vehicle.mean_wave_load(THESIS_SUBMARINE, 6)
    tank = -float(THESIS_SUBMARINE.R[0] @ d) / THESIS_SUBMARINE.B[0, 2]
    p = Plant(PlantConfig(initial_depth_ft=30.0, initial_tank_slug=tank, sea=_sea(6)))
    trimmed = Plant(PlantConfig(initial_depth_ft=30.0, sea=_sea(6)))
    for _ in range(600):
        p.advance([0, 0, tank], 0.1)
        trimmed.advance([0, 0, 0], 0.1)
    assert abs(p.truth().state[H] - 30.0) < abs(trimmed.truth().state[H] - 30.0)


def test_bow_jam_takes_effect_at_its_start_and_is_reported() -> None:
    jam = ScheduledEvent(start_s=5.0, end_s=8.0, target="bow", kind="jam", value=np.deg2rad(10.0))
    p = Plant(PlantConfig(faults=(jam,)))
    started = ended = None
    for _ in range(100):
        for tr in p.advance([0.0, 0.0, 0.0], 0.1):
            if tr.action == "start":
                started = tr.time_s
            else:
                ended = tr.time_s
        if 5.2 <= p.t <= 7.9:
            assert p.truth().actuators[0] == pytest.approx(np.deg2rad(10.0))
    assert started == pytest.approx(5.0, abs=0.021)
    assert ended == pytest.approx(8.0, abs=0.021)
    # Released, the plane returns toward the zero command.
    assert abs(p.truth().actuators[0]) < np.deg2rad(1.0)


def test_invalid_step() -> None:
    with pytest.raises(ValueError, match="dt_s"):
        PlantConfig(dt_s=0.0)
