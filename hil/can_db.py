"""The vehicle CAN database (hil/vehicle.dbc) and an end-to-end protected codec for it.

The DBC is the contract between the autopilot and the hydroplane servos and the
trim-tank pump (thesis section 2.4: two electro-hydraulic plane servos limited to
+-30 deg, and a pump setting the auxiliary-tank content M_e of (2.4), slug).
Signals travel in the DBC's physical units: deg for plane angles (the autopilot
converts to and from rad through hil.units), slug and slug/s for the tank.

End-to-end protection, in the spirit of AUTOSAR E2E profile 1:

- every protected message (one with ``Counter`` and ``Crc`` signals) ends with a
  CRC-8 SAE J1850 byte over the CAN ID as two bytes (low byte first, like
  profile 1's data ID) followed by every data byte before the CRC, so a frame
  copied onto another ID fails its CRC;
- its 4-bit ``Counter`` rolls +1 mod 16 per frame. ``FrameEncoder`` keeps one
  counter per message on the sending side; ``FrameValidator`` checks it on the
  receiving side and rejects repeated and skipped counters, frames whose length
  differs from the DBC and frames with a bad CRC, counting each reason;
- a decoded value outside its signal's DBC [min, max] is rejected (``range``),
  whatever the frame's other signals (an ``Ok`` = 1) say.

Authentication in the style of AUTOSAR SecOC (hil.secoc, docs/can_security.md):
every protected message also carries a 24-bit truncated MAC (``Mac``, bytes 4..6),
and its ``Counter`` is the 4 least significant bits of a 64-bit freshness value.
Given a key, ``FrameEncoder`` fills the MAC and ``FrameValidator`` checks it with a
freshness value newer than the last accepted (reasons ``mac`` and ``replay``) in
place of the counter rule. Without a key (a bus without SecOC, a logger) the
encoder sends Mac = 0 and the validator checks the E2E protection only.

The validator also counts ``intrusions``: frames that only a second sender of the
message explains (a MAC failure behind a good CRC, a replay of an authentic frame,
or without a key a repeated counter with other data than the frame it repeats).

A servo combines the pieces like this: each ``Accepted`` command feeds a
``CommandWatchdog``; when the watchdog reports ``TIMED_OUT`` the servo goes to
its failsafe and calls ``FrameValidator.reset`` so the first frame after the
outage is accepted whatever its counter.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from pathlib import Path
from types import MappingProxyType
from typing import Final

import can
import cantools
from cantools.database.can import Database, Message
from cantools.database.conversion import BaseConversion, IdentityConversion
from crccheck.crc import Crc8SaeJ1850

from hil.secoc import FV_EPOCH, MAC_BYTES, FreshnessVerifier, SecOcKey, Verdict

#: The vehicle's CAN database, installed next to this module as package data.
DBC_PATH: Final = Path(__file__).with_name("vehicle.dbc")

PLANE_CMD: Final = "PLANE_CMD"
TRIM_CMD: Final = "TRIM_CMD"
BOW_STATUS: Final = "BOW_STATUS"
STERN_STATUS: Final = "STERN_STATUS"
TRIM_STATUS: Final = "TRIM_STATUS"

AUTOPILOT: Final = "AUTOPILOT"
BOW_SERVO: Final = "BOW_SERVO"
STERN_SERVO: Final = "STERN_SERVO"
TRIM_PUMP: Final = "TRIM_PUMP"
#: CANopen-style node ids; a node's heartbeat has ID HEARTBEAT_BASE_ID + node id.
NODE_IDS: Final[Mapping[str, int]] = MappingProxyType(
    {AUTOPILOT: 1, BOW_SERVO: 2, STERN_SERVO: 3, TRIM_PUMP: 4}
)
HEARTBEAT_BASE_ID: Final = 0x700
#: Heartbeat message name of each node.
HEARTBEATS: Final[Mapping[str, str]] = MappingProxyType(
    {node: f"{node}_HEARTBEAT" for node in NODE_IDS}
)

COUNTER_SIGNAL: Final = "Counter"
CRC_SIGNAL: Final = "Crc"
MAC_SIGNAL: Final = "Mac"
MODE_SIGNAL: Final = "Mode"
STATE_SIGNAL: Final = "State"
REJECTED_FRAMES_SIGNAL: Final = "RejectedFrames"
COUNTER_BITS: Final = 4
COUNTER_MODULO: Final = 1 << COUNTER_BITS
#: Bytes of a secured frame: data bytes 0..3 hold the authentic signals and the
#: counter, 4..6 the MAC, 7 the CRC.
SECURED_LENGTH: Final = 8
AUTHENTIC_BYTES: Final = 4
#: A command times out after this many of its cycle times without a valid frame: 300 ms
#: for PLANE_CMD, twice the longest stall of the autopilot's loop measured on a loaded
#: 2-core host (143 ms, docs/performance.md "Real time on a loaded machine"), and three
#: periods of a 10 Hz autopilot (the thesis's 0.1 s step).
COMMAND_TIMEOUT_CYCLES: Final = 15


class CommandMode(IntEnum):
    """``Mode`` of PLANE_CMD and TRIM_CMD (VAL_ tables of the DBC)."""

    HOLD = 0
    POSITION = 1
    FAILSAFE = 2


class NodeState(IntEnum):
    """``State`` of the heartbeats: CANopen NMT states (VAL_ tables of the DBC)."""

    BOOT = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127


class DatabaseError(ValueError):
    """The DBC breaks an assumption the codec is built on."""


class UnknownMessageError(ValueError):
    """A message name that is not in the DBC."""


class CanEncodeError(ValueError):
    """Physical values that cannot be encoded (missing, unknown, non-finite, out of range)."""


class RejectReason(StrEnum):
    """Why a received frame was rejected."""

    LENGTH = "length"
    CRC = "crc"
    COUNTER_REPEAT = "counter_repeat"
    COUNTER_SKIP = "counter_skip"
    RANGE = "range"
    MAC = "mac"
    REPLAY = "replay"


class FrameError(ValueError):
    """A received frame that cannot be decoded."""


class UnknownFrameError(FrameError):
    """A frame whose ID (or kind: extended, remote, error frame) is not in the DBC."""


class LengthError(FrameError):
    """A frame whose length differs from the DBC's."""

    reason = RejectReason.LENGTH


