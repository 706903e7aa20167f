"""A CAN bus over loopback UDP unicast: frames go straight from sender to receivers;
a hub keeps the list of members.

The processes of a HIL run need one shared CAN bus on machines without kernel
CAN. On this one each member sends every frame itself to every other member,
one datagram per receiver: a frame crosses one process boundary, as on a kernel
bus, instead of two through a relay (each crossing wakes a sleeping process,
~0.1 ms in a VM: docs/performance.md). The hub is the bus's registry only: it
tells every member who is on the bus, and no frame passes through it.
Everything stays on 127.0.0.1 (unicast only; no multicast, no other host).

Frames (member to member) are ``FRAME_DATAGRAM_BYTES`` = 24 long: the Linux
SocketCAN ``struct can_frame`` in little-endian byte order (the kernel's own
layout on every little-endian host), then the frame's timestamp::

    u32 can_id   identifier | CAN_EFF_FLAG (29-bit ID) | CAN_RTR_FLAG | CAN_ERR_FLAG
    u8  len      data length code, 0..8
    u8  pad[3]   zero when sent, ignored when received
    u8  data[8]  the payload, zero-padded (an RTR frame carries none)
    u64 stamp_ns the frame's ``timestamp`` as the sender set it (a lockstep process
                 stamps its frames on its log clock: the run's start plus the
                 simulation time), else the wall time it sent the frame; ns since
                 the epoch

What one ``send_batch`` sends to one receiver goes as one datagram (a frame
alone goes as above): ``FRAMES`` datagrams, version ``BATCH_VERSION``, hold 2 to
``MAX_BATCH_FRAMES`` frames in the order they were given::

    4s  magic    b"UCAN"
    u8  opcode   FRAMES (4)
    u8  version  BATCH_VERSION (1)
    u8  count    frames that follow, 2..MAX_BATCH_FRAMES
    u8  pad      zero when sent, ignored when received
    count x (struct can_frame, u64 stamp_ns), as in a frame datagram

Its length must be exactly 8 + 24 * count; a wrong version, count or length, or
any record that is not a frame, makes the whole datagram malformed (dropped and
counted once: none of its frames is delivered). A receiver hands the frames out
one ``recv`` at a time, so python-can's filters, ``can.Notifier``, the candump
recorder and cantools see single frames as before. Batching only packs the
transport: each frame keeps its own counter, MAC and CRC (hil.can_db, hil.secoc)
and is checked on its own. A lockstep tick's frames to one receiver so cost one
``sendto`` instead of one per frame, and arrive together.

Every receiver so sees the same timestamp for the same frame, as every socket
on a vcan interface does (a stamp taken by each receiver would differ between
members by however long each took to read it, and the candump log and the live
view would disagree). Each receiver gets a sender's frames in the order they
were sent; frames of different senders have no single order across receivers
(there is no arbitration), so tools order by the stamps.

Control datagrams (member and hub) start with the magic ``b"UCAN"``, an opcode
and a flags byte (zero). A member sends ``JOIN`` (those 6 bytes, then the u16
port its frames come to: 8 bytes) to join and ``LEAVE`` (6 bytes) when shut
down. The hub sends ``MEMBERS``: the 6 bytes, then each member's
IPv4 address (4 bytes, network order) and port (u16, little-endian), in the
order they joined. It sends the list to every member when it changes (to the
members already on the bus first, then, as the answer to its JOIN, to the one
that joined, so a new member's first frames never reach a member that has not
heard of it yet), and to all every ``REFRESH_S``, which heals a lost update and
finds members that died without a LEAVE (their ports refuse the datagram).
Anything else is malformed: it is dropped and counted, never fatal.

Each member has two sockets: frames come to its data socket (the port its JOIN
names and the lists give), the hub's lists to its control socket (the address
the JOIN came from), so a member takes the latest list before each send without
reading past frames it has not received yet.

- ``UdpCanHub``: the registry (``python -m hil.udp_can --port PORT`` runs one;
  it prints one ``READY {"host": ..., "port": ...}`` line and stops on SIGTERM
  or SIGINT). Members already on the bus keep exchanging frames when the hub
  stops; only joining needs it. A hub started again on the same port starts with
  an empty list: a member that has heard no list for ``REJOIN_S`` joins again as
  it next sends or receives, so the bus is whole again within a few seconds.
- ``UdpCanBus``: a ``can.BusABC`` (python-can filters, ``can.Notifier``,
  ``fileno()`` for select) on the bus whose hub is at ``udp://127.0.0.1:PORT``.
  It sends each frame first to the members it has received frames from (the
  bus's nodes), then to those that have sent it none (recorders, viewers): a
  datagram to a sleeping listener costs the sender ~0.1 ms, which must not
  delay a node's frame (PLANE_CMD to the servos). ``send_batch(frames,
  listeners_later=True)`` holds the listeners' datagram until ``flush()`` (or
  the next send), so a lockstep process can send what wakes its peer first.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import ipaddress
import json
import select
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final
from urllib.parse import urlsplit

import can

from hil.lifecycle import die_with_parent
from hil.net import LOOPBACK, MAX_UDP_PAYLOAD, url_port

#: The hub's port unless told otherwise (python-can-remote's default is 54701, TCP).
DEFAULT_PORT: Final = 54702
SCHEME: Final = "udp"

CAN_EFF_FLAG: Final = 0x80000000
CAN_RTR_FLAG: Final = 0x40000000
CAN_ERR_FLAG: Final = 0x20000000
CAN_SFF_MASK: Final = 0x000007FF
CAN_EFF_MASK: Final = 0x1FFFFFFF
#: struct can_frame: can_id, len, 3 pad bytes, data.
_FRAME: Final = struct.Struct("<IB3x8s")
FRAME_BYTES: Final = _FRAME.size
#: What follows the frame in its datagram: the sender's wall time, ns since the epoch.
_STAMP: Final = struct.Struct("<Q")
FRAME_DATAGRAM_BYTES: Final = FRAME_BYTES + _STAMP.size
MAX_DLC: Final = 8

MAGIC: Final = b"UCAN"
JOIN: Final = 1
MEMBERS: Final = 2
LEAVE: Final = 3
#: Several frames in one datagram (module docstring).
FRAMES: Final = 4
BATCH_VERSION: Final = 1
#: magic, opcode FRAMES, version, count, pad.
_BATCH: Final = struct.Struct("<4sBBBx")
BATCH_HEADER_BYTES: Final = _BATCH.size
#: At most this many frames in one FRAMES datagram (61: 1472 bytes, ``hil.net.MAX_UDP_PAYLOAD``,
#: below ``_RECV_BYTES``, so a longer datagram shows as too long); a longer batch goes
#: as several.
MAX_BATCH_FRAMES: Final = (MAX_UDP_PAYLOAD - BATCH_HEADER_BYTES) // FRAME_DATAGRAM_BYTES
_CONTROL: Final = struct.Struct("<4sBB")
CONTROL_BYTES: Final = _CONTROL.size
#: One member in a MEMBERS datagram: IPv4 address (network order), port.
_MEMBER: Final = struct.Struct("<4sH")
#: A JOIN: the header, then the port the member's frames come to.
_PORT: Final = struct.Struct("<H")
JOIN_BYTES: Final = CONTROL_BYTES + _PORT.size
_LEAVE_DATAGRAM: Final = _CONTROL.pack(MAGIC, LEAVE, 0)
#: As many as one MEMBERS datagram holds (``hil.net.MAX_UDP_PAYLOAD``).
MAX_MEMBERS: Final = (MAX_UDP_PAYLOAD - CONTROL_BYTES) // _MEMBER.size
#: The hub sends every member the list this often, s.
REFRESH_S: Final = 0.5
#: A member that has heard no list for this long asks to join again, s: its hub was
#: restarted (with an empty list) or lost it.
REJOIN_S: Final = 3 * REFRESH_S

#: Read buffer: the longest MEMBERS datagram, and more than a frame datagram, so a
#: longer datagram shows as too long.
_RECV_BYTES: Final = 2048
#: Asked of the kernel for each socket (capped by net.core.rmem_max): ~2000 frames
#: queued at ~1 KiB of kernel memory each, so a burst is not dropped.
RCVBUF_BYTES: Final = 2 * 1024 * 1024
#: Linux IP_RECVERR (Python's socket module does not name it): ICMP errors go to
#: the socket's error queue with the address that refused them.
_IP_RECVERR: Final = 11
#: Linux SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; not named by every Python's socket module):
#: the kernel stamps each datagram with its arrival (CLOCK_REALTIME, struct timespec).
_SO_TIMESTAMPNS: Final = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC: Final = struct.Struct("@ll")
_ANC_BYTES: Final = socket.CMSG_SPACE(_TIMESPEC.size)
#: How often the hub's loop looks at its stop flag, s.
_HUB_POLL_S: Final = 0.1
#: Wait for the hub's answer before asking again, s.
_JOIN_RETRY_S: Final = 0.05

Address = tuple[str, int]


class UdpCanError(can.CanInitializationError):
    """A hub that cannot bind, or no hub answering a client."""


def _loopback_ipv4(host: str) -> str:
    """``host`` as an IPv4 loopback address ("localhost" is 127.0.0.1); ValueError if not."""
    address = LOOPBACK if host == "localhost" else host
    try:
        ok = ipaddress.IPv4Address(address).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(
            f"the UDP CAN bus stays on the loopback interface (127.0.0.1), got {host!r}"
        )
    return address


def parse_channel(channel: str) -> Address:
    """(host, port) of a channel ``udp://127.0.0.1:PORT``; ValueError if it is not one."""
    url = urlsplit(channel)
    port = url_port(url)
    if url.scheme != SCHEME or url.hostname is None or port is None or url.path not in ("", "/"):
        raise ValueError(f"a UDP CAN channel is udp://127.0.0.1:PORT, got {channel!r}")
    return _loopback_ipv4(url.hostname), port


