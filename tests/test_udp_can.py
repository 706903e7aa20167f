"""The loopback UDP CAN bus (hil.udp_can): wire format, hub, members, process, recorder.

Real sockets on 127.0.0.1: the hub runs in a thread for the unit tests and as
``python -m hil.udp_can`` for the process tests.
"""

from __future__ import annotations

import contextlib
import json
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.can_db import PLANE_CMD, Accepted, FrameEncoder, FrameValidator, Rejected, RejectReason
from hil.can_transport import BusRecorder, CanConfig, CanHub, CanTransportError, open_bus
from hil.config import ConfigError, from_mapping
from hil.secoc import SecOcKey
from hil.udp_can import (
    FRAME_BYTES,
    FRAME_DATAGRAM_BYTES,
    MAX_BATCH_FRAMES,
    MAX_MEMBERS,
    REFRESH_S,
    UdpCanBus,
    UdpCanError,
    UdpCanHub,
    batch_datagrams,
    decode_datagram,
    decode_frame,
    encode_frame,
    frame_datagram,
    join_datagram,
    members_datagram,
    parse_channel,
    parse_members,
)
from tests.candump import cantools_decode

WAIT_S = 10.0  # generous deadline for frames and lists to arrive; not a timing assertion
QUIET_S = 0.2  # how long to wait for a frame that must not come
MAGIC = b"UCAN"


def _frame_bytes(can_id: int, dlc: int, data: bytes) -> bytes:
    """struct can_frame written out by hand (little-endian u32, u8 len, 3 pad, 8 data)."""
    return can_id.to_bytes(4, "little") + bytes([dlc, 0, 0, 0]) + data.ljust(8, b"\0")


def _stamped(frame: bytes, stamp_ns: int = 1_700_000_000_250_000_000) -> bytes:
    """A frame datagram as a member sends it: then its u64 stamp in ns since the epoch."""
    return frame + stamp_ns.to_bytes(8, "little")


def _wait_for(condition: Callable[[], bool]) -> bool:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.005)
    return True


def _same(a: can.Message, b: can.Message, rtr_dlc: bool = True) -> bool:
    """Same frame; ``rtr_dlc=False`` ignores the length of RTR frames."""
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.is_remote_frame == b.is_remote_frame
        and (a.dlc == b.dlc or (a.is_remote_frame and not rtr_dlc))
        and bytes(a.data) == bytes(b.data)
    )


def _variety() -> list[can.Message]:
    """Standard and extended IDs, data frames of dlc 0..8, RTR frames."""
    frames = []
    for dlc in range(9):
        data = bytes((17 * dlc + i) & 0xFF for i in range(dlc))
        frames.append(can.Message(arbitration_id=0x7FF - dlc, data=data, is_extended_id=False))
        frames.append(can.Message(arbitration_id=0x1FFFFFF0 + dlc, data=data, is_extended_id=True))
    frames.append(
        can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=4, is_extended_id=False)
    )
    frames.append(
        can.Message(arbitration_id=0x12345, is_remote_frame=True, dlc=0, is_extended_id=True)
    )
    return frames


@contextlib.contextmanager
def running_hub(port: int = 0) -> Iterator[UdpCanHub]:
    """A hub on ``port`` (0: any free one) serving in a thread; stopped and closed on exit."""
    registry = UdpCanHub(port=port)
    thread = threading.Thread(target=registry.serve, daemon=True)
    thread.start()
    try:
        yield registry
    finally:
        registry.stop()
        thread.join(WAIT_S)
        registry.close()


@pytest.fixture
def hub() -> Iterator[UdpCanHub]:
    with running_hub() as registry:
        yield registry


@pytest.fixture
def clients(hub: UdpCanHub) -> Iterator[list[UdpCanBus]]:
    buses = [UdpCanBus(hub.channel) for _ in range(3)]
    try:
        yield buses
    finally:
        for bus in buses:
            bus.shutdown()


def _members_bytes(*ports: int) -> bytes:
    """A MEMBERS datagram written out by hand: header, then 127.0.0.1 and each port."""
    return (
        MAGIC
        + bytes([2, 0])
        + b"".join(bytes([127, 0, 0, 1]) + p.to_bytes(2, "little") for p in ports)
    )


