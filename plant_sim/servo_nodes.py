"""The plant's CAN nodes: the bow and stern hydroplane servos and the trim-tank pump.

Each node behaves as a real servo on the vehicle CAN (hil/vehicle.dbc): it
checks every command frame with its own ``FrameValidator`` (length, CRC, ranges,
rolling counter; with the run's key the SecOC MAC and freshness instead of the
counter rule), feeds a ``CommandWatchdog`` with each valid one, and acts on the
command's ``Mode``:

- from start until the first valid command the node awaits it (``AwaitingCmd``):
  it holds the actuator where it is, and that is no fault and no failsafe;
- POSITION: drive to the commanded value (plane angle rad, tank content slug);
- HOLD: drive to where the actuator was when HOLD began;
- FAILSAFE, and while the command has timed out after commands had come: a
  plane drives to ``ServoConfig.failsafe_deg``, the pump stops (holds the content
  it had when the failsafe began). On a timeout the validator is reset, so the
  first frame after the outage is accepted (with a key: the first authentic one).

A frame that only a second sender of the command explains (hil.can_db's
intrusions: a MAC failure behind a good CRC, a replay, a repeated counter with
other data) is counted and latches ``BusIntrusion`` in the node's status frames;
the node goes on following the authentic commands. ``NodeBank.shutdown_frames``
are the heartbeats with State STOPPED that announce a planned shutdown.

Nodes hold no thread and read no wall clock: the plant process passes the
simulation time (s) to every call. A node does not move its actuator either:
``target`` is what the actuator is driving to, which the plant applies through
``Plant.advance`` (``NodeBank.command()`` = [dB rad, dS rad, M_e slug] of (2.4));
the node reads the actuator back for its status frames.

Status (BOW_STATUS, STERN_STATUS, TRIM_STATUS) and NODE_HEARTBEAT frames are
due at start + k * cycle time of the DBC, in simulation time; ``due_frames(t)``
returns at most one of each per call, however long since the last call.

Assumptions (the thesis describes no servo electronics):

- A command within the DBC's +-30 deg but beyond a servo's configured limit
  (``ServoConfig.limit_deg``) is passed on unclipped: the servo model
  (2.20)-(2.21) clips it and flags it, and the status frame reports OverLimit.
- ``Ok`` = no detectable fault and not in failsafe: not jammed (stuck), not
  over the limit, no timeout, Mode not FAILSAFE. A bias or a loss of
  effectiveness is invisible to the servo's electronics and leaves Ok set.
- HOLD latches the encoder reading; with a bias fault active the plane then
  moves once by the bias (the servo model tracks its command without the bias).
- A frame with an undefined Mode or a value outside its signal's DBC range
  (a plane command beyond +-30 deg) is rejected (reason ``range``) and counted
  in RejectedFrames like the E2E rejections.
- Status values beyond a signal's DBC range are saturated to it, as a real
  sensor saturates.
- A plane servo's ``status_lost`` fault (plant_sim.events) is a node whose
  transmitter is out: no status and no heartbeat frame. With ``obeys`` it goes on
  acting on the commands it hears; without, it hears nothing either, so its
  watchdog runs out and it drives to its failsafe angle, as on a lost bus.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Final, Literal

import can
import numpy as np
from numpy.typing import NDArray

from hil.can_db import (
    BOW_SERVO,
    BOW_STATUS,
    HEARTBEATS,
    MODE_SIGNAL,
    PLANE_CMD,
    STATE_SIGNAL,
    STERN_SERVO,
    STERN_STATUS,
    TRIM_CMD,
    TRIM_PUMP,
    TRIM_STATUS,
    Accepted,
    CommandMode,
    CommandWatchdog,
    FrameEncoder,
    FrameValidator,
    NodeState,
    WatchdogEvent,
    command_timeout_s,
    cycle_time_s,
    frame_id,
    signal_ranges,
)
from hil.clock import TICK_EPS_S, TickSchedule
from hil.secoc import SecOcKey
from hil.units import deg_to_rad, rad_to_deg
from plant_sim.actuators import ActuatorSet, Pump, Servo

Array = NDArray[np.float64]
PlaneName = Literal["bow", "stern"]

_log = logging.getLogger(__name__)

# node name, status message, command signal of each plane.
_PLANES: Final[Mapping[str, tuple[str, str, str]]] = MappingProxyType(
    {
        "bow": (BOW_SERVO, BOW_STATUS, "BowAngleCmd"),
        "stern": (STERN_SERVO, STERN_STATUS, "SternAngleCmd"),
    }
)


class NodeError(ValueError):
    """A node configured or driven with values it cannot use."""


@dataclass(frozen=True)
class NodeStats:
    """What one node received: accepted frames, rejections per reason, command timeouts,
    frames from a second sender (intrusions)."""

    accepted: int
    #: Rejected command frames per reason (the RejectReason values).
    rejected: Mapping[str, int]
    timeouts: int
    recoveries: int
    in_failsafe: bool
    awaiting_command: bool
    intrusions: int
    last_intrusion: str | None

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


@dataclass(frozen=True)
class BankStats:
    """Per-node statistics (keyed by DBC node name) and the bank's own counts."""

    nodes: Mapping[str, NodeStats]
    #: Frames on IDs no node listens to (other messages, unknown IDs, non-data frames).
    ignored: int
    #: Frames whose handling raised (caught, never propagated).
    malformed: int
    last_error: str | None


