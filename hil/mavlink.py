"""MAVLink for every HIL process: one protocol setup and a loopback-only UDP endpoint.

Importing this module is the one place that selects MAVLink 2 (``MAVLINK20=1``
must be set before pymavlink is imported) and the ``ardupilotmega`` dialect
(pymavlink's default is now ``all``). Everything else imports ``mavlink`` (the
dialect module) and ``mavutil`` from here, never from pymavlink directly.

``MavEndpoint`` is a thin wrapper over ``mavutil.mavlink_connection`` for UDP:

- ``udpin`` binds ``host:port`` (port 0: an ephemeral port, reported by
  ``port``) and answers the peers it has heard from. pymavlink 2.4.50 answers
  *every* peer heard so far (``peers``), not only the last one. Nothing sent
  before the first datagram from a peer arrives can be delivered: ``send``
  returns False and the message is neither sent nor logged.
- ``udpout`` sends to ``host:port`` and receives the replies on its own
  (ephemeral) socket.
- Only loopback hosts (127.0.0.0/8, ``localhost``) unless ``allow_remote=True``:
  the simulator link must not leave the machine by accident. pymavlink's UDP
  links are IPv4 only, so ``::1`` is refused with that reason.
- ``recv(timeout_s)`` blocks on the socket with ``select`` (no sleep polling).
  Each datagram is parsed on its own: MAVLink over UDP never splits a packet
  across datagrams, so bytes left over at the end of one are a damaged packet
  and are dropped rather than allowed to swallow the start of the next.
  Damaged data (bad prefix, CRC, length) and messages outside the dialect are
  counted in ``bad_packets`` and never raised or returned.
- Input budget (every process on the machine is untrusted input): the socket is
  drained with cheap bounded reads (at most ``_FILL_READS`` datagrams and
  ``_FILL_BUDGET_S`` per fill) into one queue per source address. A datagram
  longer than ``max_datagram`` (read with MSG_TRUNC into a bounded buffer, so a
  60 kB datagram costs a 2 kB copy) is dropped unparsed (``oversized``). The
  queues are served round robin, the *trusted* sources first (a udpout link's
  destination, the configured peer; on a signed link, every source that sent an
  authenticated message; on an unsigned udpin link, the first source that sent a
  good message), so a flood from one source cannot starve another; an untrusted
  source's queue holds at most ``_SOURCE_QUEUE`` datagrams and at most
  ``_MAX_SOURCES`` untrusted sources are queued (the rest: ``dropped``). Parsing for
  untrusted sources draws on a time budget (a token bucket: ``_PARSE_BURST_S``,
  refilled at ``_PARSE_SHARE`` of wall time); while it is spent, their datagrams
  wait in their queues (``recv`` waits for the refill no longer than its
  timeout). A udpin link answers only sources that sent a good (authenticated,
  on a signed link) message.
- Sending packs with ``pack_message``: the bytes pymavlink's ``MAVLink.send`` would
  write (signature included), from a per-type layout read off the dialect's generated
  classes, without pymavlink's per-message header objects and CRC wrappers; a test
  holds it to pymavlink's bytes for every message type of the dialect.
- Sending never raises for a message that cannot be packed (a field out of its
  wire type's range): it is dropped, counted in ``unsendable`` and logged.
- Signing (``signing_key_file``): MAVLink 2 signing as the standard specifies,
  with pymavlink's implementation (``setup_signing``). The key file holds a
  passphrase whose SHA-256 is the 32-byte key (MAVProxy's ``signing setup`` /
  ``signing key`` derivation); it must not be readable by group or others. Every
  outgoing packet is signed; every incoming packet that is unsigned (MAVLink 1
  included) or badly signed (wrong key, replayed or old timestamp) is refused and
  counted (``unsigned_refused``, ``bad_signature``). The signature is checked
  before the replay timestamp is recorded (pymavlink records it first, so one
  forged packet with a far-future timestamp would lock the genuine sender out).
  The key itself is never logged, printed or put in a configuration echo.
- Every packet sent or received (not the damaged ones) goes to the ``tlog``;
  on a signed link the log holds the packets *unsigned* (flag cleared, signature
  block dropped, CRC recomputed): a log never carries a signature, and lockstep
  logs stay byte-identical between runs although each run has its own key and
  the signing timestamps follow the wall clock.
"""

