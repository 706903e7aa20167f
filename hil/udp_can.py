"""A CAN bus over loopback UDP unicast: a relay hub and a python-can interface.

The processes of a HIL run need one shared CAN bus on machines without kernel
CAN. This one costs a datagram per frame and per receiver: each client sends
its frames to the hub, which forwards every frame to all other members.
Everything stays on 127.0.0.1 (unicast only; no multicast, no other host).

Wire format: a member sends one UDP datagram per frame (``FRAME_BYTES`` = 16),
the Linux SocketCAN ``struct can_frame`` in little-endian byte order (the
kernel's own layout on every little-endian host), so any tool that understands
SocketCAN frames reads it::

    u32 can_id   identifier | CAN_EFF_FLAG (29-bit ID) | CAN_RTR_FLAG | CAN_ERR_FLAG
    u8  len      data length code, 0..8
    u8  pad[3]   zero when sent, ignored when received
    u8  data[8]  the payload, zero-padded (an RTR frame carries none)

The hub forwards each frame as the same 16 bytes followed by its timestamp
(``STAMPED_BYTES`` = 24)::

    u64 stamp_ns the wall time the frame reached the hub, ns since the epoch

(the kernel's stamp, SO_TIMESTAMPNS). Every member so sees the same timestamp
for the same frame, as every socket on a vcan interface does; a stamp taken by
each receiver would differ between members by however long the hub took
between their sends, and the candump log and the live view would disagree.

Control datagrams are ``CONTROL_BYTES`` = 6 long (never 16 or 24): the magic
``b"UCAN"``, an opcode (``JOIN``, ``JOINED``, ``LEAVE``) and a flags byte
(``ECHO`` in a JOIN: the hub also sends the member's own frames back to it).
A client joins (JOIN, the hub answers JOINED), sends and receives frames, and
leaves (LEAVE) when shut down. Anything else is malformed: it is dropped and
counted, never fatal.

- ``UdpCanHub``: the relay (``python -m hil.udp_can --port PORT`` runs one; it
  prints one ``READY {"host": ..., "port": ...}`` line and stops on SIGTERM or
  SIGINT). A member whose datagrams the kernel refuses (ICMP port unreachable:
  it exited without leaving) is dropped.
- ``UdpCanBus``: a ``can.BusABC`` (python-can filters, ``can.Notifier``,
  ``fileno()`` for select) joined to a hub at the channel ``udp://127.0.0.1:PORT``.
"""

from __future__ import annotations

import argparse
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
from dataclasses import dataclass
from typing import Final
from urllib.parse import urlsplit

import can

from hil.net import LOOPBACK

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
#: What the hub appends to a frame it forwards: the frame's wall time, ns since the epoch.
_STAMP: Final = struct.Struct("<Q")
STAMPED_BYTES: Final = FRAME_BYTES + _STAMP.size
MAX_DLC: Final = 8

MAGIC: Final = b"UCAN"
JOIN: Final = 1
JOINED: Final = 2
LEAVE: Final = 3
#: JOIN flag: the hub sends the member's own frames back to it.
ECHO: Final = 0x01
_CONTROL: Final = struct.Struct("<4sBB")
CONTROL_BYTES: Final = _CONTROL.size
_JOINED_DATAGRAM: Final = _CONTROL.pack(MAGIC, JOINED, 0)
_LEAVE_DATAGRAM: Final = _CONTROL.pack(MAGIC, LEAVE, 0)

#: Read a few bytes more than a frame, so a longer datagram shows as too long.
_RECV_BYTES: Final = 64
#: Asked of the kernel for each socket (capped by net.core.rmem_max): ~2000 frames
#: queued at ~1 KiB of kernel memory each, so a burst is not dropped.
RCVBUF_BYTES: Final = 2 * 1024 * 1024
#: Linux IP_RECVERR (Python's socket module does not name it): ICMP errors go to
#: the socket's error queue with the address that refused them.
_IP_RECVERR: Final = 11
#: Linux SO_TIMESTAMPNS (Python's socket module does not name it either): each datagram
#: comes with the wall time it was queued, a struct timespec in the ancillary data
#: (python-can's socketcan stamps frames the same way).
_SO_TIMESTAMPNS: Final = 35
_TIMESPEC: Final = struct.Struct("@qq")
_ANCILLARY_BYTES: Final = socket.CMSG_SPACE(_TIMESPEC.size)
#: How often the hub's loop looks at its stop flag, s.
_HUB_POLL_S: Final = 0.1
#: Wait for JOINED before asking again, s.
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
    try:
        port = url.port
    except ValueError:
        port = None
    if url.scheme != SCHEME or url.hostname is None or port is None or url.path not in ("", "/"):
        raise ValueError(f"a UDP CAN channel is udp://127.0.0.1:PORT, got {channel!r}")
    return _loopback_ipv4(url.hostname), port


