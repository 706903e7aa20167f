"""The autopilot's control core: one tick from sensor sample to actuator commands.

    sensor sample --(pressure -> depth)--> Measurement
        -> state estimator (Kalman / pass-through)          autopilot.estimator
        -> plane faults: jam, lost status, stern effectiveness
                                     autopilot.reconfiguration, autopilot.stern_effectiveness
        -> guidance: rate/accel-limited depth reference     autopilot.guidance
        -> depth/pitch controller (reconfiguring SMC, ...)  autopilot.depth_control
        -> trim tank                                        autopilot.trim
    -> plane commands [dB, dS] (rad), tank command M_e (slug), telemetry

Pure and I/O-free: the autopilot process (CAN + MAVLink) and the in-process
simulation drive exactly this object, so what is measured in one holds for
the other. Nothing here knows whether the vehicle is simulated.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from autopilot import vehicle
from autopilot.controller import Array, Controller, Reference
from autopilot.depth_control import DepthControlConfig, build_depth_controller
from autopilot.estimator import EstimatorConfig, Measurement, StateEstimator, build_estimator
from autopilot.guidance import DepthFilterConfig, DepthTargetFilter
from autopilot.modes import CRITICAL, INFO, WARNING, Event
from autopilot.reconfiguration import (
    PlaneDecision,
    PlaneReconfiguration,
    PlaneReport,
    ReconfigurationConfig,
)
from autopilot.stern_effectiveness import SternEffectivenessMonitor
from autopilot.trim import Trim, TrimConfig
from hil.units import P_ATM_PA, pressure_to_depth_ft
from vehicles import DEFAULT_VEHICLE, Vehicle, load_vehicle


class SensorSample(Protocol):
    """What the sensors deliver each tick (device units; None = nothing this tick)."""

    @property
    def pressure_pa(self) -> float | None: ...
    @property
    def pitch_rad(self) -> float | None: ...
    @property
    def pitch_rate_rad_s(self) -> float | None: ...
    @property
    def heave_velocity_ft_s(self) -> float | None: ...


#: STATUSTEXT (<= 50 characters) when the depth sensor is distrusted.
DEPTH_DEGRADED = "Depth sensor fault: depth degraded"
#: STATUSTEXT (<= 50 characters) when the stern's loss of effectiveness is detected.
STERN_INEFFECTIVE = "Stern plane lost effectiveness"


@dataclass(frozen=True)
class AutopilotConfig:
    """The control core's configuration; every field but ``vehicle`` is a tunable.

    ``vehicle``: the design model, a vehicle description of vehicles/ by name (or a
    .toml path): every design of the core (controller, estimator, trim, plane
    reconfiguration, pilot mix) is made on its matrices, speed and actuators. A
    configuration read by ``autopilot.runtime.config_from_mapping`` also takes the
    description's ``[tuning]`` for the fields it leaves out.
    """

    rate_hz: float = 10.0
    vehicle: str = DEFAULT_VEHICLE
    control: DepthControlConfig = field(default_factory=DepthControlConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    trim: TrimConfig = field(default_factory=TrimConfig)
    guidance: DepthFilterConfig = field(default_factory=DepthFilterConfig)
    #: Hydroplane faults: planes out of the controller, the tank's share, servo loss.
    faults: ReconfigurationConfig = field(default_factory=ReconfigurationConfig)
    #: Density and surface pressure the depth is computed with (ArduSub's way).
    water_density_kg_m3: float = 1025.0
    surface_pressure_pa: float = P_ATM_PA

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 0.5 <= self.rate_hz <= 1000.0):
            raise ValueError(f"rate_hz must be within 0.5..1000 Hz, got {self.rate_hz!r}")
        if not (math.isfinite(self.water_density_kg_m3) and 900 < self.water_density_kg_m3 < 1100):
            raise ValueError(f"water_density_kg_m3 out of range: {self.water_density_kg_m3!r}")
        load_vehicle(self.vehicle)  # an unknown vehicle is a configuration error here

    @property
    def design(self) -> Vehicle:
        """The design vehicle's description (loaded once per name, vehicles.load_vehicle)."""
        return load_vehicle(self.vehicle)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass
class AutopilotOutput:
    """One tick's result."""

    planes_rad: Array  # [dB, dS]
    tank_slug: float
    reference: Reference
    x_hat: Array  # [w ft/s, Q rad/s, theta rad, h ft]
    disturbance_hat: Array  # [a_w ft/s^2, a_q rad/s^2] from the estimator
    telemetry: dict[str, float]
    #: (severity, text) to announce: planes taken out or back, servo loss, the depth
    #: sensor distrusted, the stern's loss of effectiveness.
    events: tuple[Event, ...] = ()


@dataclass
class CoreParts:
    """What a new configuration replaces, built (and so validated) before it is installed."""

    config: AutopilotConfig
    controller: Controller | None = None
    estimator: StateEstimator | None = None
    trim: Trim | None = None
    guidance: bool = False


class DepthAutopilot:
    """Estimator + guidance + controller + trim, stepped once per control period."""

    def __init__(self, config: AutopilotConfig | None = None) -> None:
        self.config = config or AutopilotConfig()
        cfg = self.config
        self.dt = cfg.dt
        self.design = design = cfg.design
        self.estimator = build_estimator(cfg.estimator, self.dt, design)
        self.guidance = DepthTargetFilter(cfg.guidance)
        self.controller = build_depth_controller(cfg.control, self.dt, design, cfg.trim.sea_state)
        self.trim = Trim(cfg.trim, design)
        self.planes = PlaneReconfiguration(cfg.faults, self.dt, design)
        self.stern_monitor = SternEffectivenessMonitor(
            cfg.faults.stern_effectiveness, self.dt, design
        )
        self._tank_gain = vehicle.tank_gain(design)
        self.reset()

    def reset(self, depth_ft: float = 0.0) -> None:
        """Start at rest at ``depth_ft``, holding it."""
        x0 = np.array([0.0, 0.0, 0.0, depth_ft])
        self.estimator.reset(x0)
        self.guidance.reset(depth_ft)
        self.controller.reset()
        self.trim.reset()
        self.planes.reset()
        self.stern_monitor.reset()
        self._surfacing = False
        self._depth_distrusted = False
        self._tank = self.trim.command
        self._planes = [0.0, 0.0]
        self._x_hat = x0
        self.ticks = 0

    def build_parts(self, config: AutopilotConfig) -> CoreParts:
        """The parts ``config`` changes, built now (a bad configuration raises here and
        nothing changes); the loop rate and the design vehicle stay, they change only
        at restart."""
        old = self.config
        new = dataclasses.replace(config, rate_hz=old.rate_hz, vehicle=old.vehicle)
        design = self.design
        parts = CoreParts(config=new)
        # The SMCs' filters are scheduled on the trim's sea state.
        if new.control != old.control or new.trim.sea_state != old.trim.sea_state:
            parts.controller = build_depth_controller(
                new.control, self.dt, design, new.trim.sea_state
            )
        if new.estimator != old.estimator:
            parts.estimator = build_estimator(new.estimator, self.dt, design)
        if new.trim != old.trim:
            parts.trim = Trim(new.trim, design)
        if new.guidance != old.guidance:
            DepthTargetFilter(new.guidance)  # validates
            parts.guidance = True
        return parts

    def install(self, parts: CoreParts) -> None:
        """Take ``parts`` between two ticks: the estimate and the guidance's motion go on;
        a new controller starts with its integrators at zero, a new trim from its mode's
        initial command."""
        if parts.controller is not None:
            self.controller = parts.controller
            self._scale_stern()  # a detected loss carries over to the new law
        if parts.estimator is not None:
            parts.estimator.reset(self._x_hat)
            self.estimator = parts.estimator
        if parts.trim is not None:
            self.trim = parts.trim
        if parts.guidance:
            self.guidance.set_limits(parts.config.guidance)
        self.config = parts.config

    def set_depth_target(self, depth_ft: float) -> float:
        """New depth target (ft); the guidance limits rate and acceleration. Returns
        the accepted target (clipped onto the envelope when outside it)."""
        return self.guidance.set_target(depth_ft)

    def _net_heave_load(self, telemetry: dict[str, float], d_hat: Array, tank_slug: float) -> float:
        """Heave acceleration of the load the tank leaves to the planes (ft/s^2).

        The SMCs' observer extracts it directly (``rf_0``: their model has no tank);
        the Kalman estimator's a_w is the load alone, so the tank's weight is added.
        """
        if "rf_0" in telemetry:
            return telemetry["rf_0"]
        return float(d_hat[0]) + self._tank_gain * tank_slug

    def measurement(self, sample: SensorSample) -> Measurement:
        """Sensor units -> the estimator's measurement (depth from absolute pressure)."""
        cfg = self.config
        p = sample.pressure_pa
        depth = (
            None
            if p is None
            else pressure_to_depth_ft(p, cfg.water_density_kg_m3, cfg.surface_pressure_pa)
        )
        return Measurement(
            depth_ft=depth,
            pitch_rad=sample.pitch_rad,
            pitch_rate_rad_s=sample.pitch_rate_rad_s,
            heave_velocity_ft_s=sample.heave_velocity_ft_s,
        )

    @property
    def tank_command(self) -> float:
        """The tank content to command (slug): the trim's, plus the held planes' share
        and the servo-loss action (``autopilot.reconfiguration``)."""
        return self._tank

    def tick(
        self,
        sample: SensorSample,
        applied: Array | None = None,
        plane_reports: tuple[PlaneReport | None, PlaneReport | None] | None = None,
        commanded: Array | None = None,
    ) -> AutopilotOutput:
        """One control period.

        ``applied``: the actuators' measured [bow rad, stern rad, tank slug] (servo
        status), or None to take the previous commands as applied. ``plane_reports``:
        what the servos' status frames say of each plane ("ok", "jammed", "lost": no
        fresh status, its entry of ``applied`` is then not a measurement), None when
        the caller has no status flags (the servo observer still watches the angles).
        ``commanded``: the plane commands sent over the interval that just ended (rad),
        None when they were this core's (a caller that sends neutral planes while it
        does not control must say so, or the servo observer sees a jam).
        """
        # Plain floats for the 2- and 3-element vectors: numpy's per-call cost dominates.
        u_applied = (
            [*self._planes, self._tank]
            if applied is None
            else np.asarray(applied, dtype=float).tolist()  # a new list: a lost plane's entry
        )
        reports = plane_reports or (None, None)
        measured = [None if reports[i] == "lost" else u_applied[i] for i in range(2)]
        sent = self._planes if commanded is None else np.asarray(commanded, dtype=float).tolist()
        decision = self.planes.update(sent, measured, reports)
        for i, state in enumerate(decision.states):
            if state == "lost":  # no measurement: the servo model's angle acts on the boat
                u_applied[i] = decision.held[i]
        hold = getattr(self.controller, "hold_inputs", None)
        if hold is not None:
            hold(decision.held)
        est = self.estimator.update(self.measurement(sample), u_applied)
        self._x_hat = est.x_hat
        events = self._servo_loss(decision) + self._depth_sensor(est.depth_trusted)
        events += self._stern_effectiveness(est.x_hat, u_applied, decision)
        ref = self.guidance.step(self.dt)
        tank_now = u_applied[vehicle.TANK]
        out = self.controller.step(est.x_hat, ref, np.array([tank_now]))
        planes = np.asarray(out.u, dtype=float).tolist()
        for i, angle in decision.commands.items():
            planes[i] = angle  # jammed: where it is; lost: the failsafe angle
        self._planes = planes
        offset = self.planes.update_tank(out.telemetry.get("pitch_ref_rad", 0.0), self.dt)
        b_tank = self._tank_gain
        load = self._net_heave_load(out.telemetry, est.disturbance_hat, tank_now)
        trim = self.trim.update(load - b_tank * offset if offset else load, self.dt)
        self._tank = self._tank_command(trim, offset)
        self.ticks += 1
        telemetry = out.telemetry  # the controller's fresh dict for this tick
        telemetry["tank_cmd_slug"] = self._tank
        telemetry["depth_ref_ft"] = float(ref.x_d[vehicle.H])
        telemetry["planes_held"] = float(len(decision.held))
        telemetry["depth_degraded"] = float(not est.depth_trusted)
        telemetry["stern_ineffective"] = float(self.stern_monitor.detected)
        telemetry["stern_k_ratio"] = self.stern_monitor.ratio
        return AutopilotOutput(
            planes_rad=np.array(planes),
            tank_slug=self._tank,
            reference=ref,
            x_hat=est.x_hat,
            disturbance_hat=est.disturbance_hat,
            telemetry=telemetry,
            events=decision.announcements + events,
        )

    def _tank_command(self, trim: float, offset: float) -> float:
        limit = self.config.trim.limit_slug
        if self._surfacing:
            return -limit  # most buoyant: B[0, M_e] > 0, positive content is heavier
        if not offset:
            return trim
        return min(max(trim + offset, -limit), limit)

    def _depth_sensor(self, trusted: bool) -> tuple[Event, ...]:
        """Announce once that the estimator stopped trusting the depth sensor."""
        if trusted or self._depth_distrusted:
            return ()
        self._depth_distrusted = True
        return ((CRITICAL, DEPTH_DEGRADED),)

    def _stern_effectiveness(
        self, x_hat: Array, applied: list[float], decision: PlaneDecision
    ) -> tuple[Event, ...]:
        """The stern effectiveness monitor's tick (autopilot.stern_effectiveness): on a
        detection, announce, and (``reconfigure``, faults enabled, a controller that takes
        it) scale the stern's column of the allocation by the monitor's estimate; on the
        clearing, announce and restore it. Not run while a plane is held: a held plane's
        angle is the known input of (5.6) then, not the stern's work the test weighs."""
        cfg = self.config.faults
        monitor = self.stern_monitor
        if not cfg.stern_effectiveness.enabled:
            return ()
        if decision.held:
            monitor.pause()
            return ()
        was = monitor.detected
        now = monitor.update(x_hat.tolist(), applied)
        if now == was:
            return ()
        acted = self._scale_stern()
        if now:
            text = f"{STERN_INEFFECTIVE}: reconfigured" if acted else STERN_INEFFECTIVE
            return ((WARNING, text),)
        return ((INFO, "Stern plane effectiveness back: cleared"),)

    def _scale_stern(self) -> bool:
        """Tell the controller the stern's effectiveness as the monitor has it (1 when
        not detected), if it reconfigures (``reconfigure``, faults enabled, a controller
        that takes it); whether it does."""
        cfg = self.config.faults
        scale = getattr(self.controller, "set_effectiveness", None)
        if not (cfg.enabled and cfg.stern_effectiveness.reconfigure and scale is not None):
            return False
        monitor = self.stern_monitor
        scale((1.0, monitor.estimate) if monitor.detected else None)
        return True

    def _servo_loss(self, decision: PlaneDecision) -> tuple[Event, ...]:
        """The servo-loss action: with no plane left to command, surface on the tank."""
        if not decision.all_lost or self.config.faults.servo_loss_action != "surface":
            return ()
        if self._surfacing:
            return ()
        self._surfacing = True
        self.guidance.set_target(0.0)
        return ((CRITICAL, "No hydroplane left: surfacing on the trim tank"),)
