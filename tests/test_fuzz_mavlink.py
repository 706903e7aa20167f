"""Bounded-time fuzz target of the MAVLink receive path (hil.mavlink.MavEndpoint over real
loopback sockets): mutated and random datagrams interleaved with valid ones; nothing may
raise, and every valid message still arrives, in order."""

from __future__ import annotations

import socket
import time

import numpy as np

from hil.mavlink import MavEndpoint, mavlink
from tests.fuzz_bytes import mutate, valid_packets

FUZZ_S = 2.0  # how long the target runs (the suite's budget), not a timing assertion
WAIT_S = 2.0


def test_fuzzed_datagrams_never_raise_and_never_hide_a_valid_one() -> None:
    rng = np.random.default_rng(16)
    stranger = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
    packets = valid_packets(stranger, rng, 200)
    with (
        MavEndpoint("udpin", "127.0.0.1", 0, 1, 1) as rx,
        MavEndpoint("udpout", "127.0.0.1", rx.port, 2, 1) as peer,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw,
    ):
        assert peer.send(peer.mav.heartbeat_encode(6, 8, 0, 0, 0))  # the peer comes first
        assert rx.recv(WAIT_S) is not None
        end, rounds = time.monotonic() + FUZZ_S, 0
        while time.monotonic() < end:
            for _ in range(20):
                raw.sendto(mutate(packets, rng), ("127.0.0.1", rx.port))
            assert peer.send(peer.mav.system_time_encode(rounds, rounds))
            got = []
            while (msg := rx.recv(WAIT_S)) is not None:
                if msg.get_srcSystem() == 2:
                    got.append(msg.time_boot_ms)
                    break
            assert got == [rounds]
            rounds += 1
        while rx.recv(0.05) is not None:  # what is left of the hostile ones
            pass
    assert rounds > 0 and rx.bad_packets > 0
