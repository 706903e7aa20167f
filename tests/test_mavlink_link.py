"""MavEndpoint over real UDP sockets on 127.0.0.1 (ephemeral ports, every recv bounded)."""

from __future__ import annotations

import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hil.config import ConfigError, from_mapping
from hil.mavlink import (
    LinkConfigError,
    MavEndpoint,
    NonLoopbackHostError,
    UdpLinkConfig,
    mavlink,
)
from hil.tlog import TlogWriter, read_tlog

WAIT_S = 2.0  # deadline for a datagram to cross loopback; not a timing assertion
QUIET_S = 0.05  # how long to wait for something that must not come


@pytest.fixture
def pair() -> Iterator[tuple[MavEndpoint, MavEndpoint]]:
    """(autopilot-like udpin receiver, simulator-like udpout sender)."""
    rx = MavEndpoint("udpin", "127.0.0.1", 0, 1, 1)
    try:
        tx = MavEndpoint("udpout", "127.0.0.1", rx.port, 2, 220)
        try:
            yield rx, tx
        finally:
            tx.close()
    finally:
        rx.close()


@pytest.fixture
def raw_sender() -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        yield sock
    finally:
        sock.close()


def _hil_sensor(i: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_hil_sensor_message(
        1_000 * i, 0, 0, 0, 0, 0.001 * i, 0, 0, 0, 0, 1013.25 + i, 0, 0, 0, 512
    )


def _packet(msg: mavlink.MAVLink_message, seq: int = 0) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=9, srcComponent=9)
    mav.seq = seq
    return msg.pack(mav)


def test_udpin_binds_an_ephemeral_port(pair: tuple[MavEndpoint, MavEndpoint]) -> None:
    rx, tx = pair
    assert rx.port != 0
    assert rx.port == rx.connection.port.getsockname()[1]
    assert tx.port == rx.port


def test_messages_cross_in_order_with_the_senders_ids(
    pair: tuple[MavEndpoint, MavEndpoint],
) -> None:
    rx, tx = pair
    for i in range(20):
        assert tx.send(_hil_sensor(i))
    got = [rx.recv(WAIT_S) for _ in range(20)]
    assert all(m is not None for m in got)
    assert [m.time_usec for m in got] == [1_000 * i for i in range(20)]
    assert [m.abs_pressure for m in got] == [float(np.float32(1013.25 + i)) for i in range(20)]
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in got} == {(2, 220)}
    assert [m.get_seq() for m in got] == list(range(20))
    assert rx.received == 20 and tx.sent == 20 and rx.bad_packets == 0
    assert rx.recv(QUIET_S) is None


def test_udpin_answers_only_after_hearing_a_peer(pair: tuple[MavEndpoint, MavEndpoint]) -> None:
    rx, tx = pair
    heartbeat = mavlink.MAVLink_heartbeat_message(12, 3, 0, 19, 3, 3)
    assert rx.peers == ()
    assert rx.send(heartbeat) is False
    assert rx.sent == 0
    assert tx.recv(QUIET_S) is None

    tx.send(_hil_sensor(1))
    assert rx.recv(WAIT_S) is not None
    local_port = tx.connection.port.getsockname()[1]
    assert rx.peers == (("127.0.0.1", local_port),)
    assert rx.send(heartbeat) is True
    answer = tx.recv(WAIT_S)
    assert answer is not None and answer.get_type() == "HEARTBEAT"
    assert answer.custom_mode == 19
    assert (answer.get_srcSystem(), answer.get_srcComponent()) == (1, 1)


def test_recv_all_takes_everything_queued(pair: tuple[MavEndpoint, MavEndpoint]) -> None:
    rx, tx = pair
    assert rx.recv_all(QUIET_S) == []
    for i in range(5):
        tx.send(_hil_sensor(i))
    # Loopback delivers within sendto, so all five are queued before the call.
    got = rx.recv_all(WAIT_S)
    assert [m.time_usec for m in got] == [0, 1_000, 2_000, 3_000, 4_000]
    assert rx.recv_all(0.0) == []


def test_several_packets_in_one_datagram(
    pair: tuple[MavEndpoint, MavEndpoint], raw_sender: socket.socket
) -> None:
    rx, _ = pair
    raw_sender.sendto(
        _packet(_hil_sensor(1), 0) + _packet(_hil_sensor(2), 1), ("127.0.0.1", rx.port)
    )
    a, b = rx.recv(WAIT_S), rx.recv(WAIT_S)
    assert a is not None and b is not None
    assert (a.time_usec, b.time_usec) == (1_000, 2_000)


