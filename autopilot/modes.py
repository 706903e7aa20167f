"""Arming, flight modes and failsafes of the vehicle: a pure state machine (no I/O, no clock).

The runtime (``autopilot.runtime``) feeds it what it knows (a ``Snapshot``: the
autopilot clock, the depth estimate and the health of the sensors and servos)
and applies what it decides: whether the control core flies the planes
(``controlling``), the depth targets to hand to ``DepthAutopilot.set_depth_target``
(``take_target``) and the (MAV_SEVERITY, text) events for STATUSTEXT
(``pop_events``).

Modes (ArduSub's numbers, so ground stations name them):

- MANUAL: the pilot's sticks (MANUAL_CONTROL, ``autopilot.pilot_input``) straight
  onto the planes, neutral (0 rad) with no pilot input; tank held; the core does not
  fly the boat.
- STABILIZE: the autopilot holds the pitch level, the pilot commands heave (ArduSub's
  manual throttle with the attitude held); needs a healthy attitude sensor.
- ALT_HOLD: depth hold; the target is the depth at engagement (entering the mode
  armed, or arming in it), then whatever the ground station sends; the pilot's
  heave stick moves it (the runtime), centred sticks hold.
- SURFACE: depth target 0 ft.
- AUTO: a mission, from one of two sources, chosen when AUTO is entered (or
  armed in): the MAVLink mission (``MissionRunner``: uploaded by a ground
  station, kept in the mission file) when one is stored (an item after home),
  else the configuration's mission of timed depth targets (time_s on the
  autopilot clock, depth_ft), each handed to the guidance at its time (entering
  AUTO late takes the latest item already due; before the first item it holds
  the depth at entry). The uploaded mission replaces the configured one while
  it is stored; clearing it brings the configured one back. docs/missions.md.

The core flies the planes only when armed in a depth mode (ALT_HOLD, SURFACE,
AUTO); disarmed, the planes are commanded to 0 (the runtime sends them in
POSITION mode). Modes may be changed while disarmed, as in ArduSub.

Arming checks (each failure is named in the refusal): depth sensor healthy,
attitude healthy, both plane servos reporting and not jammed. A forced arm
(MAV_CMD_COMPONENT_ARM_DISARM param2 = 21196, ArduSub's) bypasses them.

Failsafes (active failsafes make MAV_STATE CRITICAL, ahead of ACTIVE/STANDBY,
as ArduSub reports it):

- depth: armed and the depth sensor unhealthy. A depth mode is left for MANUAL,
  with a CRITICAL event; it clears when the sensor is healthy again.
- gcs: the ground station's heartbeat is lost (``GcsLink``'s on_gcs_failsafe);
  the action is FS_GCS_ENABLE's: warn only, disarm, ALT_HOLD or SURFACE (if that
  mode cannot be entered, for want of a depth sensor, the vehicle disarms).
  Acted on only while armed.
- a servo jammed, in its command-timeout failsafe, or no longer reporting after
  having reported: an event naming the plane (fault detected and isolated), and
  another when it clears.
- pilot input (ArduSub's FS_PILOT_INPUT, FS_PILOT_TIMEOUT): no MANUAL_CONTROL for
  the timeout: "Lost manual control" (CRITICAL), the sticks read neutral, and with
  ``disarm`` the vehicle disarms; it clears when input comes back. Unlike ArduSub,
  which counts from boot, it watches only after a first MANUAL_CONTROL, so a vehicle
  flown without a joystick (missions, scripted depth targets) never trips it.
- max depth (FS_DEPTH_ENABLE, FS_DEPTH_MAX): the depth estimate deeper than the
  maximum: a CRITICAL event and the action: warn only, disarm, or (the default)
  SURFACE; acted on only while armed. It clears 1 ft shallower than the maximum.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from itertools import pairwise
from types import MappingProxyType
from typing import Final, Literal, get_args

from autopilot.gcs_link import (
    FS_GCS_DEPTH_HOLD,
    FS_GCS_DISARM,
    FS_GCS_SURFACE,
    MODE_ALT_HOLD,
    MODE_MANUAL,
    MODE_STABILIZE,
    MODE_SURFACE,
    CommandResult,
    mode_name,
)
from autopilot.mission_store import MissionCommand, home_command
from autopilot.params import ParameterRegistry, ParamSpec
from hil.mavlink import mavlink
from hil.units import m_to_ft

MODE_AUTO: Final[int] = mavlink.SUB_MODE_AUTO
#: The modes this vehicle flies, by ArduSub number.
MODES: Final[Mapping[int, str]] = MappingProxyType(
    {
        MODE_MANUAL: "MANUAL",
        MODE_STABILIZE: "STABILIZE",
        MODE_ALT_HOLD: "ALT_HOLD",
        MODE_SURFACE: "SURFACE",
        MODE_AUTO: "AUTO",
    }
)
#: Modes in which the control core flies the planes to a depth target (when armed).
DEPTH_MODES: Final = frozenset({MODE_ALT_HOLD, MODE_SURFACE, MODE_AUTO})
#: Modes in which the pilot's sticks fly the planes (when armed).
PILOT_MODES: Final = frozenset({MODE_MANUAL, MODE_STABILIZE})

INFO: Final[int] = mavlink.MAV_SEVERITY_INFO
WARNING: Final[int] = mavlink.MAV_SEVERITY_WARNING
CRITICAL: Final[int] = mavlink.MAV_SEVERITY_CRITICAL

FAILSAFE_DEPTH: Final = "depth"
FAILSAFE_GCS: Final = "gcs"
FAILSAFE_PILOT: Final = "pilot_input"
FAILSAFE_MAX_DEPTH: Final = "max_depth"
#: How much shallower than FS_DEPTH_MAX the max-depth failsafe clears, ft.
MAX_DEPTH_CLEAR_FT: Final = 1.0

PilotAction = Literal["disabled", "warn", "disarm"]
MaxDepthAction = Literal["disabled", "warn", "disarm", "surface"]
PLANES: Final = ("bow", "stern")

#: Slack on a mission item's time, s: a clock computed as k * dt lands on it up to rounding.
_TIME_EPS_S: Final = 1e-9

Event = tuple[int, str]


@dataclass(frozen=True)
class MissionItem:
    """Depth target ``depth_ft`` (ft, positive down) from ``time_s`` (s, autopilot clock)."""

    time_s: float
    depth_ft: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.time_s) and self.time_s >= 0.0):
            raise ValueError(f"mission time_s must be finite and >= 0 s, got {self.time_s!r}")
        if not (math.isfinite(self.depth_ft) and self.depth_ft >= 0.0):
            raise ValueError(
                f"mission depth_ft must be finite and >= 0 ft (at or below the surface), "
                f"got {self.depth_ft!r}"
            )


MISSION_STATE_NO_MISSION: Final[int] = mavlink.MISSION_STATE_NO_MISSION
MISSION_STATE_NOT_STARTED: Final[int] = mavlink.MISSION_STATE_NOT_STARTED
MISSION_STATE_ACTIVE: Final[int] = mavlink.MISSION_STATE_ACTIVE
MISSION_STATE_COMPLETE: Final[int] = mavlink.MISSION_STATE_COMPLETE


#: The mission runner's parameters, declared once (the parameter reference reads them).
MISSION_PARAMS: Final[tuple[ParamSpec, ...]] = (
    ParamSpec(
        "MIS_RESTART",
        0,
        0,
        1,
        kind="enum",
        description="Mission start when entering AUTO (ArduPilot's values)",
        choices={0: "Resume Mission", 1: "Restart Mission"},
    ),
    ParamSpec(
        "MIS_ACCEPT_FT",
        1.0,
        0.1,
        20.0,
        unit="ft",
        description="Depth error within which a mission item's depth is reached",
    ),
)


class MissionRunner:
    """The MAVLink mission and its execution in AUTO, as ArduSub's AP_Mission and
    ModeAuto fly it, for depth alone.

    State (AP_Mission's): ``stopped`` (not started, or AUTO left), ``running``,
    ``complete``. ``current`` is the item being flown (0 before the first).
    Entering AUTO starts the mission at item 1, or, with MIS_RESTART = 0 (the
    default) and a mission stopped part-way, resumes it by restarting the item
    it was flying (its depth target again, its hold time from the start); a
    completed mission starts again. MISSION_SET_CURRENT while running jumps
    there; while not running it sets where the next AUTO resumes.

    An item starts ("Mission: N WAYPOINT" event) by setting its depth target
    (``MissionCommand.depth_m``; None: the depth at that moment); it is reached
    when the depth estimate is within MIS_ACCEPT_FT of the target, then holds
    for its time (``hold_s``; LOITER_UNLIM forever) and completes ("Reached
    command #N", MISSION_ITEM_REACHED), and the next starts in the same tick.
    After the last item the mission is complete and the vehicle holds the last
    target (ArduSub loiters at its stopping point), still in AUTO.

    A mission uploaded while it runs replaces the items, and the item in flight
    carries on (ArduPilot's behaviour); one uploaded while it is stopped or
    complete starts from item 1 at the next AUTO.
    """

    def __init__(self, items: tuple[MissionCommand, ...] = ()) -> None:
        self.items: tuple[MissionCommand, ...] = ()
        self.state = "stopped"
        self.current = 0
        #: Depth acceptance, ft (MIS_ACCEPT_FT).
        self.accept_ft = 1.0
        #: MIS_RESTART: 1 restarts the mission at each AUTO, 0 resumes it.
        self.restart = False
        self._force_resume = False
        self._started = False
        self._target_ft: float | None = None
        self._reached_s: float | None = None
        self._reached: list[int] = []
        self.load(items)

    def register_params(self, params: ParameterRegistry) -> None:
        """MISSION_PARAMS (MIS_RESTART, MIS_ACCEPT_FT), applied as they change."""
        restart, accept = MISSION_PARAMS
        self.restart = bool(params.register(restart, lambda v: setattr(self, "restart", bool(v))))
        self.accept_ft = float(
            params.register(accept, lambda v: setattr(self, "accept_ft", float(v)))
        )

    @property
    def present(self) -> bool:
        """There is something to fly: an item after home (AP_Mission::present)."""
        return len(self.items) > 1

    @property
    def mission_state(self) -> int:
        """MISSION_CURRENT's mission_state, as ArduPilot maps its own."""
        if not self.present:
            return MISSION_STATE_NO_MISSION
        return {
            "stopped": MISSION_STATE_NOT_STARTED,
            "running": MISSION_STATE_ACTIVE,
            "complete": MISSION_STATE_COMPLETE,
        }[self.state]

    def load(self, items: tuple[MissionCommand, ...]) -> None:
        """Install a mission (item 0 becomes home)."""
        self.items = (home_command(), *items[1:]) if items else ()
        if self.state != "running":
            self.state = "stopped"
            self.current = 0
            self._force_resume = False

    def clear(self) -> bool:
        """Remove the mission; refused (False) while it runs, as AP_Mission::clear."""
        if self.state == "running":
            return False
        self.load(())
        return True

    def pop_reached(self) -> list[int]:
        reached, self._reached = self._reached, []
        return reached

    def start_or_resume(self) -> None:
        """Entering AUTO (or arming in it): start or resume, per MIS_RESTART."""
        fresh = self.restart or self.state == "complete" or self.current == 0
        if fresh and not self._force_resume:  # a set current item is resumed whatever
            self.current = 1
        self._force_resume = False
        self.state = "running"
        self._started = False

    def stop(self) -> None:
        """AUTO left: the item in flight will be restarted by a resume."""
        if self.state == "running":
            self.state = "stopped"
        self._started = False

    def set_current(self, seq: int) -> bool:
        """Jump to item ``seq`` (0 means 1); False if there is no such item to fly."""
        if seq >= len(self.items) or not self.present:
            return False
        self.current = max(seq, 1)
        self._started = False
        if self.state != "running":
            self.state = "stopped"
            self._force_resume = True
        return True

    def step(self, now_s: float, depth_ft: float) -> tuple[float | None, list[Event]]:
        """One AUTO tick: (new depth target or None, events)."""
        events: list[Event] = []
        target: float | None = None
        while self.state == "running":
            if self.current >= len(self.items):  # replaced by a shorter mission
                self.current = max(0, len(self.items) - 1)
                self._complete(events)
                break
            item = self.items[self.current]
            if not self._started:
                depth_m = item.depth_m
                self._target_ft = depth_ft if depth_m is None else m_to_ft(depth_m)
                self._started = True
                self._reached_s = None
                target = self._target_ft
                events.append((INFO, f"Mission: {self.current} {item.label}"))
            assert self._target_ft is not None
            if self._reached_s is None and abs(depth_ft - self._target_ft) <= self.accept_ft:
                self._reached_s = now_s
            hold = item.hold_s
            if self._reached_s is None or hold is None:
                break
            if now_s - self._reached_s + _TIME_EPS_S < hold:
                break
            events.append((INFO, f"Reached command #{self.current}"))
            self._reached.append(self.current)
            if self.current + 1 >= len(self.items):
                self._complete(events)  # the last item stays current, as in ArduPilot
                break
            self.current += 1
            self._started = False
        return target, events

    def _complete(self, events: list[Event]) -> None:
        self.state = "complete"
        self._started = False
        events.append((INFO, "Mission complete"))


@dataclass(frozen=True)
class FailsafeConfig:
    """The pilot-input and max-depth failsafes (FS_PILOT_INPUT and FS_PILOT_TIMEOUT with
    ArduSub's defaults, warn after 3 s; FS_DEPTH_ENABLE and FS_DEPTH_MAX, ft)."""

    pilot_input: PilotAction = "warn"
    pilot_timeout_s: float = 3.0
    max_depth: MaxDepthAction = "surface"
    max_depth_ft: float = 330.0

    def __post_init__(self) -> None:
        if self.pilot_input not in get_args(PilotAction):
            raise ValueError(f"pilot_input must be one of {get_args(PilotAction)}")
        if self.max_depth not in get_args(MaxDepthAction):
            raise ValueError(f"max_depth must be one of {get_args(MaxDepthAction)}")
        if not (math.isfinite(self.pilot_timeout_s) and self.pilot_timeout_s > 0.0):
            raise ValueError(f"pilot_timeout_s must be positive, got {self.pilot_timeout_s!r}")
        if not (math.isfinite(self.max_depth_ft) and self.max_depth_ft > 0.0):
            raise ValueError(f"max_depth_ft must be positive, got {self.max_depth_ft!r}")


@dataclass(frozen=True)
class ServoReport:
    """What the autopilot knows of one plane servo from its status frames."""

    #: A status frame arrived within the servo timeout.
    reporting: bool = False
    jammed: bool = False
    #: The node reports its command-timeout failsafe (CmdTimeoutFailsafe).
    timed_out: bool = False
    #: It has reported at least once since start.
    ever_reported: bool = False
    #: It announced a planned shutdown: its silence is no fault.
    stopped: bool = False

    @property
    def fault(self) -> str | None:
        """The fault to report (jammed first), or None."""
        if self.jammed:
            return "jammed"
        if self.timed_out:
            return "in command-timeout failsafe"
        if self.ever_reported and not self.reporting and not self.stopped:
            return "not reporting"
        return None


@dataclass(frozen=True)
class Health:
    """Health of what the arming checks and the failsafes watch."""

    depth_ok: bool = False
    attitude_ok: bool = False
    bow: ServoReport = ServoReport()
    stern: ServoReport = ServoReport()

    def servo(self, plane: str) -> ServoReport:
        return self.bow if plane == "bow" else self.stern


@dataclass(frozen=True)
class Snapshot:
    """The vehicle as the machine sees it: clock (s), depth estimate (ft), health."""

    now_s: float
    depth_ft: float
    health: Health
    #: Time since the last MANUAL_CONTROL, s (None: none yet).
    pilot_age_s: float | None = None


def arming_failures(health: Health) -> list[str]:
    """Every failed arming check, in a fixed order (empty: may arm)."""
    failures = []
    if not health.depth_ok:
        failures.append("depth sensor unhealthy")
    if not health.attitude_ok:
        failures.append("attitude unhealthy")
    for plane in PLANES:
        servo = health.servo(plane)
        if not servo.reporting:
            failures.append(f"{plane} servo not reporting")
        if servo.jammed:
            failures.append(f"{plane} plane jammed")
    return failures


def mode_label(mode: int) -> str:
    """The mode's name: ours, else ArduSub's (STABILIZE, GUIDED...), else its number."""
    return MODES.get(mode) or mode_name(mode)


class ModeMachine:
    """Armed state, mode, failsafes and mission of the vehicle; see the module docstring."""

    def __init__(
        self,
        mission: Iterable[MissionItem] = (),
        initial_mode: int = MODE_MANUAL,
        auto_arm: bool = False,
        failsafes: FailsafeConfig | None = None,
    ) -> None:
        self.mission: tuple[MissionItem, ...] = tuple(mission)
        #: The MAVLink mission (flown in AUTO in preference to ``mission`` when present).
        self.plan = MissionRunner()
        self._flying_plan = False
        times = [item.time_s for item in self.mission]
        if any(b <= a for a, b in pairwise(times)):
            raise ValueError(f"mission times must be strictly increasing, got {times}")
        if initial_mode not in MODES:
            raise ValueError(
                f"initial mode {initial_mode} is not one of "
                + ", ".join(f"{k} {v}" for k, v in MODES.items())
            )
        self.mode = initial_mode
        self.armed = False
        self.failsafes_config = failsafes or FailsafeConfig()
        #: Arm at the first tick whose arming checks pass (scenario runs).
        self.auto_arm_pending = auto_arm
        self._failsafes: set[str] = set()
        self._servo_faults: dict[str, str | None] = dict.fromkeys(PLANES)
        self._next_item = 0
        self._target: float | None = None
        self._events: list[Event] = []

    # -- what the runtime reads ------------------------------------------------------------
    @property
    def controlling(self) -> bool:
        """The core flies the planes: armed in a depth mode."""
        return self.armed and self.mode in DEPTH_MODES

    @property
    def pilot_flies(self) -> bool:
        """The pilot's sticks fly the planes: armed in MANUAL or STABILIZE."""
        return self.armed and self.mode in PILOT_MODES

    @property
    def pilot_lost(self) -> bool:
        """The pilot-input failsafe is active (the sticks read neutral)."""
        return FAILSAFE_PILOT in self._failsafes

    @property
    def failsafes(self) -> frozenset[str]:
        """Active failsafes: "depth", "gcs", "pilot_input", "max_depth", "bow_servo",
        "stern_servo"."""
        servo = {f"{p}_servo" for p, fault in self._servo_faults.items() if fault is not None}
        return frozenset(self._failsafes | servo)

    @property
    def system_state(self) -> int:
        """MAV_STATE: CRITICAL while a failsafe is active, else ACTIVE armed, STANDBY disarmed."""
        if self.failsafes:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    def take_target(self) -> float | None:
        """The depth target (ft) decided since the last call, if any; the latest wins."""
        target, self._target = self._target, None
        return target

    def pop_events(self) -> list[Event]:
        events, self._events = self._events, []
        return events

    # -- requests -------------------------------------------------------------------------
    def arm(self, arm: bool, force: bool, snap: Snapshot) -> CommandResult:
        """Arm (after the checks, unless ``force``) or disarm (always accepted)."""
        self.auto_arm_pending = False  # an explicit request overrides the automatic arm
        if not arm:
            if self.armed:
                self._disarm("Disarmed")
            return CommandResult.ok()
        if self.armed:
            return CommandResult.ok()
        failures = arming_failures(snap.health)
        if failures and not force:
            return CommandResult.refused("Arm: " + ", ".join(failures))
        if failures:
            self._event(WARNING, "Armed (forced, checks bypassed: " + ", ".join(failures) + ")")
        else:
            self._event(INFO, "Armed")
        self.armed = True
        self._engage(snap)
        return CommandResult.ok()

    def set_mode(self, mode: int, snap: Snapshot) -> CommandResult:
        if mode not in MODES:
            supported = ", ".join(MODES.values())
            return CommandResult.refused(f"{mode_label(mode)} not supported (modes: {supported})")
        if mode == self.mode:
            return CommandResult.ok()
        if mode in DEPTH_MODES and not snap.health.depth_ok:
            return CommandResult.refused(f"{MODES[mode]} needs a healthy depth sensor")
        if mode == MODE_STABILIZE and not snap.health.attitude_ok:
            return CommandResult.refused("STABILIZE needs a healthy attitude sensor")
        if mode == MODE_AUTO and not (self.mission or self.plan.present):
            return CommandResult.refused("AUTO needs a mission (none uploaded or configured)")
        self._enter(mode, snap, f"Mode {MODES[mode]}")
        return CommandResult.ok()

    def depth_target_check(self) -> CommandResult:
        """Whether a ground station's depth target may be applied now (ALT_HOLD, armed)."""
        if not self.armed:
            return CommandResult.refused("disarmed")
        if self.mode != MODE_ALT_HOLD:
            return CommandResult.refused(f"depth targets need ALT_HOLD (mode {MODES[self.mode]})")
        return CommandResult.ok()

    def gcs_failsafe(self, lost: bool, action: int, snap: Snapshot) -> None:
        """The GCS heartbeat was lost (``lost``) or came back; ``action`` is FS_GCS_ENABLE.

        GcsLink itself reports the loss and the recovery as STATUSTEXT; the
        events here say what the vehicle did about it.
        """
        if not lost:
            self._failsafes.discard(FAILSAFE_GCS)
            return
        self._failsafes.add(FAILSAFE_GCS)
        if not self.armed:
            return
        if action == FS_GCS_DISARM:
            self._disarm("GCS failsafe: disarmed")
        elif action in (FS_GCS_DEPTH_HOLD, FS_GCS_SURFACE):
            mode = MODE_ALT_HOLD if action == FS_GCS_DEPTH_HOLD else MODE_SURFACE
            if not snap.health.depth_ok:
                self._disarm(f"GCS failsafe: no depth sensor for {MODES[mode]}, disarmed")
            elif self.mode != mode:
                self._enter(mode, snap, f"GCS failsafe: mode {MODES[mode]}", CRITICAL)

    def tick(self, snap: Snapshot) -> None:
        """Once per control tick, before the core's tick: auto-arm, failsafes, mission."""
        if self.auto_arm_pending and not arming_failures(snap.health):
            self.auto_arm_pending = False
            self._event(INFO, "Armed (auto-arm)")
            self.armed = True
            self._engage(snap)
        self._check_depth(snap)
        self._check_servos(snap.health)
        self._check_pilot_input(snap)
        self._check_max_depth(snap)
        if self.controlling and self.mode == MODE_AUTO:
            if self._flying_plan:
                self._step_plan(snap)
            else:
                self._advance_mission(snap.now_s)

    # -- internals ------------------------------------------------------------------------
    def _event(self, severity: int, text: str) -> None:
        self._events.append((severity, text))

    def _disarm(self, text: str) -> None:
        self.armed = False
        self._event(INFO if text == "Disarmed" else CRITICAL, text)

    def _enter(self, mode: int, snap: Snapshot, text: str, severity: int = INFO) -> None:
        if self.mode == MODE_AUTO and mode != MODE_AUTO:
            self.plan.stop()
        self.mode = mode
        self._event(severity, text)
        self._engage(snap)

    def _engage(self, snap: Snapshot) -> None:
        """The depth target of the mode just entered (or armed in)."""
        if not self.controlling:
            return
        if self.mode == MODE_ALT_HOLD:
            self._target = snap.depth_ft
        elif self.mode == MODE_SURFACE:
            self._target = 0.0
        elif self.plan.present:
            self._flying_plan = True
            self._target = snap.depth_ft
            self.plan.start_or_resume()
            self._step_plan(snap)
        else:
            self._flying_plan = False
            due = [
                i for i, item in enumerate(self.mission) if item.time_s <= snap.now_s + _TIME_EPS_S
            ]
            self._target = snap.depth_ft
            self._next_item = due[-1] if due else 0
            self._advance_mission(snap.now_s)

    def _advance_mission(self, now_s: float) -> None:
        n = len(self.mission)
        while self._next_item < n and self.mission[self._next_item].time_s <= now_s + _TIME_EPS_S:
            item = self.mission[self._next_item]
            self._next_item += 1
            self._target = item.depth_ft
            self._event(INFO, f"Mission item {self._next_item}/{n}: {item.depth_ft:g} ft")

    def _step_plan(self, snap: Snapshot) -> None:
        target, events = self.plan.step(snap.now_s, snap.depth_ft)
        self._events.extend(events)
        if target is not None:
            self._target = target

    # -- the MAVLink mission (MissionHost of autopilot.mission_protocol, less the store) -----
    def set_current_item(self, seq: int) -> bool:
        return self.plan.set_current(seq)

    def mission_current(self) -> tuple[int, int, int]:
        """(seq, MISSION_STATE, mission_mode) for MISSION_CURRENT."""
        return self.plan.current, self.plan.mission_state, int(self.mode == MODE_AUTO)

    def _check_depth(self, snap: Snapshot) -> None:
        if snap.health.depth_ok:
            if FAILSAFE_DEPTH in self._failsafes:
                self._failsafes.discard(FAILSAFE_DEPTH)
                self._event(INFO, "Depth sensor recovered")
            return
        if not self.armed or FAILSAFE_DEPTH in self._failsafes:
            return
        self._failsafes.add(FAILSAFE_DEPTH)
        if self.mode in DEPTH_MODES:
            self._enter(MODE_MANUAL, snap, "Depth sensor lost: mode MANUAL", CRITICAL)
        else:
            self._event(CRITICAL, "Depth sensor lost")

    def _check_servos(self, health: Health) -> None:
        for plane in PLANES:
            fault = health.servo(plane).fault
            if fault == self._servo_faults[plane]:
                continue
            self._servo_faults[plane] = fault
            if fault is None:
                self._event(INFO, f"{plane.capitalize()} plane fault cleared")
            else:
                self._event(CRITICAL, f"Fault detected, isolated: {plane} plane {fault}")

    def _check_pilot_input(self, snap: Snapshot) -> None:
        cfg = self.failsafes_config
        age = snap.pilot_age_s
        if cfg.pilot_input == "disabled" or age is None or age <= cfg.pilot_timeout_s:
            self._failsafes.discard(FAILSAFE_PILOT)
            return
        if FAILSAFE_PILOT in self._failsafes:
            return  # act once per loss, as ArduSub
        self._failsafes.add(FAILSAFE_PILOT)
        self._event(CRITICAL, "Lost manual control")
        if cfg.pilot_input == "disarm" and self.armed:
            self._disarm("Pilot input failsafe: disarmed")

    def _check_max_depth(self, snap: Snapshot) -> None:
        cfg = self.failsafes_config
        if FAILSAFE_MAX_DEPTH in self._failsafes:
            if cfg.max_depth == "disabled" or snap.depth_ft < cfg.max_depth_ft - MAX_DEPTH_CLEAR_FT:
                self._failsafes.discard(FAILSAFE_MAX_DEPTH)
                self._event(INFO, "Max depth failsafe cleared")
            return
        if cfg.max_depth == "disabled" or not snap.health.depth_ok:
            return
        if snap.depth_ft <= cfg.max_depth_ft:
            return
        self._failsafes.add(FAILSAFE_MAX_DEPTH)
        self._event(
            CRITICAL, f"Max depth failsafe: {snap.depth_ft:.1f} ft > {cfg.max_depth_ft:g} ft"
        )
        if not self.armed:
            return
        if cfg.max_depth == "disarm":
            self._disarm("Max depth failsafe: disarmed")
        elif cfg.max_depth == "surface" and self.mode != MODE_SURFACE:
            self._enter(MODE_SURFACE, snap, "Max depth failsafe: mode SURFACE", CRITICAL)