from __future__ import annotations

import collections
import hashlib
import logging
import math
import operator
import os
import secrets
import select
import socket
import stat
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final, Literal, Protocol, get_args

DIALECT: Final = "ardupilotmega"
os.environ["MAVLINK20"] = "1"
os.environ["MAVLINK_DIALECT"] = DIALECT

# Only after the environment above is set.
from pymavlink import mavutil  # noqa: E402

from hil.net import LOOPBACK, MAX_UDP_PAYLOAD, is_loopback  # noqa: E402

# Explicitly, in case pymavlink was imported before this module set the environment.
mavutil.set_dialect(DIALECT)
mavlink = mavutil.mavlink
if mavlink is None or mavlink.WIRE_PROTOCOL_VERSION != "2.0":
    raise ImportError("pymavlink did not load the MAVLink 2 ardupilotmega dialect")


class PacketLog(Protocol):
    """Where an endpoint logs its packets: hil.tlog.TlogWriter (which imports this module)."""

    def write(
        self, packet: mavlink.MAVLink_message | bytes | bytearray, time_usec: int | None = None
    ) -> None: ...

    def write_records(
        self, packets: list[mavlink.MAVLink_message | bytes | bytearray], time_usec: int | None
    ) -> None: ...


__all__ = [
    "DIALECT",
    "MAX_PACKET_BYTES",
    "LinkConfigError",
    "MavEndpoint",
    "NonLoopbackHostError",
    "Role",
    "UdpLinkConfig",
    "load_signing_key",
    "mavlink",
    "mavutil",
    "pack_message",
    "unsigned_packet",
    "write_signing_key",
]

log = logging.getLogger(__name__)

Role = Literal["udpin", "udpout"]
Address = tuple[str, int]

#: ``send_all``'s datagram size limit (``hil.net.MAX_UDP_PAYLOAD``).
MAX_DATAGRAM_BYTES: Final = MAX_UDP_PAYLOAD
#: The longest MAVLink 2 packet: 10 header + 255 payload + 2 CRC + 13 signature bytes.
MAX_PACKET_BYTES: Final = 280
#: Datagrams read from the socket per fill at most, and the time a fill may take, s.
_FILL_READS: Final = 1024
_FILL_BUDGET_S: Final = 4e-3
#: Datagrams queued per untrusted source at most, and untrusted sources queued at most
#: (a trusted source's queue is parsed before the socket is read again).
_SOURCE_QUEUE: Final = 256
_MAX_SOURCES: Final = 16
#: Parse time for untrusted sources: the bucket's size (s) and refill (s per s of wall time).
_PARSE_BURST_S: Final = 2e-3
_PARSE_SHARE: Final = 0.02
#: The socket's receive buffer asked for (the kernel caps it at net.core.rmem_max).
_RCVBUF_BYTES: Final = 1 << 20
_SIGNED: Final = mavlink.MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN: Final = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_V2_HEADER_LEN: Final = 10


class LinkConfigError(ValueError):
    """A MAVLink endpoint configuration that cannot be used."""


class NonLoopbackHostError(LinkConfigError):
    """A host off this machine, without ``allow_remote=True``."""


def _check_host(host: str, allow_remote: bool) -> None:
    if not host:
        raise LinkConfigError("host must not be empty")
    if ":" in host:
        raise LinkConfigError(f"host {host!r}: pymavlink's UDP links are IPv4 only; use 127.0.0.1")
    if not allow_remote and not is_loopback(host):
        raise NonLoopbackHostError(
            f"host {host!r} is not a loopback address (127.0.0.1, localhost); "
            "pass allow_remote=True to open a link that leaves this machine"
        )


def _check_id(name: str, value: int) -> None:
    # 0 is the broadcast id, never a valid source.
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
        raise LinkConfigError(f"{name} must be an integer in 1..255, got {value!r}")


