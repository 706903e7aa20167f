"""The internet sockets a running process holds, read from /proc (Linux; no psutil):
/proc/<pid>/fd names each open socket's inode, /proc/<pid>/net/{udp,tcp,udp6,tcp6} the
address each inode is bound to."""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

_TABLES = ("udp", "tcp", "udp6", "tcp6")


@dataclass(frozen=True)
class ProcessSocket:
    pid: int
    protocol: str  # udp, tcp, udp6, tcp6
    local_host: str
    local_port: int
    remote_host: str
    remote_port: int

    @property
    def wildcard(self) -> bool:
        """Bound to every interface (0.0.0.0 or ::)."""
        return ipaddress.ip_address(self.local_host).is_unspecified


def _address(field: str) -> tuple[str, int]:
    """A /proc/net address (``0100007F:1F90``, hex in host byte order per 32-bit word)."""
    host_hex, port_hex = field.split(":")
    raw = bytes.fromhex(host_hex)
    # Each 32-bit word is little-endian on the machines this runs on (x86, arm64).
    host = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
    return str(ipaddress.ip_address(host)), int(port_hex, 16)


def _socket_inodes(pid: int) -> set[int]:
    inodes = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[len("socket:[") : -1]))
    return inodes


def process_sockets(pid: int) -> list[ProcessSocket]:
    """Every UDP and TCP socket (IPv4 and IPv6) process ``pid`` has open."""
    inodes = _socket_inodes(pid)
    found = []
    for table in _TABLES:
        path = Path(f"/proc/{pid}/net/{table}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            cols = line.split()
            if int(cols[9]) not in inodes:
                continue
            local, remote = _address(cols[1]), _address(cols[2])
            found.append(ProcessSocket(pid, table, *local, *remote))
    return found
