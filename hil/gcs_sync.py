"""The lockstep barrier between the plant simulator and a ground station.

In lockstep the plant is the simulation's clock: it sends the sample of t_k, waits for
the autopilot's PLANE_CMD, integrates to t_k+1. A ground station outside that loop (the
runner's own, which sends the heartbeats and plays a scenario's actions) would act at
whatever simulation time the host's load lets it see: half a second of stall at 10x real
time is 5 s of vehicle time without a heartbeat, and the GCS failsafe fires in one run and
not in the next. The barrier puts the ground station on the simulated clock:

1. before emitting the tick at ``t`` (us) that is at or past the time the ground station
   asked for, the plant sends ``SYNC <t>`` to the ground station's sync port and waits;
2. the ground station sends what it has to send by ``t`` to the autopilot, makes sure the
   autopilot has handled it (a TIMESYNC answered: ``autopilot.gcs_link``), then answers
   ``GO <t> <next>``: the plant goes on, and stops again at the first tick at or past
   ``next`` us (``-1``: never again).

The autopilot handles ground-station input between ticks (``AutopilotRuntime.run_once``),
so what the ground station sent at the barrier of ``t`` takes effect at the tick of ``t``
in every run, and lockstep stays repeatable bit for bit whatever the host does.

Both ends are UDP sockets bound to 127.0.0.1; each is ``connect``-ed to the other's
address, so the kernel drops datagrams from any other process. A datagram that is not a
well-formed message for the time waited on is counted and ignored.
"""

from __future__ import annotations

import contextlib
import math
import re
import select
import socket
import threading
import time
from dataclasses import dataclass
from typing import Final

from hil.net import is_loopback

#: ``next`` of a GO that releases the plant for the rest of the run.
NEVER: Final = -1
#: Longest message of the protocol, bytes (a longer datagram is malformed).
MAX_MESSAGE: Final = 64
#: Longest single blocking wait, s: how soon a stop request is noticed.
_POLL_S: Final = 0.1

_SYNC = re.compile(rb"SYNC (\d{1,19})")
_GO = re.compile(rb"GO (\d{1,19}) (-1|\d{1,19})")


class SyncTimeoutError(RuntimeError):
    """The other end of the barrier did not answer in time."""


def encode_sync(usec: int) -> bytes:
    return b"SYNC %d" % usec


def parse_sync(data: bytes) -> int | None:
    """The time (us) of a SYNC message; None for anything else."""
    m = _SYNC.fullmatch(data)
    return int(m.group(1)) if m else None


def encode_go(usec: int, next_usec: int) -> bytes:
    if next_usec != NEVER and next_usec <= usec:
        raise ValueError(f"the next barrier ({next_usec} us) must come after {usec} us")
    return b"GO %d %d" % (usec, next_usec)


def parse_go(data: bytes) -> tuple[int, int] | None:
    """(time released, next barrier) of a GO message, us; None for anything else."""
    m = _GO.fullmatch(data)
    if not m:
        return None
    usec, next_usec = int(m.group(1)), int(m.group(2))
    if next_usec != NEVER and next_usec <= usec:
        return None
    return usec, next_usec


def _loopback_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock


@dataclass(frozen=True)
class GcsSyncConfig:
    """The plant's end of the barrier (its TOML table ``[gcs_sync]``).

    ``port``: the ground station's sync port on ``host``; ``timeout_s``: wall time the
    plant waits at one barrier before it ends the run ("ground station not answering").
    """

    port: int
    host: str = "127.0.0.1"
    timeout_s: float = 30.0

    def __post_init__(self) -> None:
        if isinstance(self.port, bool) or not isinstance(self.port, int):
            raise ValueError(f"gcs_sync.port must be an integer, got {self.port!r}")
        if not 1 <= self.port <= 65535:
            raise ValueError(f"gcs_sync.port must be in 1..65535, got {self.port}")
        if not is_loopback(self.host):
            raise ValueError(f"gcs_sync.host {self.host!r} is not a loopback address")
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"gcs_sync.timeout_s must be positive, got {self.timeout_s!r}")


