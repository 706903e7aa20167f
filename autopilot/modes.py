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
- AUTO: a mission of timed depth targets (time_s on the autopilot clock,
  depth_ft), each handed to the guidance at its time. Entering AUTO late takes the
  latest item already due; before the first item it holds the depth at entry.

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
from hil.mavlink import mavlink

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

    @property
    def fault(self) -> str | None:
        """The fault to report (jammed first), or None."""
        if self.jammed:
            return "jammed"
        if self.timed_out:
            return "in command-timeout failsafe"
        if self.ever_reported and not self.reporting:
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
        if mode == MODE_AUTO and not self.mission:
            return CommandResult.refused("AUTO needs a mission (none configured)")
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
            self._advance_mission(snap.now_s)

    # -- internals ------------------------------------------------------------------------
    def _event(self, severity: int, text: str) -> None:
        self._events.append((severity, text))

    def _disarm(self, text: str) -> None:
        self.armed = False
        self._event(INFO if text == "Disarmed" else CRITICAL, text)

    def _enter(self, mode: int, snap: Snapshot, text: str, severity: int = INFO) -> None:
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
        else:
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
