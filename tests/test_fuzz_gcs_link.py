"""Property-based and bounded-time fuzzing of the ground-station handler
(autopilot.gcs_link.GcsLink) through an in-process endpoint: generated messages of every
type it handles, with any values their wire types carry, and mutated packets. Nothing may
raise or reach the handler's error count, every command addressed to the vehicle gets
exactly one COMMAND_ACK, every parameter stays in its range, and everything the link
sends can be packed."""

from __future__ import annotations

import collections
import time
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autopilot.gcs_link import GcsLink
from hil.mavlink import mavlink
from tests.fuzz_bytes import mutate, valid_packets
from tests.mav_strategies import classes_named, wire_message
from tests.test_gcs_link import FakeVehicle, _registry

HANDLED = classes_named(
    "HEARTBEAT",
    "COMMAND_LONG",
    "COMMAND_INT",
    "SET_MODE",
    "SET_POSITION_TARGET_GLOBAL_INT",
    "SET_POSITION_TARGET_LOCAL_NED",
    "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ",
    "PARAM_SET",
    "REQUEST_DATA_STREAM",
    "MISSION_REQUEST_LIST",
)
OTHERS = classes_named("SYSTEM_TIME", "MANUAL_CONTROL", "MISSION_COUNT", "TIMESYNC", "STATUSTEXT")
FUZZ_S = 1.5  # the bounded-time target's budget in the suite, not a timing assertion


class FakeEndpoint:
    """What GcsLink needs of a MavEndpoint, in process: a queue in, packed packets out."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.bad_packets = 0
        self.inbox: collections.deque[Any] = collections.deque()
        self.sent: list[Any] = []

    def send(self, msg: Any) -> bool:
        msg.pack(self.mav)  # raises if the link built a message the wire cannot carry
        self.sent.append(msg)
        return True

    def recv(self, timeout_s: float) -> Any:
        return self.inbox.popleft() if self.inbox else None

    def origin(self) -> FakeEndpoint:
        return self

    def channels(self) -> tuple[FakeEndpoint]:
        return (self,)


def _for_vehicle(msg: Any) -> bool:
    return msg.target_system in (0, 1) and msg.target_component in (0, 1)


def _check_link_after(link: GcsLink, endpoint: FakeEndpoint, fed: list[Any]) -> None:
    stats = link.stats()
    assert stats.handler_errors == 0
    # Every command for the vehicle is acknowledged once, in order; SET_MODE as ArduPilot
    # acknowledges it, with its message id (11) as the command.
    expected = [
        m.command if m.get_type() != "SET_MODE" else mavlink.MAVLINK_MSG_ID_SET_MODE
        for m in fed
        if (m.get_type() in ("COMMAND_LONG", "COMMAND_INT") and _for_vehicle(m))
        or (m.get_type() == "SET_MODE" and m.target_system in (0, 1))
    ]
    acks = [m for m in endpoint.sent if m.get_type() == "COMMAND_ACK"]
    assert [a.command for a in acks] == expected
    params = link._params  # the registry the vehicle shares with the link
    for spec in params:
        value = params.get(spec.name)
        assert spec.minimum <= value <= spec.maximum, (spec.name, value)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(wire_message(HANDLED + OTHERS), min_size=1, max_size=12))
def test_generated_messages_never_break_the_link(messages: list[Any]) -> None:
    endpoint, vehicle = FakeEndpoint(), FakeVehicle(_registry())
    link = GcsLink(endpoint, vehicle)
    for k, msg in enumerate(messages):
        endpoint.inbox.append(msg)
        link.service(0.1 * k)
    for k in range(20):  # let queued parameter downloads and streams run out
        link.service(0.1 * (len(messages) + k))
    _check_link_after(link, endpoint, messages)


@settings(max_examples=100, deadline=None)
@given(
    name=st.one_of(
        st.binary(max_size=16), st.sampled_from([b"SMC_ETA", b"LOOP_DIV", b"FS_GCS_ENABLE"])
    ),
    value=st.floats(width=32),
    kind=st.integers(0, 255),
)
def test_parameter_sets_with_any_value_keep_every_parameter_in_range(
    name: bytes, value: float, kind: int
) -> None:
    endpoint, vehicle = FakeEndpoint(), FakeVehicle(_registry())
    link = GcsLink(endpoint, vehicle)
    stranger = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    packet = mavlink.MAVLink_param_set_message(1, 1, name, value, kind).pack(stranger)
    parser = mavlink.MAVLink(None)
    (msg,) = parser.parse_buffer(packet)
    endpoint.inbox.append(msg)
    link.service(0.0)
    _check_link_after(link, endpoint, [msg])
    echoes = [m for m in endpoint.sent if m.get_type() == "PARAM_VALUE"]
    # A known name is answered with its value in force (ArduPilot's echo); no other answer.
    assert len(echoes) <= 1


def test_mutated_packets_for_a_bounded_time_never_break_the_link() -> None:
    rng = np.random.default_rng(1616)
    stranger = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    packets = valid_packets(stranger, rng, 300)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    endpoint, vehicle = FakeEndpoint(), FakeVehicle(_registry())
    link = GcsLink(endpoint, vehicle)
    fed: list[Any] = []
    end, now = time.monotonic() + FUZZ_S, 0.0
    while time.monotonic() < end:
        for msg in parser.parse_buffer(mutate(packets, rng)) or ():
            if msg.get_type() != "BAD_DATA" and msg.get_msgId() >= 0:
                endpoint.inbox.append(msg)
                fed.append(msg)
        parser.buf, parser.buf_index = bytearray(), 0
        parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        now += 0.02
        link.service(now)
    assert fed
    _check_link_after(link, endpoint, fed)