class RawMember:
    """A member written with bare sockets: it speaks the wire format directly (one socket
    for the hub, one for frames)."""

    def __init__(self, hub: UdpCanHub) -> None:
        self.data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.data.bind(("127.0.0.1", 0))
        self.data.settimeout(WAIT_S)
        self.port = self.data.getsockname()[1]
        self.control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.control.bind(("127.0.0.1", 0))
        self.control.connect(hub.address)
        self.control.settimeout(WAIT_S)
        self.control.send(MAGIC + bytes([1, 0]) + self.port.to_bytes(2, "little"))
        members = parse_members(self.control.recv(2048))
        assert members is not None and ("127.0.0.1", self.port) in members

    def close(self) -> None:
        self.data.close()
        self.control.close()


# --- wire format -----------------------------------------------------------------------


@given(
    extended=st.booleans(),
    remote=st.booleans(),
    data=st.binary(max_size=8),
    rtr_dlc=st.integers(0, 8),
    raw_id=st.integers(0, 0x1FFFFFFF),
)
def test_frames_are_struct_can_frame_and_decode_back(
    extended: bool, remote: bool, data: bytes, rtr_dlc: int, raw_id: int
) -> None:
    can_id = raw_id if extended else raw_id & 0x7FF
    msg = can.Message(
        arbitration_id=can_id,
        is_extended_id=extended,
        is_remote_frame=remote,
        data=None if remote else data,
        dlc=rtr_dlc if remote else len(data),
    )
    flags = (0x80000000 if extended else 0) | (0x40000000 if remote else 0)
    expected = _frame_bytes(can_id | flags, msg.dlc, b"" if remote else data)
    assert encode_frame(msg) == expected and len(expected) == FRAME_BYTES
    back = decode_frame(_stamped(expected, 12_500_000_000), "udp://127.0.0.1:1")
    assert back is not None and _same(back, msg)
    assert (back.timestamp, back.channel) == (12.5, "udp://127.0.0.1:1")


def test_error_frames_carry_the_err_flag() -> None:
    msg = can.Message(arbitration_id=0x04, is_error_frame=True, data=bytes(8), is_extended_id=False)
    datagram = encode_frame(msg)
    assert struct.unpack_from("<I", datagram)[0] == 0x20000004
    back = decode_frame(_stamped(datagram), "c")
    assert back is not None and back.is_error_frame and back.arbitration_id == 0x04


@pytest.mark.parametrize(
    "msg",
    [
        can.Message(arbitration_id=0x800, is_extended_id=False),
        can.Message(arbitration_id=0x20000000, is_extended_id=True),
        can.Message(arbitration_id=0x1, is_fd=True, data=bytes(12)),
    ],
)
def test_what_classic_can_cannot_carry_is_refused(msg: can.Message) -> None:
    with pytest.raises(ValueError):
        encode_frame(msg)


@pytest.mark.parametrize(
    "datagram",
    [
        b"",
        bytes(23),
        bytes(25),
        _frame_bytes(0x100, 1, b"\x01"),  # a frame without its stamp
        _stamped(_frame_bytes(0x100, 9, b"")),  # len above 8
        _stamped(_frame_bytes(0x800, 0, b"")),  # an 11-bit frame with a 12th bit
    ],
)
def test_what_is_not_a_frame_datagram_does_not_decode(datagram: bytes) -> None:
    assert len(_stamped(bytes(16))) == FRAME_DATAGRAM_BYTES
    assert decode_frame(datagram, "c") is None


def _batch_bytes(records: list[bytes], version: int = 1, count: int | None = None) -> bytes:
    """A FRAMES datagram written out by hand: magic, opcode 4, version, count, pad, then
    the frame datagrams."""
    n = len(records) if count is None else count
    return MAGIC + bytes([4, version, n, 0]) + b"".join(records)


def _records(n: int) -> list[bytes]:
    return [
        _stamped(_frame_bytes(0x100 + k, 2, bytes([k & 0xFF, 0x5A])), 1000 + k) for k in range(n)
    ]


