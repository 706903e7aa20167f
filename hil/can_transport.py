"""CAN buses for the HIL system: which one is chosen by configuration, and an embedded hub.

Four interfaces (``CanConfig.interface``):

- ``udp`` (the default): the loopback UDP bus of ``hil.udp_can`` joins the
  autopilot and plant-simulator processes on machines without kernel CAN (each
  member sends a frame straight to each other member, SocketCAN frame layout,
  127.0.0.1 unicast only; its hub only keeps the list of members). ``CanHub``
  runs the hub as a subprocess.
- ``remote``: a python-can-remote hub (websocket, 127.0.0.1), which any python-can
  tool joins; ``CanHub(interface="remote")`` runs one. It relays each frame over
  TCP and a websocket to every client: several times the CPU per frame of the
  UDP bus, and a slower round trip (docs/performance.md).
- ``socketcan``: kernel CAN (vcan0 for HIL on a Linux host, can0 on the vehicle).
- ``virtual``: python-can's in-process bus, for unit tests only.

``add_can_arguments`` and ``can_config_from_args`` are the processes' shared
``--can-interface``/``--can-channel`` options. ``BusRecorder`` writes
everything on a bus to a candump ``.log``, which ``cantools decode
hil/vehicle.dbc < file.log`` reads.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import selectors
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Final, Literal, get_args, overload
from urllib.parse import urlsplit

import can
from can_remote import DEFAULT_PORT

from hil import udp_can
from hil.lifecycle import child_env
from hil.net import LOOPBACK, free_port, is_loopback, url_port

#: The hub only ever listens on the loopback interface.
HUB_HOST: Final = LOOPBACK
#: Linux interface names: at most 15 characters (IFNAMSIZ - 1).
_IFNAME = re.compile(r"[A-Za-z0-9_.-]{1,15}")
_VCAN_HINT: Final = (
    "on a Linux host with kernel CAN create it with: "
    "sudo ip link add dev {0} type vcan; sudo ip link set up {0}"
)
# `python -m can_remote` forces the root logger to DEBUG in its __main__, and its
# -v option only ever raises the `can` logger's level (default INFO), so no option
# silences it. Installing the root handler first, itself limited to WARNING, turns
# that basicConfig into a no-op; the module then runs exactly as `python -m
# can_remote` with the same arguments.
_HUB_LAUNCHER: Final = (
    "import logging, runpy; "
    "logging.basicConfig(format='can_remote %(levelname)s: %(message)s'); "
    "logging.root.handlers[0].setLevel(logging.WARNING); "
    "runpy.run_module('can_remote', run_name='__main__', alter_sys=True)"
)
_RETRY_S: Final = 0.05

Interface = Literal["udp", "remote", "socketcan", "virtual"]
#: The interfaces ``CanHub`` can run a hub for.
HubInterface = Literal["udp", "remote"]
#: The hub ``CanHub`` (and so the runner) starts unless told otherwise: the faster one.
DEFAULT_HUB: Final[HubInterface] = "udp"
#: The channel each interface joins unless told otherwise.
DEFAULT_CHANNELS: Final[Mapping[Interface, str]] = {
    "udp": udp_can.channel_of(udp_can.DEFAULT_PORT, HUB_HOST),
    "remote": f"ws://{HUB_HOST}:{DEFAULT_PORT}/",
    "socketcan": "vcan0",
    "virtual": "virtual",
}


class CanTransportError(RuntimeError):
    """A bus that cannot be opened or a hub that cannot be started."""


class SocketCanUnavailableError(CanTransportError):
    """The host has no kernel CAN, or not the requested interface."""


@dataclass(frozen=True)
class CanConfig:
    """Which CAN bus a process joins.

    ``channel``: for ``udp`` the hub's ``udp://127.0.0.1:PORT`` and for ``remote``
    its URL ``ws://127.0.0.1:PORT/`` (both loopback only); for ``socketcan`` an
    interface name such as ``vcan0``; for ``virtual`` any name shared by the
    buses of one process.
    ``connect_timeout_s``: how long ``open_bus`` retries a ``udp`` or ``remote``
    hub that is not answering yet, s.
    """

    interface: Interface = "udp"
    channel: str = DEFAULT_CHANNELS["udp"]
    connect_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if self.interface not in get_args(Interface):
            raise ValueError(
                f"interface must be one of {list(get_args(Interface))}, got {self.interface!r}"
            )
        if not self.connect_timeout_s >= 0.0:
            raise ValueError(f"connect_timeout_s must be >= 0 s, got {self.connect_timeout_s!r}")
        if self.interface == "udp":
            udp_can.parse_channel(self.channel)
        elif self.interface == "remote":
            url = urlsplit(self.channel)
            port = url_port(url)
            if url.scheme != "ws" or url.hostname is None or port is None:
                raise ValueError(
                    f"remote channel must be ws://127.0.0.1:PORT/, got {self.channel!r}"
                )
            if not is_loopback(url.hostname):
                raise ValueError(
                    f"remote channel must be on the loopback interface (127.0.0.1), "
                    f"got host {url.hostname!r}"
                )
        elif self.interface == "socketcan" and not _IFNAME.fullmatch(self.channel):
            raise ValueError(
                f"socketcan channel must be a network interface name such as vcan0, "
                f"got {self.channel!r}"
            )


def add_can_arguments(parser: argparse.ArgumentParser) -> None:
    """The command line's CAN options: ``--can-interface`` and ``--can-channel``."""
    parser.add_argument("--can-interface", choices=get_args(Interface), help="CAN interface")
    parser.add_argument(
        "--can-channel",
        metavar="CHANNEL",
        help="udp://127.0.0.1:PORT (udp), ws://127.0.0.1:PORT/ (remote) or vcan0/can0 "
        "(socketcan); default: the interface's default, "
        + ", ".join(f"{i} {c}" for i, c in DEFAULT_CHANNELS.items()),
    )