def channel_of(port: int, host: str = LOOPBACK) -> str:
    """The channel of the hub on ``host``:``port``."""
    return f"{SCHEME}://{host}:{port}"


def encode_frame(msg: can.Message) -> bytes:
    """The datagram of ``msg`` (struct can_frame); ValueError for what classic CAN cannot carry."""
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


def unpack_frame(datagram: bytes) -> tuple[int, int, bytes] | None:
    """(can_id with its flags, len, data) of a frame datagram, or None if it is not one:
    not 16 bytes, len above 8, or a standard (11-bit) ID with higher bits set."""
    if len(datagram) != FRAME_BYTES:
        return None
    can_id, dlc, data = _FRAME.unpack(datagram)
    eleven_bits = not can_id & (CAN_EFF_FLAG | CAN_ERR_FLAG)
    if dlc > MAX_DLC or (eleven_bits and (can_id & CAN_EFF_MASK) > CAN_SFF_MASK):
        return None
    return can_id, dlc, data


def decode_frame(datagram: bytes, channel: str) -> can.Message | None:
    """The ``can.Message`` of a frame the hub forwarded (struct can_frame, then its u64
    stamp in ns), on ``channel``; None if the datagram is not one."""
    if len(datagram) != STAMPED_BYTES:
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


def _control(datagram: bytes) -> tuple[int, int] | None:
    """(opcode, flags) of a control datagram, or None if it is not one."""
    if len(datagram) != CONTROL_BYTES:
        return None
    magic, op, flags = _CONTROL.unpack(datagram)
    return (op, flags) if magic == MAGIC else None