class CrcError(FrameError):
    """A frame whose CRC byte does not match its ID and data."""

    reason = RejectReason.CRC


def _load_database(path: Path) -> Database:
    db = cantools.database.load_file(path, strict=True)
    if not isinstance(db, Database):
        raise DatabaseError(f"{path} is not a CAN database")
    return db


DATABASE: Final = _load_database(DBC_PATH)


def message(name: str) -> Message:
    """The DBC message ``name``; raises UnknownMessageError."""
    try:
        return DATABASE.get_message_by_name(name)
    except KeyError:
        names = sorted(m.name for m in DATABASE.messages)
        raise UnknownMessageError(
            f"no message {name!r} in {DBC_PATH.name}; known: {names}"
        ) from None


def frame_id(name: str) -> int:
    """The 11-bit CAN ID of message ``name``."""
    return int(message(name).frame_id)


def cycle_time_s(name: str) -> float:
    """Cycle time of message ``name`` (``GenMsgCycleTime``), s."""
    ms = message(name).cycle_time
    if ms is None:
        raise DatabaseError(f"message {name} has no GenMsgCycleTime")
    return ms / 1000.0


def command_timeout_s(name: str) -> float:
    """Time without a valid frame of ``name`` after which a receiver declares a timeout, s."""
    return COMMAND_TIMEOUT_CYCLES * cycle_time_s(name)


@functools.cache
def is_protected(name: str) -> bool:
    """Message ``name`` carries the rolling counter and the CRC."""
    return CRC_SIGNAL in {s.name for s in message(name).signals}