def _saturated(name: str, values: Mapping[str, float]) -> dict[str, float]:
    """``values`` clipped to the [min, max] of their signals in message ``name``."""
    ranges = signal_ranges(name)  # looked up once per message: this runs for every status frame
    out = {}
    for key, value in values.items():
        low, high = ranges[key]
        out[key] = min(max(value, low), high)
    return out


class ActuatorNode(ABC):
    """Command reception, watchdog, mode logic and frame schedule shared by the nodes.

    ``target`` is in the actuator's internal unit (rad for a plane, slug for the
    pump). Times are simulation seconds, non-decreasing across calls.
    """

    def __init__(
        self,
        node: str,
        command_name: str,
        status_name: str,
        timeout_s: float | None,
        start_s: float,
        key: SecOcKey | None,
    ) -> None:
        self.node = node
        self.command_name = command_name
        self.command_id = frame_id(command_name)
        self.status_name = status_name
        self.start_s = float(start_s)
        self._validator = FrameValidator([command_name], key)
        self._watchdog = CommandWatchdog(
            command_timeout_s(command_name) if timeout_s is None else timeout_s
        )
        self._encoder = FrameEncoder(key)
        self._status_ticks = TickSchedule(cycle_time_s(status_name), self.start_s)
        self._heartbeat_ticks = TickSchedule(cycle_time_s(HEARTBEATS[node]), self.start_s)
        self._now = -math.inf
        # Awaiting the first command: hold where the actuator is (the watchdog starts
        # timed out, but no command has been lost yet).
        self._mode = CommandMode.HOLD
        self._commanded = 0.0
        self._latched = self._present()
        self._accepted = 0
        self._intrusion_logged = False
        self._timeouts = 0
        self._recoveries = 0

    # -- what a concrete node provides --------------------------------------
    @abstractmethod
    def _present(self) -> float:
        """The actuator's measured value now (rad or slug)."""

    @abstractmethod
    def _failsafe_target(self) -> float:
        """Where the actuator goes in failsafe (rad or slug)."""

    @abstractmethod
    def _command_value(self, values: Mapping[str, float]) -> float:
        """The node's commanded value (rad or slug) from a valid command's signals."""

    @abstractmethod
    def _faulted(self) -> bool:
        """The actuator reports a fault (stuck, over limit)."""

    @abstractmethod
    def _status_values(self, t: float) -> dict[str, float]:
        """The actuator-specific signals of the status frame at ``t``."""

    def _silent(self) -> bool:
        """The node's transmitter is out (a fault): it sends no frame."""
        return False

    def _deaf(self) -> bool:
        """The node hears no frame (a fault): its watchdog runs out, as on a lost bus."""
        return False

    # -- reception ------------------------------------------------------------
    @property
    def timed_out(self) -> bool:
        return self._watchdog.timed_out

    @property
    def mode(self) -> CommandMode:
        """What the node does now (FAILSAFE while timed out)."""
        return self._mode

    @property
    def in_failsafe(self) -> bool:
        return self._mode is CommandMode.FAILSAFE

    @property
    def awaiting_command(self) -> bool:
        """No valid command has come since start."""
        return self._accepted == 0

    @property
    def intrusions(self) -> int:
        return self._validator.intrusions

    @property
    def authenticating(self) -> bool:
        """The node checks the SecOC MAC (it was given a key)."""
        return self._validator.authenticating

    @property
    def target(self) -> float:
        """What the actuator is driving to (rad or slug)."""
        if self._mode is CommandMode.POSITION:
            return self._commanded
        if self._mode is CommandMode.HOLD:
            return self._latched
        return self._failsafe_target()

    def _enter(self, mode: CommandMode) -> None:
        if mode is not self._mode:
            # HOLD (and the pump's failsafe) keep the value the actuator has now.
            self._latched = self._present()
            self._mode = mode

    def poll(self, t: float) -> float:
        """Time is ``t`` s: declare a command timeout if one is due; return the time used.

        A time up to TICK_EPS_S before the last one is rounding in the caller's
        time arithmetic and counts as the last time; earlier raises ValueError.
        """
        if self._now - TICK_EPS_S <= t < self._now:
            t = self._now
        if self._watchdog.poll(t) is WatchdogEvent.TIMED_OUT:
            self._timeouts += 1
            self._validator.reset()
            self._enter(CommandMode.FAILSAFE)
        self._now = t
        return t

    def handle(self, frame: can.Message, t: float) -> bool:
        """A frame received at ``t`` s; True when it was a valid command for this node.

        A deaf node (``_deaf``) acts on none, but still says whether a frame was valid:
        in lockstep that answers the plant's tick whatever the node hears."""
        t = self.poll(t)
        result = self._validator.validate(frame, t)
        if self._validator.intrusions and not self._intrusion_logged:
            self._intrusion_logged = True  # the first one; the status and stats count them all
            _log.warning("%s: CAN bus intrusion, %s", self.node, self._validator.last_intrusion)
        if not isinstance(result, Accepted):
            return False
        if self._deaf():
            return True
        mode = CommandMode(int(result.values[MODE_SIGNAL]))  # its range was checked
        value = self._command_value(result.values)
        self._accepted += 1
        if self._watchdog.feed(t) is WatchdogEvent.RECOVERED:
            self._recoveries += 1
        if mode is CommandMode.POSITION:
            self._commanded = value
        self._enter(mode)
        return True

    @property
    def rejected_frames(self) -> int:
        """The saturating RejectedFrames count of the status frame."""
        return self._validator.rejected_frames(self.status_name)

    def stats(self) -> NodeStats:
        rejected = {str(reason): n for reason, n in self._validator.rejections.items()}
        return NodeStats(
            accepted=self._accepted,
            rejected=MappingProxyType(rejected),
            timeouts=self._timeouts,
            recoveries=self._recoveries,
            in_failsafe=self.in_failsafe,
            awaiting_command=self.awaiting_command,
            intrusions=self.intrusions,
            last_intrusion=self._validator.last_intrusion,
        )

    # -- transmission ---------------------------------------------------------
    def _common_status(self) -> dict[str, float]:
        return {
            "Ok": int(not (self._faulted() or self.in_failsafe)),
            "CmdTimeoutFailsafe": int(self.timed_out and not self.awaiting_command),
            "AwaitingCmd": int(self.awaiting_command),
            "BusIntrusion": int(self.intrusions > 0),
            "RejectedFrames": self.rejected_frames,
        }

    def due_frames(self, t: float) -> list[can.Message]:
        """Status and heartbeat frames whose cycle boundary passed since the last call."""
        t = self.poll(t)
        frames = []
        # The schedules move on while the node is silent, so it resumes on its cycle.
        status_due = self._status_ticks.take(t) is not None
        heartbeat_due = self._heartbeat_ticks.take(t) is not None
        if self._silent():
            return frames
        if status_due:
            values = {**self._status_values(t), **self._common_status()}
            frames.append(
                self._encoder.encode(self.status_name, _saturated(self.status_name, values))
            )
        if heartbeat_due:
            frames.append(self._heartbeat(t, NodeState.OPERATIONAL))
        return frames

    def _heartbeat(self, t: float, state: NodeState) -> can.Message:
        heartbeat = HEARTBEATS[self.node]
        values = {STATE_SIGNAL: state, "Uptime": math.floor(t - self.start_s)}
        return self._encoder.encode(heartbeat, _saturated(heartbeat, values))

    def shutdown_frame(self, t: float) -> can.Message:
        """The heartbeat with State STOPPED that announces a planned shutdown at ``t`` s."""
        return self._heartbeat(self.poll(t), NodeState.STOPPED)


