"""The MAVLink mission protocol, vehicle side: a pure state machine (messages in, messages out).

``MissionProtocol`` answers a ground station as ArduPilot's GCS_MAVLINK and
MissionItemProtocol do for MAV_MISSION_TYPE_MISSION:

- upload: MISSION_COUNT -> the vehicle requests each item with
  MISSION_REQUEST_INT -> MISSION_ITEM_INT (or MISSION_ITEM) -> ... -> MISSION_ACK
  ACCEPTED and "Flight plan received". A count above ``max_items`` is
  MAV_MISSION_NO_SPACE ("Only N items are supported"); an item out of sequence
  MAV_MISSION_INVALID_SEQUENCE (the upload goes on: the request is sent again);
  an item from another system or component than the one uploading, or a
  second upload while one runs, MAV_MISSION_DENIED; an item this vehicle cannot
  fly, its refusal (``autopilot.mission_store.check_command``), ending the upload;
  an item with no upload under way MAV_MISSION_ERROR. The same ground station
  sending MISSION_COUNT again restarts its upload. With no item for 1 s the
  request is sent again; after ``upload_timeout_s`` (8 s, ArduPilot's) of silence
  the upload is abandoned with MAV_MISSION_OPERATION_CANCELLED and "Mission
  upload timeout".

  Unlike ArduPilot, which writes each item to storage as it arrives (a failed
  upload leaves a truncated mix), the items are kept aside and the mission
  changes only when the last one is accepted: a failed upload loses nothing.
- download: MISSION_REQUEST_LIST -> MISSION_COUNT (items including home; 0 for
  no mission) -> MISSION_REQUEST_INT (or MISSION_REQUEST, answered by
  MISSION_ITEM) per item -> MISSION_ITEM_INT, ``current`` = 1 on the item being
  flown. A request beyond the mission is answered with the true MISSION_COUNT
  and MAV_MISSION_ERROR (item 0, home, can always be read). Requests during an
  upload are MAV_MISSION_DENIED. The ground station's final MISSION_ACK needs
  no answer.
- MISSION_CLEAR_ALL: ACCEPTED, or MAV_MISSION_ERROR during an upload or while
  the mission runs (ArduPilot's AP_Mission refuses to clear a running mission).
- MISSION_SET_CURRENT: the vehicle jumps to that item (0 means 1); on success
  MISSION_CURRENT with exactly the requested seq, as ArduPilot sends it (some
  ground stations take it as the acknowledgement); no answer on failure.
  MAV_CMD_DO_SET_MISSION_CURRENT, the command form (``set_current``), is
  acknowledged ACCEPTED (then MISSION_CURRENT) or FAILED.
- MISSION_CURRENT (seq, total excluding home, mission_state, mission_mode)
  whenever the current item changes, to every link; its stream, at ``current_hz``
  by default, is each link's (``current_msg``, streamed by autopilot.gcs_link in
  EXTENDED_STATUS, as ArduSub); MISSION_ITEM_REACHED when an item completes.
- other mission types (fence, rally, all): ArduSub's answer where it has no
  protocol for the type, MAV_MISSION_UNSUPPORTED to MISSION_COUNT,
  MISSION_REQUEST_LIST, MISSION_CLEAR_ALL and items; requests are ignored.

The protocol never raises on what it receives (the caller's dispatcher catches
what a bug might): it reads only the fields it needs and checks them. It owns
no socket and no clock: ``handle(msg, now_s, link)`` and ``update(now_s)`` return the
``Output`` to send: replies on the link the request came on (``link``, opaque here;
an upload's retries and its timeout on the link that started it, as ArduPilot's
MissionItemProtocol keeps its uploading link), MISSION_CURRENT and
MISSION_ITEM_REACHED on every link, and (severity, text) pairs (every link).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

from autopilot.mission_store import (
    ACCEPTED,
    E7,
    GLOBAL_FRAMES,
    MissionCommand,
    MissionItemError,
    check_command,
    home_command,
    result_name,
)
from hil.mavlink import mavlink

Message = Any
MISSION: Final[int] = mavlink.MAV_MISSION_TYPE_MISSION
#: The message types this protocol handles.
MESSAGE_TYPES: Final = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_ITEM",
        "MISSION_ITEM_INT",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST",
        "MISSION_REQUEST_INT",
        "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT",
        "MISSION_ACK",
    }
)
WARNING: Final[int] = mavlink.MAV_SEVERITY_WARNING
INFO: Final[int] = mavlink.MAV_SEVERITY_INFO


class MissionHost(Protocol):
    """The vehicle's side: its mission and where it is in it."""

    def mission_items(self) -> Sequence[MissionCommand]:
        """The stored mission (item 0 home), empty for no mission."""
        ...

    def replace_mission(self, items: tuple[MissionCommand, ...]) -> bool:
        """Install (and keep) an uploaded mission, item 0 as uploaded (the host puts home
        there); False if it could not be kept (MAV_MISSION_ERROR)."""
        ...

    def clear_mission(self) -> bool:
        """Clear the mission; False if it cannot be cleared now (running, or not kept)."""
        ...

    def set_current_item(self, seq: int) -> bool:
        """Make ``seq`` the current item; False if there is no such item to fly."""
        ...

    def mission_current(self) -> tuple[int, int, int]:
        """(current seq, MISSION_STATE, mission_mode 1 in AUTO else 0)."""
        ...

    def pop_reached(self) -> list[int]:
        """The items completed since the last call, in order."""
        ...


