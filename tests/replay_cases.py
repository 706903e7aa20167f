"""The in-process dives the per-tick path is replayed on (tests/test_inprocess_replay.py).

Each case is a full closed loop through ``hil.inprocess.simulate``: the sea state 6
dive of the benchmarks (50 Hz, affine loads (2.19), approach 2 (5.14)), the chapter-5
dive in its realistic setting (10 Hz, full loads (2.11)-(2.17), Kalman estimator,
adaptive trim), every other controller in the thesis's setting, a bow-plane jam with
realistic sensors (the reconfiguration path) and a sea that changes state (the
schedule's cross-fade, two wave fields). ``sampled`` keeps every ``STRIDE_S`` of a
run's per-tick arrays: a change anywhere in a closed loop shows in what follows it.

The plant's readings reach the core fresh only (a held value as None, what the sensor
link carries): ``hil.inprocess.simulate`` has done so since its sensors were found to
give the core a 20 Hz depth on every 50 Hz tick (the bow jam's realistic sensors), and
``record`` makes the reference code, from before that, do the same, so that the two
per-tick paths are compared on the same readings.

    python -m tests.replay_cases OUT.npz   # record the cases with the code checked out
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.inprocess import RunRecord, SimulationSpec, simulate
from hil.scenario import inprocess_spec, load_scenario
from plant_sim.plant import Plant
from plant_sim.waves import SeaConfig, SeaEvent, SeaScheduleConfig
from tools.bench import REPO, ss6_dive
from tools.reproduce.chapter5 import Case, spec_for

#: Spacing of the kept samples, s of simulated time.
STRIDE_S = 1.0
#: The RunRecord arrays compared.
FIELDS = (
    "state",
    "x_hat",
    "depth_ref_ft",
    "planes_cmd_rad",
    "actuators",
    "tank_cmd_slug",
    "wave_load",
    "elevation_ft",
)


def _sea_change() -> SimulationSpec:
    """The chapter-5 realistic dive (approach 2) with the sea rising from state 4 to 6."""
    spec = spec_for(Case("approach2", 6, "realistic", 2, duration_s=200.0))
    first, second = (SeaConfig(sea_state=s, seed=2, load_model="full") for s in (4, 6))
    sea = SeaScheduleConfig(events=(SeaEvent(0.0, first), SeaEvent(60.0, second)))
    return dataclasses.replace(spec, plant=dataclasses.replace(spec.plant, sea=sea))


def _bow_jam() -> SimulationSpec:
    """The sea state 6 bow jam (the reconfiguration path) on the one-plane law of the
    reference code: its pitch surface keeps the two planes' slope, as before issue 16's
    steeper one (``degraded_pitch_lambda``, a field the reference code does not have)."""
    spec = inprocess_spec(load_scenario(REPO / "scenarios" / "ss6_bow_jam.toml"))
    control = spec.autopilot.control
    if not hasattr(control.smc, "degraded_pitch_lambda"):
        return spec
    smc = dataclasses.replace(control.smc, degraded_pitch_lambda=control.smc.lambda_diag[1])
    autopilot = dataclasses.replace(spec.autopilot, control=dataclasses.replace(control, smc=smc))
    return dataclasses.replace(spec, autopilot=autopilot)


CASES: dict[str, Callable[[], SimulationSpec]] = {
    "ss6_dive": lambda: inprocess_spec(ss6_dive()),
    "ch5_approach2_realistic": lambda: spec_for(Case("approach2", 6, "realistic", 1)),
    **{
        f"ch5_{kind}_thesis": (lambda kind=kind: spec_for(Case(kind, 6, "thesis", 1, 200.0)))
        for kind in ("standard_smc", "approach1", "pid", "lqi")
    },
    # At sea state 6 the self-tuning loop (RLS, forgetting factor 0.98) fails as the
    # thesis says and amplifies rounding: 1e-13 in the waves moves its planes by 2e-8.
    "ch5_self_tuning_thesis_ss1": lambda: spec_for(Case("self_tuning", 1, "thesis", 1, 200.0)),
    "ss6_bow_jam": _bow_jam,
    "sea_change": _sea_change,
}


def sampled(rec: RunRecord) -> dict[str, NDArray[np.float64]]:
    """Every ``STRIDE_S`` of the run's arrays in ``FIELDS``, each as float64."""
    stride = max(1, round(STRIDE_S / rec.dt))
    return {name: np.asarray(getattr(rec, name), dtype=float)[::stride] for name in FIELDS}


def _fresh_only(reading: Any) -> Any:
    """The plant's reading with its held values None (idempotent)."""
    return dataclasses.replace(
        reading,
        pressure_pa=reading.pressure_pa if reading.pressure_fresh else None,
        pitch_rad=reading.pitch_rad if reading.pitch_fresh else None,
        pitch_rate_rad_s=reading.pitch_rate_rad_s if reading.pitch_rate_fresh else None,
        heave_velocity_ft_s=reading.heave_velocity_ft_s if reading.heave_velocity_fresh else None,
    )


def record(name: str) -> dict[str, NDArray[np.float64]]:
    """Case ``name`` run through ``simulate`` on fresh readings only, sampled."""
    sense = Plant.sense
    Plant.sense = lambda self: _fresh_only(sense(self))  # type: ignore[method-assign]
    try:
        return sampled(simulate(CASES[name]()))
    finally:
        Plant.sense = sense  # type: ignore[method-assign]


def main(out: str) -> None:
    arrays = {f"{name}/{key}": v for name in CASES for key, v in record(name).items()}
    np.savez_compressed(out, **arrays)


if __name__ == "__main__":
    main(sys.argv[1])