@given(n=st.integers(1, 3 * MAX_BATCH_FRAMES + 1))
def test_a_batch_is_frames_datagrams_of_whole_frames_and_decodes_back(n: int) -> None:
    frames = [f for _ in range(n // 20 + 1) for f in _variety()][:n]
    records = [frame_datagram(f, 5_000_000_000 + k) for k, f in enumerate(frames)]
    datagrams = batch_datagrams(records)
    # Hand-written layout: up to MAX_BATCH_FRAMES per datagram, a lone frame as itself.
    chunks = [records[i : i + MAX_BATCH_FRAMES] for i in range(0, n, MAX_BATCH_FRAMES)]
    expected = [c[0] if len(c) == 1 else _batch_bytes(c) for c in chunks]
    assert datagrams == expected
    decoded = [m for d in datagrams for m in (decode_datagram(d, "c") or [])]
    assert len(decoded) == n
    assert all(_same(got, f) for got, f in zip(decoded, frames, strict=True))
    assert [round(m.timestamp * 1e9) for m in decoded] == [5_000_000_000 + k for k in range(n)]


@pytest.mark.parametrize(
    "datagram",
    [
        _batch_bytes(_records(2), version=2),  # a version this receiver does not know
        _batch_bytes(_records(2), version=0),
        _batch_bytes(_records(1)),  # a batch of one is sent as the frame itself
        _batch_bytes(_records(3), count=2),  # a record more than the count
        _batch_bytes(_records(2), count=3),  # a record less
        _batch_bytes(_records(2))[:-1],  # cut short
        _batch_bytes(_records(2)) + b"\0",  # a byte over
        _batch_bytes(_records(MAX_BATCH_FRAMES + 1)),  # over the limit
        _batch_bytes([_records(1)[0], _stamped(_frame_bytes(0x100, 9, b""))]),  # a bad record
        _batch_bytes([_records(1)[0], _stamped(_frame_bytes(0x800, 0, b""))]),
        MAGIC + bytes([3, 1, 2, 0]) + b"".join(_records(2)),  # a LEAVE's opcode
        b"UCAB" + bytes([4, 1, 2, 0]) + b"".join(_records(2)),
        MAGIC + bytes([4, 1, 0, 0]),  # empty
    ],
)
def test_what_is_not_a_frames_datagram_does_not_decode(datagram: bytes) -> None:
    assert decode_datagram(_batch_bytes(_records(2)), "c") is not None
    assert decode_datagram(datagram, "c") is None


@pytest.mark.parametrize(
    "channel",
    ["127.0.0.1:5", "ws://127.0.0.1:5/", "udp://127.0.0.1", "udp://0.0.0.0:5", "udp://10.1.2.3:5"],
)
def test_channels_are_loopback_udp_urls(channel: str) -> None:
    with pytest.raises(ValueError):
        parse_channel(channel)
    with pytest.raises(ConfigError, match=r"udp://127\.0\.0\.1:PORT|loopback"):
        from_mapping(CanConfig, {"interface": "udp", "channel": channel})


def test_channel_parses() -> None:
    assert parse_channel("udp://127.0.0.1:54702") == ("127.0.0.1", 54702)
    assert parse_channel("udp://localhost:7") == ("127.0.0.1", 7)


@given(ports=st.lists(st.integers(1, 65535), max_size=MAX_MEMBERS))
def test_member_lists_are_whole_entries_and_parse_back(ports: list[int]) -> None:
    members = [("127.0.0.1", port) for port in ports]
    datagram = members_datagram(members)
    assert datagram == _members_bytes(*ports)
    assert parse_members(datagram) == members


@pytest.mark.parametrize(
    "datagram",
    [
        MAGIC + bytes([2, 0]) + bytes([127, 0, 0, 1, 5]),  # half an entry
        MAGIC + bytes([2, 0]) + bytes([10, 0, 0, 1, 5, 0]),  # off the loopback
        MAGIC + bytes([2, 0]) + bytes([127, 0, 0, 1, 0, 0]),  # port 0
        MAGIC + bytes([1, 0]) + bytes([127, 0, 0, 1, 5, 0]),  # a JOIN's opcode
        b"NOPE" + bytes([2, 0]),
        b"",
    ],
)
def test_what_is_not_a_member_list_does_not_parse(datagram: bytes) -> None:
    assert parse_members(datagram) is None


def test_a_list_longer_than_a_datagram_is_refused() -> None:
    with pytest.raises(ValueError, match=f"at most {MAX_MEMBERS}"):
        members_datagram([("127.0.0.1", 1000 + i) for i in range(MAX_MEMBERS + 1)])


def test_a_join_names_the_data_port() -> None:
    assert join_datagram(0xBEEF) == MAGIC + bytes([1, 0, 0xEF, 0xBE])


# --- hub and members -------------------------------------------------------------------


def test_frames_cross_both_ways_intact(clients: list[UdpCanBus]) -> None:
    a, b, _ = clients
    frames = _variety()
    for sender, receiver in ((a, b), (b, a)):
        for frame in frames:
            sender.send(frame)
        got = [receiver.recv(WAIT_S) for _ in frames]
        assert all(g is not None for g in got)
        assert all(_same(g, f) for g, f in zip(got, frames, strict=True))  # type: ignore[arg-type]
        assert all(g.channel == a.channel and g.is_rx for g in got)  # type: ignore[union-attr]
        assert all(g.timestamp > 1.6e9 for g in got)  # type: ignore[union-attr]  # wall time


def test_a_stamp_the_sender_set_is_the_one_every_receiver_gets(
    clients: list[UdpCanBus],
) -> None:
    """A lockstep process stamps its frames on its log clock (start + simulation time)."""
    sender, receiver, other = clients
    stamp_s = 1_766_000_000.02  # a run's start plus 20 ms of simulation
    frame = can.Message(arbitration_id=0x23, data=b"c", is_extended_id=False, timestamp=stamp_s)
    sender.send(frame)
    got = [r.recv(WAIT_S) for r in (receiver, other)]
    # Carried in ns: to the microsecond a candump log keeps (a float has 0.2 us here).
    assert all(g is not None and g.timestamp == pytest.approx(stamp_s, abs=1e-6) for g in got)


def test_each_frame_carries_the_senders_stamp_and_the_receiver_its_arrival(
    clients: list[UdpCanBus],
) -> None:
    sender, receiver, _ = clients
    assert receiver.arrival_s is None  # nothing received yet
    before = time.time()
    sender.send(can.Message(arbitration_id=0x21, data=b"a", is_extended_id=False))
    time.sleep(0.05)  # read late: the arrival is still when it came, not when it was read
    got = receiver.recv(WAIT_S)
    read = time.time()
    assert got is not None and receiver.arrival_s is not None
    assert before <= got.timestamp <= receiver.arrival_s <= read - 0.04
    first = receiver.arrival_s
    sender.send(can.Message(arbitration_id=0x22, data=b"b", is_extended_id=False))
    assert receiver.recv(WAIT_S) is not None and receiver.arrival_s > first


def test_no_echo_to_the_sender_and_a_third_member_gets_everything(
    clients: list[UdpCanBus],
) -> None:
    a, b, c = clients
    first = can.Message(arbitration_id=0x10, data=b"a", is_extended_id=False)
    second = can.Message(arbitration_id=0x11, data=b"b", is_extended_id=False)
    a.send(first)
    got_b = b.recv(WAIT_S)
    b.send(second)
    # Had `first` come back to a, a would see it before `second`.
    got_a = a.recv(WAIT_S)
    assert got_b is not None and _same(got_b, first)
    assert got_a is not None and _same(got_a, second)
    got_c = [c.recv(WAIT_S), c.recv(WAIT_S)]
    assert all(g is not None for g in got_c)
    assert [bytes(g.data) for g in got_c] == [b"a", b"b"]  # type: ignore[union-attr]
    # Every member sees the sender's stamp of a frame: the same one.
    assert got_c[0].timestamp == got_b.timestamp  # type: ignore[union-attr]
    assert got_c[1].timestamp == got_a.timestamp >= got_b.timestamp  # type: ignore[union-attr]
    assert a.recv(QUIET_S) is None and b.recv(QUIET_S) is None


def test_frames_do_not_pass_through_the_hub(hub: UdpCanHub, clients: list[UdpCanBus]) -> None:
    a, b, _ = clients
    before = hub.counters.lists_sent
    hub.stop()  # the registry is gone: the members already on the bus still talk
    for _ in range(2):
        a.send(can.Message(arbitration_id=0x33, data=b"p2p", is_extended_id=False))
    assert [bytes(m.data) for m in (b.recv(WAIT_S), b.recv(WAIT_S)) if m] == [b"p2p"] * 2
    assert hub.counters.malformed == 0 and hub.counters.lists_sent == before


def test_receive_own_messages_echoes_in_order(hub: UdpCanHub) -> None:
    with UdpCanBus(hub.channel, receive_own_messages=True) as own, UdpCanBus(hub.channel) as other:
        frames = [
            can.Message(arbitration_id=0x1ABCDE, data=bytes([i]), is_extended_id=True)
            for i in range(3)
        ]
        for frame in frames:
            own.send(frame)
        back = [own.recv(WAIT_S) for _ in frames]
        there = [other.recv(WAIT_S) for _ in frames]
        assert all(m is not None and _same(m, f) for m, f in zip(back, frames, strict=True))
        assert all(m is not None and _same(m, f) for m, f in zip(there, frames, strict=True))


def test_python_can_filters_notifier_and_select(clients: list[UdpCanBus], hub: UdpCanHub) -> None:
    a, b, _ = clients
    with UdpCanBus(hub.channel, can_filters=[{"can_id": 0x200, "can_mask": 0x7F0}]) as picky:
        reader = can.BufferedReader()
        notifier = can.Notifier(b, [reader], timeout=0.05)
        try:
            for can_id in (0x100, 0x205, 0x300, 0x20F):
                a.send(can.Message(arbitration_id=can_id, data=b"x", is_extended_id=False))
            # select() on the bus itself (fileno) says a frame is waiting.
            readable, _, _ = select.select([picky], [], [], WAIT_S)
            assert readable == [picky]
            kept = [picky.recv(WAIT_S), picky.recv(WAIT_S)]
            assert [m.arbitration_id for m in kept if m is not None] == [0x205, 0x20F]
            assert picky.recv(QUIET_S) is None
            notified = [reader.get_message(WAIT_S) for _ in range(4)]
            assert [m.arbitration_id for m in notified if m is not None] == [
                0x100,
                0x205,
                0x300,
                0x20F,
            ]
        finally:
            notifier.stop()


def test_members_join_a_restarted_hub_again_and_reach_those_that_joined_it() -> None:
    with running_hub() as first:
        port = first.address[1]
        old_a, old_b = UdpCanBus(first.channel), UdpCanBus(first.channel)
    try:
        with running_hub(port) as second:  # the same port, and no members
            new = UdpCanBus(second.channel)
            try:
                assert new.targets == []  # the new hub knows of nobody else yet
                # The old members hear no list for REJOIN_S and join again as they go on.
                probe = can.Message(arbitration_id=0x77, data=b"again", is_extended_id=False)

                def all_rejoined() -> bool:
                    old_a.send(probe)
                    old_b.recv(0.0)
                    return len(second.members) == 3

                assert _wait_for(all_rejoined)

                def sender_knows_all() -> bool:
                    # The hub's list of three reaches old_a after the hub has it (a busy
                    # host can take its time): until then old_a's sends miss ``new``.
                    old_a.recv(0.0)
                    return len(old_a.targets) == 2

                assert _wait_for(sender_knows_all)
                while new.recv(0.0) is not None:  # what came while it waited
                    pass
                old_a.send(probe)
                got = new.recv(WAIT_S)
                assert got is not None and bytes(got.data) == b"again"
                new.send(can.Message(arbitration_id=0x78, data=b"hello", is_extended_id=False))
                assert _wait_for(
                    lambda: (m := old_b.recv(0.0)) is not None and m.arbitration_id == 0x78
                )
            finally:
                new.shutdown()
    finally:
        old_a.shutdown()
        old_b.shutdown()


def test_frames_of_a_member_that_has_left_since_are_still_delivered(hub: UdpCanHub) -> None:
    """The list that announces a LEAVE can reach a receiver before it reads the frames the
    member sent just before leaving (python -m can.player, then exit)."""
    with UdpCanBus(hub.channel) as receiver:
        with UdpCanBus(hub.channel) as brief:
            for i in range(5):
                brief.send(can.Message(arbitration_id=0x90 + i, data=b"", is_extended_id=False))
        assert _wait_for(lambda: len(hub.members) == 1)
        receiver._take_lists()  # the LEAVE's list is taken before the frames are read
        got = [receiver.recv(WAIT_S) for _ in range(5)]
        assert [m.arbitration_id for m in got if m is not None] == [0x90 + i for i in range(5)]
        assert receiver.strangers == 0


def test_a_member_that_only_sends_reaches_members_that_joined_after_it(hub: UdpCanHub) -> None:
    # The talker never receives: it learns of the others as it sends.
    with (
        UdpCanBus(hub.channel) as talker,
        UdpCanBus(hub.channel) as late,
        UdpCanBus(hub.channel) as later,
    ):
        talker.send(can.Message(arbitration_id=0x44, data=b"hi", is_extended_id=False))
        for member in (late, later):
            got = member.recv(WAIT_S)
            assert got is not None and bytes(got.data) == b"hi"


def test_a_client_without_a_hub_gets_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    channel = f"udp://127.0.0.1:{port}"
    with pytest.raises(UdpCanError, match=f"no UDP CAN hub answers at {channel} within 0.2 s"):
        UdpCanBus(channel, connect_timeout_s=0.2)
    cfg = CanConfig(interface="udp", channel=channel, connect_timeout_s=0.2)
    with pytest.raises(CanTransportError, match=r"no UDP CAN hub answers.*python -m hil\.udp_can"):
        open_bus(cfg)


def test_a_silent_hub_is_an_error_too() -> None:
    """Something listens on the port but never answers JOIN."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as mute:
        mute.bind(("127.0.0.1", 0))
        channel = f"udp://127.0.0.1:{mute.getsockname()[1]}"
        with pytest.raises(UdpCanError, match=r"within 0.2 s \(no answer\)"):
            UdpCanBus(channel, connect_timeout_s=0.2)


def test_malformed_datagrams_at_the_hub_are_dropped_and_counted(
    hub: UdpCanHub, clients: list[UdpCanBus]
) -> None:
    member = RawMember(hub)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        garbage = [
            b"x",
            bytes(40),
            _stamped(_frame_bytes(0x100, 1, b"\x01")),  # a frame: they never go to the hub
            MAGIC + bytes([1, 0]),  # a JOIN without its port
            MAGIC + bytes([1, 0, 0, 0]),  # ... or with port 0
            b"NOPE\x01\x00",
            MAGIC + bytes([9, 0]),
        ]
        for datagram in garbage:
            member.control.send(datagram)
        stranger.sendto(MAGIC + bytes([3, 0]), hub.address)  # LEAVE from a non-member
        assert _wait_for(lambda: hub.counters.malformed == len(garbage))
        assert len(hub.members) == 4 and hub.counters.leaves == 0
    finally:
        member.close()
        stranger.close()


@dataclass
class FakeHubMember:
    """A bus that joined a fake hub (a bare socket) whose list names one bare-socket
    peer; a stranger socket the list does not name."""

    bus: UdpCanBus
    fake_hub: socket.socket
    control: tuple[str, int]
    peer: socket.socket
    stranger: socket.socket
    join: bytes

    @property
    def member(self) -> tuple[str, int]:
        """Where the bus's frames arrive."""
        return ("127.0.0.1", int.from_bytes(self.join[6:], "little"))


@contextlib.contextmanager
def _member_of_a_fake_hub() -> Iterator[FakeHubMember]:
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fake_hub,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
    ):
        for sock in (fake_hub, peer, stranger):
            sock.bind(("127.0.0.1", 0))
        fake_hub.settimeout(WAIT_S)
        result: list[UdpCanBus] = []
        joiner = threading.Thread(
            target=lambda: result.append(UdpCanBus(f"udp://127.0.0.1:{fake_hub.getsockname()[1]}"))
        )
        joiner.start()
        join, control = fake_hub.recvfrom(64)
        data_port = int.from_bytes(join[6:], "little")
        fake_hub.sendto(_members_bytes(peer.getsockname()[1], data_port), control)
        joiner.join(WAIT_S)
        (bus,) = result
        try:
            yield FakeHubMember(bus, fake_hub, control, peer, stranger, join)
        finally:
            bus.shutdown()


def test_malformed_datagrams_and_strangers_at_a_member_are_dropped_and_counted() -> None:
    """A fake hub (a bare socket) answers JOIN with a list that names a fake member;
    garbage, and a frame from an address not on the list, come between good frames."""
    with _member_of_a_fake_hub() as m:
        assert m.join[:6] == MAGIC + bytes([1, 0]) and len(m.join) == 8
        bus, peer = m.bus, m.peer
        assert bus.targets == [("127.0.0.1", peer.getsockname()[1])]
        m.fake_hub.sendto(MAGIC + bytes([2, 0, 1]), m.control)  # a list cut short
        for datagram in (
            bytes(3),
            _stamped(_frame_bytes(0x7FF, 12, b"")),
            _frame_bytes(0x43, 1, b"\x2b"),  # no stamp
            b"\xff" * 24 + b"\x00",
        ):
            peer.sendto(datagram, m.member)
        m.stranger.sendto(_stamped(_frame_bytes(0x41, 1, b"\x29")), m.member)
        peer.sendto(_stamped(_frame_bytes(0x42, 1, b"\x2a"), 3_000_000_000), m.member)
        got = bus.recv(WAIT_S)
        assert got is not None and (got.arbitration_id, bytes(got.data)) == (0x42, b"\x2a")
        assert got.timestamp == 3.0
        assert bus.recv(QUIET_S) is None
        assert (bus.malformed, bus.strangers) == (5, 1)
        bus.shutdown()  # (again on the way out: a no-op)
        assert m.fake_hub.recvfrom(64)[0] == MAGIC + bytes([3, 0])  # it left


def test_a_batch_reaches_a_member_frame_by_frame_and_a_bad_one_is_dropped_whole() -> None:
    """A fake hub lists a bare-socket peer; the peer sends batches, good and bad, and a
    datagram longer than any the bus sends; a stranger sends a good batch."""
    with _member_of_a_fake_hub() as m:
        good = _records(5)
        bad = [*good[:2], _stamped(_frame_bytes(0x100, 9, b"")), *good[3:]]
        for datagram in (
            _batch_bytes(bad),
            _batch_bytes(good, version=2),
            _batch_bytes(_records(40)) + bytes(2048),  # longer than the read: cut, refused
        ):
            m.peer.sendto(datagram, m.member)
        m.stranger.sendto(_batch_bytes(good), m.member)
        m.peer.sendto(_batch_bytes(good), m.member)
        got = [m.bus.recv(WAIT_S) for _ in range(5)]
        assert [f.arbitration_id for f in got if f] == [0x100 + k for k in range(5)]
        assert [f.timestamp for f in got if f] == [(1000 + k) * 1e-9 for k in range(5)]
        assert m.bus.recv(QUIET_S) is None
        assert (m.bus.malformed, m.bus.strangers) == (3, 1)


def test_send_batch_delivers_in_order_with_one_arrival_and_holds_the_listeners(
    clients: list[UdpCanBus],
) -> None:
    listener, a, b = clients
    b.send(can.Message(arbitration_id=0x60, data=b"", is_extended_id=False))  # b talks to a
    assert _wait_for(lambda: (m := a.recv(0.0)) is not None and m.arbitration_id == 0x60)
    assert listener.recv(WAIT_S) is not None
    frames = [
        can.Message(arbitration_id=0x70 + k, data=bytes([k]), is_extended_id=False, timestamp=7.0)
        for k in range(3)
    ]
    a.send_batch(frames, listeners_later=True)
    got = [b.recv(WAIT_S) for _ in frames]
    assert all(m is not None and _same(m, f) for m, f in zip(got, frames, strict=True))
    assert {m.arbitration_id: m.timestamp for m in got if m} == {0x70: 7.0, 0x71: 7.0, 0x72: 7.0}
    assert len({b.arrival_s}) == 1 and b.arrival_s is not None  # one datagram, one arrival
    assert listener.recv(QUIET_S) is None  # held
    a.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))  # sends the held first
    got = [listener.recv(WAIT_S) for _ in range(4)]
    assert [m.arbitration_id for m in got if m] == [0x70, 0x71, 0x72, 0x80]
    a.send_batch(frames[:2], listeners_later=True)
    a.flush()
    assert [m.arbitration_id for m in (listener.recv(WAIT_S) for _ in range(2)) if m] == [
        0x70,
        0x71,
    ]