class PlaneServoNode(ActuatorNode):
    """The bow or stern hydroplane servo on PLANE_CMD / BOW_STATUS or STERN_STATUS.

    ``timeout_s``: command timeout, s (default ``command_timeout_s(PLANE_CMD)``).
    """

    def __init__(
        self,
        which: PlaneName,
        servo: Servo,
        *,
        timeout_s: float | None = None,
        start_s: float = 0.0,
        key: SecOcKey | None = None,
    ) -> None:
        if which not in _PLANES:
            raise NodeError(f"which must be one of {sorted(_PLANES)}, got {which!r}")
        node, status_name, self._signal = _PLANES[which]
        self.which = which
        self.servo = servo
        self._failsafe_rad = deg_to_rad(servo.config.failsafe_deg)
        super().__init__(node, PLANE_CMD, status_name, timeout_s, start_s, key)

    def _present(self) -> float:
        return self.servo.position

    def _failsafe_target(self) -> float:
        return self._failsafe_rad

    def _command_value(self, values: Mapping[str, float]) -> float:
        return deg_to_rad(values[self._signal])

    def _faulted(self) -> bool:
        status = self.servo.status
        return status.jammed or status.over_limit

    def _silent(self) -> bool:
        return self.servo.status.status_lost

    def _deaf(self) -> bool:
        status = self.servo.status
        return status.status_lost and not status.obeys

    def _status_values(self, t: float) -> dict[str, float]:
        status = self.servo.status
        return {
            "MeasuredAngle": rad_to_deg(self.servo.position),
            "Jammed": int(status.jammed),
            "OverLimit": int(status.over_limit),
        }


