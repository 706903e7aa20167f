"""A hostile local process for the input-budget tests: ``python -m tests.udp_attack --size N
--rate R --duration S [--mavlink]`` prints READY once set up (its imports take seconds on a
loaded machine), reads the target port from stdin, then sends R datagrams/s to
127.0.0.1:PORT for S seconds, each N random bytes, or with --mavlink one valid MAVLink 2
HEARTBEAT of a stranger (system 77). Paced in 1 ms batches; prints how many it sent."""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import sys
import time

from hil.mavlink import mavlink


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--size", type=int, default=60_000)
    parser.add_argument("--rate", type=float, default=100.0)
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--mavlink", action="store_true")
    args = parser.parse_args()
    mav = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
    heartbeat = mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    if args.mavlink:
        payloads = []
        for seq in range(256):  # packed once: the attacker's pace is the socket's
            mav.seq = seq
            payloads.append(heartbeat.pack(mav))
    else:
        payloads = [os.urandom(args.size) for _ in range(8)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    print("READY", flush=True)
    line = sys.stdin.readline().strip()
    if not line:  # stdin closed: the test ended before it needed this attacker
        print(0, flush=True)
        return
    dest = ("127.0.0.1", int(line))
    start = time.monotonic()
    sent = 0
    while (elapsed := time.monotonic() - start) < args.duration:
        due = int(elapsed * args.rate) + 1
        while sent < due:
            # The receiver may have gone (ICMP port unreachable): keep the pace.
            with contextlib.suppress(OSError):
                sock.sendto(payloads[sent % len(payloads)], dest)
            sent += 1
        time.sleep(0.001)
    print(sent, flush=True)


if __name__ == "__main__":
    main()