def channel_of(port: int, host: str = LOOPBACK) -> str:
    """The channel of the hub on ``host``:``port``."""
    return f"{SCHEME}://{host}:{port}"


def encode_frame(msg: can.Message) -> bytes:
    """The struct can_frame of ``msg``; ValueError for what classic CAN cannot carry."""
    if msg.is_fd:
        raise ValueError("the UDP CAN bus carries classic CAN frames only, not CAN FD")
    if not 0 <= msg.dlc <= MAX_DLC:
        raise ValueError(f"dlc must be 0..{MAX_DLC}, got {msg.dlc}")
    can_id = msg.arbitration_id
    mask = CAN_EFF_MASK if msg.is_extended_id or msg.is_error_frame else CAN_SFF_MASK
    if not 0 <= can_id <= mask:
        raise ValueError(
            f"arbitration_id 0x{can_id:X} does not fit the frame's {mask.bit_length()} bits"
        )
    if msg.is_extended_id:
        can_id |= CAN_EFF_FLAG
    if msg.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    if msg.is_error_frame:
        can_id |= CAN_ERR_FLAG
    return _FRAME.pack(can_id, msg.dlc, b"" if msg.is_remote_frame else bytes(msg.data))


def frame_datagram(msg: can.Message, stamp_ns: int) -> bytes:
    """The datagram of ``msg`` sent at ``stamp_ns`` (ns since the epoch); ValueError as
    ``encode_frame``."""
    return encode_frame(msg) + _STAMP.pack(stamp_ns)