class PumpNode(ActuatorNode):
    """The trim-tank pump on TRIM_CMD / TRIM_STATUS; its failsafe stops the pump.

    ``timeout_s``: command timeout, s (default ``command_timeout_s(TRIM_CMD)``).
    """

    def __init__(
        self,
        pump: Pump,
        *,
        timeout_s: float | None = None,
        start_s: float = 0.0,
        key: SecOcKey | None = None,
    ) -> None:
        self.pump = pump
        super().__init__(TRIM_PUMP, TRIM_CMD, TRIM_STATUS, timeout_s, start_s, key)

    def _present(self) -> float:
        return self.pump.content

    def _failsafe_target(self) -> float:
        return self._latched

    def _command_value(self, values: Mapping[str, float]) -> float:
        return float(values["TankContentCmd"])

    def _faulted(self) -> bool:
        status = self.pump.status
        return status.stuck or status.over_limit

    def _status_values(self, t: float) -> dict[str, float]:
        return {"TankContent": self.pump.content, "Stuck": int(self.pump.status.stuck)}


@dataclass(frozen=True)
class NodeBankConfig:
    """Command timeouts of the plant's nodes, s (defaults: hil.can_db.command_timeout_s,
    COMMAND_TIMEOUT_CYCLES of each command's DBC cycle)."""

    plane_timeout_s: float = command_timeout_s(PLANE_CMD)
    trim_timeout_s: float = command_timeout_s(TRIM_CMD)

    def __post_init__(self) -> None:
        for name in ("plane_timeout_s", "trim_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(
                    f"NodeBankConfig.{name} must be positive and finite, got {value!r}"
                )


