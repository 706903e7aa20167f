"""Ground-station endpoints named in the URL style of MAVProxy and mavlink-router, and
a group of them that the vehicle's ground-station link uses as one endpoint.

    udpout:127.0.0.1:14551   the vehicle sends to a ground station listening there
                             (QGroundControl and MAVProxy listen on 14550)
    udpin:127.0.0.1:14552    the vehicle listens there and answers whoever sends to it
    tcpin:127.0.0.1:5760     the vehicle listens for TCP ground stations (any number)

Loopback only: any other host is refused (``EndpointUrlError``, one line naming the
URL). UDP endpoints are ``hil.mavlink.MavEndpoint``; ``TcpServerEndpoint`` is the TCP
one. A udpin port another socket has bound is refused at open (pymavlink binds with
SO_REUSEADDR, under which a second bind would silently share the port's traffic).

``EndpointGroup`` satisfies ``autopilot.gcs_link.Endpoint``: ``send`` packs and sends
each message on every member (each with its own sequence numbers, so each ground
station sees a gapless stream), ``recv`` takes from the members in turn (round robin:
a chatty ground station cannot starve another), ``origin`` is the member the last
received message came from (the link replies to it go on, as ArduPilot answers on
the channel a request came on), ``bad_packets`` is the members' sum. A member is one
channel: the clients of one tcpin, and the peers of one udpin, share their member's
replies.
"""

from __future__ import annotations

import errno
import math
import select
import selectors
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final, Literal, get_args

from hil.mavlink import LinkConfigError, MavEndpoint, mavlink
from hil.net import LOOPBACK, is_loopback

Kind = Literal["udpout", "udpin", "tcpin"]
#: Where ground stations listen by default: the vehicle sends there (ArduSub's SITL too).
DEFAULT_GCS_URL: Final = "udpout:127.0.0.1:14550"
#: A TCP client whose unsent bytes pass this is too slow to follow: it is dropped.
MAX_TCP_BACKLOG_BYTES: Final = 256 * 1024
#: Bytes read per TCP client per ``recv`` call at most (a flood cannot stall the loop).
TCP_READ_BYTES: Final = 8192
MAX_TCP_CLIENTS: Final = 8


class EndpointUrlError(LinkConfigError):
    """A ground-station URL that is malformed or not on this machine."""


@dataclass(frozen=True)
class EndpointUrl:
    kind: Kind
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_url(text: str) -> EndpointUrl:
    """``KIND:HOST:PORT`` with KIND udpout, udpin or tcpin and a loopback HOST."""
    parts = text.strip().split(":")
    if len(parts) != 3 or parts[0] not in get_args(Kind):
        raise EndpointUrlError(
            f"ground-station endpoint {text!r}: expected udpout:HOST:PORT, udpin:HOST:PORT "
            "or tcpin:HOST:PORT"
        )
    kind, host, port_text = parts
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise EndpointUrlError(f"ground-station endpoint {text!r}: port must be 1..65535")
    if not is_loopback(host) or ":" in host:
        raise EndpointUrlError(
            f"ground-station endpoint {text!r}: only loopback hosts (127.0.0.1) are allowed"
        )
    return EndpointUrl(kind, LOOPBACK if host == "localhost" else host, int(port_text))  # type: ignore[arg-type]


def parse_urls(texts: Sequence[str]) -> tuple[EndpointUrl, ...]:
    """Each of ``texts`` parsed; the same endpoint twice is an error."""
    urls = tuple(parse_url(t) for t in texts)
    seen: set[tuple[str, int]] = set()
    for url in urls:
        # udpout to a port that a udpin of the same run binds would talk to itself.
        key = ("tcp" if url.kind == "tcpin" else "udp", url.port)
        if key in seen:
            raise EndpointUrlError(f"ground-station endpoint {url}: its port is given twice")
        seen.add(key)
    return urls