PLANE_CMD_ID: Final = frame_id(PLANE_CMD)
TRIM_CMD_ID: Final = frame_id(TRIM_CMD)
BOW_STATUS_ID: Final = frame_id(BOW_STATUS)
STERN_STATUS_ID: Final = frame_id(STERN_STATUS)
TRIM_STATUS_ID: Final = frame_id(TRIM_STATUS)


#: CRC-8 SAE J1850's initial register and final XOR (its polynomial is 0x1D).
_CRC8_INIT: Final = 0xFF
_CRC8_XOR_OUT: Final = 0xFF


def _crc8_table() -> tuple[int, ...]:
    """CRC-8 SAE J1850's register after each byte value from a zero register, computed by
    crccheck: with it the CRC costs one lookup per byte instead of eight shifts."""
    return tuple(
        int(Crc8SaeJ1850.calc(bytes([b]), initvalue=0)) ^ _CRC8_XOR_OUT for b in range(256)
    )


_CRC8_TABLE: Final = _crc8_table()


def e2e_crc(can_id: int, payload: bytes) -> int:
    """CRC-8 SAE J1850 over ``can_id`` (two bytes, low first) and ``payload`` (data before CRC)."""
    reg = _CRC8_INIT
    for byte in (can_id & 0xFF, (can_id >> 8) & 0xFF, *payload):
        reg = _CRC8_TABLE[reg ^ byte]
    return reg ^ _CRC8_XOR_OUT


