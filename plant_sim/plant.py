"""The simulated vehicle: hull, sea, actuators, sensors and scheduled faults.

One object that the in-process simulation and the plant-simulator process
both drive the same way:

    plant.advance(command, duration)   # hold [dB, dS, M_e] for `duration` s
    plant.sense()                      # the sensors' reading at plant.t
    plant.truth()                      # ground truth for logs (never to the autopilot)

Each integration step (``dt_s``) runs, in this order: due fault events, the
actuators (lag, limits, faults), the hull (RK4 with the wave loads evaluated
at the stage points), so faults take effect on the step they are due.

The hull is the vehicle description ``vehicle`` names (vehicles/), perturbed by
``model_error`` (vehicles.model_error): the truth, which the autopilot's design
model (the nominal description) need not match.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.units import deg_to_rad
from plant_sim.actuators import ActuatorConfig, ActuatorSet, Floats3, ServoConfig, command_floats
from plant_sim.events import EventSchedule, EventTransition, ScheduledEvent
from plant_sim.sensors import SensorConfig, SensorReading, SensorSuite
from plant_sim.submarine import Submarine, SubmarineParams
from plant_sim.waves import SeaSchedule, SeaScheduleConfig
from vehicles import DEFAULT_VEHICLE, Vehicle, load_vehicle
from vehicles.model_error import ModelError, apply_model_error

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant simulator needs; the defaults are a calm-water hold."""

    #: Integration step, s. Head-sea encounter frequencies reach tens of rad/s
    #: at low sea states, so keep it well below the control period.
    dt_s: float = 0.02
    initial_depth_ft: float = 30.0
    initial_pitch_deg: float = 0.0
    #: Initial auxiliary-tank content, slug (a trimmed boat starts at its trim).
    initial_tank_slug: float = 0.0
    hull: SubmarineParams = field(default_factory=SubmarineParams)
    #: The servos and the pump; None: the vehicle's (ActuatorConfig.of_vehicle).
    actuators: ActuatorConfig | None = None
    sensors: SensorConfig = field(default_factory=SensorConfig)
    sea: SeaScheduleConfig = field(default_factory=SeaScheduleConfig)
    faults: tuple[ScheduledEvent, ...] = ()
    #: The vehicle simulated: a description in vehicles/ by name, or a .toml path.
    vehicle: str = DEFAULT_VEHICLE
    #: How the simulated truth differs from that description (none by default).
    model_error: ModelError = field(default_factory=ModelError)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f"dt_s must be positive, got {self.dt_s!r}")
        # Checked here, so a bad error is a configuration error, not a failed start.
        self.truth_vehicle()
        truth_actuators(self.vehicle_actuators(), self.model_error)

    def truth_vehicle(self) -> Vehicle:
        """The vehicle as simulated: the description with the model error applied."""
        return apply_model_error(load_vehicle(self.vehicle), self.model_error)

    def vehicle_actuators(self) -> ActuatorConfig:
        """The actuators as configured, or the vehicle description's (nominal: before the
        model error's actuator terms, truth_actuators)."""
        if self.actuators is not None:
            return self.actuators
        return ActuatorConfig.of_vehicle(load_vehicle(self.vehicle))


def truth_actuators(actuators: ActuatorConfig, error: ModelError) -> ActuatorConfig:
    """The actuators with the model error's actuator terms (servo lag, plane rate, pump)."""
    if not error:
        return actuators
    lag, rate = error.term("servo_lag"), error.term("plane_rate_limit")

    def servo(cfg: ServoConfig) -> ServoConfig:
        return replace(
            cfg,
            time_constant_s=lag(cfg.time_constant_s),
            rate_limit_deg_s=rate(cfg.rate_limit_deg_s),
        )

    pump = replace(actuators.pump, rate_slug_s=error.term("pump_rate")(actuators.pump.rate_slug_s))
    return ActuatorConfig(bow=servo(actuators.bow), stern=servo(actuators.stern), pump=pump)