@overload
def can_config_from_args(args: argparse.Namespace, base: CanConfig) -> CanConfig: ...
@overload
def can_config_from_args(args: argparse.Namespace, base: None) -> CanConfig | None: ...
def can_config_from_args(args: argparse.Namespace, base: CanConfig | None) -> CanConfig | None:
    """``base`` (None: ``CanConfig()``) with the options of ``add_can_arguments``; None if
    ``base`` is None and neither option is given. An interface named without a channel
    joins that interface's default channel. ValueError for a bad combination."""
    if base is None and args.can_interface is None and args.can_channel is None:
        return None
    cfg = base or CanConfig()
    interface = args.can_interface or cfg.interface
    if args.can_channel is not None:
        channel = args.can_channel
    elif interface != cfg.interface:
        channel = DEFAULT_CHANNELS[interface]
    else:
        channel = cfg.channel
    return dataclasses.replace(cfg, interface=interface, channel=channel)


def socketcan_unavailable_reason(channel: str = "vcan0") -> str | None:
    """Why socketcan on ``channel`` cannot work on this host, or None if it can."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN (no kernel CAN support)"
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return f"the kernel refuses CAN sockets ({exc})"
    flags = Path("/sys/class/net") / channel / "flags"
    if not flags.is_file():
        return f"no network interface {channel}"
    if not int(flags.read_text(), 16) & 0x1:  # IFF_UP
        return f"interface {channel} is down"
    return None


def _connect_remote(
    url: str, timeout_s: float, failed: Callable[[], str | None] = lambda: None
) -> can.BusABC:
    """Join the hub at ``url``, retrying until ``timeout_s`` while ``failed()`` says nothing."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return can.Bus(interface="remote", channel=url)
        except (OSError, can.CanError) as exc:
            last_error = exc
        failure = failed()
        if failure is not None:
            raise CanTransportError(failure)
        if time.monotonic() >= deadline:
            raise CanTransportError(
                f"no CAN hub answers at {url} within {timeout_s} s ({last_error}); "
                "start one with hil.can_transport.CanHub"
            )
        time.sleep(_RETRY_S)


