"""Every socket of a running HIL run is bound to 127.0.0.1: the runner, the CAN hub, the
autopilot and the plant simulator as real processes, their sockets read from /proc."""

from __future__ import annotations

import dataclasses
import os
import socket
import sys
from pathlib import Path

import pytest

from hil.mavlink import MavEndpoint
from hil.runner import hil_session
from hil.scenario import load_scenario
from tests.sockets import ProcessSocket, process_sockets

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="reads the sockets from /proc"
)


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid ...: comm may hold spaces, so split after its ')'.
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            found.append(int(entry.name))
    return found


def test_process_sockets_sees_a_wildcard_socket() -> None:
    # The check below must be able to fail: a socket bound to every interface is seen.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as wild:
        wild.bind(("0.0.0.0", 0))
        port = wild.getsockname()[1]
        mine = [s for s in process_sockets(os.getpid()) if s.local_port == port]
    assert len(mine) == 1 and mine[0].wildcard


def test_udpout_endpoint_binds_loopback_before_sending() -> None:
    with MavEndpoint("udpout", "127.0.0.1", 9, 1, 1) as out:
        assert out.local_address[0] == "127.0.0.1"
        port = out.local_address[1]
        mine = [s for s in process_sockets(os.getpid()) if s.local_port == port]
    assert [(s.local_host, s.wildcard) for s in mine] == [("127.0.0.1", False)]


@pytest.mark.untraced
def test_every_socket_of_a_running_hil_run_is_on_loopback(tmp_path: Path) -> None:
    full = load_scenario(REPO / "scenarios" / "calm_hold.toml")
    scenario = dataclasses.replace(
        full, run=dataclasses.replace(full.run, duration_s=3.0, settle_s=0.0)
    )
    # Children of this process that earlier tests left (multiprocessing's resource
    # tracker, pool workers) are not the runner's.
    before = set(_children(os.getpid()))
    with hil_session(scenario, tmp_path, realtime=True) as session:
        pids = {"autopilot": session.autopilot.proc.pid, "plant_sim": session.plant.proc.pid}
        hubs = [
            p for p in _children(os.getpid()) if p not in pids.values() and p not in before
        ]  # the CAN hub (and nothing else the runner started)
        assert session.running()
        sockets: dict[str, list[ProcessSocket]] = {
            name: process_sockets(pid) for name, pid in pids.items()
        }
        sockets["runner"] = process_sockets(os.getpid())
        for pid in hubs:
            sockets[f"child {pid}"] = process_sockets(pid)
    # Each process has its links open: the sensor and GCS links, the CAN bus.
    assert len(sockets["autopilot"]) >= 3 and len(sockets["plant_sim"]) >= 2
    assert hubs and all(sockets[f"child {pid}"] for pid in hubs)
    off_loopback = [
        s for group in sockets.values() for s in group if s.wildcard or s.local_host != "127.0.0.1"
    ]
    assert off_loopback == [], off_loopback