def _check_link_id(value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
        raise LinkConfigError(f"signing_link_id must be an integer in 0..255, got {value!r}")


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte MAVLink 2 signing key of the key file ``path``: SHA-256 of its first
    line, the passphrase (MAVProxy's derivation). The file must not be readable by group
    or others; errors name the file, never its content."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = type(exc).__name__
        raise LinkConfigError(f"signing key file {p}: cannot read it ({reason})") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise LinkConfigError(
            f"signing key file {p}: readable by group or others (mode {stat.S_IMODE(mode):o}); "
            "chmod 600 it"
        )
    lines = text.splitlines()
    passphrase = lines[0].strip() if lines else ""
    if not passphrase:
        raise LinkConfigError(f"signing key file {p}: empty (its first line is the passphrase)")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def write_signing_key(path: str | Path) -> Path:
    """Write a new random passphrase (32 random bytes as hex) to the key file ``path``,
    readable by its owner only (created 0600: never readable by others, even briefly)."""
    p = Path(path)
    p.unlink(missing_ok=True)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(secrets.token_hex(32) + "\n")
    return p


def unsigned_packet(buf: bytes | bytearray) -> bytes:
    """A MAVLink 2 packet as it would have been sent unsigned: the signed flag cleared,
    the signature block dropped and the CRC recomputed; any other packet unchanged."""
    if len(buf) < _V2_HEADER_LEN + 2 + _SIGNATURE_LEN or buf[0] != mavlink.PROTOCOL_MARKER_V2:
        return bytes(buf)
    if not buf[2] & _SIGNED:
        return bytes(buf)
    msg_id = buf[7] | (buf[8] << 8) | (buf[9] << 16)
    msg_type = mavlink.mavlink_map.get(msg_id)
    if msg_type is None:
        return bytes(buf)
    body = bytearray(buf[: -(_SIGNATURE_LEN + 2)])
    body[2] &= ~_SIGNED & 0xFF
    crc = mavlink.x25crc(body[1:])
    crc.accumulate(struct.pack("B", msg_type.crc_extra))
    return bytes(body) + struct.pack("<H", crc.crc)


_HEADER_V2: Final = struct.Struct("<BBBBBBBHB")
_CRC: Final = struct.Struct("<H")
#: The signature block's link id and timestamp: "<BQ" cut to 7 bytes (a 48-bit timestamp).
_SIGNATURE_HEAD: Final = struct.Struct("<BQ")
_MARKER_V2: Final = mavlink.PROTOCOL_MARKER_V2

if mavlink.mcrf4xx is not None:  # fastcrc's C CRC, what pymavlink's x25crc calls when it has it

    def _x25crc(data: bytes) -> int:
        return int(mavlink.mcrf4xx(data, 0xFFFF))

else:

    def _x25crc(data: bytes) -> int:
        return int(mavlink.x25crc(data).crc)


class _Layout:
    """How one message type packs: its payload's struct, its field values in wire order
    (as its generated ``pack`` reads them), its id and CRC extra byte."""

    __slots__ = ("crc_extra", "msg_id", "payload", "values")

    def __init__(self, msg_type: type[mavlink.MAVLink_message]) -> None:
        types = dict(zip(msg_type.fieldnames, msg_type.fieldtypes, strict=True))
        # A char field packs from its raw bytes ("_<name>_raw"), an array element by element.
        names = [
            f"_{name}_raw" if types[name] == "char" else name
            for name in msg_type.ordered_fieldnames
        ]
        wire = zip(msg_type.ordered_fieldnames, msg_type.array_lengths, strict=True)
        arrays = [length if types[name] != "char" else 0 for name, length in wire]
        getter = operator.attrgetter(*names)  # one name: the value itself, not a tuple
        fields: Callable[[mavlink.MAVLink_message], Sequence[object]] = (
            getter if len(names) > 1 else lambda msg: (getter(msg),)
        )
        self.payload: Callable[..., bytes] = msg_type.unpacker.pack
        self.values = (lambda msg: _flattened(fields(msg), arrays)) if any(arrays) else fields
        self.msg_id: int = msg_type.id
        self.crc_extra = bytes((msg_type.crc_extra,))


def _flattened(values: Sequence[object], arrays: list[int]) -> list[object]:
    """Field values with each array field's first elements in its place, as pymavlink's
    ``pack`` reads them (element by element: a short array raises IndexError, extra
    elements are ignored)."""
    flat: list[object] = []
    for value, length in zip(values, arrays, strict=True):
        if length:
            elements = value[:length]  # type: ignore[index]
            if len(elements) < length:
                raise IndexError(f"an array field of {len(elements)} elements, {length} needed")
            flat.extend(elements)
        else:
            flat.append(value)
    return flat


_LAYOUTS: dict[type[mavlink.MAVLink_message], _Layout] = {}


def pack_message(mav: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> tuple[bytes, bytes]:
    """``msg.pack(mav)`` as MAVLink 2 without pymavlink's per-message layers: the packet
    (byte for byte what pymavlink packs: header with ``mav``'s sequence and ids, payload
    with its trailing zeros cut, CRC with the CRC extra byte, and on a signing ``mav``
    the signature block, stepping ``mav.signing.timestamp`` as pymavlink does), and the
    same packet unsigned (``unsigned_packet`` of it; the packet itself when not signed).
    The message's buffer (``get_msgbuf``) is set to the packet as pymavlink sets it.

    Like ``msg.pack``, it leaves ``mav.seq`` alone and raises (struct.error,
    OverflowError, TypeError, IndexError) for a value its wire type cannot hold,
    before anything changes."""
    layout = _LAYOUTS.get(type(msg))
    if layout is None:
        layout = _LAYOUTS[type(msg)] = _Layout(type(msg))
    payload = layout.payload(*layout.values(msg))
    # MAVLink 2 drops a payload's trailing zero bytes, keeping at least one.
    payload = payload.rstrip(b"\0") or payload[:1]
    signing, msg_id = mav.signing, layout.msg_id
    ids = (mav.seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16)
    unsigned = _HEADER_V2.pack(_MARKER_V2, len(payload), 0, 0, *ids) + payload
    unsigned += _CRC.pack(_x25crc(unsigned[1:] + layout.crc_extra))
    if not signing.sign_outgoing:
        msg._msgbuf = bytearray(unsigned)
        return unsigned, unsigned
    packet = _HEADER_V2.pack(_MARKER_V2, len(payload), _SIGNED, 0, *ids) + payload
    packet += _CRC.pack(_x25crc(packet[1:] + layout.crc_extra))
    packet += _SIGNATURE_HEAD.pack(signing.link_id, signing.timestamp)[:7]
    packet += hashlib.sha256(signing.secret_key + packet).digest()[:6]
    signing.timestamp += 1
    msg._msgbuf = bytearray(packet)
    return packet, unsigned


def _check_signature(
    mav: mavlink.MAVLink, msgbuf: bytearray, src_system: int, src_component: int
) -> bool:
    """pymavlink's ``MAVLink.check_signature`` with the signature checked *before* the
    stream's replay timestamp is recorded (and the same rules otherwise: a known stream's
    timestamp must increase; a new stream's may be at most 60 s behind ours)."""
    signing = mav.signing
    key = signing.secret_key
    if key is None or len(msgbuf) < _SIGNATURE_LEN:
        return False
    if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
        return False
    timestamp = int.from_bytes(msgbuf[-12:-6], "little")
    stream = (msgbuf[-13], src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None and timestamp <= last:
        return False
    if last is None and timestamp + 6_000_000 < signing.timestamp:
        return False
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


def _check_timeout(timeout_s: float) -> None:
    if not (math.isfinite(timeout_s) and timeout_s >= 0.0):
        raise ValueError(f"timeout_s must be finite and non-negative, got {timeout_s!r}")


@dataclass(frozen=True)
class UdpLinkConfig:
    """One MAVLink UDP endpoint, as a process's TOML table describes it."""

    role: Role = "udpin"
    host: str = "127.0.0.1"
    #: udpin: the port to bind (0: ephemeral); udpout: the destination port.
    port: int = 0
    source_system: int = 1
    source_component: int = 1
    allow_remote: bool = False
    #: Datagrams longer than this (bytes) are dropped unparsed: MAX_PACKET_BYTES..65507.
    max_datagram: int = MAX_UDP_PAYLOAD
    #: MAVLink 2 signing: the key file (see ``load_signing_key``); None: unsigned.
    signing_key_file: str | None = None
    #: The signature's link id (0..255), this link's own.
    signing_link_id: int = 0

    def __post_init__(self) -> None:
        if self.role not in get_args(Role):
            raise LinkConfigError(f"role must be one of {get_args(Role)}, got {self.role!r}")
        low = 0 if self.role == "udpin" else 1
        if isinstance(self.port, bool) or not isinstance(self.port, int):
            raise LinkConfigError(f"port must be an integer, got {self.port!r}")
        if not low <= self.port <= 65535:
            raise LinkConfigError(f"{self.role} port must be in {low}..65535, got {self.port}")
        _check_host(self.host, self.allow_remote)
        _check_id("source_system", self.source_system)
        _check_id("source_component", self.source_component)
        datagram = self.max_datagram
        if isinstance(datagram, bool) or not isinstance(datagram, int):
            raise LinkConfigError(f"max_datagram must be an integer, got {datagram!r}")
        if not MAX_PACKET_BYTES <= datagram <= 65507:
            raise LinkConfigError(
                f"max_datagram must be in {MAX_PACKET_BYTES}..65507 bytes, got {datagram}"
            )
        if self.signing_key_file is not None and not isinstance(self.signing_key_file, str):
            raise LinkConfigError(f"signing_key_file must be a path, got {self.signing_key_file!r}")
        _check_link_id(self.signing_link_id)


def _datagrams(packets: list[bytes], limit: int) -> list[bytes]:
    """``packets`` joined in order into datagrams of at most ``limit`` bytes (a longer
    packet alone)."""
    datagrams: list[bytes] = []
    batch: list[bytes] = []
    size = 0
    for packet in packets:
        if batch and size + len(packet) > limit:
            datagrams.append(b"".join(batch))
            batch, size = [], 0
        batch.append(packet)
        size += len(packet)
    if batch:
        datagrams.append(b"".join(batch))
    return datagrams


class _Inbox:
    """Datagrams read but not parsed yet, one queue per source, served round robin with the
    trusted sources first (module docstring: input budget)."""

    def __init__(self) -> None:
        self._queues: dict[Address, collections.deque[bytes]] = {}
        self._order: collections.deque[Address] = collections.deque()
        self.trusted: set[Address] = set()

    def __bool__(self) -> bool:
        return bool(self._order)

    def put(self, source: Address, buffer: bytes | bytearray, size: int | None = None) -> bool:
        """Queue ``buffer[:size]`` (copied only when queued); False (dropped) when an
        untrusted source's queue, or the room for untrusted sources, is full."""
        trusted = source in self.trusted
        queue = self._queues.get(source)
        if queue is None:
            if not trusted and len(self._queues) >= _MAX_SOURCES:
                return False
            queue = self._queues[source] = collections.deque()
            self._order.append(source)
        if not trusted and len(queue) >= _SOURCE_QUEUE:
            return False
        queue.append(bytes(buffer[:size]))
        return True

    def take(self, untrusted: bool) -> tuple[Address, bytes] | None:
        """The next datagram: a trusted source's first, else (``untrusted``) the next
        source's in turn."""
        for source in self._order:
            if source in self.trusted:
                return source, self._pop(source)
        if not untrusted or not self._order:
            return None
        source = self._order[0]
        self._order.rotate(-1)
        return source, self._pop(source)

    def _pop(self, source: Address) -> bytes:
        queue = self._queues[source]
        data = queue.popleft()
        if not queue:
            del self._queues[source]
            self._order.remove(source)
        return data


class MavEndpoint:
    """A MAVLink 2 UDP endpoint (see the module docstring for the semantics)."""

    def __init__(
        self,
        role: Role,
        host: str,
        port: int,
        source_system: int,
        source_component: int,
        tlog: PacketLog | None = None,
        *,
        allow_remote: bool = False,
        max_datagram: int = MAX_UDP_PAYLOAD,
        signing_key_file: str | None = None,
        signing_link_id: int = 0,
    ) -> None:
        self.config = UdpLinkConfig(
            role=role,
            host=host,
            port=port,
            source_system=source_system,
            source_component=source_component,
            allow_remote=allow_remote,
            max_datagram=max_datagram,
            signing_key_file=signing_key_file,
            signing_link_id=signing_link_id,
        )
        key = None if signing_key_file is None else load_signing_key(signing_key_file)
        self._tlog = tlog
        try:
            self._conn = mavutil.mavlink_connection(
                f"{role}:{host}:{port}",
                source_system=source_system,
                source_component=source_component,
                dialect=DIALECT,
            )
        except OSError as exc:
            raise LinkConfigError(f"cannot open {role} {host}:{port}: {exc}") from exc
        self._sock: socket.socket = self._conn.port
        try:
            if role == "udpout" and is_loopback(host):
                # pymavlink's udpout never binds: the kernel would bind every interface at
                # the first send. A remote link (allow_remote=True, the user's choice) is
                # left unbound for the kernel to bind so, as it must reach off the machine.
                self._sock.bind((host, 0))
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
        except OSError as exc:
            self._conn.close()
            raise LinkConfigError(f"cannot bind {role} {host}:{port}: {exc}") from exc
        self._signed = key is not None
        if key is not None:
            self._conn.setup_signing(
                key, sign_outgoing=True, allow_unsigned_callback=None, link_id=signing_link_id
            )
            mav = self._conn.mav
            mav.check_signature = lambda buf, system, component: _check_signature(
                mav, buf, system, component
            )
        self._buffer = bytearray(max_datagram + 1)
        self._inbox = _Inbox()
        if role == "udpout":
            self._inbox.trusted.add((host if host != "localhost" else LOOPBACK, port))
        self._parse_tokens_s = _PARSE_BURST_S
        self._parse_refilled = time.monotonic()
        self._pending: collections.deque[mavlink.MAVLink_message] = collections.deque()
        self._closed = False
        #: Damaged datagrams/packets and messages outside the dialect, dropped.
        self.bad_packets = 0
        self.last_bad_reason: str | None = None
        #: Datagrams longer than ``max_datagram``, dropped unparsed.
        self.oversized = 0
        #: Datagrams dropped unparsed by the input budget (their source's queue was full).
        self.dropped = 0
        #: Signed links: packets refused as unsigned (MAVLink 1 included) / badly signed.
        self.unsigned_refused = 0
        self.bad_signature = 0
        #: Messages that could not be packed (a field out of range), not sent.
        self.unsendable = 0
        self.received = 0
        self.sent = 0
        #: When ``send_all`` last handed a batch to the socket (``time.time()``, s).
        self.sent_at_s = math.nan

    @classmethod
    def from_config(cls, config: UdpLinkConfig, tlog: PacketLog | None = None) -> MavEndpoint:
        return cls(
            config.role,
            config.host,
            config.port,
            config.source_system,
            config.source_component,
            tlog,
            allow_remote=config.allow_remote,
            max_datagram=config.max_datagram,
            signing_key_file=config.signing_key_file,
            signing_link_id=config.signing_link_id,
        )

    # -- properties -------------------------------------------------------------
    @property
    def mav(self) -> mavlink.MAVLink:
        """The protocol object: encoders (``mav.heartbeat_encode``...), ids, sequence."""
        return self._conn.mav

    @property
    def connection(self) -> mavutil.mavudp:
        """The pymavlink connection, for what this wrapper does not cover."""
        return self._conn

    @property
    def signed(self) -> bool:
        """Signing is on: outgoing packets are signed, unsigned ones refused."""
        return self._signed

    @property
    def refused(self) -> int:
        """Packets refused by signing (unsigned plus badly signed)."""
        return self.unsigned_refused + self.bad_signature

    @property
    def port(self) -> int:
        """udpin: the bound port (the real one when bound to 0); udpout: the destination."""
        if self.config.role == "udpin":
            return int(self._sock.getsockname()[1])
        return self.config.port

    @property
    def local_address(self) -> Address:
        """The address the socket is bound to."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def peers(self) -> tuple[Address, ...]:
        """Where ``send`` goes: udpin, the peers heard so far; udpout, the destination."""
        if self.config.role == "udpin":
            return tuple(sorted(self._conn.clients))
        return ((self.config.host, self.config.port),)

    @property
    def closed(self) -> bool:
        return self._closed

    def fileno(self) -> int:
        """The socket, for callers that select on several endpoints at once."""
        return self._sock.fileno()

    # -- traffic ------------------------------------------------------------------
    def send(self, msg: mavlink.MAVLink_message) -> bool:
        """Pack ``msg`` with this endpoint's ids and sequence and send it.

        Returns False (nothing sent, nothing logged) for a udpin endpoint that
        has not yet heard from any peer, or a message that cannot be packed.
        """
        return self.send_all([msg]) == 1

    def send_all(self, messages: Iterable[mavlink.MAVLink_message]) -> int:
        """``send`` each of ``messages`` (one tick's worth) in order, packed into as few
        datagrams as fit ``MAX_DATAGRAM_BYTES`` (MAVLink over UDP may carry several
        packets per datagram; receivers parse them in order): the peer wakes once per
        tick, not once per message. Logged as one tlog batch (one write, at most one
        flush). A message that cannot be packed (a field out of its wire range) is
        skipped, counted in ``unsendable`` and logged. Returns how many were sent (0 if
        no peer yet); ``sent_at_s`` is when the first datagram went to the socket (wall
        clock, s)."""
        self._check_open()
        if not self.peers:
            return 0
        mav = self._conn.mav
        packets: list[bytes] = []
        logged: list[bytes] = []
        for msg in messages:
            try:
                packet, unsigned = pack_message(mav, msg)
            except (struct.error, ValueError, OverflowError, TypeError) as exc:
                self.unsendable += 1
                log.warning("cannot pack %s: %s", msg.get_type(), exc)
                continue
            # What pymavlink's MAVLink.send does after packing (but its send_callback,
            # which nothing in the project sets, is not called).
            mav.seq = (mav.seq + 1) % 256
            mav.total_packets_sent += 1
            mav.total_bytes_sent += len(packet)
            packets.append(packet)
            logged.append(unsigned)
        self.sent_at_s = time.time()
        for datagram in _datagrams(packets, MAX_DATAGRAM_BYTES):
            self._conn.write(datagram)
        self.sent += len(packets)
        if self._tlog is not None and logged:
            self._tlog.write_records(logged, None)
        return len(packets)

    def recv(self, timeout_s: float) -> mavlink.MAVLink_message | None:
        """The next good message, waiting at most ``timeout_s`` s; None if none came.

        Once the time is up, what is queued is still parsed within the input budget and
        the socket is drained once more (bounded reads), so ``recv(0.0)`` returns at
        once with what is there."""
        _check_timeout(timeout_s)
        self._check_open()
        deadline = time.monotonic() + timeout_s
        drained_late = False
        while not self._pending:
            if (datagram := self._next_datagram()) is not None:
                self._parse(*datagram)
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                if drained_late:
                    return None
                drained_late = True
            # Datagrams left queued are waiting for parse budget: wait no longer than that.
            starved = bool(self._inbox)
            wait_s = max(remaining, 0.0)
            if starved:
                wait_s = min(wait_s, -self._parse_tokens_s / _PARSE_SHARE)
            if not self._fill(wait_s) and not starved:
                return None
        return self._pending.popleft()

    def origin(self) -> MavEndpoint:
        """Where replies to a received message go (``autopilot.gcs_link.Endpoint``): this
        endpoint, one channel (a udpin answers every peer it has heard)."""
        return self

    def channels(self) -> tuple[MavEndpoint]:
        """The endpoint's channels (``autopilot.gcs_link.Endpoint``): itself."""
        return (self,)

    def recv_all(self, timeout_s: float = 0.0) -> list[mavlink.MAVLink_message]:
        """Wait at most ``timeout_s`` s for a first message, then take all that are queued."""
        first = self.recv(timeout_s)
        if first is None:
            return []
        messages = [first]
        while (msg := self.recv(0.0)) is not None:
            messages.append(msg)
        return messages

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._conn.close()

    def __enter__(self) -> MavEndpoint:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- internals ----------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError("MavEndpoint is closed")

    def _bad(self, reason: str) -> None:
        self.bad_packets += 1
        self.last_bad_reason = reason

    def _logged(self, msg: mavlink.MAVLink_message) -> bytes | mavlink.MAVLink_message:
        return unsigned_packet(msg.get_msgbuf()) if self._signed else msg

    def _fill(self, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` s for the socket, then drain it into the inbox with
        bounded reads; False if nothing came."""
        readable, _, _ = select.select([self._sock], [], [], timeout_s)
        if not readable:
            return False
        started = time.monotonic()
        buffer, limit, inbox = self._buffer, self.config.max_datagram, self._inbox
        for _ in range(_FILL_READS):
            try:
                size, source = self._sock.recvfrom_into(
                    buffer, len(buffer), socket.MSG_TRUNC | socket.MSG_DONTWAIT
                )
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable reported on a udpout socket
                self._bad(f"socket error: {exc}")
                break
            if size > limit:
                self.oversized += 1
            elif size and not inbox.put(source[:2], buffer, size):
                self.dropped += 1
            if time.monotonic() - started > _FILL_BUDGET_S:
                break
        return True

    def _next_datagram(self) -> tuple[Address, bytes] | None:
        """The next datagram to parse within the budget: trusted sources' always,
        untrusted ones' while the parse-time bucket has tokens (else they stay queued)."""
        if not self._inbox:
            return None
        now = time.monotonic()
        self._parse_tokens_s = min(
            _PARSE_BURST_S, self._parse_tokens_s + (now - self._parse_refilled) * _PARSE_SHARE
        )
        self._parse_refilled = now
        return self._inbox.take(untrusted=self._parse_tokens_s > 0.0)

    def _parse(self, source: Address, data: bytes) -> None:
        started = time.monotonic()
        trusted = source in self._inbox.trusted
        parser = self._conn.mav
        try:
            messages = parser.parse_buffer(data) or ()
        except Exception as exc:  # whatever the bytes, the loop goes on
            messages = ()
            self._bad(f"parser error: {type(exc).__name__}: {exc}")
        good = False
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                self._bad_data(msg)
            elif msg.get_msgId() < 0:
                self._bad(f"message outside the {DIALECT} dialect: {msg.get_type()}")
            else:
                good = True
                self._conn.post_message(msg)
                self.received += 1
                if self._tlog is not None:
                    self._tlog.write(self._logged(msg))
                self._pending.append(msg)
        if parser.buf_len() > 0:
            self._bad(f"{parser.buf_len()} bytes of an incomplete packet at the end of a datagram")
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        if good:
            self._heard(source)
        if not trusted:
            self._parse_tokens_s -= time.monotonic() - started

    def _heard(self, source: Address) -> None:
        """A source sent a good message: a udpin link answers it; a signed link trusts
        it, an unsigned udpin link trusts the first such source (its peer)."""
        if self.config.role == "udpin":
            self._conn.clients.add(source)
            self._conn.clients_last_alive[source] = time.time()
        if self._signed or not self._inbox.trusted:
            self._inbox.trusted.add(source)

    def _bad_data(self, msg: mavlink.MAVLink_bad_data) -> None:
        reason = str(msg.reason)
        if self._signed and reason == "Invalid signature":
            data = msg.data
            signed = len(data) > 2 and data[0] == mavlink.PROTOCOL_MARKER_V2 and data[2] & _SIGNED
            if signed:
                self.bad_signature += 1
            else:
                self.unsigned_refused += 1
        self._bad(reason)