def _kernel_stamp_ns(ancillary: list[tuple[int, int, bytes]]) -> int:
    """The SO_TIMESTAMPNS wall time of a received datagram, ns since the epoch."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
            seconds, nanoseconds = _TIMESPEC.unpack_from(data)
            return int(seconds * 1_000_000_000 + nanoseconds)
    return time.time_ns()  # the kernel always sends it once asked; now is the next best


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
    return sock


# --- the hub ----------------------------------------------------------------------------------


@dataclass
class HubCounters:
    """What the hub has seen (datagrams)."""

    frames: int = 0  #: frames received from members
    forwarded: int = 0  #: frame datagrams sent to members
    malformed: int = 0  #: neither a frame nor a control datagram
    strangers: int = 0  #: frames from an address that has not joined
    joins: int = 0
    leaves: int = 0
    dropped: int = 0  #: members dropped because their port refused a datagram
    send_errors: int = 0  #: sends that failed for another reason (the frame is lost for them)
    recv_errors: int = 0  #: receives that failed (not seen on loopback)


class UdpCanHub:
    """The relay: one UDP socket on 127.0.0.1:``port`` (0: any free port) and its members.

    ``serve()`` runs the loop until ``stop()`` (from another thread or a signal
    handler); ``close()`` releases the socket. Not thread-safe otherwise.
    """

    def __init__(self, host: str = LOOPBACK, port: int = DEFAULT_PORT) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port!r}")
        address = _loopback_ipv4(host)
        self.counters = HubCounters()
        #: member address -> whether it receives its own frames; in forwarding order
        self._members: dict[Address, bool] = {}
        #: members that have sent a frame (the bus's nodes, not its listeners)
        self._senders: set[Address] = set()
        self._stop = threading.Event()
        self._sock = _udp_socket()
        try:
            self._sock.setsockopt(socket.SOL_IP, _IP_RECVERR, 1)
            self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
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
        """In the order frames are forwarded: the members that send frames (the bus's
        nodes), in the order they first sent, then those that only listen (recorders,
        viewers) in the order they joined. A sleeping listener takes the hub ~0.1 ms
        to wake (a datagram to a blocked process on another vCPU): listeners last,
        it does not delay the nodes' frames (PLANE_CMD to the servos)."""
        return list(self._members)

    def serve(self) -> None:
        """Relay until ``stop()``; errors from the outside world are counted, never raised."""
        poller = select.poll()
        poller.register(self._sock, select.POLLIN)
        timeout_ms = _HUB_POLL_S * 1000.0
        while not self._stop.is_set():
            for _fd, events in poller.poll(timeout_ms):
                if events & select.POLLERR:
                    self._drop_refused()
                self._drain()

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self._sock.close()

    def _drain(self) -> None:
        while True:
            try:
                datagram, ancillary, _flags, sender = self._sock.recvmsg(
                    _RECV_BYTES, _ANCILLARY_BYTES
                )
            except BlockingIOError:
                return
            except ConnectionRefusedError:  # reported for an earlier send
                self._drop_refused()
                continue
            except OSError:
                self.counters.recv_errors += 1
                return
            self._handle(datagram, sender, _kernel_stamp_ns(ancillary))

    def _handle(self, datagram: bytes, sender: Address, stamp_ns: int) -> None:
        """One datagram from ``sender``, received at ``stamp_ns`` (ns since the epoch):
        forward a frame with its stamp, or act on a control datagram."""
        if len(datagram) == FRAME_BYTES:
            echo = self._members.get(sender)
            if echo is None:
                self.counters.strangers += 1
            elif unpack_frame(datagram) is None:
                self.counters.malformed += 1
            else:
                self.counters.frames += 1
                if sender not in self._senders:
                    self._senders.add(sender)
                    # Stable: the senders first, each group keeping its order.
                    self._members = dict(
                        sorted(self._members.items(), key=lambda m: m[0] not in self._senders)
                    )
                stamped = datagram + _STAMP.pack(stamp_ns)
                for member in list(self._members):
                    if member != sender or echo:
                        self.counters.forwarded += self._send(stamped, member)
            return
        control = _control(datagram)
        if control is None:
            self.counters.malformed += 1
        elif control[0] == JOIN:
            self.counters.joins += 1
            self._members[sender] = bool(control[1] & ECHO)
            self._send(_JOINED_DATAGRAM, sender)
        elif control[0] == LEAVE:
            self.counters.leaves += self._members.pop(sender, None) is not None
            self._senders.discard(sender)
        else:
            self.counters.malformed += 1

    def _send(self, datagram: bytes, member: Address) -> bool:
        """Send ``datagram`` to ``member``; whether it went."""
        # A refusal is reported on the socket's next call, whichever address that
        # call is for (and that call sends nothing): drop who refused, then retry.
        for _attempt in range(2):
            try:
                self._sock.sendto(datagram, member)
            except ConnectionRefusedError:
                self._drop_refused()
                if member not in self._members:
                    return False
                continue
            except OSError:
                break
            return True
        self.counters.send_errors += 1
        return False

    def _drop_refused(self) -> None:
        """Drop the members whose port refused a datagram (the socket's error queue names them)."""
        while True:
            try:
                _data, _anc, _flags, address = self._sock.recvmsg(1, 512, socket.MSG_ERRQUEUE)
            except OSError:  # BlockingIOError: the queue is empty
                return
            if self._members.pop(address, None) is not None:
                self.counters.dropped += 1
            self._senders.discard(address)


# --- the client -------------------------------------------------------------------------------