def test_authenticated_frames_in_one_batch_are_checked_each_on_its_own(
    clients: list[UdpCanBus],
) -> None:
    """Batching packs the transport only: a forged frame between authentic ones in one
    datagram is rejected, the authentic ones around it accepted."""
    key = SecOcKey(bytes(range(32)))
    values = {"BowAngleCmd": 1.5, "SternAngleCmd": -2.0, "Mode": 1}
    authentic = FrameEncoder(key)
    frames = [authentic.encode(PLANE_CMD, values) for _ in range(2)]
    forged = FrameEncoder(SecOcKey(bytes(32))).encode(PLANE_CMD, values)
    sender, receiver, _ = clients
    sender.send_batch([frames[0], forged, frames[1]])
    validator = FrameValidator([PLANE_CMD], key)
    verdicts = [validator.validate(receiver.recv(WAIT_S), 0.02 * k) for k in range(3)]
    assert isinstance(verdicts[0], Accepted) and isinstance(verdicts[2], Accepted)
    assert isinstance(verdicts[1], Rejected) and verdicts[1].reason is RejectReason.MAC


def test_leave_and_dead_members_are_removed(hub: UdpCanHub, clients: list[UdpCanBus]) -> None:
    a, b, c = clients
    assert len(hub.members) == 3
    c.shutdown()
    assert _wait_for(lambda: len(hub.members) == 2) and hub.counters.leaves == 1
    dead = RawMember(hub)
    assert _wait_for(lambda: len(hub.members) == 3)
    dead.close()  # gone without a word: its ports now refuse datagrams
    # The hub's next refresh (every REFRESH_S) finds it; the members hear at once.
    assert _wait_for(lambda: hub.counters.dropped == 1)
    assert sorted(hub.members) == sorted([a._address, b._address])
    assert REFRESH_S < WAIT_S
    a.send(can.Message(arbitration_id=0x50, data=b"", is_extended_id=False))
    assert a.targets == [b._address]
    got = b.recv(WAIT_S)
    assert got is not None and got.arbitration_id == 0x50