@dataclass(frozen=True)
class MissionProtocolConfig:
    """Limits and timing of the protocol (s, Hz)."""

    #: Most items (home included) a mission may have.
    max_items: int = 200
    #: An upload with no item for this long is abandoned (ArduPilot: 8 s).
    upload_timeout_s: float = 8.0
    #: The next request is sent again after this long without its item (ArduPilot: 1 s).
    request_retry_s: float = 1.0
    #: MISSION_CURRENT's default stream rate on each link (ArduSub sends it with its
    #: extended status, 1-2 Hz).
    current_hz: float = 1.0

    def __post_init__(self) -> None:
        if not 2 <= self.max_items <= 65535:
            raise ValueError(f"max_items = {self.max_items} must be in 2..65535")
        for name in ("upload_timeout_s", "request_retry_s", "current_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value!r} must be positive")


@dataclass
class Output:
    """What to send: ``messages`` on ``link`` (the requester's; None: every link), then
    ``broadcast`` on every link, then (MAV_SEVERITY, text) STATUSTEXTs."""

    messages: list[Message] = field(default_factory=list)
    broadcast: list[Message] = field(default_factory=list)
    texts: list[tuple[int, str]] = field(default_factory=list)
    link: Any = None


@dataclass
class _Upload:
    sysid: int
    compid: int
    count: int
    #: The link the upload came on: its requests and its final ACK go there.
    link: Any = None
    items: list[MissionCommand] = field(default_factory=list)
    last_receive_s: float = 0.0
    last_request_s: float = 0.0