def batch_datagrams(records: list[bytes]) -> list[bytes]:
    """The datagrams carrying frame ``records`` (each a frame datagram, ``frame_datagram``)
    in order: a lone frame as itself, more in FRAMES datagrams of up to
    ``MAX_BATCH_FRAMES``."""
    datagrams = []
    for start in range(0, len(records), MAX_BATCH_FRAMES):
        chunk = records[start : start + MAX_BATCH_FRAMES]
        if len(chunk) == 1:
            datagrams.append(chunk[0])
        else:
            header = _BATCH.pack(MAGIC, FRAMES, BATCH_VERSION, len(chunk))
            datagrams.append(header + b"".join(chunk))
    return datagrams


def decode_datagram(datagram: bytes, channel: str) -> list[can.Message] | None:
    """The frames of a frame or FRAMES datagram, in order, on ``channel``; None if the
    datagram is neither (or any of its records is not a frame)."""
    if len(datagram) == FRAME_DATAGRAM_BYTES:
        msg = decode_frame(datagram, channel)
        return None if msg is None else [msg]
    if len(datagram) < BATCH_HEADER_BYTES + 2 * FRAME_DATAGRAM_BYTES:
        return None
    magic, op, version, count = _BATCH.unpack_from(datagram)
    if (magic, op, version) != (MAGIC, FRAMES, BATCH_VERSION) or not (
        2 <= count <= MAX_BATCH_FRAMES
    ):
        return None
    if len(datagram) != BATCH_HEADER_BYTES + count * FRAME_DATAGRAM_BYTES:
        return None
    frames = []
    for k in range(count):
        start = BATCH_HEADER_BYTES + k * FRAME_DATAGRAM_BYTES
        msg = decode_frame(datagram[start : start + FRAME_DATAGRAM_BYTES], channel)
        if msg is None:
            return None
        frames.append(msg)
    return frames