def test_damaged_datagrams_are_counted_never_raised(
    pair: tuple[MavEndpoint, MavEndpoint], raw_sender: socket.socket
) -> None:
    rx, _ = pair
    dest = ("127.0.0.1", rx.port)
    good = _packet(_hil_sensor(7))

    def send_then_good(bad: bytes) -> None:
        raw_sender.sendto(bad, dest)
        raw_sender.sendto(good, dest)
        msg = rx.recv(WAIT_S)
        assert msg is not None and msg.time_usec == 7_000

    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x5A
    send_then_good(bytes(bad_crc))
    assert rx.bad_packets == 1
    assert "CRC" in (rx.last_bad_reason or "")

    # Cut short: the 30 bytes must not swallow the start of the next datagram.
    send_then_good(good[:30])
    assert rx.bad_packets == 2

    rng = np.random.default_rng(20240611)
    for _ in range(50):
        send_then_good(
            rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        )
    assert rx.bad_packets >= 52
    assert rx.recv(QUIET_S) is None


def test_unknown_message_ids_are_bad(
    pair: tuple[MavEndpoint, MavEndpoint], raw_sender: socket.socket
) -> None:
    rx, _ = pair
    packet = bytearray(_packet(_hil_sensor(1)))
    packet[7:10] = (0xFF, 0xFF, 0x00)  # message id 65535: not in the dialect
    raw_sender.sendto(bytes(packet), ("127.0.0.1", rx.port))
    raw_sender.sendto(_packet(_hil_sensor(2)), ("127.0.0.1", rx.port))
    msg = rx.recv(WAIT_S)
    assert msg is not None and msg.time_usec == 2_000
    assert rx.bad_packets == 1


def test_both_ends_log_every_packet(tmp_path: Path) -> None:
    rx_log = TlogWriter(tmp_path / "rx.tlog", clock_usec=lambda: 42)
    tx_log = TlogWriter(tmp_path / "tx.tlog", clock_usec=lambda: 43)
    rx = MavEndpoint("udpin", "127.0.0.1", 0, 1, 1, rx_log)
    try:
        with MavEndpoint("udpout", "localhost", rx.port, 2, 220, tx_log) as tx:
            for i in range(4):
                tx.send(_hil_sensor(i))
            got = [rx.recv(WAIT_S) for _ in range(4)]
            assert all(m is not None for m in got)
            rx.send(mavlink.MAVLink_heartbeat_message(12, 3, 0, 0, 3, 3))
            assert tx.recv(WAIT_S) is not None
    finally:
        rx.close()
        rx_log.close()
        tx_log.close()
    rx_records = list(read_tlog(tmp_path / "rx.tlog"))
    tx_records = list(read_tlog(tmp_path / "tx.tlog"))
    assert [m.get_type() for _, m in tx_records] == ["HIL_SENSOR"] * 4 + ["HEARTBEAT"]
    assert [m.get_type() for _, m in rx_records] == ["HIL_SENSOR"] * 4 + ["HEARTBEAT"]
    assert [bytes(m.get_msgbuf()) for _, m in rx_records[:4]] == [
        bytes(m.get_msgbuf()) for _, m in tx_records[:4]
    ]
    assert {round(t * 1e6) for t, _ in rx_records} == {42}


@pytest.mark.parametrize("host", ["192.0.2.1", "0.0.0.0", "example.com", "10.0.0.1"])
def test_non_loopback_hosts_are_refused(host: str) -> None:
    for role, port in (("udpin", 0), ("udpout", 14550)):
        with pytest.raises(NonLoopbackHostError, match="allow_remote"):
            MavEndpoint(role, host, port, 1, 1)  # type: ignore[arg-type]


def test_remote_host_only_when_allowed() -> None:
    # Opening a udpout sends nothing; TEST-NET-1 is never routed anyway.
    with MavEndpoint("udpout", "192.0.2.1", 14550, 1, 1, allow_remote=True) as link:
        assert link.peers == (("192.0.2.1", 14550),)


