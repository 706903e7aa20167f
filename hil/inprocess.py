"""The autopilot's control core against the simulated plant, in one process.

No transports: what the reproductions and parameter campaigns use, and the
reference the HIL runs are compared with. The tick order is the HIL's:

    t_k: sensors sample the plant -> autopilot tick (with the servos' measured
         positions, as the CAN status frames report them) -> the commands are
         held by the plant from t_k to t_k+1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from autopilot import vehicle
from autopilot.core import AutopilotConfig, DepthAutopilot
from hil.sensor_link import fresh_sample
from plant_sim.events import EventTransition
from plant_sim.plant import Plant, PlantConfig
from tools.metrics import depth_run_metrics

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DepthCommand:
    """A depth target given at ``time_s`` (as a ground station would)."""

    time_s: float
    depth_ft: float


@dataclass(frozen=True)
class SimulationSpec:
    plant: PlantConfig = field(default_factory=PlantConfig)
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    duration_s: float = 60.0
    commands: tuple[DepthCommand, ...] = ()

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise ValueError(f"duration_s must be positive, got {self.duration_s!r}")


@dataclass
class RunRecord:
    """Per-tick arrays of a run (internal units), plus the fault transitions."""

    dt: float
    t: Array
    state: Array  # truth [w, Q, theta, h]
    x_hat: Array  # estimate [w, Q, theta, h]
    depth_ref_ft: Array
    planes_cmd_rad: Array  # [bow, stern]
    actuators: Array  # measured [bow rad, stern rad, tank slug]
    tank_cmd_slug: Array
    wave_load: Array  # truth [Z lbf, M lbf ft]
    elevation_ft: Array
    at_surface: NDArray[np.bool_]
    telemetry: dict[str, Array]
    transitions: list[EventTransition]
    #: The simulated planes' limit, rad (the truth vehicle's).
    plane_limit_rad: float

    def metrics(self, *, settle_s: float, hf_cutoff_hz: float) -> dict[str, float | bool]:
        """The run's depth-autopilot metrics (tools.metrics.depth_run_metrics)."""
        return depth_run_metrics(
            self.t,
            self.state[:, vehicle.H],
            self.depth_ref_ft,
            self.state[:, vehicle.THETA],
            self.actuators[:, :2],
            settle_s=settle_s,
            plane_limit_rad=self.plane_limit_rad,
            hf_cutoff_hz=hf_cutoff_hz,
            at_surface=self.at_surface,
        )


def simulate(spec: SimulationSpec, progress: bool = False) -> RunRecord:
    """Run ``spec`` and record every tick (collected per tick, made arrays at the end)."""
    plant = Plant(spec.plant)
    ap = DepthAutopilot(spec.autopilot)
    ap.reset(spec.plant.initial_depth_ft)
    dt = ap.dt
    n = round(spec.duration_s / dt)
    commands = sorted(spec.commands, key=lambda c: c.time_s)
    columns: dict[str, list[object]] = {name: [] for name in _COLUMNS}
    telemetry_rows: list[dict[str, float]] = []
    next_cmd = 0
    for k in tqdm(range(n), disable=not progress, unit="tick", leave=False):
        t = k * dt
        while next_cmd < len(commands) and commands[next_cmd].time_s <= t + 1e-9:
            ap.set_depth_target(commands[next_cmd].depth_ft)
            next_cmd += 1
        truth = plant.truth()
        out = ap.tick(fresh_sample(plant.sense(), round(t * 1e6)), truth.actuators)
        for name, value in (
            ("state", truth.state),
            ("x_hat", out.x_hat),
            ("depth_ref_ft", out.reference.x_d[3]),
            ("planes_cmd_rad", out.planes_rad),
            ("actuators", truth.actuators),
            ("tank_cmd_slug", out.tank_slug),
            ("wave_load", truth.wave_load),
            ("elevation_ft", truth.elevation_ft),
            ("at_surface", truth.at_surface),
        ):
            columns[name].append(value)
        telemetry_rows.append(out.telemetry)
        plant.advance([*out.planes_rad.tolist(), out.tank_slug], dt)
    rec = {name: np.array(values, dtype=_COLUMNS[name]) for name, values in columns.items()}
    for name, width in (("state", 4), ("x_hat", 4), ("planes_cmd_rad", 2), ("actuators", 3)):
        rec[name] = rec[name].reshape(n, width)
    rec["wave_load"] = rec["wave_load"].reshape(n, 2)
    return RunRecord(
        dt=dt,
        t=np.arange(n) * dt,
        telemetry=_telemetry_columns(telemetry_rows),
        transitions=plant.transitions,
        plane_limit_rad=plant.vehicle.plane_limit_rad,
        **rec,  # type: ignore[arg-type]
    )


#: The per-tick columns of a RunRecord and their dtypes.
_COLUMNS: dict[str, type] = {
    "state": float,
    "x_hat": float,
    "depth_ref_ft": float,
    "planes_cmd_rad": float,
    "actuators": float,
    "tank_cmd_slug": float,
    "wave_load": float,
    "elevation_ft": float,
    "at_surface": bool,
}


def _telemetry_columns(rows: list[dict[str, float]]) -> dict[str, Array]:
    """One array per telemetry key (in the order the keys first appear), NaN where a
    tick did not report it."""
    if not rows:
        return {}
    first = list(rows[0])
    if all(list(row) == first for row in rows):  # the same keys in the same order
        table = np.array([list(row.values()) for row in rows], dtype=float)
        return {key: table[:, j].copy() for j, key in enumerate(first)}
    keys: dict[str, None] = {}
    for row in rows:
        keys.update(dict.fromkeys(row))
    return {
        key: np.fromiter((row.get(key, np.nan) for row in rows), float, len(rows)) for key in keys
    }