class SyncClient:
    """The plant's end: ``due(t)`` says whether the tick at ``t`` us waits, ``wait(t)``
    waits for the ground station's GO."""

    def __init__(self, config: GcsSyncConfig) -> None:
        self.config = config
        self._sock = _loopback_socket()
        self._sock.connect((config.host, config.port))
        #: The first tick waits (the ground station's heartbeat and actions of t = 0).
        self.next_usec = 0
        self.barriers = 0
        self.malformed = 0
        self.wait_total_s = 0.0

    @property
    def port(self) -> int:
        """The bound port (the ground station connects its end to it)."""
        return int(self._sock.getsockname()[1])

    def due(self, usec: int) -> bool:
        return self.next_usec != NEVER and usec >= self.next_usec

    def wait(self, usec: int, stop: threading.Event) -> bool:
        """Send SYNC for ``usec`` and wait for its GO: True when released, False when
        ``stop`` was set; raises SyncTimeoutError after ``timeout_s`` of wall time."""
        start = time.monotonic()
        deadline = start + self.config.timeout_s
        self._send(encode_sync(usec))
        try:
            while not stop.is_set():
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    raise SyncTimeoutError(
                        f"no GO for the barrier at t = {usec / 1e6:.3f} s within "
                        f"{self.config.timeout_s:g} s (wall)"
                    )
                readable, _, _ = select.select([self._sock], [], [], min(remaining, _POLL_S))
                if not readable:
                    continue
                try:
                    data = self._sock.recv(MAX_MESSAGE + 1)
                except ConnectionRefusedError:  # the ground station's port is not bound yet
                    time.sleep(min(remaining, _POLL_S))
                    self._send(encode_sync(usec))
                    continue
                go = parse_go(data)
                if go is None or go[0] != usec:
                    self.malformed += 1
                    continue
                self.next_usec = go[1]
                self.barriers += 1
                return True
            return False
        finally:
            self.wait_total_s += time.monotonic() - start

    def _send(self, data: bytes) -> None:
        # ConnectionRefused: an ICMP error of an earlier datagram; the SYNC is sent again.
        with contextlib.suppress(ConnectionRefusedError):
            self._sock.send(data)

    def close(self) -> None:
        self._sock.close()


class SyncServer:
    """The ground station's end: bound at construction (``port`` goes into the plant's
    configuration), ``connect`` once the plant said its port, then ``poll``/``release``."""

    def __init__(self) -> None:
        self._sock = _loopback_socket()
        self._connected = False
        self.malformed = 0

    @property
    def port(self) -> int:
        return int(self._sock.getsockname()[1])

    def fileno(self) -> int:
        return self._sock.fileno()

    def connect(self, plant_port: int) -> None:
        """Accept barrier messages only from the plant's socket on 127.0.0.1."""
        self._sock.connect(("127.0.0.1", plant_port))
        self._connected = True

    def poll(self, timeout_s: float) -> int | None:
        """The time (us) of a SYNC that arrived within ``timeout_s`` s; None otherwise."""
        if not self._connected:
            raise RuntimeError("SyncServer.poll before connect")
        readable, _, _ = select.select([self._sock], [], [], max(timeout_s, 0.0))
        if not readable:
            return None
        try:
            data = self._sock.recv(MAX_MESSAGE + 1)
        except ConnectionRefusedError:
            return None
        usec = parse_sync(data)
        if usec is None:
            self.malformed += 1
        return usec

    def release(self, usec: int, next_usec: int) -> None:
        """Let the plant go on from ``usec``, to stop again at ``next_usec`` (NEVER: not)."""
        # ConnectionRefused: the plant has gone; the runner sees it exit.
        with contextlib.suppress(ConnectionRefusedError):
            self._sock.send(encode_go(usec, next_usec))

    def close(self) -> None:
        self._sock.close()