def _bind_error(url: EndpointUrl, exc: OSError) -> LinkConfigError:
    reason = "is in use" if exc.errno == errno.EADDRINUSE else f"cannot be bound: {exc.strerror}"
    return LinkConfigError(f"{url}: port {url.port} {reason}")


def check_free(url: EndpointUrl) -> None:
    """For an endpoint that binds (udpin, tcpin): a one-line ``LinkConfigError`` naming the
    port if a socket on this host holds it now. A plain bind (no SO_REUSEADDR) fails
    against any socket there, also one bound with SO_REUSEADDR as pymavlink's udpin is."""
    if url.kind == "udpout":
        return
    kind = socket.SOCK_STREAM if url.kind == "tcpin" else socket.SOCK_DGRAM
    with socket.socket(socket.AF_INET, kind) as probe:
        try:
            probe.bind((url.host, url.port))
        except OSError as exc:
            raise _bind_error(url, exc) from exc


def open_endpoint(url: EndpointUrl, source_system: int, source_component: int) -> Any:
    """The endpoint ``url`` names, open (bound for udpin and tcpin)."""
    if url.kind == "tcpin":
        return TcpServerEndpoint(url.host, url.port, source_system, source_component)
    check_free(url)
    return MavEndpoint(url.kind, url.host, url.port, source_system, source_component)


class _TcpClient:
    def __init__(self, sock: socket.socket, mav: Any) -> None:
        self.sock = sock
        self.parser = mavlink.MAVLink(None, srcSystem=mav.srcSystem, srcComponent=mav.srcComponent)
        self.parser.robust_parsing = True
        self.backlog = bytearray()