def unpack_frame(frame: bytes) -> tuple[int, int, bytes] | None:
    """(can_id with its flags, len, data) of a struct can_frame, or None if it is not one:
    not 16 bytes, len above 8, or a standard (11-bit) ID with higher bits set."""
    if len(frame) != FRAME_BYTES:
        return None
    can_id, dlc, data = _FRAME.unpack(frame)
    eleven_bits = not can_id & (CAN_EFF_FLAG | CAN_ERR_FLAG)
    if dlc > MAX_DLC or (eleven_bits and (can_id & CAN_EFF_MASK) > CAN_SFF_MASK):
        return None
    return can_id, dlc, data


def decode_frame(datagram: bytes, channel: str) -> can.Message | None:
    """The ``can.Message`` of a frame datagram (struct can_frame, then its u64 stamp in
    ns), on ``channel``; None if the datagram is not one."""
    if len(datagram) != FRAME_DATAGRAM_BYTES:
        return None
    unpacked = unpack_frame(datagram[:FRAME_BYTES])
    if unpacked is None:
        return None
    can_id, dlc, data = unpacked
    remote = bool(can_id & CAN_RTR_FLAG)
    return can.Message(
        timestamp=_STAMP.unpack_from(datagram, FRAME_BYTES)[0] * 1e-9,
        arbitration_id=can_id & CAN_EFF_MASK,
        is_extended_id=bool(can_id & CAN_EFF_FLAG),
        is_remote_frame=remote,
        is_error_frame=bool(can_id & CAN_ERR_FLAG),
        dlc=dlc,
        data=None if remote else data[:dlc],
        channel=channel,
        is_rx=True,
    )


def members_datagram(members: list[Address]) -> bytes:
    """The MEMBERS datagram listing ``members`` (IPv4 loopback addresses), in order."""
    if len(members) > MAX_MEMBERS:
        raise ValueError(f"at most {MAX_MEMBERS} members fit one list, got {len(members)}")
    entries = b"".join(_MEMBER.pack(socket.inet_aton(host), port) for host, port in members)
    return _CONTROL.pack(MAGIC, MEMBERS, 0) + entries


def parse_members(datagram: bytes) -> list[Address] | None:
    """The members a MEMBERS datagram lists, or None if it is not a well-formed one (a
    wrong header, a length that is not whole entries, an address off the loopback)."""
    body = len(datagram) - CONTROL_BYTES
    if body < 0 or body % _MEMBER.size or _control(datagram[:CONTROL_BYTES]) != (MEMBERS, 0):
        return None
    members = []
    for packed, port in _MEMBER.iter_unpack(datagram[CONTROL_BYTES:]):
        host = socket.inet_ntoa(packed)
        if not ipaddress.IPv4Address(host).is_loopback or port == 0:
            return None
        members.append((host, port))
    return members


def _control(datagram: bytes) -> tuple[int, int] | None:
    """(opcode, flags) of a 6-byte control datagram, or None if it is not one."""
    if len(datagram) != CONTROL_BYTES:
        return None
    magic, op, flags = _CONTROL.unpack(datagram)
    return (op, flags) if magic == MAGIC else None


def join_datagram(data_port: int) -> bytes:
    """The JOIN of a member whose frames come to ``data_port`` (on the joining address)."""
    return _CONTROL.pack(MAGIC, JOIN, 0) + _PORT.pack(data_port)


def _join_port(datagram: bytes) -> int | None:
    """The data port of a JOIN, or None if the datagram is not one."""
    if len(datagram) != JOIN_BYTES or _control(datagram[:CONTROL_BYTES]) != (JOIN, 0):
        return None
    port = int(_PORT.unpack_from(datagram, CONTROL_BYTES)[0])
    return port or None


