"""Scenario files: one TOML that describes a HIL run, and the configurations it makes.

    name = "ss6_dive"
    description = "..."

    [run]                 # the run as a whole
    duration_s = 600.0    # simulated time
    rate_hz = 50.0        # control rate (both processes)
    seed = 1              # sea and sensor noise (overrides their own seeds)
    pretrim = true        # start with the tank at the autopilot's a-priori content
    settle_s = 250.0      # metrics are taken from here on

    [plant]               # plant_sim.runtime.load_plant_config: hull, sea, sensors, faults
    vehicle = "thesis_submarine"   # the vehicle (vehicles/): the truth's description and,
                                   # unless [autopilot.core] names another, the design model
    [plant.model_error]   # the truth's error against that description (vehicles.model_error)
    Z_w = { scale = 1.2 }
    [plant_sim]           # the plant process (plant_sim.runtime.PlantProcessConfig):
    realtime_nice = -10   # realtime_nice, lockstep_timeout_s, nodes (the servo nodes)
    [autopilot]           # autopilot.runtime.config_from_mapping: core, mission, auto_arm ...
    [[gcs]]               # ground-station actions the runner performs over MAVLink
    time_s = 20.0         # (simulation time; lockstep: at the first tick at or after it)
    action = "depth"      # "arm" | "disarm" | "mode" (value: ArduSub mode number) | "depth" (ft)
    value = 20.0

    [expect]              # bounds on the run's summary (hil.verdict): the run's verdict
    max_depth_error_ft = { max = 1.2 }
    failsafes = 0

The runner fills in what only it knows (ports, log paths, the clock) and writes
each process's configuration as a TOML file next to the logs, so a run can be
repeated by hand process by process.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from autopilot.trim import a_priori_tank
from hil.config import ConfigError, from_mapping, load_toml
from hil.verdict import Expectation, expectations_from_toml
from vehicles import DEFAULT_VEHICLE, Vehicle, load_vehicle
from vehicles.model_error import ModelError, model_error_from_toml

if TYPE_CHECKING:
    from hil.inprocess import SimulationSpec

GcsActionKind = Literal["arm", "disarm", "mode", "depth"]


@dataclass(frozen=True)
class RunSettings:
    duration_s: float = 600.0
    rate_hz: float = 50.0
    seed: int = 1
    pretrim: bool = False
    settle_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be positive, got {self.duration_s!r}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz!r}")
        if not 0.0 <= self.settle_s < self.duration_s:
            raise ValueError(f"settle_s must be within [0, duration_s), got {self.settle_s!r}")


@dataclass(frozen=True)
class GcsAction:
    time_s: float
    action: GcsActionKind
    value: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.time_s) and self.time_s >= 0):
            raise ValueError(f"gcs action time_s must be >= 0, got {self.time_s!r}")
        if self.action not in ("arm", "disarm", "mode", "depth"):
            raise ValueError(f"unknown gcs action {self.action!r}")
        if self.action in ("mode", "depth") and self.value is None:
            raise ValueError(f"gcs action {self.action!r} needs a value")


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    run: RunSettings
    #: Raw tables, completed by the runner and validated by each process's loader.
    plant: Mapping[str, Any] = field(default_factory=dict)
    autopilot: Mapping[str, Any] = field(default_factory=dict)
    #: The plant process's own settings (``[plant_sim]``), beside what the runner sets.
    plant_sim: Mapping[str, Any] = field(default_factory=dict)
    gcs: tuple[GcsAction, ...] = ()
    #: The ``[expect]`` table: bounds the run's summary must meet.
    expect: tuple[Expectation, ...] = ()
    source: Path | None = None

    def plant_table(self) -> dict[str, Any]:
        """The plant table with the run's seed and pre-trim applied."""
        plant = copy.deepcopy(dict(self.plant))
        seed = self.run.seed
        sensors = plant.get("sensors")
        if isinstance(sensors, str):
            plant["sensors"] = {"preset": sensors, "seed": seed}
        elif isinstance(sensors, Mapping):
            plant["sensors"] = {**sensors, "seed": seed}
        else:
            plant["sensors"] = {"preset": "ideal", "seed": seed}
        sea = plant.get("sea", {})
        if "events" in sea:
            sea["events"] = [
                {**e, "sea": {**e.get("sea", {}), "seed": seed}} for e in sea["events"]
            ]
        else:
            sea = {**sea, "seed": seed}
        plant["sea"] = sea
        if self.run.pretrim:
            plant["initial_tank_slug"] = a_priori_tank(self.trim_sea_state(), self.design())
        return plant

    def model_error(self) -> ModelError:
        """The error of the plant's truth against its vehicle description (none if not set)."""
        return model_error_from_toml(self.plant.get("model_error", {}), "[plant.model_error]")

    def plant_vehicle(self) -> str:
        """The vehicle description the plant simulates (vehicles/)."""
        return str(self.plant.get("vehicle", DEFAULT_VEHICLE))

    def design_vehicle(self) -> str:
        """The autopilot's design model: ``[autopilot.core] vehicle``, else the plant's."""
        return str(self.autopilot.get("core", {}).get("vehicle", self.plant_vehicle()))

    def design(self) -> Vehicle:
        """The design vehicle's description."""
        return load_vehicle(self.design_vehicle())

    def autopilot_table(self) -> dict[str, Any]:
        """The autopilot's table with the run's rate and the design vehicle filled in."""
        table = copy.deepcopy(dict(self.autopilot))
        core = dict(table.get("core", {}))
        core["rate_hz"] = self.run.rate_hz
        core["vehicle"] = self.design_vehicle()
        table["core"] = core
        return table

    def trim_sea_state(self) -> int:
        """The sea state the autopilot's trim is set for (0 if not given)."""
        trim = self.autopilot.get("core", {}).get("trim", {})
        return int(trim.get("sea_state", 0))

    def depth_targets(self) -> list[tuple[float, float]]:
        """Every depth target of the run in time order: the mission's and the GCS's."""
        mission = [
            (float(m["time_s"]), float(m["depth_ft"])) for m in self.autopilot.get("mission", ())
        ]
        gcs = [(a.time_s, float(a.value)) for a in self.gcs if a.action == "depth"]  # type: ignore[arg-type]
        return sorted(mission + gcs)


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file (the process tables are checked by the processes'
    own loaders when the runner builds their configurations)."""
    p = Path(path)
    data = load_toml(p)
    known = {"name", "description", "run", "plant", "plant_sim", "autopilot", "gcs", "expect"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{p}: unknown key(s) {unknown}; expected some of {sorted(known)}")
    try:
        gcs = tuple(
            from_mapping(GcsAction, a, f"gcs[{i}]") for i, a in enumerate(data.get("gcs", []))
        )
        scenario = Scenario(
            name=str(data.get("name", p.stem)),
            description=str(data.get("description", "")),
            run=from_mapping(RunSettings, data.get("run", {}), "run"),
            plant=data.get("plant", {}),
            autopilot=data.get("autopilot", {}),
            plant_sim=data.get("plant_sim", {}),
            gcs=gcs,
            expect=expectations_from_toml(data.get("expect", {})),
            source=p,
        )
        scenario.model_error()  # an unknown key is an error before any process starts
        if scenario.run.pretrim:
            _check_pretrim(scenario)
        return scenario
    except (ConfigError, ValueError) as exc:
        raise ConfigError(f"{p}: {exc}") from exc


def _check_pretrim(scenario: Scenario) -> None:
    """The trim's sea state, which ``run.pretrim`` turns into the plant's initial tank
    content, must be one the a-priori trim knows (else a traceback at the run's start)."""
    value: Any = None
    try:
        value = scenario.autopilot.get("core", {}).get("trim", {}).get("sea_state", 0)
        a_priori_tank(scenario.trim_sea_state(), scenario.design())
    except (AttributeError, TypeError, ValueError) as exc:
        raise ConfigError(
            f"[autopilot.core.trim] sea_state = {value!r} (run.pretrim uses it): {exc}"
        ) from None


def inprocess_spec(scenario: Scenario) -> SimulationSpec:
    """The same scenario without transports (hil.inprocess): the plant and the
    autopilot's control core; the depth targets at their times (mission and ground
    station), as the autopilot applies them in AUTO and depth hold."""
    from autopilot.runtime import config_from_mapping
    from hil.inprocess import DepthCommand, SimulationSpec
    from plant_sim.runtime import load_plant_config

    return SimulationSpec(
        plant=load_plant_config(scenario.plant_table()),
        autopilot=config_from_mapping(scenario.autopilot_table()).core,
        duration_s=scenario.run.duration_s,
        commands=tuple(DepthCommand(t, d) for t, d in scenario.depth_targets()),
    )
