"""Ground-station endpoints by URL and their fan-out group, on real loopback sockets."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from typing import Any

import pytest

from autopilot.runtime import AutopilotProcessConfig
from hil.gcs_endpoints import (
    EndpointGroup,
    EndpointUrl,
    EndpointUrlError,
    TcpServerEndpoint,
    check_free,
    open_endpoint,
    parse_url,
    parse_urls,
)
from hil.mavlink import LinkConfigError, MavEndpoint, mavlink, mavutil
from hil.net import free_port


def _heartbeat(mav: Any) -> Any:
    return mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def _until(get: Callable[[], Any], timeout_s: float = 5.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = get()
        if value is not None:
            return value
    raise AssertionError("nothing came")


# -- URLs ---------------------------------------------------------------------------------------
def test_the_three_kinds_parse() -> None:
    assert parse_url("udpout:127.0.0.1:14551") == EndpointUrl("udpout", "127.0.0.1", 14551)
    assert parse_url("udpin:localhost:14552") == EndpointUrl("udpin", "127.0.0.1", 14552)
    assert str(parse_url(" tcpin:127.0.0.1:5760")) == "tcpin:127.0.0.1:5760"


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("udpout:192.168.1.10:14550", "loopback"),
        ("udpin:0.0.0.0:14550", "loopback"),
        ("tcpin:example.com:5760", "loopback"),
        ("udp:127.0.0.1:14550", "expected udpout"),
        ("serial:/dev/ttyUSB0:57600", "expected udpout"),
        ("udpout:127.0.0.1", "expected udpout"),
        ("udpout:127.0.0.1:0", "1..65535"),
        ("udpout:127.0.0.1:70000", "1..65535"),
        ("udpout:127.0.0.1:x", "1..65535"),
    ],
)
def test_a_bad_url_is_one_line_naming_it(text: str, reason: str) -> None:
    with pytest.raises(EndpointUrlError, match=reason) as caught:
        parse_url(text)
    assert text.strip() in str(caught.value) and "\n" not in str(caught.value)


def test_the_same_port_twice_is_refused() -> None:
    with pytest.raises(EndpointUrlError, match="given twice"):
        parse_urls(["udpout:127.0.0.1:14551", "udpin:127.0.0.1:14551"])
    assert len(parse_urls(["udpin:127.0.0.1:14551", "tcpin:127.0.0.1:14551"])) == 2


def test_the_autopilot_config_checks_its_extra_endpoints() -> None:
    assert AutopilotProcessConfig(gcs_extra=("tcpin:127.0.0.1:5760",)).gcs_extra
    with pytest.raises(ValueError, match="loopback"):
        AutopilotProcessConfig(gcs_extra=("udpout:10.1.2.3:14550",))


# -- ports in use -----------------------------------------------------------------------------
def test_a_udpin_port_held_with_reuseaddr_is_refused_by_port() -> None:
    # pymavlink binds udpin with SO_REUSEADDR, under which a second bind would succeed
    # and share the port's datagrams: the check sees the first one anyway.
    port = free_port()
    refused = pytest.raises(LinkConfigError, match=f"port {port} is in use")
    with MavEndpoint("udpin", "127.0.0.1", port, 1, 1), refused:
        open_endpoint(parse_url(f"udpin:127.0.0.1:{port}"), 1, 1)
    check_free(parse_url(f"udpin:127.0.0.1:{port}"))  # free again


def test_a_tcpin_port_in_use_is_refused_by_port() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen(1)
        port = holder.getsockname()[1]
        with pytest.raises(LinkConfigError, match=f"tcpin:127.0.0.1:{port}: port {port} is in use"):
            open_endpoint(parse_url(f"tcpin:127.0.0.1:{port}"), 1, 1)


# -- TCP server ---------------------------------------------------------------------------------
def test_tcp_server_talks_to_a_pymavlink_client_and_survives_garbage() -> None:
    server = TcpServerEndpoint("127.0.0.1", 0, 1, 1)
    try:
        assert not server.send(_heartbeat(server.mav))  # nobody connected yet
        client = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{server.port}", source_system=255, source_component=190
        )
        try:
            client.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            got = _until(lambda: server.recv(0.1))
            assert got.get_type() == "HEARTBEAT" and got.get_srcSystem() == 255
            client.write(b"\xfd\x09garbage-that-is-not-mavlink" * 4)
            client.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            assert _until(lambda: server.recv(0.1)).get_type() == "HEARTBEAT"
            for _ in range(3):
                assert server.send(server.mav.system_time_encode(0, 1234))
            seqs = []
            for _ in range(3):
                msg = client.recv_match(type="SYSTEM_TIME", blocking=True, timeout=5)
                assert msg is not None and msg.time_boot_ms == 1234
                seqs.append(msg.get_seq())
            assert seqs == [seqs[0], (seqs[0] + 1) % 256, (seqs[0] + 2) % 256]
        finally:
            client.close()
        # The client has gone: the next sends find nobody, without an error.
        _until(lambda: True if server.recv(0.05) is None and server.clients == 0 else None)
        assert not server.send(_heartbeat(server.mav))
    finally:
        server.close()


# -- the group ------------------------------------------------------------------------------------
def test_group_sends_to_every_member_and_receives_in_turn() -> None:
    first = MavEndpoint("udpin", "127.0.0.1", 0, 1, 1)
    second = MavEndpoint("udpin", "127.0.0.1", 0, 1, 1)
    listener = MavEndpoint("udpin", "127.0.0.1", 0, 254, 190)
    third = open_endpoint(parse_url(f"udpout:127.0.0.1:{listener.port}"), 1, 1)
    group = EndpointGroup([first, second, third])
    gcs_a = MavEndpoint("udpout", "127.0.0.1", first.port, 255, 190)
    gcs_b = MavEndpoint("udpout", "127.0.0.1", second.port, 250, 190)
    try:
        # A floods, B sends a little: B is not starved behind A's queue.
        for _ in range(20):
            gcs_a.send(_heartbeat(gcs_a.mav))
        for _ in range(3):
            gcs_b.send(_heartbeat(gcs_b.mav))
        time.sleep(0.2)
        order = [group.recv(1.0).get_srcSystem() for _ in range(6)]
        assert order == [255, 250, 255, 250, 255, 250]
        while group.recv(0.0) is not None:
            pass
        assert group.recv(0.05) is None

        # One message out: each ground station has it, each member with its own sequence.
        assert group.send(group.mav.system_time_encode(0, 42))
        for station in (gcs_a, gcs_b, listener):
            msg = _until(lambda s=station: s.recv(0.1))
            assert msg.get_type() == "SYSTEM_TIME" and msg.time_boot_ms == 42
            assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1)
        # A damaged datagram at one member counts in the group's bad_packets.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            raw.sendto(b"\xfd\x09\x00\x00damaged", ("127.0.0.1", second.port))
        _until(lambda: (group.recv(0.1), group.bad_packets)[1] or None)
        assert group.bad_packets == second.bad_packets == 1
    finally:
        for endpoint in (group, gcs_a, gcs_b, listener):
            endpoint.close()