def _arrival_s(ancillary: list[tuple[int, int, bytes]]) -> float | None:
    """The kernel's arrival stamp among a datagram's ancillary data (s since the epoch)."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec + nsec * 1e-9
    return None


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
    return sock


# --- the hub ----------------------------------------------------------------------------------


@dataclass
class HubCounters:
    """What the hub has seen and sent (datagrams)."""

    joins: int = 0
    leaves: int = 0
    dropped: int = 0  #: members dropped because their port refused a datagram
    refused: int = 0  #: JOINs refused: the bus already had MAX_MEMBERS members
    lists_sent: int = 0  #: MEMBERS datagrams sent
    malformed: int = 0  #: not a JOIN or a LEAVE (frames included: none go to the hub)
    send_errors: int = 0  #: sends that failed for another reason
    recv_errors: int = 0  #: receives that failed (not seen on loopback)


class UdpCanHub:
    """The registry: one UDP socket on 127.0.0.1:``port`` (0: any free port) and the
    list of members.

    ``serve()`` runs the loop until ``stop()`` (from another thread or a signal
    handler); ``close()`` releases the socket. Not thread-safe otherwise.
    """

    def __init__(self, host: str = LOOPBACK, port: int = DEFAULT_PORT) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port!r}")
        address = _loopback_ipv4(host)
        self.counters = HubCounters()
        #: control address -> data address, in the order they joined
        self._members: dict[Address, Address] = {}
        #: control addresses that refused a datagram, dropped once the queue is read
        #: (a LEAVE queued behind the refusal is a leave, not a death)
        self._refused: set[Address] = set()
        self._stop = threading.Event()
        self._sock = _udp_socket()
        try:
            self._sock.setsockopt(socket.SOL_IP, _IP_RECVERR, 1)
            self._sock.bind((address, port))
        except OSError as exc:
            self._sock.close()
            raise UdpCanError(f"the UDP CAN hub cannot bind {address}:{port}: {exc}") from exc
        # Non-blocking: the loop waits in poll() and then drains every queued datagram.
        self._sock.setblocking(False)

    @property
    def address(self) -> Address:
        host, port = self._sock.getsockname()
        return str(host), int(port)

    @property
    def channel(self) -> str:
        """How a client names this hub."""
        return channel_of(self.address[1], self.address[0])

    @property
    def members(self) -> list[Address]:
        """Where the members receive frames, in the order they joined."""
        return list(self._members.values())

    def serve(self) -> None:
        """Serve until ``stop()``; errors from the outside world are counted, never raised."""
        poller = select.poll()
        poller.register(self._sock, select.POLLIN)
        next_refresh = time.monotonic() + REFRESH_S
        while not self._stop.is_set():
            for _fd, events in poller.poll(_HUB_POLL_S * 1000.0):
                if events & select.POLLERR:
                    self._note_refused()
                self._drain()
            if time.monotonic() >= next_refresh:
                next_refresh = time.monotonic() + REFRESH_S
                self._announce()

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self._sock.close()

    def _drain(self) -> None:
        while True:
            try:
                datagram, sender = self._sock.recvfrom(_RECV_BYTES)
            except BlockingIOError:
                self._drop_refused()
                return
            except ConnectionRefusedError:  # reported for an earlier send
                self._note_refused()
                continue
            except OSError:
                self.counters.recv_errors += 1
                return
            self._handle(datagram, sender)

    def _handle(self, datagram: bytes, sender: Address) -> None:
        """One datagram from the control socket ``sender``: a JOIN or a LEAVE."""
        port = _join_port(datagram)
        if port is not None:
            self._join(sender, (sender[0], port))
        elif _control(datagram) == (LEAVE, 0):
            if sender in self._members:
                del self._members[sender]
                self.counters.leaves += 1
                self._announce()
        else:
            self.counters.malformed += 1

    def _join(self, control: Address, data: Address) -> None:
        """Add the member (again: a repeated JOIN is answered the same) and announce it:
        to the others first, then to it (module docstring)."""
        self.counters.joins += 1
        if self._members.get(control) != data:
            if control not in self._members and len(self._members) >= MAX_MEMBERS:
                self.counters.refused += 1
                return
            self._members[control] = data
            self._announce(but=control)
        self._send(members_datagram(self.members), control)

    def _announce(self, but: Address | None = None) -> None:
        """Send the list to every member (except ``but``)."""
        datagram = members_datagram(self.members)
        for control in list(self._members):
            if control != but:
                self._send(datagram, control)

    def _send(self, datagram: bytes, control: Address) -> None:
        # A refusal is reported on the socket's next call, whichever address that
        # call is for (and that call sends nothing): drop who refused, then retry.
        for _attempt in range(2):
            try:
                self._sock.sendto(datagram, control)
            except ConnectionRefusedError:
                self._note_refused()
                if control in self._refused:
                    return
                continue
            except OSError:
                break
            self.counters.lists_sent += 1
            return
        self.counters.send_errors += 1

    def _note_refused(self) -> None:
        """Read the socket's error queue: who refused a datagram (ICMP port unreachable)."""
        while True:
            try:
                _data, _anc, _flags, address = self._sock.recvmsg(1, 512, socket.MSG_ERRQUEUE)
            except OSError:  # BlockingIOError: the queue is empty
                return
            self._refused.add(address)

    def _drop_refused(self) -> None:
        """Drop the members that refused a datagram and have not left since; tell the
        others."""
        self._note_refused()
        dropped = [control for control in self._refused if control in self._members]
        self._refused.clear()
        for control in dropped:
            del self._members[control]
        self.counters.dropped += len(dropped)
        if dropped:
            self._announce()