def truth_sea(sea: SeaScheduleConfig, nominal: Vehicle, truth: Vehicle) -> SeaScheduleConfig:
    """The sea met at the truth's speed: each sea's U (the nominal vehicle's when the
    sea gives none) scaled by the truth's/nominal's."""
    ratio = truth.speed_ft_s / nominal.speed_ft_s
    events = tuple(
        replace(e, sea=replace(e.sea, speed_ft_s=e.sea.at_speed(nominal).speed * ratio))
        for e in sea.events
    )
    return replace(sea, events=events)


@dataclass(frozen=True)
class TruthSample:
    """Ground truth at one instant (for the truth log and the metrics)."""

    time_s: float
    state: Array  # [w ft/s, Q rad/s, theta rad, h ft]
    elevation_ft: float
    wave_load: Array  # [Z_wave lbf, M_wave lbf ft]
    actuators: Array  # measured [bow rad, stern rad, tank slug]
    effective_input: Array  # what the hull felt over the last step [dB, dS, M_e]
    at_surface: bool


class Plant:
    """The simulated vehicle with explicit state; deterministic for a given config."""

    def __init__(self, config: PlantConfig | None = None) -> None:
        self.config = cfg = config or PlantConfig()
        self.vehicle = cfg.truth_vehicle()
        self.hull = Submarine(cfg.hull, self.vehicle)
        self.sea_config = truth_sea(cfg.sea, load_vehicle(cfg.vehicle), self.vehicle)
        # The RK4 stages fall on the grid of half steps: the phasors recur there (2.9).
        self.sea = SeaSchedule.from_config(
            self.sea_config, self.vehicle, grid_step_s=0.5 * cfg.dt_s
        )
        self.actuators = ActuatorSet(truth_actuators(cfg.vehicle_actuators(), cfg.model_error))
        self.sensors = SensorSuite(self.config.sensors)
        self.events = EventSchedule(self.config.faults)
        self.reset()

    def reset(self) -> None:
        cfg = self.config
        self.t = 0.0
        self._steps = 0
        x0 = self.hull.initial_state(cfg.initial_depth_ft, deg_to_rad(cfg.initial_pitch_deg))
        # The state and the effective input as floats: the per-step path makes no array.
        self._x: list[float] = x0.tolist()
        self.actuators.reset()
        self.actuators.pump.reset(cfg.initial_tank_slug)
        self.sensors.reset()
        self.events.reset()
        bow, stern, tank = self.actuators.measured().tolist()
        self._u_eff: Floats3 = (bow, stern, tank)
        self.transitions: list[EventTransition] = []

    @property
    def x(self) -> Array:
        """The state [w ft/s, Q rad/s, theta rad, h ft] now (a copy)."""
        return np.array(self._x)

    def advance(self, command: ArrayLike, duration: float) -> list[EventTransition]:
        """Hold ``command`` = [dB rad, dS rad, M_e slug] for ``duration`` s.

        ``duration`` is rounded to whole integration steps. Returns the fault
        transitions that happened (also appended to ``self.transitions``).
        """
        u_cmd = command_floats(command)
        n = max(1, round(duration / self.config.dt_s))
        dt = self.config.dt_s
        happened: list[EventTransition] = []
        for _ in range(n):
            happened.extend(self.events.apply(self.t, self.actuators, self.sensors))
            self._u_eff = self.actuators.step_floats(u_cmd, dt)
            self._x = self.hull.step_floats(self._x, self._u_eff, self.sea.load, self.t, dt)
            self._steps += 1
            # Time from the step count, so long runs do not accumulate rounding.
            self.t = self._steps * dt
        self.transitions.extend(happened)
        return happened

    def sense(self) -> SensorReading:
        """The sensors' reading at the current time."""
        return self.sensors.sample_floats(self.t, self._x)

    def truth(self) -> TruthSample:
        return TruthSample(
            time_s=self.t,
            state=np.array(self._x),
            elevation_ft=self.sea.elevation_at(self.t),
            wave_load=np.array(self.sea.load(self.t, self._x)),
            actuators=self.actuators.measured(),
            effective_input=np.array(self._u_eff),
            at_surface=self.hull.at_surface(self._x),
        )