def _check_database(db: Database) -> None:
    """Fail at import if the DBC breaks what encoder and validator rely on."""
    for msg in db.messages:
        where = f"{DBC_PATH.name}: {msg.name}"
        if msg.is_extended_frame or msg.is_fd or msg.frame_id > 0x7FF:
            raise DatabaseError(f"{where}: only classic CAN with 11-bit IDs is supported")
        signals = {s.name: s for s in msg.signals}
        if any(s.byte_order != "little_endian" for s in msg.signals):
            raise DatabaseError(f"{where}: signals must be little-endian")
        if (CRC_SIGNAL in signals) != (COUNTER_SIGNAL in signals):
            raise DatabaseError(f"{where}: needs both {COUNTER_SIGNAL} and {CRC_SIGNAL}, or none")
        if (CRC_SIGNAL in signals) != (MAC_SIGNAL in signals):
            raise DatabaseError(f"{where}: a protected message is secured too ({MAC_SIGNAL})")
        if CRC_SIGNAL in signals:
            crc, mac, counter = (signals[n] for n in (CRC_SIGNAL, MAC_SIGNAL, COUNTER_SIGNAL))
            if msg.length != SECURED_LENGTH or crc.length != 8 or crc.start != 56:
                raise DatabaseError(f"{where}: {CRC_SIGNAL} must be the last of 8 bytes")
            # With the MAC and the CRC there, the other signals can only be in bytes 0..3.
            if mac.start != 8 * AUTHENTIC_BYTES or mac.length != 8 * MAC_BYTES:
                raise DatabaseError(f"{where}: {MAC_SIGNAL} must be bytes 4..6")
            if counter.length != COUNTER_BITS or COUNTER_MODULO != FV_EPOCH:
                raise DatabaseError(f"{where}: {COUNTER_SIGNAL} must have {COUNTER_BITS} bits")
        for s in msg.signals:
            if s.is_float or s.minimum is None or s.maximum is None or not s.scale > 0:
                raise DatabaseError(
                    f"{where}.{s.name}: signals must be integers with a range and a positive scale"
                )
            bits = 1 << s.length
            lowest, highest = (-bits // 2, bits // 2 - 1) if s.is_signed else (0, bits - 1)
            raw = [s.conversion.numeric_scaled_to_raw(v) for v in (s.minimum, s.maximum)]
            if not lowest <= raw[0] <= raw[1] <= highest:
                raise DatabaseError(f"{where}.{s.name}: its range does not fit {s.length} bits")
        for signal_name, enum in ((MODE_SIGNAL, CommandMode), (STATE_SIGNAL, NodeState)):
            if signal_name in signals:
                choices = {int(k): str(v) for k, v in (signals[signal_name].choices or {}).items()}
                if choices != {m.value: m.name for m in enum}:
                    raise DatabaseError(
                        f"{where}: VAL_ of {signal_name} differ from {enum.__name__}"
                    )
    by_name = {m.name: m for m in db.messages}
    for node, node_id in NODE_IDS.items():
        heartbeat = by_name.get(HEARTBEATS[node])
        if (
            heartbeat is None
            or heartbeat.frame_id != HEARTBEAT_BASE_ID + node_id
            or heartbeat.senders != [node]
        ):
            raise DatabaseError(f"{HEARTBEATS[node]} must be sent by {node} on 0x700 + {node_id}")


_check_database(DATABASE)


def rejected_frames_max(name: str) -> int:
    """Largest value of message ``name``'s saturating ``RejectedFrames`` count (its raw max)."""
    return (1 << message(name).get_signal_by_name(REJECTED_FRAMES_SIGNAL).length) - 1


@functools.cache
def signal_ranges(name: str) -> Mapping[str, tuple[float, float]]:
    """(min, max) of each signal of message ``name`` in the DBC, +-inf where it gives none."""
    return MappingProxyType(
        {
            signal.name: (
                -math.inf if signal.minimum is None else signal.minimum,
                math.inf if signal.maximum is None else signal.maximum,
            )
            for signal in message(name).signals
        }
    )


class _Layout:
    """Message ``name``'s signals as bit fields of the frame's little-endian integer,
    read off the DBC once, with each signal's cantools conversion: the frames of
    cantools' encode and decode without its per-call layers (dicts of raw values,
    bitstruct formats, the strict check). tests/test_can_db.py holds both directions
    to cantools for every message."""

    __slots__ = ("fields", "length")

    def __init__(self, msg: Message) -> None:
        self.length = msg.length
        #: (name, start bit, mask, sign bit or 0, DBC min, DBC max, physical -> raw,
        #: scale, offset)
        self.fields = tuple(
            (
                s.name,
                s.start,
                (1 << s.length) - 1,
                1 << (s.length - 1) if s.is_signed else 0,
                s.minimum,
                s.maximum,
                _to_raw(s.conversion),
                s.conversion.scale,
                s.conversion.offset,
            )
            for s in msg.signals
        )

    def pack(self, values: Mapping[str, float | str]) -> bytes | None:
        """The frame's data bytes when every signal is given, nothing else, each a number
        within its DBC [min, max] (values cantools' strict check passes, which then fit
        their bits: _check_database); None otherwise, for cantools' own encode to judge.
        Anything else in ``values`` (a string, NaN, an object) gives None too."""
        if len(values) != len(self.fields):
            return None
        packed = 0
        for name, start, mask, _, low, high, to_raw, _, _ in self.fields:
            value = values.get(name)
            if not isinstance(value, int | float) or not low <= value <= high:
                return None
            packed |= (to_raw(value) & mask) << start
        return packed.to_bytes(self.length, "little")

    def unpack(self, data: bytes) -> dict[str, float]:
        """Physical values of ``data`` (exactly the message's length), enumerated signals
        as numbers: cantools' ``decode(data, decode_choices=False, scaling=True)``, whose
        every conversion of a number is raw * scale + offset."""
        packed = int.from_bytes(data, "little")
        values = {}
        for name, start, mask, sign, _, _, _, scale, offset in self.fields:
            raw = (packed >> start) & mask
            if raw & sign:
                raw -= mask + 1
            values[name] = raw * scale + offset
        return values


def _to_raw(conversion: BaseConversion) -> Callable[[float], int]:
    """cantools' physical -> raw conversion of a number; ``round`` itself where that is
    all it does (scale 1, offset 0: most signals), a call less per signal."""
    inner = getattr(conversion, "_conversion", conversion)  # a VAL_ table's numbers
    return round if isinstance(inner, IdentityConversion) else conversion.numeric_scaled_to_raw


@functools.cache
def _layout(name: str) -> _Layout:
    return _Layout(message(name))


@functools.cache
def _ranges(name: str) -> tuple[tuple[str, float, float], ...]:
    """(signal, min, max) of message ``name``, widened by half a step for the rounding
    of raw * scale."""
    return tuple(
        (s.name, float(s.minimum) - abs(s.scale) / 2, float(s.maximum) + abs(s.scale) / 2)
        for s in message(name).signals
        if s.minimum is not None and s.maximum is not None
    )


def out_of_range(name: str, values: Mapping[str, float]) -> str | None:
    """The first signal of ``values`` outside its DBC [min, max], described; None if none."""
    for signal, low, high in _ranges(name):
        value = values.get(signal)
        if value is not None and not low <= value <= high:
            return f"{name}.{signal} = {value:g} outside the DBC's range"
    return None


def _check_values(msg: Message, values: Mapping[str, float | str]) -> None:
    """Reject what cantools would misreport (NaN) or report obscurely (bad choice names)."""
    for key, value in values.items():
        if isinstance(value, str):
            signal = next((s for s in msg.signals if s.name == key), None)
            choices = [str(c) for c in (signal.choices or {}).values()] if signal else []
            if value not in choices:
                raise CanEncodeError(f"{msg.name}.{key}: {value!r} is not one of {choices}")
        elif not isinstance(value, int | float) or not math.isfinite(value):
            raise CanEncodeError(f"{msg.name}.{key}: expected a finite number, got {value!r}")


class FrameEncoder:
    """Encodes physical values into frames, with one freshness value per protected message
    (its low 4 bits are the rolling counter); with ``key`` the frames carry their MAC."""

    def __init__(self, key: SecOcKey | None = None) -> None:
        self._key = key
        self._counters: dict[str, int] = {}

    def reset(self) -> None:
        """Restart every counter at 0 (a node restart)."""
        self._counters.clear()

    def encode(self, name: str, values: Mapping[str, float | str]) -> can.Message:
        """Frame of message ``name`` from its physical values (DBC units: deg, slug, slug/s, s).

        ``values`` holds every signal except ``Counter``, ``Mac`` and ``Crc``, which
        the encoder fills. Enumerated signals take a number or a VAL_ name. A value
        outside the DBC's [min, max] raises CanEncodeError: nothing is clipped.
        """
        msg = message(name)
        protected = is_protected(name)
        reserved = {COUNTER_SIGNAL, MAC_SIGNAL, CRC_SIGNAL} & set(values) if protected else set()
        if reserved:
            raise CanEncodeError(f"{name}: {sorted(reserved)} are set by the encoder, not given")
        counter = self._counters.get(name, 0)
        full = (
            {**values, COUNTER_SIGNAL: counter % COUNTER_MODULO, MAC_SIGNAL: 0, CRC_SIGNAL: 0}
            if protected
            else dict(values)
        )
        packed = _layout(name).pack(full)
        if packed is None:  # a value refused below, or cantools' strict encode judges
            _check_values(msg, values)
            try:
                packed = msg.encode(full, scaling=True, padding=False, strict=True)
            except (cantools.database.EncodeError, ValueError) as exc:
                raise CanEncodeError(f"{name}: {exc}") from exc
        data = bytearray(packed)
        if protected:
            if self._key is not None:
                mac = self._key.mac(msg.frame_id, bytes(data[:AUTHENTIC_BYTES]), counter)
                data[AUTHENTIC_BYTES : AUTHENTIC_BYTES + MAC_BYTES] = mac
            data[-1] = e2e_crc(msg.frame_id, data[:-1])
            # The freshness advances only for frames actually produced.
            self._counters[name] = counter + 1
        return can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False)