def test_ipv6_loopback_is_refused_with_the_reason() -> None:
    with pytest.raises(LinkConfigError, match="IPv4"):
        MavEndpoint("udpin", "::1", 0, 1, 1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"role": "tcpin"}, "role"),
        ({"port": -1}, "port"),
        ({"port": 65536}, "port"),
        ({"role": "udpout", "port": 0}, "port"),
        ({"source_system": 0}, "source_system"),
        ({"source_system": 256}, "source_system"),
        ({"source_component": 0}, "source_component"),
        ({"host": ""}, "host"),
    ],
)
def test_bad_configuration_is_refused(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {
        "role": "udpin",
        "host": "127.0.0.1",
        "port": 0,
        "source_system": 1,
        "source_component": 1,
    }
    args.update(kwargs)
    with pytest.raises(LinkConfigError, match=match):
        MavEndpoint(**args)  # type: ignore[arg-type]


def test_config_from_toml_table() -> None:
    cfg = from_mapping(UdpLinkConfig, {"role": "udpin", "port": 0, "source_component": 191})
    with MavEndpoint.from_config(cfg) as link:
        assert link.mav.srcComponent == 191 and link.port != 0
    with pytest.raises(ConfigError, match="prot"):
        from_mapping(UdpLinkConfig, {"prot": 14550})
    with pytest.raises(ConfigError, match="allow_remote"):
        from_mapping(UdpLinkConfig, {"host": "192.0.2.1"})


def test_port_in_use_is_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))  # no SO_REUSEADDR, so a second bind must fail
        port = taken.getsockname()[1]
        with pytest.raises(LinkConfigError, match=str(port)):
            MavEndpoint("udpin", "127.0.0.1", port, 1, 1)


def test_bad_timeouts_and_closed_endpoint(pair: tuple[MavEndpoint, MavEndpoint]) -> None:
    rx, _ = pair
    for timeout in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="timeout_s"):
            rx.recv(timeout)
    rx.close()
    rx.close()
    assert rx.closed
    with pytest.raises(ValueError, match="closed"):
        rx.recv(0.0)
    with pytest.raises(ValueError, match="closed"):
        rx.send(_hil_sensor(0))


def test_mavlink2_and_the_dialect_even_if_pymavlink_was_imported_first() -> None:
    script = (
        "import os\n"
        "os.environ.pop('MAVLINK20', None)\n"
        "from pymavlink import mavutil\n"
        "assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == '1.0'\n"
        "from hil.mavlink import mavlink, mavutil as m2\n"
        "print(mavlink.WIRE_PROTOCOL_VERSION, mavlink.__name__, m2.current_dialect)\n"
    )
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=root, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["2.0", "pymavlink.dialects.v20.ardupilotmega", "ardupilotmega"]


def test_send_all_sends_in_order_and_logs_one_batch(tmp_path: Path) -> None:
    tx_log = TlogWriter(tmp_path / "tx.tlog", clock_usec=lambda: 7)
    rx = MavEndpoint("udpin", "127.0.0.1", 0, 1, 1)
    try:
        assert rx.send_all([_hil_sensor(0)]) == 0  # udpin: no peer heard yet, nothing sent
        with MavEndpoint("udpout", "127.0.0.1", rx.port, 2, 220, tx_log) as tx:
            assert tx.send_all(_hil_sensor(i) for i in range(3)) == 3
            assert tx.send_all([]) == 0
            got = [rx.recv(WAIT_S) for _ in range(3)]
            assert tx.sent == 3
    finally:
        rx.close()
        tx_log.close()
    assert [m.time_usec for m in got if m is not None] == [0, 1_000, 2_000]
    records = list(read_tlog(tmp_path / "tx.tlog"))
    assert [bytes(m.get_msgbuf()) for _, m in records] == [bytes(m.get_msgbuf()) for m in got]


def test_send_all_packs_a_tick_into_one_datagram_and_splits_long_batches() -> None:
    import socket

    from hil.mavlink import MAX_DATAGRAM_BYTES

    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.bind(("127.0.0.1", 0))
    raw.settimeout(WAIT_S)
    parser = mavlink.MAVLink(None)
    try:
        with MavEndpoint("udpout", "127.0.0.1", raw.getsockname()[1], 2, 220) as tx:
            assert tx.send_all(_hil_sensor(i) for i in range(3)) == 3
            one = raw.recv(65536)
            assert [m.time_usec for m in parser.parse_buffer(one)] == [0, 1_000, 2_000]
            assert tx.send_all(_hil_sensor(i) for i in range(60)) == 60
            got, sizes = [], []
            while len(got) < 60:
                datagram = raw.recv(65536)
                sizes.append(len(datagram))
                got += parser.parse_buffer(datagram)
    finally:
        raw.close()
    assert [m.time_usec for m in got] == [1_000 * i for i in range(60)]
    assert len(sizes) > 1 and max(sizes) <= MAX_DATAGRAM_BYTES