def test_frames_go_to_the_sending_members_before_the_listeners(
    clients: list[UdpCanBus],
) -> None:
    listener, a, b = clients  # joined in this order; the listener never sends
    names = {bus._address: name for bus, name in zip(clients, "LAB", strict=True)}
    a.send(can.Message(arbitration_id=0x5F, data=b"", is_extended_id=False))  # takes the list
    assert [names[m] for m in a.targets] == ["L", "B"]
    b.send(can.Message(arbitration_id=0x60, data=b"", is_extended_id=False))
    assert a.recv(WAIT_S) is not None
    assert [names[m] for m in a.targets] == ["B", "L"]
    # The listener still gets every frame, each sender's in its order.
    got = [m.arbitration_id for m in (listener.recv(WAIT_S) for _ in range(2)) if m]
    assert sorted(got) == [0x5F, 0x60]


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.4", "::1", "example.com"])
def test_the_hub_refuses_a_non_loopback_bind(host: str) -> None:
    with pytest.raises(ValueError, match="loopback"):
        UdpCanHub(host=host, port=0)


# --- the hub process ---------------------------------------------------------------------


def _read_ready(proc: subprocess.Popen[str]) -> dict[str, object]:
    assert proc.stdout is not None
    readable, _, _ = select.select([proc.stdout], [], [], WAIT_S)
    assert readable, "no READY line"
    line = proc.stdout.readline()
    assert line.startswith("READY "), line
    return dict(json.loads(line.removeprefix("READY ")))


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT])
def test_hub_process_serves_and_stops_on_a_signal(stop_signal: signal.Signals) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.udp_can", "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready = _read_ready(proc)
        assert ready["host"] == "127.0.0.1" and int(str(ready["port"])) > 0
        channel = f"udp://127.0.0.1:{ready['port']}"
        with UdpCanBus(channel) as a, UdpCanBus(channel) as b:
            a.send(can.Message(arbitration_id=0x5BC, data=b"hub", is_extended_id=False))
            got = b.recv(WAIT_S)
            assert got is not None and bytes(got.data) == b"hub"
        proc.send_signal(stop_signal)
        _, stderr = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0
    assert "2 joins, 2 leaves, 0 dropped members" in stderr