def _message_of(frame: can.Message) -> Message:
    if frame.is_extended_id or frame.is_remote_frame or frame.is_error_frame:
        raise UnknownFrameError(f"not a standard data frame: {frame}")
    try:
        return DATABASE.get_message_by_frame_id(frame.arbitration_id)
    except KeyError:
        raise UnknownFrameError(f"no message with ID 0x{frame.arbitration_id:03X}") from None


def decode(frame: can.Message) -> tuple[str, dict[str, float]]:
    """Name and physical values (Counter and Crc included) of a received frame.

    Checks length and CRC, not the counter (that needs state: FrameValidator).
    Enumerated signals come back as numbers (see CommandMode, NodeState).
    Raises UnknownFrameError, LengthError or CrcError.
    """
    msg = _message_of(frame)
    data = bytes(frame.data)
    if frame.dlc != msg.length or len(data) != msg.length:
        raise LengthError(
            f"{msg.name}: {len(data)} data bytes (DLC {frame.dlc}), the DBC says {msg.length}"
        )
    if is_protected(msg.name):
        expected = e2e_crc(msg.frame_id, data[:-1])
        if data[-1] != expected:
            raise CrcError(f"{msg.name}: CRC 0x{data[-1]:02X}, expected 0x{expected:02X}")
    return msg.name, _layout(msg.name).unpack(data)


