"""Model error: a plant whose truth differs from the autopilot's nominal description."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.config import ConfigError
from hil.inprocess import SimulationSpec, simulate
from hil.runner import summarize
from hil.scenario import inprocess_spec, load_scenario
from plant_sim.plant import Plant, PlantConfig
from plant_sim.runtime import load_plant_config
from vehicles import THESIS_SUBMARINE
from vehicles.model_error import FT_S_PER_KNOT, ModelError, apply_model_error

ROOT = Path(__file__).resolve().parents[1]


def _truth(table: dict) -> PlantConfig:
    return load_plant_config({"model_error": table})


def test_each_kind_of_term_changes_the_truth_as_documented() -> None:
    nominal = THESIS_SUBMARINE.coefficients
    v = _truth(
        {
            "Z_w": {"scale": 1.2},
            "heave_mass": {"scale": 1.25},
            "pitch_restoring": {"scale": 0.7},
            "plane_effectiveness": {"scale": 0.75},
        }
    ).truth_vehicle()
    c = v.coefficients
    assert c.Z_w == pytest.approx(nominal.Z_w * 1.2 / 1.25)
    assert c.Z_tank == pytest.approx(nominal.Z_tank / 1.25)
    assert c.M_theta == pytest.approx(nominal.M_theta * 0.7)
    assert c.M_q == nominal.M_q
    assert c.Z_bow == pytest.approx(nominal.Z_bow * 0.75 / 1.25)
    assert c.M_stern == pytest.approx(nominal.M_stern * 0.75)
    fast = _truth({"U_kn": {"offset": 2.0}}).truth_vehicle()
    ratio = fast.speed_ft_s / THESIS_SUBMARINE.speed_ft_s
    assert fast.speed_ft_s == pytest.approx(THESIS_SUBMARINE.speed_ft_s + 2 * FT_S_PER_KNOT)
    assert fast.coefficients.Z_w == pytest.approx(nominal.Z_w * ratio)
    assert fast.coefficients.M_bow == pytest.approx(nominal.M_bow * ratio**2)
    assert fast.coefficients.M_theta == nominal.M_theta
    # The nominal description, the autopilot's, is untouched.
    assert THESIS_SUBMARINE.coefficients == nominal
    assert apply_model_error(THESIS_SUBMARINE, ModelError()) is THESIS_SUBMARINE


def test_a_model_error_changes_the_simulated_truth() -> None:
    def run(config: PlantConfig) -> np.ndarray:
        plant = Plant(config)
        for _ in range(100):
            plant.advance([0.1, -0.1, 0.0], 0.1)
        return plant.x

    nominal = run(PlantConfig())
    assert np.array_equal(run(load_plant_config({})), nominal)
    for table in (
        {"M_theta": {"scale": 0.7}},
        {"plane_effectiveness": {"scale": 0.75}},
        {"U_kn": {"offset": -2.0}},
        {"servo_lag": {"scale": 2.0}},
    ):
        changed = run(_truth(table))
        assert not np.allclose(changed, nominal, rtol=1e-3), table
    lagging = Plant(_truth({"servo_lag": {"scale": 2.0}}))
    assert lagging.actuators.bow.config.time_constant_s == pytest.approx(
        2 * THESIS_SUBMARINE.planes.time_constant_s
    )
    fast = Plant(_truth({"U_kn": {"offset": 2.0}}))
    assert fast.hull.speed_ft_s == fast.vehicle.speed_ft_s > THESIS_SUBMARINE.speed_ft_s
    # The sea gives no speed: it is met at the truth's.
    assert fast.config.sea.events[0].sea.speed_ft_s is None
    assert fast.sea_config.events[0].sea.speed_ft_s == pytest.approx(fast.vehicle.speed_ft_s)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"Z_ww": {"scale": 1.2}}, r"plant\.model_error: unknown model error key\(s\) \['Z_ww'\]"),
        ({"Z_w": {"factor": 1.2}}, r"plant\.model_error\.Z_w: unknown key\(s\) \['factor'\]"),
        ({"Z_w": 1.2}, r"plant\.model_error\.Z_w: expected a table"),
        ({"heave_mass": {"scale": 0.0}}, r"heave_mass must leave a positive inertia"),
        ({"U_kn": {"offset": -6.0}}, r"U_kn leaves a speed of"),
    ],
)
def test_a_bad_model_error_is_a_one_line_error_naming_the_key(table: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        _truth(table)
    assert "\n" not in str(info.value)


def _scenario(tmp_path: Path, model_error: str) -> Path:
    path = tmp_path / "err.toml"
    path.write_text(
        'name = "err"\n[run]\nduration_s = 20.0\n'
        "[plant]\ninitial_depth_ft = 30.0\n"
        '[plant.sea]\nsea_state = 4\n[autopilot.core.control]\nkind = "approach2"\n'
        f"[plant.model_error]\n{model_error}\n"
    )
    return path


def test_the_scenario_refuses_an_unknown_key_and_the_summary_records_the_error(
    tmp_path: Path,
) -> None:
    with pytest.raises(ConfigError, match=r"err\.toml: \[plant\.model_error\]: .*\['Zw'\]"):
        load_scenario(_scenario(tmp_path, "Zw = { scale = 1.2 }"))
    scenario = load_scenario(_scenario(tmp_path, "Z_w = { scale = 1.2 }\nU_kn = { offset = 2 }"))
    spec = inprocess_spec(scenario)
    assert spec.plant.model_error == scenario.model_error()
    assert spec.plant.truth_vehicle().coefficients.Z_w != THESIS_SUBMARINE.coefficients.Z_w
    summary = summarize(scenario, tmp_path, {})
    assert summary["vehicle"] == "thesis_submarine"
    assert summary["model_error"] == {
        "U_kn": {"scale": 1.0, "offset": 2.0},
        "Z_w": {"scale": 1.2, "offset": 0.0},
    }
    # In process, the autopilot keeps its nominal model and flies the perturbed truth.
    nominal_spec = inprocess_spec(load_scenario(_scenario(tmp_path, "")))
    assert nominal_spec.autopilot == spec.autopilot
    record = simulate(SimulationSpec(spec.plant, spec.autopilot, duration_s=2.0))
    nominal = simulate(SimulationSpec(nominal_spec.plant, spec.autopilot, duration_s=2.0))
    assert not np.array_equal(record.state, nominal.state)