class MissionProtocol:
    """One ground-station link's mission protocol; see the module docstring."""

    def __init__(
        self, mav: Any, host: MissionHost, config: MissionProtocolConfig | None = None
    ) -> None:
        self._mav = mav
        self._host = host
        self.config = config if config is not None else MissionProtocolConfig()
        self._upload: _Upload | None = None
        self._last_current: int | None = None
        self._handlers = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM": self._on_item,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST": self._on_request,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_CLEAR_ALL": self._on_clear_all,
            "MISSION_SET_CURRENT": self._on_set_current,
            "MISSION_ACK": lambda msg, out: None,  # the end of a download: nothing to answer
        }

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    def handle(self, msg: Message, now_s: float, link: Any = None) -> Output:
        """Answer one MISSION_* message (types in ``MESSAGE_TYPES``) received at ``now_s``
        on ``link`` (the answer's ``link``)."""
        out = Output(link=link)
        self._now_s = now_s
        handler = self._handlers.get(msg.get_type())
        if handler is not None:
            handler(msg, out)
        return out

    def update(self, now_s: float) -> Output:
        """Timeouts and retries of an upload; MISSION_ITEM_REACHED, and MISSION_CURRENT
        when the current item changed (its stream is the link's: ``current_msg``)."""
        up = self._upload
        out = Output(link=None if up is None else up.link)
        if up is not None:
            if now_s - up.last_receive_s > self.config.upload_timeout_s:
                self._upload = None
                out.texts.append((WARNING, "Mission upload timeout"))
                out.messages.append(
                    self._ack(up.sysid, up.compid, mavlink.MAV_MISSION_OPERATION_CANCELLED)
                )
            elif now_s - up.last_request_s > self.config.request_retry_s:
                out.messages.append(self._request(up, now_s))
        for seq in self._host.pop_reached():
            out.broadcast.append(self._mav.mission_item_reached_encode(seq))
        seq = self._host.mission_current()[0]
        if seq != self._last_current:
            out.broadcast.append(self.mission_current_msg(seq))
            self._last_current = seq
        return out

    def current_msg(self) -> Message:
        """MISSION_CURRENT now: the message of its stream."""
        return self.mission_current_msg(self._host.mission_current()[0])

    def mission_current_msg(self, seq: int) -> Message:
        _, state, mode = self._host.mission_current()
        total = max(0, len(self._host.mission_items()) - 1)  # home excluded
        return self._mav.mission_current_encode(seq, total, state, mode)

    # -- helpers ------------------------------------------------------------------------------
    def _ack(self, sysid: int, compid: int, result: int, mission_type: int = MISSION) -> Message:
        return self._mav.mission_ack_encode(sysid, compid, result, mission_type)

    def _reply_ack(self, msg: Message, out: Output, result: int) -> None:
        kind = getattr(msg, "mission_type", MISSION)
        out.messages.append(self._ack(msg.get_srcSystem(), msg.get_srcComponent(), result, kind))

    def _request(self, up: _Upload, now_s: float) -> Message:
        up.last_request_s = now_s
        return self._mav.mission_request_int_encode(up.sysid, up.compid, len(up.items), MISSION)

    @staticmethod
    def _other_type(msg: Message) -> bool:
        return getattr(msg, "mission_type", MISSION) != MISSION

    # -- handlers -----------------------------------------------------------------------------
    def _on_count(self, msg: Message, out: Output) -> None:
        if self._other_type(msg):
            self._reply_ack(msg, out, mavlink.MAV_MISSION_UNSUPPORTED)
            return
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        up = self._upload
        if up is not None and (up.sysid, up.compid) != sender:
            self._reply_ack(msg, out, mavlink.MAV_MISSION_DENIED)
            return
        self._upload = None  # the same sender restarts its upload
        if msg.count > self.config.max_items:
            self._reply_ack(msg, out, mavlink.MAV_MISSION_NO_SPACE)
            out.texts.append((WARNING, f"Only {self.config.max_items} items are supported"))
            return
        if msg.count == 0:
            self._complete(msg, out, [])
            return
        up = _Upload(*sender, count=msg.count, link=out.link, last_receive_s=self._now_s)
        self._upload = up
        out.messages.append(self._request(up, self._now_s))

    def _on_item(self, msg: Message, out: Output) -> None:
        if self._other_type(msg):
            self._reply_ack(msg, out, mavlink.MAV_MISSION_UNSUPPORTED)
            return
        up = self._upload
        if up is None:
            self._reply_ack(msg, out, mavlink.MAV_MISSION_ERROR)
            return
        if msg.seq != len(up.items):
            self._reply_ack(msg, out, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (up.sysid, up.compid):
            self._reply_ack(msg, out, mavlink.MAV_MISSION_DENIED)
            return
        try:
            cmd = MissionCommand.from_msg(msg)
        except MissionItemError as exc:
            result, reason = exc.result, str(exc)
        else:
            result, reason = check_command(msg.seq, cmd)
        if result != ACCEPTED:
            self._upload = None
            self._reply_ack(msg, out, result)
            out.texts.append(
                (WARNING, f"Mission item {msg.seq} refused: {result_name(result)}: {reason}")
            )
            return
        up.items.append(cmd)
        up.last_receive_s = self._now_s
        if len(up.items) == up.count:
            self._upload = None
            self._complete(msg, out, up.items)
        else:
            out.messages.append(self._request(up, self._now_s))

    def _complete(self, msg: Message, out: Output, items: list[MissionCommand]) -> None:
        if not self._host.replace_mission(tuple(items)):
            self._reply_ack(msg, out, mavlink.MAV_MISSION_ERROR)
            return
        self._reply_ack(msg, out, ACCEPTED)
        out.texts.append((INFO, "Flight plan received"))

    def _on_request_list(self, msg: Message, out: Output) -> None:
        if self._other_type(msg):
            self._reply_ack(msg, out, mavlink.MAV_MISSION_UNSUPPORTED)
        elif self._upload is not None:
            self._reply_ack(msg, out, mavlink.MAV_MISSION_DENIED)
        else:
            out.messages.append(self._count_msg(msg))

    def _count_msg(self, msg: Message) -> Message:
        n = len(self._host.mission_items())
        return self._mav.mission_count_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), n, MISSION
        )

    def _on_request(self, msg: Message, out: Output) -> None:
        if self._other_type(msg):
            return  # ArduPilot ignores requests of a type it has no protocol for
        if self._upload is not None:
            self._reply_ack(msg, out, mavlink.MAV_MISSION_DENIED)
            return
        items = self._host.mission_items()
        seq = msg.seq
        if seq != 0 and seq >= len(items):
            out.messages.append(self._count_msg(msg))
            self._reply_ack(msg, out, mavlink.MAV_MISSION_ERROR)
            return
        cmd = items[seq] if items else home_command()
        current = 1 if items and seq == self._host.mission_current()[0] else 0
        dest = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_type() == "MISSION_REQUEST":
            out.messages.append(self._item_float(dest, seq, cmd, current))
            return
        out.messages.append(
            self._mav.mission_item_int_encode(
                *dest,
                seq,
                cmd.frame,
                cmd.command,
                current,
                cmd.autocontinue,
                cmd.param1,
                cmd.param2,
                cmd.param3,
                cmd.param4,
                cmd.x,
                cmd.y,
                cmd.z,
                MISSION,
            )
        )

    def _item_float(
        self, dest: tuple[int, int], seq: int, cmd: MissionCommand, current: int
    ) -> Message:
        scale = 1.0 / E7 if cmd.frame in GLOBAL_FRAMES else 1.0
        return self._mav.mission_item_encode(
            *dest,
            seq,
            cmd.frame,
            cmd.command,
            current,
            cmd.autocontinue,
            cmd.param1,
            cmd.param2,
            cmd.param3,
            cmd.param4,
            cmd.x * scale,
            cmd.y * scale,
            cmd.z,
            MISSION,
        )

    def _on_clear_all(self, msg: Message, out: Output) -> None:
        if self._other_type(msg):
            self._reply_ack(msg, out, mavlink.MAV_MISSION_UNSUPPORTED)
            return
        ok = self._upload is None and self._host.clear_mission()
        self._reply_ack(msg, out, ACCEPTED if ok else mavlink.MAV_MISSION_ERROR)

    def _on_set_current(self, msg: Message, out: Output) -> None:
        if self._host.set_current_item(msg.seq):
            out.messages.append(self.mission_current_msg(msg.seq))

    def set_current(self, seq: int) -> Message | None:
        """MAV_CMD_DO_SET_MISSION_CURRENT (MAVProxy's ``wp set``): the MISSION_CURRENT to
        send after the ACCEPTED, or None for MAV_RESULT_FAILED (no such item). Its param2
        (reset jump counters) changes nothing: this vehicle flies no jumps."""
        if not self._host.set_current_item(seq):
            return None
        return self.mission_current_msg(seq)