class NodeBank:
    """The plant's three CAN nodes over one ``ActuatorSet``; bus traffic never raises out.
    ``key``: the run's SecOC key (None: the E2E protection only)."""

    def __init__(
        self,
        actuators: ActuatorSet,
        config: NodeBankConfig | None = None,
        *,
        start_s: float = 0.0,
        key: SecOcKey | None = None,
    ) -> None:
        self.config = config or NodeBankConfig()
        plane_timeout = self.config.plane_timeout_s
        self.bow = PlaneServoNode(
            "bow", actuators.bow, timeout_s=plane_timeout, start_s=start_s, key=key
        )
        self.stern = PlaneServoNode(
            "stern", actuators.stern, timeout_s=plane_timeout, start_s=start_s, key=key
        )
        self.pump = PumpNode(
            actuators.pump, timeout_s=self.config.trim_timeout_s, start_s=start_s, key=key
        )
        self.nodes: tuple[ActuatorNode, ...] = (self.bow, self.stern, self.pump)
        self._command_ids = frozenset(node.command_id for node in self.nodes)
        self._ignored = 0
        self._malformed = 0
        self._last_error: str | None = None

    def poll(self, t: float) -> None:
        """Run the command watchdogs at ``t`` s (a time going backwards raises NodeError)."""
        for node in self.nodes:
            try:
                node.poll(t)
            except ValueError as exc:  # from the watchdog: a caller's bug, not bus traffic
                raise NodeError(f"{node.node}: {exc}") from exc

    @property
    def authenticating(self) -> bool:
        """The nodes check the SecOC MAC (they were given a key)."""
        return self.bow.authenticating

    def handle(self, frame: can.Message, t: float) -> bool:
        """Dispatch a frame received at ``t`` s to the nodes; unknown IDs are ignored.
        True when a node took it as a valid command.

        An exception raised while a node handles the frame is caught and counted
        (``malformed``); the other nodes still get the frame.
        """
        self.poll(t)
        if (
            frame.is_extended_id
            or frame.is_remote_frame
            or frame.is_error_frame
            or (frame.arbitration_id not in self._command_ids)
        ):
            self._ignored += 1
            return False
        broke = accepted = False
        for node in self.nodes:
            if node.command_id != frame.arbitration_id:
                continue  # its validator would ignore the frame (the watchdogs were polled above)
            try:
                accepted |= node.handle(frame, t)
            except Exception as exc:  # the plant must never die of bus traffic
                broke = True
                self._last_error = f"{node.node}: {type(exc).__name__}: {exc}"
                _log.debug("frame %s broke %s", frame, node.node, exc_info=True)
        if broke:
            self._malformed += 1
        return accepted

    def due_frames(self, t: float) -> list[can.Message]:
        """Every node's status and heartbeat frames due at ``t`` s."""
        self.poll(t)
        return [frame for node in self.nodes for frame in node.due_frames(t)]

    def shutdown_frames(self, t: float) -> list[can.Message]:
        """Every node's STOPPED heartbeat: the plant shuts down as planned at ``t`` s."""
        self.poll(t)
        return [node.shutdown_frame(t) for node in self.nodes]

    def command(self) -> Array:
        """[dB rad, dS rad, M_e slug] the actuators are driving to (what Plant.advance takes)."""
        return np.array([self.bow.target, self.stern.target, self.pump.target])

    def stats(self) -> BankStats:
        return BankStats(
            nodes=MappingProxyType({node.node: node.stats() for node in self.nodes}),
            ignored=self._ignored,
            malformed=self._malformed,
            last_error=self._last_error,
        )
