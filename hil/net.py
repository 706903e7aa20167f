"""Loopback networking helpers: every socket of the project stays on this machine."""

from __future__ import annotations

import ipaddress
import socket
from urllib.parse import SplitResult

LOOPBACK = "127.0.0.1"
#: The largest UDP payload an Ethernet MTU carries unfragmented (1500 - 20 - 8 bytes):
#: the project's datagrams stay within it, so they would cross a real network whole.
MAX_UDP_PAYLOAD = 1472


def is_loopback(host: str) -> bool:
    """``host`` is this machine's loopback (127.0.0.0/8, ::1 or "localhost")."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def free_port(kind: socket.SocketKind = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that is free now (UDP by default; SOCK_STREAM for TCP)."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind((LOOPBACK, 0))
        return int(probe.getsockname()[1])


def url_port(url: SplitResult) -> int | None:
    """The port of a parsed URL, or None when it has none or one outside 0..65535
    (``SplitResult.port`` raises ValueError for that)."""
    try:
        return url.port
    except ValueError:
        return None
