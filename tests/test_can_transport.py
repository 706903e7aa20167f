"""CAN buses by configuration and the command line, the embedded hubs (UDP and
python-can-remote), the candump recorder."""

from __future__ import annotations

import argparse
import dataclasses
import gc
import re
import socket
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from hil.can_db import BOW_STATUS, PLANE_CMD, Accepted, FrameEncoder, FrameValidator
from hil.can_transport import (
    DEFAULT_HUB,
    HUB_HOST,
    BusPoller,
    BusRecorder,
    CanConfig,
    CanHub,
    CanTransportError,
    HubInterface,
    SocketCanUnavailableError,
    StampOrder,
    add_can_arguments,
    can_config_from_args,
    open_bus,
    socketcan_unavailable_reason,
)
from hil.config import ConfigError, from_mapping
from tests.candump import cantools_decode

WAIT_S = 10.0  # generous deadline for frames to cross the hub; not a timing assertion


def _status(angle: float) -> dict[str, float]:
    return {
        "MeasuredAngle": angle,
        "Ok": 1,
        "Jammed": 0,
        "OverLimit": 0,
        "CmdTimeoutFailsafe": 0,
        "AwaitingCmd": 0,
        "BusIntrusion": 0,
        "RejectedFrames": 0,
    }


def _receive(bus: can.BusABC, n: int) -> list[can.Message]:
    received: list[can.Message] = []
    deadline = time.monotonic() + WAIT_S
    while len(received) < n and time.monotonic() < deadline:
        frame = bus.recv(timeout=0.5)
        if frame is not None:
            received.append(frame)
    return received


def _listening_addresses(port: int, proto: str = "tcp") -> list[str]:
    """Local addresses of TCP sockets listening on ``port`` (``proto`` "udp": UDP sockets
    bound to it), from Linux /proc/net/tcp or /proc/net/udp, IPv4 and IPv6."""
    addresses = []
    for table in (f"/proc/net/{proto}", f"/proc/net/{proto}6"):
        path = Path(table)
        if not path.is_file():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            local, state = fields[1], fields[3]
            address, port_hex = local.rsplit(":", 1)
            listening = proto == "udp" or state == "0A"  # 0A = LISTEN
            if listening and int(port_hex, 16) == port:
                addresses.append(address)
    return addresses


def _hub_socket_type(interface: HubInterface) -> socket.SocketKind:
    return socket.SOCK_DGRAM if interface == "udp" else socket.SOCK_STREAM


@pytest.fixture(scope="module", params=["udp", "remote"])
def hub(request: pytest.FixtureRequest) -> Iterator[CanHub]:
    started = CanHub(interface=request.param)
    try:
        started.start()
        yield started
    finally:
        started.close()


@pytest.fixture
def hub_clients(hub: CanHub) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    buses: list[can.BusABC] = []
    try:
        buses.append(open_bus(hub.config))
        buses.append(open_bus(hub.config))
        yield buses[0], buses[1]
    finally:
        for bus in buses:
            bus.shutdown()


# --- configuration -------------------------------------------------------------