def open_bus(cfg: CanConfig) -> can.BusABC:
    """Open the bus ``cfg`` names; raises CanTransportError with a hint when it cannot."""
    if cfg.interface == "udp":
        try:
            return udp_can.UdpCanBus(cfg.channel, connect_timeout_s=cfg.connect_timeout_s)
        except udp_can.UdpCanError as exc:
            raise CanTransportError(
                f"{exc}; start one with hil.can_transport.CanHub or python -m hil.udp_can"
            ) from exc
    if cfg.interface == "remote":
        return _connect_remote(cfg.channel, cfg.connect_timeout_s)
    if cfg.interface == "socketcan":
        reason = socketcan_unavailable_reason(cfg.channel)
        if reason is not None:
            raise SocketCanUnavailableError(
                f"socketcan on {cfg.channel}: {reason}; {_VCAN_HINT.format(cfg.channel)}"
            )
    return can.Bus(interface=cfg.interface, channel=cfg.channel)


def send_frames(
    bus: can.BusABC, frames: Sequence[can.Message], listeners_later: bool = False
) -> None:
    """Send ``frames`` in order: on the UDP bus what goes to one member as one datagram,
    its listeners' (recorders, viewers) held until ``flush_bus`` with
    ``listeners_later`` (``hil.udp_can.UdpCanBus.send_batch``); on any other bus one
    ``send`` each. Raises what the bus's send raises."""
    if isinstance(bus, udp_can.UdpCanBus):
        bus.send_batch(frames, listeners_later)
        return
    for frame in frames:
        bus.send(frame)


def flush_bus(bus: can.BusABC) -> None:
    """Send what ``send_frames(..., listeners_later=True)`` held (nothing on a bus that
    holds nothing)."""
    if isinstance(bus, udp_can.UdpCanBus):
        bus.flush()


def close_bus(bus: can.BusABC) -> str | None:
    """Shut ``bus`` down. One whose peer is gone (python-can-remote's hub died) cannot:
    the error's text is returned, not raised, and the bus is marked shut down so
    that its finaliser does not try (and fail) again; None when it went well."""
    try:
        bus.shutdown()
    except Exception as exc:  # python-can interfaces raise CanError, OSError or their own
        can.BusABC.shutdown(bus)
        return f"{type(exc).__name__}: {exc}"
    return None