def test_hub_process_refuses_a_non_loopback_host() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "hil.udp_can", "--host", "0.0.0.0", "--port", "0"],
        capture_output=True,
        text=True,
        timeout=WAIT_S * 3,
    )
    assert out.returncode == 2 and out.stdout == ""
    assert "loopback" in out.stderr and "0.0.0.0" in out.stderr


@pytest.mark.untraced
@pytest.mark.parametrize("batched", [False, True])
def test_recorder_on_the_hub_process_writes_a_log_python_can_and_cantools_read(
    tmp_path: Path, batched: bool
) -> None:
    log = tmp_path / "udp.log"
    encoder = FrameEncoder()
    commands = [
        encoder.encode(PLANE_CMD, {"BowAngleCmd": 2.0 * i, "SternAngleCmd": -i, "Mode": 1})
        for i in range(5)
    ]
    sent = _variety() + commands
    with CanHub() as hub:
        assert hub.config.interface == "udp" and hub.url.startswith("udp://127.0.0.1:")
        with BusRecorder(hub.config, log) as recorder, open_bus(hub.config) as sender:
            if batched:
                assert isinstance(sender, UdpCanBus)
                sender.send_batch(sent)
            else:
                for frame in sent:
                    sender.send(frame)
            assert _wait_for(lambda: recorder.frames == len(sent))
    logged = list(can.LogReader(log))
    assert len(logged) == len(sent)
    # python-can's candump writer drops an RTR frame's length ("123#R", not "123#R4").
    assert all(_same(got, frame, rtr_dlc=False) for got, frame in zip(logged, sent, strict=True))
    decoded = [line for line in cantools_decode(log) if "PLANE_CMD(" in line]
    assert len(decoded) == 5
    assert "BowAngleCmd: 8.0 deg" in decoded[4] and "SternAngleCmd: -4.0 deg" in decoded[4]