def test_default_config_is_the_loopback_hub() -> None:
    cfg = from_mapping(CanConfig, {})
    assert (cfg.interface, cfg.channel) == ("udp", "udp://127.0.0.1:54702")
    assert DEFAULT_HUB == "udp" and CanHub().interface == "udp"
    cfg = from_mapping(CanConfig, {"interface": "remote", "channel": "ws://127.0.0.1:54701/"})
    assert (cfg.interface, cfg.channel) == ("remote", "ws://127.0.0.1:54701/")
    cfg = from_mapping(CanConfig, {"interface": "socketcan", "channel": "vcan0"})
    assert (cfg.interface, cfg.channel) == ("socketcan", "vcan0")


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"interface": "udp_multicast"}, "udp_multicast"),
        ({"channel": "ws://127.0.0.1:54701/"}, "udp://"),
        ({"channel": "udp://0.0.0.0:54702"}, "loopback"),
        ({"interface": "remote"}, "ws://"),
        ({"interface": "remote", "channel": "ws://0.0.0.0:54701/"}, "loopback"),
        ({"interface": "remote", "channel": "ws://192.168.1.4:54701/"}, "loopback"),
        ({"interface": "remote", "channel": "http://127.0.0.1:54701/"}, "ws://"),
        ({"interface": "remote", "channel": "ws://127.0.0.1/"}, "ws://"),
        ({"interface": "socketcan"}, "interface name"),
        ({"interface": "socketcan", "channel": "vcan0; reboot"}, "interface name"),
        ({"connect_timeout_s": -1.0}, "connect_timeout_s"),
    ],
)
def test_bad_config_is_refused(table: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        from_mapping(CanConfig, table)


def _cli(argv: list[str], base: CanConfig | None) -> CanConfig | None:
    parser = argparse.ArgumentParser()
    add_can_arguments(parser)
    return can_config_from_args(parser.parse_args(argv), base)


def test_command_line_options_override_the_configuration() -> None:
    base = CanConfig(interface="udp", channel="udp://127.0.0.1:4000", connect_timeout_s=1.5)
    assert _cli([], base) == base
    assert _cli([], None) is None  # nothing named: the runner starts its own hub
    assert _cli(["--can-channel", "udp://127.0.0.1:9"], base) == CanConfig(
        "udp", "udp://127.0.0.1:9", 1.5
    )
    # An interface without a channel joins that interface's default channel.
    assert _cli(["--can-interface", "remote"], base) == CanConfig(
        "remote", "ws://127.0.0.1:54701/", 1.5
    )
    assert _cli(["--can-interface", "socketcan"], None) == CanConfig("socketcan", "vcan0")
    assert _cli(["--can-interface", "udp", "--can-channel", "udp://127.0.0.1:7"], None) == (
        CanConfig("udp", "udp://127.0.0.1:7")
    )
    with pytest.raises(ValueError, match="loopback"):
        _cli(["--can-channel", "udp://10.0.0.1:7"], base)
    with pytest.raises(SystemExit):
        _cli(["--can-interface", "udp_multicast"], base)


# --- virtual (in-process) --------------------------------------------------------


def test_virtual_buses_of_one_channel_exchange_valid_frames(tmp_path: Path) -> None:
    cfg = CanConfig(interface="virtual", channel=f"test-{uuid.uuid4()}")
    sender, receiver = open_bus(cfg), open_bus(cfg)
    try:
        with BusRecorder(cfg, tmp_path / "virtual.log") as recorder:
            frame = FrameEncoder().encode(
                PLANE_CMD, {"BowAngleCmd": 1.5, "SternAngleCmd": 2.5, "Mode": 1}
            )
            sender.send(frame)
            got = receiver.recv(timeout=WAIT_S)
            assert got is not None
            verdict = FrameValidator().validate(got)
            assert isinstance(verdict, Accepted) and verdict.values["SternAngleCmd"] == 2.5
            deadline = time.monotonic() + WAIT_S
            while recorder.frames < 1 and time.monotonic() < deadline:
                time.sleep(0.01)
        lines = (tmp_path / "virtual.log").read_text().splitlines()
        assert len(lines) == 1 and f"100#{bytes(frame.data).hex().upper()}" in lines[0]
    finally:
        sender.shutdown()
        receiver.shutdown()


def test_frames_are_written_in_the_order_of_their_stamps(tmp_path: Path) -> None:
    """Two senders' frames of one instant reach the recorder in either order; the log has
    them by stamp, then ID (one sender's frames in the order sent), on the bus's name."""
    log = tmp_path / "ordered.log"
    writer = can.Logger(log)
    order = StampOrder(writer, "udp", hold_s=0.5)
    start = 1_766_000_000.0

    def frame(t: float, can_id: int, data: bytes) -> can.Message:
        return can.Message(timestamp=start + t, arbitration_id=can_id, data=data,
                           is_extended_id=False, channel="udp://127.0.0.1:40000")  # fmt: skip

    arrivals = [
        (0.02, 0x181, b"a"), (0.02, 0x100, b"b"), (0.0, 0x181, b"c"),
        (0.02, 0x181, b"d"), (2.0, 0x100, b"e"), (0.04, 0x100, b"f"),
    ]  # fmt: skip
    for f in (frame(*a) for a in arrivals):
        order.on_message_received(f)
    order.stop()
    lines = log.read_text().splitlines()
    written = [line.split()[2] for line in lines]
    assert written == ["181#63", "100#62", "181#61", "181#64", "100#66", "100#65"]
    assert all(line.split()[1] == "udp" for line in lines)


# python-can-remote's client leaves its TCP socket to the collector when its hub is gone.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_recorder_keeps_what_came_when_its_bus_fails_and_stops_cleanly(tmp_path: Path) -> None:
    """python-can-remote's hub relays every frame: once it is gone, the recorder's reads
    fail; they are counted, and the frames from before are in the log."""
    log = tmp_path / "failed.log"
    with CanHub(interface="remote") as remote:
        recorder = BusRecorder(remote.config, log)
        with open_bus(remote.config) as sender:
            for i in range(3):
                sender.send(can.Message(arbitration_id=0x70 + i, data=b"r", is_extended_id=False))
            deadline = time.monotonic() + WAIT_S
            while recorder.frames < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
    deadline = time.monotonic() + WAIT_S
    while recorder.errors == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    recorder.stop()
    assert recorder.frames == 3 and recorder.errors > 0 and recorder.last_error
    assert [m.arbitration_id for m in can.LogReader(log)] == [0x70, 0x71, 0x72]
    del recorder
    gc.collect()  # the socket's warning comes here, where the mark above filters it


def test_poller_feeds_every_listener_in_order_and_reads_the_rest_on_stop() -> None:
    cfg = CanConfig(interface="virtual", channel=f"test-{uuid.uuid4()}")
    with open_bus(cfg) as sender, open_bus(cfg) as listened:
        seen: list[int] = []
        buffered = can.BufferedReader()  # a can.Listener: stop() stops it too
        poller = BusPoller(listened, [lambda m: seen.append(m.arbitration_id), buffered])
        for i in range(3):
            sender.send(can.Message(arbitration_id=0x10 + i, data=b"p", is_extended_id=False))
        deadline = time.monotonic() + WAIT_S
        while len(seen) < 3 and time.monotonic() < deadline:
            time.sleep(0.005)
        sender.send(can.Message(arbitration_id=0x20, data=b"last", is_extended_id=False))
        poller.stop()  # the last frame came after the poller's last look, or not: all read
        poller.stop()  # twice is harmless
        assert seen == [0x10, 0x11, 0x12, 0x20]
        got = [buffered.get_message(0.0) for _ in range(4)]
        assert [m.arbitration_id for m in got if m is not None] == seen
        with pytest.raises(RuntimeError, match="stopped"):  # stop() stopped the reader
            buffered.on_message_received(got[0])  # type: ignore[arg-type]
        assert poller.errors == 0


def test_poller_refuses_a_period_that_is_not_positive() -> None:
    cfg = CanConfig(interface="virtual", channel=f"test-{uuid.uuid4()}")
    with open_bus(cfg) as bus, pytest.raises(ValueError, match="period_s"):
        BusPoller(bus, [], period_s=0.0)


def test_recorder_insists_on_a_candump_log(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"\.log"):
        BusRecorder(CanConfig(interface="virtual", channel="unused"), tmp_path / "x.asc")


# --- the hub ---------------------------------------------------------------------


def test_hub_listens_on_loopback_only(hub: CanHub) -> None:
    proto = "udp" if hub.interface == "udp" else "tcp"
    addresses = _listening_addresses(hub.port, proto)
    if not addresses:
        pytest.skip(f"no /proc/net/{proto} to inspect")
    assert addresses == ["0100007F"]  # 127.0.0.1 in /proc/net's byte order
    scheme, tail = ("udp", "") if hub.interface == "udp" else ("ws", "/")
    assert hub.url == f"{scheme}://{HUB_HOST}:{hub.port}{tail}" and HUB_HOST == "127.0.0.1"
    assert hub.config == CanConfig(interface=hub.interface, channel=hub.url)


def test_two_clients_and_recorder_over_the_hub_then_cantools_decodes_the_log(
    hub: CanHub, hub_clients: tuple[can.BusABC, can.BusABC], tmp_path: Path
) -> None:
    sender, receiver = hub_clients
    log = tmp_path / "hub.log"
    encoder = FrameEncoder()
    sent = []
    for i in range(10):
        angle = -20.0 + 4.25 * i
        sent.append(
            encoder.encode(PLANE_CMD, {"BowAngleCmd": angle, "SternAngleCmd": -angle, "Mode": 1})
        )
        sent.append(encoder.encode(BOW_STATUS, _status(angle / 2)))
    with BusRecorder(hub.config, log) as recorder:
        for frame in sent:
            sender.send(frame)
        received = _receive(receiver, len(sent))
        deadline = time.monotonic() + WAIT_S
        while recorder.frames < len(sent) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert recorder.frames == len(sent)

    # The receiver sees every frame, in order, and every one passes the E2E checks.
    assert [bytes(f.data) for f in received] == [bytes(f.data) for f in sent]
    validator = FrameValidator()
    verdicts = [validator.validate(f) for f in received]
    assert all(isinstance(v, Accepted) for v in verdicts)
    assert validator.rejected_total == 0

    # The candump log holds every frame, and cantools decodes it with the DBC.
    lines = log.read_text().splitlines()
    assert len(lines) == len(sent)
    assert all(re.match(r"\(\d+\.\d+\) \S+ [0-9A-F]{3}#[0-9A-F]+", line) for line in lines)
    decoded = cantools_decode(log)
    out = "\n".join(decoded)
    assert len(decoded) == len(sent)
    assert sum("PLANE_CMD(" in line for line in decoded) == 10
    assert sum("BOW_STATUS(" in line for line in decoded) == 10
    assert "BowAngleCmd: -20.0 deg" in out and "SternAngleCmd: -18.25 deg" in out
    assert "Mode: POSITION" in out and "MeasuredAngle: -10.0 deg" in out
    assert "Counter: 9" in out


def test_a_client_finds_no_hub_with_a_clear_error() -> None:
    with socket.socket() as probe:
        probe.bind((HUB_HOST, 0))
        port = probe.getsockname()[1]
    cfg = CanConfig(interface="remote", channel=f"ws://127.0.0.1:{port}/", connect_timeout_s=0.2)
    with pytest.raises(CanTransportError, match="no CAN hub answers"):
        open_bus(cfg)


@pytest.mark.parametrize("interface", ["udp", "remote"])
def test_hub_that_cannot_bind_reports_its_output(interface: HubInterface) -> None:
    with socket.socket(socket.AF_INET, _hub_socket_type(interface)) as squatter:
        squatter.bind((HUB_HOST, 0))  # bound (TCP: not listening): the hub's bind fails
        port = squatter.getsockname()[1]
        hub = CanHub(port=port, interface=interface)
        with pytest.raises(
            CanTransportError, match=r"(?s)exited with code .*Address already in use"
        ):
            hub.start()
        assert not hub.running


@pytest.mark.parametrize("interface", ["udp", "remote"])
def test_hub_stops_on_context_exit_even_after_an_error(interface: HubInterface) -> None:
    hub = CanHub(interface=interface)
    config = None
    with pytest.raises(RuntimeError, match="boom"), hub:
        config = hub.config
        assert hub.running
        raise RuntimeError("boom")
    assert not hub.running and config is not None
    with pytest.raises(CanTransportError, match="hub answers"):
        open_bus(dataclasses.replace(config, connect_timeout_s=0.2))
    hub.close()  # a second close is harmless


def test_a_hub_is_udp_or_remote() -> None:
    with pytest.raises(ValueError, match="udp"):
        CanHub(interface="socketcan")  # type: ignore[arg-type]


# --- socketcan -------------------------------------------------------------------


def test_socketcan_is_refused_clearly_where_the_host_has_none() -> None:
    reason = socketcan_unavailable_reason("vcan0")
    if reason is None:
        pytest.skip("this host has kernel CAN on vcan0")
    with pytest.raises(SocketCanUnavailableError, match="ip link add dev vcan0 type vcan") as info:
        open_bus(CanConfig(interface="socketcan", channel="vcan0"))
    assert reason in str(info.value)


@pytest.mark.skipif(
    socketcan_unavailable_reason("vcan0") is not None,
    reason=f"no kernel CAN: {socketcan_unavailable_reason('vcan0')}",
)
def test_socketcan_vcan0_carries_valid_frames() -> None:
    cfg = CanConfig(interface="socketcan", channel="vcan0")
    sender, receiver = open_bus(cfg), open_bus(cfg)
    try:
        frame = FrameEncoder().encode(
            PLANE_CMD, {"BowAngleCmd": -3.0, "SternAngleCmd": 3.0, "Mode": 1}
        )
        sender.send(frame)
        got = receiver.recv(timeout=WAIT_S)
        assert got is not None and isinstance(FrameValidator().validate(got), Accepted)
    finally:
        sender.shutdown()
        receiver.shutdown()