@dataclass(frozen=True)
class Accepted:
    """A valid frame and its physical values."""

    name: str
    values: Mapping[str, float]


@dataclass(frozen=True)
class Rejected:
    """A frame of a watched message that failed a check, and why."""

    name: str
    reason: RejectReason
    detail: str


class FrameValidator:
    """Receiver-side checks of length, CRC, signal ranges and freshness, per message.

    ``names`` are the messages this receiver consumes (default: all of the DBC);
    frames of other or unknown IDs are ignored. Frames failing length, CRC or a
    range are rejected and leave the freshness state alone.

    Without ``key``: a counter equal to the last accepted one + 1 mod 16 is
    accepted, as is any counter on the first frame after construction or
    ``reset``. A repeated counter is rejected; a skipped one is rejected and
    resynchronises, so the next in-order frame passes.

    With ``key``, for the protected messages: the MAC must match with a freshness
    value newer than the last accepted (hil.secoc.FreshnessVerifier; ``now_s``, the
    receiver's clock in s, sizes the window after lost frames); ``reset`` does not
    forget the freshness, so no frame is ever accepted twice.
    """

    def __init__(self, names: Iterable[str] | None = None, key: SecOcKey | None = None) -> None:
        chosen = [m.name for m in DATABASE.messages] if names is None else list(names)
        self._ids = {frame_id(n) for n in chosen}
        self._key = key
        self._last: dict[str, tuple[int, bytes]] = {}
        self._freshness = {n: FreshnessVerifier(cycle_time_s(n)) for n in chosen if is_protected(n)}
        self._rejections: Counter[RejectReason] = Counter()
        self.intrusions = 0
        #: What the last intrusion was (message and reason), None before the first.
        self.last_intrusion: str | None = None

    @property
    def authenticating(self) -> bool:
        return self._key is not None

    def reset(self, name: str | None = None) -> None:
        """Forget the last counter of ``name`` (all messages if None): start or after a
        timeout. The freshness of authenticated messages is kept."""
        if name is None:
            self._last.clear()
        else:
            message(name)
            self._last.pop(name, None)

    @property
    def rejections(self) -> Mapping[RejectReason, int]:
        """Rejected frames per reason since construction."""
        return {reason: self._rejections[reason] for reason in RejectReason}

    @property
    def rejected_total(self) -> int:
        return sum(self._rejections.values())

    def rejected_frames(self, name: str) -> int:
        """The saturating count for status message ``name``'s ``RejectedFrames`` signal."""
        return min(self.rejected_total, rejected_frames_max(name))

    def validate(
        self, frame: can.Message, now_s: float | None = None
    ) -> Accepted | Rejected | None:
        """Check one frame received at ``now_s``; None when it is not a watched message."""
        try:
            msg = _message_of(frame)
        except UnknownFrameError:
            return None
        if msg.frame_id not in self._ids:
            return None
        try:
            name, values = decode(frame)
        except (LengthError, CrcError) as exc:
            return self._reject(msg.name, exc.reason, str(exc))
        bad = out_of_range(name, values)
        if bad is not None:
            return self._reject(name, RejectReason.RANGE, bad)
        if COUNTER_SIGNAL not in values:
            return Accepted(name, values)
        data = bytes(frame.data)
        if self._key is not None:
            return self._authenticate(msg, name, values, data, now_s)
        counter = int(values[COUNTER_SIGNAL])
        last = self._last.get(name)
        if last is not None:
            step = (counter - last[0]) % COUNTER_MODULO
            if step == 0:
                if data != last[1]:
                    self._intrusion(name, "a repeated counter with other data")
                return self._reject(name, RejectReason.COUNTER_REPEAT, f"counter {counter} again")
            if step != 1:
                self._last[name] = (counter, data)
                return self._reject(
                    name, RejectReason.COUNTER_SKIP, f"counter {counter} after {last[0]}"
                )
        self._last[name] = (counter, data)
        return Accepted(name, values)

    def _authenticate(
        self,
        msg: Message,
        name: str,
        values: dict[str, float],
        data: bytes,
        now_s: float | None,
    ) -> Accepted | Rejected:
        assert self._key is not None
        result = self._freshness[name].verify(
            self._key,
            msg.frame_id,
            data[:AUTHENTIC_BYTES],
            int(values[COUNTER_SIGNAL]),
            data[AUTHENTIC_BYTES : AUTHENTIC_BYTES + MAC_BYTES],
            now_s,
        )
        if result.verdict is Verdict.AUTHENTIC:
            return Accepted(name, values)
        # The CRC was good: not a damaged frame but one its genuine sender did not send now.
        if result.verdict is Verdict.REPLAY:
            self._intrusion(name, "a replayed frame")
            return self._reject(
                name, RejectReason.REPLAY, f"freshness {result.freshness} already accepted"
            )
        self._intrusion(name, "a MAC failure")
        return self._reject(name, RejectReason.MAC, "no freshness in the window verifies the MAC")

    def _intrusion(self, name: str, what: str) -> None:
        self.intrusions += 1
        self.last_intrusion = f"{name}: {what}"

    def _reject(self, name: str, reason: RejectReason, detail: str) -> Rejected:
        self._rejections[reason] += 1
        return Rejected(name, reason, detail)


