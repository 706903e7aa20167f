"""Chapter 5's controllers in the autopilot core, on the simulated plant (short scenarios)."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot import vehicle
from autopilot.controller import Reference
from autopilot.core import AutopilotConfig, DepthAutopilot
from autopilot.depth_control import (
    CONTROLLER_KINDS,
    DepthControlConfig,
    SubmarineSMCConfig,
    build_depth_controller,
    pitch_compensated_reference,
)
from autopilot.estimator import EstimatorConfig
from autopilot.trim import TrimConfig
from hil.inprocess import DepthCommand, SimulationSpec, simulate
from plant_sim.plant import PlantConfig
from plant_sim.sensors import SensorReading
from plant_sim.waves import SeaConfig, SeaEvent, SeaScheduleConfig
from vehicles import THESIS_SUBMARINE

U = THESIS_SUBMARINE.speed_ft_s


def _calm_step(kind: str) -> SimulationSpec:
    return SimulationSpec(
        plant=PlantConfig(initial_depth_ft=30.0),
        autopilot=AutopilotConfig(
            rate_hz=10.0,
            control=DepthControlConfig(kind=kind),  # type: ignore[arg-type]
            estimator=EstimatorConfig(kind="pass_through"),
            trim=TrimConfig(mode="none"),
        ),
        duration_s=240.0,
        commands=(DepthCommand(5.0, 35.0),),
    )


#: Calm-water 30 -> 35 ft step (``_calm_step``), what each controller achieves, measured
#: (PYTHONPATH=. python: simulate(_calm_step(kind)) per kind), and the bounds below at 3x
#: of it, so a tenfold regression fails: [depth error over the last 20 s (ft), pitch
#: over the run (deg), pitch over the last 20 s (deg), servo travel over the last 20 s
#: (peak to peak of the measured plane angles, deg)].
CALM_MEASURED: dict[str, tuple[float, float, float, float]] = {
    "standard_smc": (1.06e-3, 9.1e-3, 2.6e-4, 6.4e-3),
    "approach1": (1.06e-3, 1.11e-2, 2.6e-4, 6.4e-3),
    "approach2": (2.8e-6, 1.15e-2, 2.3e-6, 3.7e-2),
    "self_tuning": (6.4e-5, 1.99e-2, 8.2e-5, 6.6e-3),
    "pid": (3.95e-2, 2.95, 2.8e-2, 5.4e-2),
    "lqi": (2.5e-6, 3.7e-3, 2.2e-6, 3.9e-3),
}


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
def test_calm_water_depth_change_converges_within_the_plane_limits(kind: str) -> None:
    rec = simulate(_calm_step(kind))
    depth = rec.state[:, vehicle.H]
    pitch_deg = np.degrees(rec.state[:, vehicle.THETA])
    depth_tail, pitch_max, pitch_tail, travel = (3.0 * v for v in CALM_MEASURED[kind])
    # Settled: the last 20 s stay on the target, level, with the planes at rest.
    tail = rec.t > rec.t[-1] - 20.0
    assert np.max(np.abs(depth[tail] - 35.0)) < depth_tail, f"{kind} ends off 35 ft"
    assert np.max(np.abs(pitch_deg)) < pitch_max
    assert np.max(np.abs(pitch_deg[tail])) < pitch_tail
    servos_deg = np.degrees(rec.actuators[tail, :2])
    assert np.all(np.ptp(servos_deg, axis=0) < travel), np.ptp(servos_deg, axis=0)
    assert np.all(np.abs(rec.planes_cmd_rad) <= THESIS_SUBMARINE.plane_limit_rad + 1e-12)


@pytest.mark.untraced
@pytest.mark.parametrize("kind", ["approach1", "approach2"])
def test_reconfiguration_switches_on_with_the_sea_and_off_when_it_goes(kind: str) -> None:
    # Calm, then sea state 4 from 60 s to 150 s, then calm again.
    sea = SeaScheduleConfig(
        events=(
            SeaEvent(0.0, SeaConfig(sea_state=0)),
            SeaEvent(60.0, SeaConfig(sea_state=4, seed=2)),
            SeaEvent(150.0, SeaConfig(sea_state=0)),
        ),
        crossfade_s=5.0,
    )
    spec = SimulationSpec(
        plant=PlantConfig(initial_depth_ft=30.0, sea=sea),
        autopilot=AutopilotConfig(
            rate_hz=10.0,
            control=DepthControlConfig(kind=kind),  # type: ignore[arg-type]
            estimator=EstimatorConfig(kind="pass_through"),
            trim=TrimConfig(mode="none", sea_state=4),
        ),
        duration_s=400.0,
    )
    rec = simulate(spec)
    fault = rec.telemetry["fault"]

    def share(a: float, b: float) -> float:
        return float(np.mean(fault[(rec.t >= a) & (rec.t < b)]))

    assert share(0.0, 60.0) == 0.0
    assert share(70.0, 150.0) > 0.9
    assert share(350.0, 400.0) == 0.0


def test_standard_smc_without_trim_cannot_leave_the_surface_at_sea_state_6() -> None:
    sea = SeaScheduleConfig(events=(SeaEvent(0.0, SeaConfig(sea_state=6, seed=1)),))
    spec = SimulationSpec(
        plant=PlantConfig(initial_depth_ft=0.0, sea=sea),
        autopilot=AutopilotConfig(
            rate_hz=10.0,
            control=DepthControlConfig(kind="standard_smc"),
            estimator=EstimatorConfig(kind="pass_through"),
            trim=TrimConfig(mode="none", sea_state=6),
        ),
        duration_s=150.0,
        commands=(DepthCommand(5.0, 30.0),),
    )
    rec = simulate(spec)
    assert np.max(rec.state[:, vehicle.H]) < 3.0
    assert np.mean(rec.state[rec.t > 100.0, vehicle.H]) < 1.5
    assert rec.at_surface[rec.t > 100.0].any()


def test_pitch_compensated_reference_tracks_the_depth_rate() -> None:
    for theta in (-0.05, 0.0, 0.03):
        x = np.array([0.1, 1e-3, theta, 30.0])
        ref = Reference(x_d=np.array([0.2, 0.0, 0.0, 31.0]), xdot_d=np.array([0.0, 0.0, 0.0, 0.2]))
        r = pitch_compensated_reference(x, ref, U)
        # The heave velocity it asks for gives the desired depth rate at this pitch (5.9).
        assert vehicle.depth_rate(r.x_d[0], theta, U) == pytest.approx(0.2, abs=1e-12)
    x0 = np.array([0.0, 0.0, 0.0, 30.0])
    assert pitch_compensated_reference(x0, ref, U).x_d[0] == pytest.approx(0.2)


def test_filters_follow_the_operator_sea_state() -> None:
    cfg = SubmarineSMCConfig()
    calm_wave, calm_tau = cfg.filter_time_constants(0, U)
    assert calm_wave == 0.0 and calm_tau == cfg.min_tau_f_s
    w1, t1 = cfg.filter_time_constants(1, U)
    w6, t6 = cfg.filter_time_constants(6, U)
    assert w1 < 1.0 < 5.0 < w6 < 10.0  # sea state 6: peak encounter period ~10.8 s
    assert t6 > w6 and t1 >= cfg.min_tau_f_s


def test_every_kind_builds_at_the_requested_rate() -> None:
    for kind in CONTROLLER_KINDS:
        c = build_depth_controller(DepthControlConfig(kind=kind), 0.02, THESIS_SUBMARINE, 6)  # type: ignore[arg-type]
        assert c.dt == pytest.approx(0.02)
    with pytest.raises(ValueError, match="controller kind"):
        DepthControlConfig(kind="fuzzy")  # type: ignore[arg-type]


def test_depth_from_pressure_uses_the_configured_density() -> None:
    ap = DepthAutopilot(AutopilotConfig(water_density_kg_m3=1000.0))
    p = 101325.0 + 1000.0 * 9.80665 * 3.048  # 10 ft of fresh water
    reading = SensorReading(0.0, p, 0.0, 0.0, None, True, True, True, False)
    assert ap.measurement(reading).depth_ft == pytest.approx(10.0, rel=1e-9)
    dropped = SensorReading(0.0, None, 0.0, 0.0, None, False, True, True, False)
    assert ap.measurement(dropped).depth_ft is None
