"""The benchmarks' far ends, as light processes of their own (no numpy, no project core):

    python -m tools.bench.peers echo UDP_PORT [--can-interface IF] [--can-channel CH]
    python -m tools.bench.peers gcs UDP_PORT [--stream]

``echo`` answers every CAN frame on the bus (``hil.can_transport.add_can_arguments``;
default the UDP bus) with a MAVLink HEARTBEAT to 127.0.0.1:UDP_PORT (one heartbeat on
joining the bus says it is ready); a frame holding b"stop" ends it.
``gcs`` is a ground station listening on UDP_PORT: heartbeats at 1 Hz, and with
``--stream`` every data stream requested at FULL_RATE_HZ (REQUEST_DATA_STREAM ALL, the
link clamps it to its maximum) once a second; it drains what arrives until SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from types import FrameType

from hil.can_transport import CanConfig, add_can_arguments, can_config_from_args, open_bus
from hil.mavlink import MavEndpoint, mavlink

STOP = b"stop"
FULL_RATE_HZ = 1000


def echo(can: CanConfig, udp_port: int) -> None:
    bus = open_bus(can)
    link = MavEndpoint("udpout", "127.0.0.1", udp_port, source_system=1, source_component=1)
    beat = link.mav.heartbeat_encode(0, 0, 0, 0, 0)
    try:
        link.send(beat)
        while (frame := bus.recv(5.0)) is not None and bytes(frame.data) != STOP:
            link.send(beat)
    finally:
        link.close()
        bus.shutdown()


def ground_station(udp_port: int, stream: bool) -> None:
    running = True

    def stop(_sig: int, _frame: FrameType | None) -> None:
        nonlocal running
        running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    link = MavEndpoint("udpin", "127.0.0.1", udp_port, source_system=255, source_component=190)
    mav = link.mav
    try:
        while running:
            link.send(
                mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            )
            if stream:
                link.send(
                    mav.request_data_stream_encode(
                        1, 1, mavlink.MAV_DATA_STREAM_ALL, FULL_RATE_HZ, 1
                    )
                )
            deadline = time.monotonic() + 1.0
            while running and (remaining := deadline - time.monotonic()) > 0:
                link.recv_all(min(remaining, 0.1))
    finally:
        link.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench.peers")
    sub = parser.add_subparsers(dest="peer", required=True)
    e = sub.add_parser("echo")
    e.add_argument("udp_port", type=int)
    add_can_arguments(e)
    g = sub.add_parser("gcs")
    g.add_argument("udp_port", type=int)
    g.add_argument("--stream", action="store_true")
    args = parser.parse_args(argv)
    if args.peer == "echo":
        echo(can_config_from_args(args, CanConfig()), args.udp_port)
    else:
        ground_station(args.udp_port, args.stream)
    return 0


if __name__ == "__main__":
    sys.exit(main())