class TcpServerEndpoint:
    """A MAVLink TCP server on a loopback ``host:port``: accepts up to ``MAX_TCP_CLIENTS``
    ground stations, sends every message to each, receives from each. Never blocks: a
    client that stops reading is dropped once ``MAX_TCP_BACKLOG_BYTES`` are queued for it."""

    def __init__(self, host: str, port: int, source_system: int, source_component: int) -> None:
        if not is_loopback(host):
            raise EndpointUrlError(f"tcpin:{host}:{port}: only loopback hosts are allowed")
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listen.bind((host, port))
            self._listen.listen(MAX_TCP_CLIENTS)
        except OSError as exc:
            self._listen.close()
            raise _bind_error(EndpointUrl("tcpin", host, port), exc) from exc
        self._listen.setblocking(False)
        self._mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listen, selectors.EVENT_READ)
        self._clients: list[_TcpClient] = []
        self._pending: list[Any] = []
        self.port = int(self._listen.getsockname()[1])
        self.bad_packets = 0
        self.dropped_clients = 0
        self.received = 0
        self.sent = 0

    @property
    def mav(self) -> Any:
        return self._mav

    @property
    def clients(self) -> int:
        return len(self._clients)

    def origin(self) -> TcpServerEndpoint:
        """Where replies to a received message go: this endpoint (all its clients)."""
        return self

    def channels(self) -> tuple[TcpServerEndpoint]:
        """The endpoint's channels: itself (its clients share one, as one ArduPilot link)."""
        return (self,)

    def fileno(self) -> int:
        """Readable when a client connects or sends (an epoll descriptor on Linux)."""
        return self._selector.fileno()

    def send(self, msg: Any) -> bool:
        """Pack ``msg`` once and queue it for every client; False when none is connected."""
        self._accept()
        if not self._clients:
            return False
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        for client in list(self._clients):
            client.backlog += data
            self._flush(client)
        self.sent += 1
        return True

    def recv(self, timeout_s: float) -> Any | None:
        """The next message from any client, waiting at most ``timeout_s`` s."""
        if not (math.isfinite(timeout_s) and timeout_s >= 0.0):
            raise ValueError(f"timeout_s must be finite and non-negative, got {timeout_s!r}")
        deadline = time.monotonic() + timeout_s
        while not self._pending:
            self._accept()
            for client in list(self._clients):
                self._read(client)
            if self._pending:
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return None
            select.select([self.fileno()], [], [], remaining)
        return self._pending.pop(0)

    def close(self) -> None:
        for client in self._clients:
            client.sock.close()
        self._clients.clear()
        self._selector.close()
        self._listen.close()

    def _accept(self) -> None:
        while len(self._clients) < MAX_TCP_CLIENTS:
            try:
                sock, _addr = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _TcpClient(sock, self._mav)
            self._clients.append(client)
            self._selector.register(sock, selectors.EVENT_READ)

    def _drop(self, client: _TcpClient) -> None:
        self._clients.remove(client)
        self._selector.unregister(client.sock)
        client.sock.close()

    def _flush(self, client: _TcpClient) -> None:
        try:
            sent = client.sock.send(client.backlog)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._drop(client)
            return
        del client.backlog[:sent]
        if len(client.backlog) > MAX_TCP_BACKLOG_BYTES:
            self.dropped_clients += 1
            self._drop(client)

    def _read(self, client: _TcpClient) -> None:
        if client.backlog:
            self._flush(client)
            if client not in self._clients:
                return
        try:
            data = client.sock.recv(TCP_READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:  # the ground station closed the connection
            self._drop(client)
            return
        for msg in client.parser.parse_buffer(data) or ():
            if msg.get_type() == "BAD_DATA" or msg.get_msgId() < 0:
                self.bad_packets += 1
            else:
                self.received += 1
                self._pending.append(msg)


class EndpointGroup:
    """Several ground-station endpoints as one (``autopilot.gcs_link.Endpoint``): each
    message goes to all, messages come from each in turn, and ``origin()`` is the member
    the last one came from. The first member's protocol object (``mav``) encodes the
    messages; every member packs them with its own sequence."""

    def __init__(self, members: Sequence[Any]) -> None:
        if not members:
            raise ValueError("an endpoint group needs at least one endpoint")
        self.members = tuple(members)
        self._next = 0
        self._origin: Any = self

    @property
    def mav(self) -> Any:
        return self.members[0].mav

    @property
    def bad_packets(self) -> int:
        return sum(int(m.bad_packets) for m in self.members)

    def send(self, msg: Any) -> bool:
        """Send ``msg`` on every member; True if at least one sent it."""
        sent = False
        for member in self.members:
            sent = bool(member.send(msg)) or sent
        return sent

    def recv(self, timeout_s: float) -> Any | None:
        """The next message of the member whose turn it is (the next that has one),
        waiting at most ``timeout_s`` s for any."""
        if not (math.isfinite(timeout_s) and timeout_s >= 0.0):
            raise ValueError(f"timeout_s must be finite and non-negative, got {timeout_s!r}")
        deadline = time.monotonic() + timeout_s
        n = len(self.members)
        while True:
            for i in range(n):
                k = (self._next + i) % n
                msg = self.members[k].recv(0.0)
                if msg is not None:
                    self._next = (k + 1) % n
                    self._origin = self.members[k]
                    return msg
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return None
            select.select([m.fileno() for m in self.members], [], [], remaining)

    def origin(self) -> Any:
        """The member the message ``recv`` last returned came from, to send replies to it
        on (the whole group before any message)."""
        return self._origin

    def channels(self) -> tuple[Any, ...]:
        """The members, each a channel with its own streams."""
        return self.members

    def filenos(self) -> list[int]:
        """The members' sockets, for callers that wait on the group with others."""
        return [m.fileno() for m in self.members]

    def close(self) -> None:
        for member in self.members:
            member.close()


__all__ = [
    "DEFAULT_GCS_URL",
    "EndpointGroup",
    "EndpointUrl",
    "EndpointUrlError",
    "TcpServerEndpoint",
    "open_endpoint",
    "parse_url",
    "parse_urls",
]