# --- the client -------------------------------------------------------------------------------


class UdpCanBus(can.BusABC):
    """A python-can bus on the UDP CAN bus whose ``UdpCanHub`` is at ``channel``
    (``udp://127.0.0.1:PORT``).

    Two sockets on 127.0.0.1 (any ports): frames come to the data socket (its
    ``fileno()`` is the bus's, for select), the hub's lists to the control socket,
    connected to the hub. ``connect_timeout_s``: how long the constructor keeps
    asking the hub to let it join before raising ``UdpCanError``, s.
    ``receive_own_messages``: this client's frames also come back to it (sent to
    itself with the others). Received frames carry ``channel`` and the wall time
    they were sent (s since the epoch; the same for every member, see the module
    docstring), not the time a busy process got round to reading them. Counted,
    not raised: ``malformed`` datagrams (neither a frame nor a well-formed list),
    ``strangers`` (frames from an address no list has named). Thread-safe as
    python-can needs: ``send`` in one thread while a ``can.Notifier`` receives in
    another.
    """

    def __init__(
        self,
        channel: str,
        can_filters: can.typechecking.CanFilters | None = None,
        receive_own_messages: bool = False,
        connect_timeout_s: float = 5.0,
        **kwargs: object,
    ) -> None:
        if not connect_timeout_s >= 0.0:
            raise ValueError(f"connect_timeout_s must be >= 0 s, got {connect_timeout_s!r}")
        self._hub = parse_channel(channel)
        self.channel = channel
        self.channel_info = f"UDP CAN bus of the hub at {self._hub[0]}:{self._hub[1]}"
        self.receive_own_messages = receive_own_messages
        self.malformed = 0
        self.strangers = 0
        #: The ancillary data of the frame ``recv`` returned last (``arrival_s``).
        self._ancillary: list[tuple[int, int, bytes]] = []
        #: the members this one sends to (itself too with receive_own_messages), in the
        #: hub's order; replaced, never changed, so the Notifier's thread may read it
        #: while another thread sends
        self._members: dict[Address, None] = {}
        #: every address any list has named: a frame from a member that has left since
        #: it sent it (a LEAVE's list can overtake its last frames) is still delivered
        self._ever: set[Address] = set()
        #: members this one has received frames from, in the order they first sent
        self._talkers: dict[Address, None] = {}
        #: where a frame goes, in order: the talkers, then the others (the listeners)
        self._talking: tuple[Address, ...] = ()
        self._listening: tuple[Address, ...] = ()
        #: datagrams held for the listeners until ``flush`` (send_batch's listeners_later)
        self._held: list[tuple[bytes, tuple[Address, ...]]] = []
        #: frames of a FRAMES datagram not handed out yet (recv returns one at a time)
        self._pending: collections.deque[can.Message] = collections.deque()
        self._lists = threading.Lock()  # one thread at a time takes the hub's lists
        #: when (monotonic s) a list last came, the control socket was last read, and
        #: this member last asked to join again
        self._heard_s = self._looked_s = self._asked_s = time.monotonic()
        self._sock = _udp_socket()
        self._control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            self._sock.bind((LOOPBACK, 0))
            self._address: Address = self._sock.getsockname()
            self._control.bind((LOOPBACK, 0))
            self._control.connect(self._hub)
            self._join(connect_timeout_s)
            self._control.setblocking(False)
        except BaseException:
            self._sock.close()
            self._control.close()
            raise
        super().__init__(channel, can_filters, **kwargs)

    def _join(self, timeout_s: float) -> None:
        """Ask the hub to join until it answers with a list, within ``timeout_s``."""
        join = join_datagram(self._address[1])
        deadline = time.monotonic() + timeout_s
        last_error = "no answer"
        while True:
            try:
                self._control.send(join)
                wait_s = min(_JOIN_RETRY_S, max(deadline - time.monotonic(), 1e-3))
                if select.select([self._control], [], [], wait_s)[0] and self._take_list(
                    self._control.recv(_RECV_BYTES)
                ):
                    return
            except ConnectionRefusedError as exc:  # nothing listens there (yet)
                last_error = str(exc)
                time.sleep(min(_JOIN_RETRY_S, max(deadline - time.monotonic(), 0.0)))
            if time.monotonic() >= deadline:
                raise UdpCanError(
                    f"no UDP CAN hub answers at {self.channel} within {timeout_s} s ({last_error})"
                )

    def _take_list(self, datagram: bytes) -> bool:
        """Take a datagram from the hub; whether it was a list of the members."""
        members = parse_members(datagram)
        if members is None:
            self.malformed += 1
            return False
        if not self.receive_own_messages and self._address in members:
            members.remove(self._address)
        self._members = dict.fromkeys(members)
        self._ever.update(members)
        self._order_targets()
        self._heard_s = time.monotonic()
        return True

    def _take_lists(self) -> None:
        """Take the lists the hub has sent since the last look (never waits); join again
        when none has come for ``REJOIN_S``."""
        with self._lists:
            while True:
                try:
                    datagram = self._control.recv(_RECV_BYTES)
                except OSError:  # BlockingIOError: none; ConnectionRefused: no hub now
                    break
                self._take_list(datagram)
            now = self._looked_s = time.monotonic()
            if now - self._heard_s > REJOIN_S and now - self._asked_s > REFRESH_S:
                self._asked_s = now
                with contextlib.suppress(OSError):  # no hub yet: ask again later
                    self._control.send(join_datagram(self._address[1]))

    @property
    def targets(self) -> list[Address]:
        """Where a frame sent now goes, in order: the members that have sent this one
        frames (in the order they first did), then the others (in the hub's order)."""
        return [*self._talking, *self._listening]

    def _order_targets(self) -> None:
        # Snapshots: a Notifier's thread may add a talker while another takes a list.
        members, talkers = self._members, list(self._talkers)
        first = [m for m in talkers if m in members]
        self._talking = tuple(first)
        self._listening = tuple(m for m in members if m not in first)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to every member (UDP to loopback does not block: ``timeout`` is
        unused); CanOperationError as ``send_batch``."""
        self.send_batch([msg])

    def send_batch(self, msgs: Sequence[can.Message], listeners_later: bool = False) -> None:
        """Send ``msgs`` to every member in order, one datagram per member where they fit
        (module docstring). CanOperationError if a frame cannot be sent (then none is)
        or a send failed (the others still went). ``listeners_later``: the members
        that have sent this one no frames (recorders, viewers) get theirs at the next
        ``flush()`` or send, so what the talkers are waiting for goes out first (for a
        bus that one thread sends on: the held datagrams are not shared safely)."""
        records = []
        for msg in msgs:
            try:
                # A stamp the sender set (a lockstep process: its log clock) goes as it is.
                stamp_ns = round(msg.timestamp * 1e9) if msg.timestamp > 0 else time.time_ns()
                records.append(frame_datagram(msg, stamp_ns))
            except ValueError as exc:
                raise can.CanOperationError(f"cannot send 0x{msg.arbitration_id:X}: {exc}") from exc
        if not records:
            return
        self._take_lists()  # a sender that never receives still learns who joined
        datagrams = batch_datagrams(records)
        # The listeners' held datagrams first: every member gets a sender's frames in order.
        failed = self._flush()
        failed += self._deliver(datagrams, self._talking)
        if listeners_later:
            self._held.extend((datagram, self._listening) for datagram in datagrams)
        else:
            failed += self._deliver(datagrams, self._listening)
        if failed:
            ids = ", ".join(f"0x{msg.arbitration_id:X}" for msg in msgs)
            raise can.CanOperationError(f"{ids} did not reach {'; '.join(failed)}")

    def flush(self) -> None:
        """Send the datagrams ``send_batch`` held for the listeners; CanOperationError if
        a send failed (the others still went)."""
        failed = self._flush()
        if failed:
            raise can.CanOperationError(f"held frames did not reach {'; '.join(failed)}")

    def _flush(self) -> list[str]:
        held, self._held = self._held, []
        failed = []
        for datagram, members in held:
            failed += self._deliver([datagram], members)
        return failed

    def _deliver(self, datagrams: list[bytes], members: tuple[Address, ...]) -> list[str]:
        """Send each datagram to each member; what failed, as text."""
        failed = []
        for member in members:
            for datagram in datagrams:
                try:
                    self._sock.sendto(datagram, member)
                except OSError as exc:  # not seen on loopback (a full kernel buffer, ENOBUFS)
                    failed.append(f"{member[0]}:{member[1]}: {exc}")
        return failed

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """The next frame within ``timeout`` s (None: wait for ever); other datagrams are
        counted (``malformed``, ``strangers``) and the wait goes on."""
        if self._pending:  # the rest of a FRAMES datagram, from a sender already checked
            return self._pending.popleft(), False
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if time.monotonic() - self._looked_s > REFRESH_S:
                self._take_lists()  # a member that only receives hears of a restarted hub
            # With a deadline, wait in select first (the socket itself blocks): select
            # takes microseconds, where poll would round a 0.3 ms wait up to 1 ms.
            if deadline is not None:
                remaining = max(deadline - time.monotonic(), 0.0)
                if not select.select([self._sock], [], [], remaining)[0]:
                    return None, False
            try:
                datagram, ancillary, _flags, sender = self._sock.recvmsg(_RECV_BYTES, _ANC_BYTES)
            except OSError as exc:  # not seen on loopback
                raise can.CanOperationError(
                    f"receive on the UDP CAN bus {self.channel} failed: {exc}"
                ) from exc
            frames = decode_datagram(datagram, self.channel)
            if frames is None:
                self.malformed += 1
                continue
            if sender not in self._ever:
                self._take_lists()  # it may have joined since the last look
                if sender not in self._ever:
                    self.strangers += 1
                    continue
            if sender not in self._talkers:
                self._talkers[sender] = None
                self._order_targets()
            self._ancillary = ancillary  # parsed only when asked for (the same for its frames)
            self._pending.extend(frames[1:])
            return frames[0], False

    @property
    def arrival_s(self) -> float | None:
        """When the frame ``recv`` returned last reached this member's socket: the kernel's
        stamp, wall clock s since the epoch (None before the first). The frame's
        ``timestamp`` is the sender's, the same for every receiver; this is the
        receiver's own, however late it reads the frame."""
        return _arrival_s(self._ancillary)

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        """Leave the bus and close the sockets; safe to call twice."""
        if self._is_shutdown:
            return
        super().shutdown()
        with contextlib.suppress(can.CanOperationError):  # as a failed send: not fatal here
            self.flush()
        with contextlib.suppress(OSError):  # the hub is gone: nothing to leave
            self._control.send(_LEAVE_DATAGRAM)
        self._sock.close()
        self._control.close()


# --- python -m hil.udp_can ---------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hil.udp_can",
        description="The hub of a CAN bus over loopback UDP: keeps and sends the list of "
        "members, who send their frames to each other.",
    )
    parser.add_argument("--host", default=LOOPBACK, help="loopback address to bind (127.0.0.1)")
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"UDP port (0: any free; default {DEFAULT_PORT})",
    )
    args = parser.parse_args(argv)
    die_with_parent()
    try:
        hub = UdpCanHub(args.host, args.port)
    except ValueError as exc:
        print(f"udp_can: error: {exc}", file=sys.stderr)
        return 2
    except UdpCanError as exc:
        print(f"udp_can: error: {exc}", file=sys.stderr)
        return 1
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda _sig, _frame: hub.stop())
    host, port = hub.address
    print("READY " + json.dumps({"host": host, "port": port}), flush=True)
    try:
        hub.serve()
    finally:
        hub.close()
    c = hub.counters
    print(
        f"udp_can: stopped; {c.joins} joins, {c.leaves} leaves, {c.dropped} dropped members, "
        f"{c.refused} refused, {c.lists_sent} member lists sent, {c.malformed} malformed, "
        f"{c.send_errors} send and {c.recv_errors} receive errors",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