class WatchdogEvent(StrEnum):
    TIMED_OUT = "timed_out"
    RECOVERED = "recovered"


class CommandWatchdog:
    """Command timeout for a receiver's failsafe, on the receiver's clock (s).

    Starts timed out (no command yet). ``feed(t)`` with the time of each valid
    command; ``poll(t)`` as time passes. A command older than ``timeout_s`` (more
    than, not equal) is a timeout. Each call returns the transition it caused,
    if any: TIMED_OUT once when the command goes stale, RECOVERED on the first
    valid command after that.
    """

    def __init__(self, timeout_s: float) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise ValueError(f"timeout_s must be a positive finite number of s, got {timeout_s!r}")
        self.timeout_s = timeout_s
        self._last_command: float | None = None
        self._now = -math.inf
        self._timed_out = True

    @property
    def timed_out(self) -> bool:
        return self._timed_out

    def _advance(self, t: float) -> None:
        if not math.isfinite(t):
            raise ValueError(f"time must be finite, got {t!r}")
        if t < self._now:
            raise ValueError(f"time went backwards: {t} s after {self._now} s")
        self._now = t

    def feed(self, t: float) -> WatchdogEvent | None:
        """A valid command arrived at ``t``."""
        self._advance(t)
        self._last_command = t
        if self._timed_out:
            self._timed_out = False
            return WatchdogEvent.RECOVERED
        return None

    def poll(self, t: float) -> WatchdogEvent | None:
        """Time is now ``t``: TIMED_OUT when the last command just became stale."""
        self._advance(t)
        if self._timed_out or self._last_command is None:
            return None
        if t - self._last_command > self.timeout_s:
            self._timed_out = True
            return WatchdogEvent.TIMED_OUT
        return None
