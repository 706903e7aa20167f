"""Hostile local processes against a real-time HIL run (real processes, real sockets):
60 kB datagrams at 100/s at the sensor and ground-station sockets, then a flood of
10,000 MAVLink messages/s at the ground-station socket, while the run's own ground station
sends a command every 0.2 s. The loop must keep every deadline, the servos must never fall
into their command timeout, and every command of the real ground station is acknowledged.

Also, in-process: an oversized datagram is dropped unparsed, and a flood from one source
does not delay another source's messages (``hil.mavlink.MavEndpoint``'s input budget)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from hil.mavlink import _MAX_SOURCES, _SOURCE_QUEUE, MavEndpoint, _Inbox, mavlink
from hil.runner import hil_session
from hil.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
WAIT_S = 2.0  # deadline for a datagram to cross loopback; not a timing assertion
#: The attack plan, s of the run: 60 kB at both sockets from ATTACK_S for 5 s, then the flood.
ATTACK_S = 1.5
OVERSIZED_S = 5.0
FLOOD_S = 3.0
COMMAND_PERIOD_S = 0.2


def _attacker(*args: str) -> subprocess.Popen[str]:
    """An attacker process (tests.udp_attack), set up and waiting for its target port."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.udp_attack", *args],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "READY"
    return proc


def _launch(attacker: subprocess.Popen[str], port: int) -> None:
    assert attacker.stdin is not None
    attacker.stdin.write(f"{port}\n")
    attacker.stdin.flush()


def test_oversized_datagram_is_dropped_unparsed() -> None:
    with (
        MavEndpoint("udpin", "127.0.0.1", 0, 1, 1, max_datagram=840) as rx,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw,
    ):
        mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
        packet = mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)
        raw.sendto(packet * 200, ("127.0.0.1", rx.port))  # 200 valid packets, 4 kB
        raw.sendto(packet, ("127.0.0.1", rx.port))
        msg = rx.recv(WAIT_S)
        assert msg is not None and msg.get_type() == "HEARTBEAT"
        assert rx.recv(0.1) is None
        assert (rx.oversized, rx.received, rx.bad_packets) == (1, 1, 0)


def test_inbox_serves_the_trusted_source_first_then_sources_in_turn() -> None:
    inbox = _Inbox()
    peer, flood, other = ("127.0.0.1", 1), ("127.0.0.1", 2), ("127.0.0.1", 3)
    inbox.trusted.add(peer)
    for i in range(200):
        assert inbox.put(flood, b"f%d" % i)
    assert inbox.put(other, b"o0") and inbox.put(other, b"o1")
    assert inbox.put(peer, b"p0")
    # The configured peer first, then the two others in turn: the flood cannot starve "other".
    taken = [inbox.take(untrusted=True) for _ in range(5)]
    assert taken == [(peer, b"p0"), (flood, b"f0"), (other, b"o0"), (flood, b"f1"), (other, b"o1")]
    # Without parse budget, only trusted sources are served.
    assert inbox.take(untrusted=False) is None
    assert inbox.put(peer, b"p1") and inbox.take(untrusted=False) == (peer, b"p1")


def test_an_untrusted_source_queue_is_bounded() -> None:
    inbox = _Inbox()
    flood = ("127.0.0.1", 2)
    accepted = sum(inbox.put(flood, b"x") for _ in range(_SOURCE_QUEUE + 10))
    assert accepted == _SOURCE_QUEUE
    sources = [("127.0.0.1", 100 + i) for i in range(_MAX_SOURCES + 5)]
    assert sum(inbox.put(s, b"y") for s in sources) == _MAX_SOURCES - 1
    trusted = ("127.0.0.1", 9)
    inbox.trusted.add(trusted)
    assert all(inbox.put(trusted, b"t") for _ in range(_SOURCE_QUEUE + 10))