class CanHub:
    """A CAN hub (one shared bus) in a subprocess on 127.0.0.1.

    ``interface="udp"`` (the default) runs ``python -m hil.udp_can --port PORT``;
    ``"remote"`` runs ``python -m can_remote -i virtual -c 0 -H 127.0.0.1 -p PORT``.
    ``start()`` (or entering the context) returns once a client can join;
    ``close()`` (or leaving the context) stops it. ``port=None`` picks a free one.
    """

    def __init__(
        self,
        port: int | None = None,
        start_timeout_s: float = 10.0,
        interface: HubInterface = DEFAULT_HUB,
    ) -> None:
        if port is not None and not 1 <= port <= 65535:
            raise ValueError(f"port must be 1..65535 or None, got {port!r}")
        if not start_timeout_s > 0.0:
            raise ValueError(f"start_timeout_s must be > 0 s, got {start_timeout_s!r}")
        if interface not in get_args(HubInterface):
            raise ValueError(
                f"a hub's interface is one of {list(get_args(HubInterface))}, got {interface!r}"
            )
        self._requested_port = port
        self.start_timeout_s = start_timeout_s
        self.interface: HubInterface = interface
        self._port: int | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._output: IO[bytes] | None = None

    @property
    def port(self) -> int:
        if self._port is None:
            raise CanTransportError("the CAN hub is not started")
        return self._port

    @property
    def url(self) -> str:
        """The channel a client joins: udp://127.0.0.1:PORT or ws://127.0.0.1:PORT/."""
        if self.interface == "udp":
            return udp_can.channel_of(self.port, HUB_HOST)
        return f"ws://{HUB_HOST}:{self.port}/"

    @property
    def config(self) -> CanConfig:
        """How a client joins this hub."""
        return CanConfig(interface=self.interface, channel=self.url)

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self) -> CanHub:
        if self._proc is not None:
            raise CanTransportError("the CAN hub is already started")
        # The hub writes here for its whole life; close() closes it.
        self._output = tempfile.TemporaryFile()  # noqa: SIM115
        try:
            if self.interface == "udp":
                self._start_udp()
            else:
                self._start_remote()
        except BaseException:
            self.close()
            raise
        return self

    def _start_udp(self) -> None:
        """Launch ``python -m hil.udp_can``; its READY line gives the port it bound."""
        command = [sys.executable, "-m", "hil.udp_can", "--host", HUB_HOST]
        command += ["--port", str(self._requested_port or 0)]
        self._proc = proc = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self._output,
            env=child_env(),  # it ends by itself if this process dies (hil.lifecycle)
        )
        assert proc.stdout is not None
        deadline = time.monotonic() + self.start_timeout_s
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            while not sel.select(max(deadline - time.monotonic(), 0.0)):
                if time.monotonic() >= deadline:
                    raise CanTransportError(
                        f"the UDP CAN hub did not start within {self.start_timeout_s} s: "
                        f"{self._hub_output() or '(no output)'}"
                    )
        line = proc.stdout.readline().decode(errors="replace")
        if not line.startswith("READY "):
            proc.wait(timeout=self.start_timeout_s)  # it failed: let it finish its message
            raise CanTransportError(self._failure() or f"the UDP CAN hub said {line!r}")
        self._port = int(json.loads(line.removeprefix("READY "))["port"])

    def _start_remote(self) -> None:
        """Launch python-can-remote's hub and wait until a client can join it."""
        # can_remote cannot listen on port 0: ask the kernel for a free port first.
        self._port = self._requested_port or free_port(socket.SOCK_STREAM)
        command = [sys.executable, "-c", _HUB_LAUNCHER, "-i", "virtual", "-c", "0"]
        command += ["-H", HUB_HOST, "-p", str(self._port)]
        self._proc = subprocess.Popen(
            command, stdin=subprocess.DEVNULL, stdout=self._output, stderr=subprocess.STDOUT
        )
        probe = _connect_remote(self.url, self.start_timeout_s, self._failure)
        probe.shutdown()

    def _hub_output(self) -> str:
        if self._output is None:
            return ""
        self._output.seek(0)
        return self._output.read().decode(errors="replace").strip()

    def _failure(self) -> str | None:
        if self._proc is None or self._proc.poll() is None:
            return None
        return (
            f"the CAN hub on {HUB_HOST}:{self._port or self._requested_port or 0} exited with "
            f"code {self._proc.returncode}: {self._hub_output() or '(no output)'}"
        )

    def close(self) -> None:
        """Stop the hub (terminate, then kill if it does not exit); safe to call twice."""
        proc, self._proc = self._proc, None
        if proc is not None:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=3.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            if proc.stdout is not None:
                proc.stdout.close()
        if self._output is not None:
            self._output.close()
            self._output = None
        self._port = None

    def __enter__(self) -> CanHub:
        return self if self._proc is not None else self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class BusPoller:
    """Feeds ``listeners`` (callables, or ``can.Listener``s) every frame of ``bus``, as a
    ``can.Notifier`` does, but a thread reads what has queued every ``period_s``
    instead of waiting on the bus: a sender pays for waking a process blocked on its
    socket (~0.1 ms per datagram in a VM, more than the frame's own cost:
    docs/performance.md), and a log or a viewer does not need a frame the moment it
    comes (its stamp is the sender's). For listeners only: a node that must answer
    frames waits on the bus. A receive that fails is counted (``errors``,
    ``last_error``) and tried again next period, never fatal. ``stop()`` reads what
    is left, then stops the ``can.Listener``s (a writer flushes and closes its file);
    the bus stays open.
    """

    #: The socket holds far more than a bus sends in this time (hil.udp_can.RCVBUF_BYTES).
    DEFAULT_PERIOD_S: Final = 0.01

    def __init__(
        self,
        bus: can.BusABC,
        listeners: list[Callable[[can.Message], object]],
        period_s: float = DEFAULT_PERIOD_S,
    ) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0 s, got {period_s!r}")
        self.bus = bus
        self.listeners = list(listeners)
        self.period_s = float(period_s)
        self.errors = 0
        self.last_error: str | None = None
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = threading.Thread(
            target=self._run, name=f"BusPoller {bus.channel_info}", daemon=True
        )
        self._thread.start()

    def _run(self) -> None:
        while not self._stopping.wait(self.period_s):
            self._read()
        self._read()

    def _read(self) -> None:
        """Give every frame queued now to the listeners."""
        while True:
            try:
                frame = self.bus.recv(0.0)
            # python-can interfaces raise CanError, OSError or their own (can_remote:
            # WebsocketClosed).
            except Exception as exc:
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                return
            if frame is None:
                return
            for listener in self.listeners:
                listener(frame)

    def stop(self) -> None:
        """Read what is left, then stop the listeners; safe to call twice."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stopping.set()
        thread.join()
        for listener in self.listeners:
            if isinstance(listener, can.Listener):
                listener.stop()


class StampOrder(can.Listener):
    """Hands frames on to ``sink`` in the order of their stamps (then IDs), once
    a frame stamped ``hold_s`` later has come (``stop`` hands on the rest), with the
    channel named ``channel``. Frames of one instant from different senders reach a
    recorder in whatever order the senders' processes ran; with the senders' stamps on
    the simulation clock (a lockstep run) this makes the log the same in every run."""

    def __init__(self, sink: can.Listener, channel: str, hold_s: float = 0.5) -> None:
        self._sink = sink
        self._channel = channel
        self._hold_s = hold_s
        self._held: list[can.Message] = []
        self._newest = -math.inf

    @staticmethod
    def _key(frame: can.Message) -> tuple[float, int]:
        # A stable sort: one sender's frames of one ID and stamp keep their order.
        return (frame.timestamp, frame.arbitration_id)

    def _hand_on(self, frames: list[can.Message]) -> None:
        for frame in sorted(frames, key=self._key):
            frame.channel = self._channel
            self._sink.on_message_received(frame)

    def on_message_received(self, msg: can.Message) -> None:
        self._held.append(msg)
        self._newest = max(self._newest, msg.timestamp)
        if self._held[0].timestamp < self._newest - 2 * self._hold_s:
            cut = self._newest - self._hold_s
            self._hand_on([f for f in self._held if f.timestamp < cut])
            self._held = [f for f in self._held if f.timestamp >= cut]

    def stop(self) -> None:
        self._hand_on(self._held)
        self._held = []
        self._sink.stop()


class BusRecorder:
    """Writes every frame on the bus ``cfg`` names to the candump log ``path``.

    It joins the bus as one more client, so it records what others send from
    the moment the constructor returns; a ``BusPoller`` reads the frames, and
    ``StampOrder`` writes them in the order of their stamps, on a channel named
    for the bus rather than its port (``udp``, ``remote``, or the interface's
    channel, ``vcan0``), so that a lockstep run's log is the same in every run.
    ``stop()`` (or leaving the context) writes the rest, flushes and closes the
    file, and leaves the bus. Failures to read or to leave are counted
    (``errors``, ``last_error``), never raised.
    """

    def __init__(self, cfg: CanConfig, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.suffix != ".log":
            raise ValueError(f"a candump log must end in .log, got {self.path.name!r}")
        self._frames = 0
        self._shutdown_error: str | None = None
        self._bus = open_bus(cfg)
        try:
            writer = can.Logger(self.path)
        except BaseException:
            self._bus.shutdown()
            raise
        channel = cfg.interface if "://" in str(cfg.channel) else str(cfg.channel)
        self._poller = BusPoller(self._bus, [StampOrder(writer, channel), self._count])
        self._stopped = False

    def _count(self, _frame: can.Message) -> None:
        self._frames += 1

    @property
    def frames(self) -> int:
        """Frames received so far (all of them are in the file once stopped)."""
        return self._frames

    @property
    def errors(self) -> int:
        return self._poller.errors + (self._shutdown_error is not None)

    @property
    def last_error(self) -> str | None:
        return self._shutdown_error or self._poller.last_error

    def stop(self) -> None:
        """Stop recording: write what is left, flush and close the file, leave the bus."""
        if self._stopped:
            return
        self._stopped = True
        try:
            self._poller.stop()
        finally:
            self._shutdown_error = close_bus(self._bus)

    def __enter__(self) -> BusRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
