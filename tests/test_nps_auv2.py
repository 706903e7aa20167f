"""The second vehicle, the NPS AUV II (vehicles/nps_auv2.toml): its file is recomputed from
the cited coefficients (tools.nps_auv2), both processes fly it with its own tuning, and it
meets its scenario's bounds with approach 2 and with the PID baseline."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from autopilot.core import AutopilotConfig
from autopilot.runtime import config_from_mapping
from hil.config import merged
from hil.inprocess import RunRecord, simulate
from hil.runner import run_scenario
from hil.scenario import Scenario, inprocess_spec, load_scenario
from tools import nps_auv2
from tools import telemetry as tm
from tools.metrics import wave_band_cutoff_hz
from vehicles import THESIS_SUBMARINE, load_vehicle

REPO = Path(__file__).resolve().parents[1]
AUV = load_vehicle("nps_auv2")


def test_the_file_holds_the_linearisation_of_the_cited_coefficients() -> None:
    derived = nps_auv2.coefficients()
    for name, value in derived.items():
        assert getattr(AUV.coefficients, name) == pytest.approx(value, rel=1e-5), name
    hull = nps_auv2.hull()
    assert AUV.speed_ft_s == pytest.approx(hull["speed_ft_s"], rel=1e-5)
    assert AUV.hull_length_ft == pytest.approx(hull["hull_length_ft"], rel=1e-5)
    assert AUV.displacement_ft3 == pytest.approx(hull["displacement_ft3"], rel=1e-5)
    assert AUV.wave_load_constants.rho_slug_ft3 == pytest.approx(hull["rho_slug_ft3"], rel=1e-5)
    assert AUV.planes.limit_deg == nps_auv2.PLANE_LIMIT_DEG


def test_the_mass_matrix_is_the_one_npsauv_m_inverts() -> None:
    # npsauv.m's xdot rows print the inverse mass matrix: w' = 4.315e-5 Z - 2.357e-6 M,
    # q' = -2.357e-6 Z + 2.049e-5 M (its 6x6 inverse; the surge coupling through z_G is
    # below its printed digits here).
    inverse = np.linalg.inv(nps_auv2.mass_matrix())
    printed = np.array([[4.315e-5, -2.357e-6], [-2.357e-6, 2.049e-5]])
    np.testing.assert_allclose(inverse, printed, rtol=2e-3)


def test_the_derived_model_is_a_stable_hull_with_planes_that_steer_both_channels() -> None:
    eig = np.linalg.eigvals(AUV.A)
    assert np.all(eig.real < 0)  # open-loop stable: pitch restoring z_G W, heave damping
    assert abs(np.linalg.det(AUV.B[:2, :2])) > 1e-3  # B_n of (5.1) invertible
    # The tank is at the centre of gravity, as the thesis's (one slug weighs g lbf).
    np.testing.assert_allclose(AUV.B[:2, 2] / AUV.R[:2, 0], [32.174, 32.174], rtol=1e-3)


def test_the_sea_loads_are_the_thesis_table_scaled_to_this_hull() -> None:
    scaled = nps_auv2.scaled_sea_loads(AUV)
    assert set(scaled) == set(AUV.sea_loads) == set(range(1, 7))
    for code, abcd in scaled.items():
        np.testing.assert_allclose(AUV.sea_loads[code], abcd, rtol=1e-3, err_msg=str(code))
    # The scale is the hull's: 2.5e-3 of the thesis's displacement, so loads ~ 1e-3 times.
    assert 1e-3 < AUV.sea_loads[6][1] / THESIS_SUBMARINE.sea_loads[6][1] < 4e-3


def test_the_tuning_follows_its_rules_on_this_vehicles_matrices() -> None:
    config = config_from_mapping({"core": {"vehicle": "nps_auv2"}}).core
    smc, b, limit = config.control.smc, AUV.B, AUV.plane_limit_rad
    heave = (abs(b[0, 0]) + abs(b[0, 1])) * limit
    pitch = abs(b[1, 1]) * limit
    np.testing.assert_allclose(smc.k_nom, [heave / 5, pitch / 5], rtol=2e-3)
    np.testing.assert_allclose(smc.allocation_weights, [1 / heave, 3 / pitch], rtol=2e-3)
    np.testing.assert_allclose(np.divide(smc.k_nom, smc.phi), [0.5, 0.5])
    tau = AUV.planes.time_constant_s
    assert config.control.pid.actuator_time_constant_s == pytest.approx(tau, rel=1e-5)
    assert config.trim.limit_slug == AUV.tank.limit_slug
    # Pure heave at zero pitch: the guidance asks less than the planes can give.
    w_per_plane = np.linalg.solve(b[:2, :2], -AUV.A[:2, 0])
    assert config.guidance.max_speed_ft_s < limit / np.abs(w_per_plane).max()
    # The thesis submarine keeps the code's defaults.
    assert config_from_mapping({}).core.control == AutopilotConfig().control


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(REPO / "scenarios" / "auv_ss4_dive.toml")


def _with(scenario: Scenario, core: dict) -> Scenario:
    return dataclasses.replace(scenario, autopilot=merged(dict(scenario.autopilot), {"core": core}))


def _metrics(scenario: Scenario, rec: RunRecord) -> dict[str, float | bool]:
    cutoff = wave_band_cutoff_hz(scenario.trim_sea_state(), scenario.run.rate_hz, AUV.speed_ft_s)
    return rec.metrics(settle_s=scenario.run.settle_s, hf_cutoff_hz=cutoff)


def test_both_sides_take_the_scenarios_vehicle_and_its_tuning(scenario: Scenario) -> None:
    spec = inprocess_spec(scenario)
    assert spec.plant.vehicle == spec.autopilot.vehicle == "nps_auv2"
    assert spec.plant.truth_vehicle() is AUV and spec.autopilot.design is AUV
    assert spec.autopilot.control.smc.lambda_diag == (0.1, 0.2)  # the vehicle's [tuning]
    assert spec.plant.initial_tank_slug == pytest.approx(0.2847, rel=1e-3)  # its sea state 4
    # A scenario's own key wins over the vehicle's tuning.
    own = inprocess_spec(_with(scenario, {"control": {"smc": {"lambda_diag": [0.2, 0.3]}}}))
    assert own.autopilot.control.smc.lambda_diag == (0.2, 0.3)
    assert own.autopilot.control.smc.k_nom == spec.autopilot.control.smc.k_nom


@pytest.mark.untraced
def test_approach2_flies_the_auv_dive_within_its_scenarios_bounds(scenario: Scenario) -> None:
    rec = simulate(inprocess_spec(scenario))
    m = _metrics(scenario, rec)
    # The tracking bounds (the counts of texts and failsafes are the HIL run's).
    tracking = [e for e in scenario.expect if e.metric in m]
    assert {e.metric for e in tracking} >= {"max_depth_error_ft", "plane_saturation_pct"}
    failures = [why for e in tracking if (why := e.check(m[e.metric])) is not None]
    assert not failures, failures
    assert m["submerged_after_settle"] is True
    assert abs(rec.state[-1, 3] - 20.0) < 0.11  # at the target depth


@pytest.mark.untraced
def test_pid_flies_the_auv_dive_with_its_own_tuning(scenario: Scenario) -> None:
    # Stated bounds: 1.25 x what this branch measured in process (0.147 ft, 0.977 deg).
    rec = simulate(inprocess_spec(_with(scenario, {"control": {"kind": "pid"}})))
    m = _metrics(scenario, rec)
    assert m["max_depth_error_ft"] < 0.19
    assert m["max_pitch_error_deg"] < 1.3
    assert m["plane_saturation_pct"] == 0.0


@pytest.mark.untraced
def test_the_thesis_tuning_does_not_fly_this_hull(scenario: Scenario) -> None:
    """Why the vehicle has its own tuning: the thesis submarine's wave filter (0.75 encounter
    periods) in the loop of this faster hull loses the dive (measured: the SMC diverges)."""
    rec = simulate(
        inprocess_spec(_with(scenario, {"control": {"smc": {"wave_filter_periods": 0.75}}}))
    )
    assert _metrics(scenario, rec)["max_depth_error_ft"] > 10 * 0.11


@pytest.mark.untraced
def test_lockstep_hil_flies_the_auv_as_in_process(
    scenario: Scenario, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """Both processes over real sockets, 20 s holding 20 ft at sea state 4: the plant
    simulates the AUV and the autopilot process designs on it (a thesis design model
    would not track the in-process run)."""
    plant = {**scenario.plant, "initial_depth_ft": 20.0}
    run = dataclasses.replace(scenario.run, duration_s=20.0, settle_s=0.0)
    short = dataclasses.replace(scenario, run=run, plant=plant, expect=())
    out = tmp_path_factory.mktemp("auv")
    assert run_scenario(short, out).ok
    truth = tm.load_run(out).truth
    rec = simulate(inprocess_spec(short))
    n = min(len(truth), len(rec.t))
    assert n >= 999
    hil = np.array([[r.depth_ft, r.theta_rad] for r in truth[:n]])
    # The HIL path quantises plane angles to 0.01 deg (CAN) and sensors to float32.
    np.testing.assert_allclose(hil[:, 0], rec.state[:n, 3], atol=0.02)
    np.testing.assert_allclose(hil[:, 1], rec.state[:n, 2], atol=np.radians(0.05))
    assert np.abs(hil[:, 0] - 20.0).max() < 0.11


def test_fly_sets_the_controller_and_the_operators_sea_state(scenario: Scenario) -> None:
    from tools.fly import variant

    spec = inprocess_spec(variant(scenario, "lqi", 6))
    assert spec.autopilot.control.kind == "lqi"
    assert spec.autopilot.trim.sea_state == 6
    assert spec.plant.sea.events[0].sea.sea_state == 6
    assert spec.autopilot.control.smc.lambda_diag == (0.1, 0.2)  # still the AUV's tuning