class UdpCanBus(can.BusABC):
    """A python-can bus joined to the ``UdpCanHub`` at ``channel`` (``udp://127.0.0.1:PORT``).

    The socket is bound to 127.0.0.1 (any port) and connected to the hub, so the
    kernel delivers datagrams from the hub only. ``connect_timeout_s``: how long
    the constructor keeps asking the hub to let it join before raising
    ``UdpCanError``, s. ``receive_own_messages``: the hub also sends this
    client's frames back to it (in bus order). Received frames carry ``channel``
    and the wall time they reached the hub (s since the epoch; the same for every
    member, see the module docstring), not the time a busy process got round to
    reading them.
    ``malformed``: datagrams received that were not frames (dropped).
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
        self.channel_info = f"UDP CAN hub at {self._hub[0]}:{self._hub[1]}"
        self.receive_own_messages = receive_own_messages
        self.malformed = 0
        self._sock = _udp_socket()
        try:
            self._sock.bind((LOOPBACK, 0))
            self._sock.connect(self._hub)
            self._join(connect_timeout_s)
        except BaseException:
            self._sock.close()
            raise
        super().__init__(channel, can_filters, **kwargs)

    def _join(self, timeout_s: float) -> None:
        """Ask the hub to join until it answers JOINED, within ``timeout_s``."""
        join = _CONTROL.pack(MAGIC, JOIN, ECHO if self.receive_own_messages else 0)
        deadline = time.monotonic() + timeout_s
        last_error = "no answer"
        while True:
            try:
                self._sock.send(join)
                # Frames cannot come before JOINED: the hub adds a member as it answers.
                self._sock.settimeout(min(_JOIN_RETRY_S, max(deadline - time.monotonic(), 1e-3)))
                if self._sock.recv(_RECV_BYTES) == _JOINED_DATAGRAM:
                    self._sock.settimeout(None)
                    return
            except TimeoutError:
                last_error = "no answer"
            except OSError as exc:  # ConnectionRefusedError: nothing listens there yet
                last_error = str(exc)
                time.sleep(min(_JOIN_RETRY_S, max(deadline - time.monotonic(), 0.0)))
            if time.monotonic() >= deadline:
                raise UdpCanError(
                    f"no UDP CAN hub answers at {self.channel} within {timeout_s} s ({last_error})"
                )

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to the hub (UDP to loopback does not block: ``timeout`` is unused)."""
        try:
            datagram = encode_frame(msg)
        except ValueError as exc:
            raise can.CanOperationError(f"cannot send 0x{msg.arbitration_id:X}: {exc}") from exc
        try:
            self._sock.send(datagram)
        except OSError as exc:  # ConnectionRefusedError: the hub is gone
            raise can.CanOperationError(
                f"send to the UDP CAN hub at {self.channel} failed: {exc}"
            ) from exc

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """The next frame within ``timeout`` s (None: wait for ever); other datagrams are
        counted in ``malformed`` (or, a repeated JOINED, ignored) and the wait goes on."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            # With a deadline, wait in select first (the socket itself blocks): select
            # takes microseconds, where poll would round a 0.3 ms wait up to 1 ms.
            if deadline is not None:
                remaining = max(deadline - time.monotonic(), 0.0)
                if not select.select([self._sock], [], [], remaining)[0]:
                    return None, False
            try:
                datagram = self._sock.recv(_RECV_BYTES)
            except OSError as exc:  # ConnectionRefusedError: the hub is gone
                raise can.CanOperationError(
                    f"receive from the UDP CAN hub at {self.channel} failed: {exc}"
                ) from exc
            msg = decode_frame(datagram, self.channel)
            if msg is not None:
                return msg, False
            if datagram != _JOINED_DATAGRAM:  # an answer to a repeated JOIN is expected
                self.malformed += 1

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        """Leave the hub and close the socket; safe to call twice."""
        if self._is_shutdown:
            return
        super().shutdown()
        with contextlib.suppress(OSError):  # the hub is gone: nothing to leave
            self._sock.send(_LEAVE_DATAGRAM)
        self._sock.close()


# --- python -m hil.udp_can ---------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hil.udp_can",
        description="A CAN bus hub over loopback UDP: relays every frame to the other members.",
    )
    parser.add_argument("--host", default=LOOPBACK, help="loopback address to bind (127.0.0.1)")
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"UDP port (0: any free; default {DEFAULT_PORT})",
    )
    args = parser.parse_args(argv)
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
        f"udp_can: stopped; {c.frames} frames in, {c.forwarded} out, {c.joins} joins, "
        f"{c.leaves} leaves, {c.dropped} dropped members, {c.malformed} malformed, "
        f"{c.strangers} from strangers, {c.send_errors} send and {c.recv_errors} receive errors",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
