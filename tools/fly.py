"""Fly one scenario in process under several controllers and sea states; print a table.

    python -m tools.fly scenarios/auv_ss4_dive.toml --sea-states 1 4 6 \\
        --controllers approach2 pid lqi

Each run is the scenario (hil.inprocess, its vehicle and that vehicle's tuning) with
``[autopilot.core.control] kind`` set to the controller and the sea state set in both
``[plant.sea]`` and ``[autopilot.core.trim]`` (the operator knows the sea); its metrics
(tools.metrics.depth_run_metrics) are taken from the scenario's ``settle_s`` on.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence

from autopilot.depth_control import CONTROLLER_KINDS
from hil.config import merged
from hil.inprocess import simulate
from hil.scenario import Scenario, inprocess_spec, load_scenario
from tools.metrics import wave_band_cutoff_hz

#: The metrics the table shows.
COLUMNS = (
    "max_depth_error_ft",
    "rms_depth_error_ft",
    "max_pitch_error_deg",
    "plane_saturation_pct",
)


def variant(scenario: Scenario, controller: str, sea_state: int) -> Scenario:
    """``scenario`` flown by ``controller`` at ``sea_state`` (module docstring)."""
    plant = merged(dict(scenario.plant), {"sea": {"sea_state": sea_state}})
    core = {"control": {"kind": controller}, "trim": {"sea_state": sea_state}}
    autopilot = merged(dict(scenario.autopilot), {"core": core})
    return dataclasses.replace(scenario, plant=plant, autopilot=autopilot)


def fly(scenario: Scenario) -> dict[str, float | bool]:
    """The in-process run's metrics after the scenario's settle_s."""
    spec = inprocess_spec(scenario)
    rec = simulate(spec)
    cutoff = wave_band_cutoff_hz(
        scenario.trim_sea_state(), scenario.run.rate_hz, spec.plant.truth_vehicle().speed_ft_s
    )
    return rec.metrics(settle_s=scenario.run.settle_s, hf_cutoff_hz=cutoff)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.fly", description=__doc__.split("\n")[0])
    parser.add_argument("scenario")
    parser.add_argument("--sea-states", type=int, nargs="+", default=[1, 4, 6])
    parser.add_argument(
        "--controllers", nargs="+", choices=CONTROLLER_KINDS, default=["approach2", "pid", "lqi"]
    )
    args = parser.parse_args(argv)
    base = load_scenario(args.scenario)
    print("| sea state | controller | " + " | ".join(COLUMNS) + " |")
    print("|---|---|" + "---|" * len(COLUMNS))
    for sea_state in args.sea_states:
        for controller in args.controllers:
            m = fly(variant(base, controller, sea_state))
            cells = " | ".join(f"{float(m[c]):.3g}" for c in COLUMNS)
            print(f"| {sea_state} | {controller} | {cells} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