def test_a_flood_does_not_lose_the_configured_peers_message() -> None:
    with (
        MavEndpoint("udpin", "127.0.0.1", 0, 2, 1) as peer,
        MavEndpoint("udpout", "127.0.0.1", peer.port, 1, 1) as vehicle,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as flood,
    ):
        assert vehicle.send(vehicle.mav.heartbeat_encode(12, 3, 0, 0, 0))
        assert peer.recv(WAIT_S) is not None  # the peer now knows the vehicle
        mav = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
        junk = mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)
        for _ in range(200):  # queued before the peer's message
            flood.sendto(junk, vehicle.local_address)
        assert peer.send(peer.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
        got = []
        while (msg := vehicle.recv(WAIT_S)) is not None:
            got.append(msg.get_srcSystem())
        # Untrusted parsing is on a time budget: deferred, not lost (no queue overflowed).
        assert sorted(got) == [2] + [77] * 200 and vehicle.dropped == 0


@pytest.mark.untraced
def test_realtime_run_under_attack_keeps_deadlines_servos_and_commands(tmp_path: Path) -> None:
    full = load_scenario(REPO / "scenarios" / "calm_hold.toml")
    duration = ATTACK_S + OVERSIZED_S + FLOOD_S + 1.5
    run = dataclasses.replace(full.run, duration_s=duration, settle_s=0.0)
    scenario = dataclasses.replace(full, run=run)
    commands = acks = 0
    oversized = ("--size", "60000", "--rate", "100", "--duration", str(OVERSIZED_S))
    flood = ("--mavlink", "--rate", "10000", "--duration", str(FLOOD_S))
    at_sensor, at_gcs, flooder = _attacker(*oversized), _attacker(*oversized), _attacker(*flood)
    attackers = (at_sensor, at_gcs, flooder)
    sent: dict[int, int] = {}

    def finish(i: int) -> None:  # stdin closed: an attacker not launched ends at once
        sent[i] = int(attackers[i].communicate(timeout=30)[0])

    with contextlib.ExitStack() as stack:
        for i in range(len(attackers)):
            stack.callback(finish, i)
        session = stack.enter_context(hil_session(scenario, tmp_path, realtime=True))
        gcs = session.gcs
        sensor_port = tomllib.loads((tmp_path / "autopilot.toml").read_text())["sensor_link"][
            "port"
        ]
        start = time.monotonic()
        next_command = next_heartbeat = start
        phase = "quiet"
        vehicle_port: int | None = None
        while session.running():
            now = time.monotonic()
            for msg in gcs.recv_all(0.005):
                if msg.get_type() == "COMMAND_ACK" and msg.command == 511:
                    acks += 1
            if vehicle_port is None and gcs.peers:
                vehicle_port = gcs.peers[0][1]  # the autopilot's ground-station socket
            if now >= next_heartbeat:
                gcs.send(gcs.mav.heartbeat_encode(6, 8, 0, 0, 0))
                next_heartbeat += 1.0
            stop_commands = start + duration - 0.8  # the last acks still arrive in the run
            if vehicle_port is not None and now >= next_command and now < stop_commands:
                # MAV_CMD_GET_MESSAGE_INTERVAL (511) of ATTITUDE: acknowledged, changes nothing.
                gcs.send(gcs.mav.command_long_encode(1, 1, 511, 0, 30, 0, 0, 0, 0, 0, 0))
                commands += 1
                next_command += COMMAND_PERIOD_S
            if phase == "quiet" and vehicle_port is not None and now - start >= ATTACK_S:
                _launch(at_sensor, sensor_port)
                _launch(at_gcs, vehicle_port)
                phase = "oversized"
            elif phase == "oversized" and now - start >= ATTACK_S + OVERSIZED_S:
                _launch(flooder, vehicle_port)
                phase = "flood"
    assert phase == "flood"
    autopilot = json.loads((tmp_path / "autopilot_status.json").read_text())
    plant = json.loads((tmp_path / "plant_status.json").read_text())
    assert session.exit_codes == {"plant_sim": 0, "autopilot": 0}
    print("attackers sent", sent, "commands", commands, "acks", acks)
    print(json.dumps({k: autopilot[k] for k in ("timing", "sensor_link", "gcs_link")}))
    print(json.dumps(plant["nodes"]))
    # At least half the nominal rates (a loaded machine slows the attackers too).
    assert sent[0] >= 250 and sent[1] >= 250 and sent[2] >= 15_000
    # The attacks reached their sockets and were dropped unparsed.
    assert autopilot["sensor_link"]["oversized"] > 0 and autopilot["gcs_link"]["oversized"] > 0
    # The target: 0 missed deadlines. In the suite the other xdist worker shares
    # the 2 cores, so a deadline may be missed while the loop waited for a CPU or hardly
    # ran (the host's, timing.overruns_host, read from the kernel's scheduler statistics);
    # none may be the loop's own, which a parse on the loop's path (9-13 ms per 60 kB
    # datagram, thousands per tick before the budget) makes by the dozen, the loop's thread
    # on a CPU for most of each interval (checked with the budget removed, two runs: 15 of
    # 19 and 22 of 27 overruns its own; the second's 8 kept ran 85-100 % of their 36-297 ms).
    timing = autopilot["timing"]
    assert timing["overruns"] - timing["overruns_host"] == 0, timing
    assert timing["own_overruns"] == [], timing
    assert all(node["timeouts"] == 0 for node in plant["nodes"].values()), plant["nodes"]
    assert commands >= 30 and acks == commands, (commands, acks, autopilot["gcs_link"])
