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
- Every packet sent or received (not the damaged ones) goes to the ``tlog``.
"""

from __future__ import annotations

import collections
import math
import os
import select
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final, Literal, get_args

DIALECT: Final = "ardupilotmega"
os.environ["MAVLINK20"] = "1"
os.environ["MAVLINK_DIALECT"] = DIALECT

# Only after the environment above is set.
from pymavlink import mavutil  # noqa: E402

from hil.net import MAX_UDP_PAYLOAD, is_loopback  # noqa: E402

# Explicitly, in case pymavlink was imported before this module set the environment.
mavutil.set_dialect(DIALECT)
mavlink = mavutil.mavlink
if mavlink is None or mavlink.WIRE_PROTOCOL_VERSION != "2.0":
    raise ImportError("pymavlink did not load the MAVLink 2 ardupilotmega dialect")

if TYPE_CHECKING:
    from hil.tlog import TlogWriter

__all__ = [
    "DIALECT",
    "LinkConfigError",
    "MavEndpoint",
    "NonLoopbackHostError",
    "Role",
    "UdpLinkConfig",
    "mavlink",
    "mavutil",
]

Role = Literal["udpin", "udpout"]
Address = tuple[str, int]

#: After the deadline, datagrams already queued are still read, at most this many
#: per call, so a flood of damaged datagrams cannot keep ``recv`` from returning.
_LATE_READS: Final = 64
#: ``send_all``'s datagram size limit (``hil.net.MAX_UDP_PAYLOAD``).
MAX_DATAGRAM_BYTES: Final = MAX_UDP_PAYLOAD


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


class _Packets:
    """Where pymavlink writes packed packets during ``send_all``, to be sent together."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def write(self, buf: bytes | bytearray) -> None:
        self.parts.append(bytes(buf))

    def datagrams(self, limit: int) -> Iterator[bytes]:
        """The packets joined in order into datagrams of at most ``limit`` bytes (a
        longer packet alone)."""
        batch: list[bytes] = []
        size = 0
        for part in self.parts:
            if batch and size + len(part) > limit:
                yield b"".join(batch)
                batch, size = [], 0
            batch.append(part)
            size += len(part)
        if batch:
            yield b"".join(batch)


class MavEndpoint:
    """A MAVLink 2 UDP endpoint (see the module docstring for the semantics)."""

    def __init__(
        self,
        role: Role,
        host: str,
        port: int,
        source_system: int,
        source_component: int,
        tlog: TlogWriter | None = None,
        *,
        allow_remote: bool = False,
    ) -> None:
        self.config = UdpLinkConfig(
            role=role,
            host=host,
            port=port,
            source_system=source_system,
            source_component=source_component,
            allow_remote=allow_remote,
        )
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
        self._sock = self._conn.port
        self._pending: collections.deque[mavlink.MAVLink_message] = collections.deque()
        self._closed = False
        #: Damaged datagrams/packets and messages outside the dialect, dropped.
        self.bad_packets = 0
        self.last_bad_reason: str | None = None
        self.received = 0
        self.sent = 0
        #: When ``send_all`` last handed a batch to the socket (``time.time()``, s).
        self.sent_at_s = math.nan

    @classmethod
    def from_config(cls, config: UdpLinkConfig, tlog: TlogWriter | None = None) -> MavEndpoint:
        return cls(
            config.role,
            config.host,
            config.port,
            config.source_system,
            config.source_component,
            tlog,
            allow_remote=config.allow_remote,
        )

    # -- properties -------------------------------------------------------------
    @property
    def mav(self) -> mavlink.MAVLink:
        """The protocol object: encoders (``mav.heartbeat_encode``...), ids, sequence."""
        return self._conn.mav

    @property
    def connection(self) -> mavutil.mavudp:
        """The pymavlink connection, for what this wrapper does not cover (signing)."""
        return self._conn

    @property
    def port(self) -> int:
        """udpin: the bound port (the real one when bound to 0); udpout: the destination."""
        if self.config.role == "udpin":
            return int(self._sock.getsockname()[1])
        return self.config.port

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
        has not yet heard from any peer.
        """
        return self.send_all([msg]) == 1

    def send_all(self, messages: Iterable[mavlink.MAVLink_message]) -> int:
        """``send`` each of ``messages`` (one tick's worth) in order, packed into as few
        datagrams as fit ``MAX_DATAGRAM_BYTES`` (MAVLink over UDP may carry several
        packets per datagram; receivers parse them in order): the peer wakes once per
        tick, not once per message. Logged as one tlog batch (one write, at most one
        flush). Returns how many were sent (0 if no peer yet); ``sent_at_s`` is when the
        first datagram went to the socket (wall clock, s)."""
        self._check_open()
        if not self.peers:
            return 0
        mav, packets = self._conn.mav, _Packets()
        real_file, mav.file = mav.file, packets  # pymavlink's own send packs and counts
        sent = []
        try:
            for msg in messages:
                mav.send(msg)
                sent.append(msg)
        finally:
            mav.file = real_file
        self.sent_at_s = time.time()
        for datagram in packets.datagrams(MAX_DATAGRAM_BYTES):
            self._conn.write(datagram)
        self.sent += len(sent)
        if self._tlog is not None and sent:
            self._tlog.write_records(sent, None)
        return len(sent)

    def recv(self, timeout_s: float) -> mavlink.MAVLink_message | None:
        """The next good message, waiting at most ``timeout_s`` s; None if none came."""
        _check_timeout(timeout_s)
        self._check_open()
        deadline = time.monotonic() + timeout_s
        late_reads = 0
        while not self._pending:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                if late_reads >= _LATE_READS:
                    return None
                late_reads += 1
            readable, _, _ = select.select([self._sock], [], [], max(remaining, 0.0))
            if not readable:
                return None
            self._read_datagram()
        return self._pending.popleft()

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

    def _read_datagram(self) -> None:
        # mavudp.recv reads one datagram and records its sender as a peer.
        data = self._conn.recv()
        if not data:
            return
        parser = self._conn.mav
        for msg in parser.parse_buffer(data) or ():
            if msg.get_type() == "BAD_DATA":
                self._bad(str(msg.reason))
            elif msg.get_msgId() < 0:
                self._bad(f"message outside the {DIALECT} dialect: {msg.get_type()}")
            else:
                self._conn.post_message(msg)
                self.received += 1
                if self._tlog is not None:
                    self._tlog.write(msg)
                self._pending.append(msg)
        if parser.buf_len() > 0:
            self._bad(f"{parser.buf_len()} bytes of an incomplete packet at the end of a datagram")
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2
