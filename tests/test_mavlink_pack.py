"""hil.mavlink.pack_message against pymavlink's own packing: the same bytes for every message
type of the dialect, signed and unsigned, with any value each field's wire type carries, and
the same effect on the MAVLink object (signing timestamp) and the same refusal of a value
out of its wire range."""

from __future__ import annotations

import hashlib
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hil.mavlink
from hil.mavlink import mavlink, pack_message, unsigned_packet
from tests.mav_strategies import classes_named, field_values

ALL_CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda cls: cls.id)
#: What a lockstep tick packs: the sensor link, the truth log, the ground-station telemetry.
PER_TICK = classes_named(
    "ATTITUDE",
    "ODOMETRY",
    "HIL_SENSOR",
    "NAMED_VALUE_FLOAT",
    "HIL_STATE_QUATERNION",
    "HEARTBEAT",
    "SYS_STATUS",
    "VFR_HUD",
    "GLOBAL_POSITION_INT",
    "SERVO_OUTPUT_RAW",
    "STATUSTEXT",
    "TIMESYNC",
)


@pytest.fixture(autouse=True)
def _fresh_layouts(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test builds the packing layouts it uses: layouts cached by an earlier test
    would hide one built wrong (a mutation run's survivors said so)."""
    monkeypatch.setattr(hil.mavlink, "_LAYOUTS", {})


def _pair(draw: st.DrawFn, signed: bool) -> tuple[mavlink.MAVLink, mavlink.MAVLink]:
    """Two MAVLink objects in the same state: ids, sequence and (``signed``) signing."""
    system, component = draw(st.integers(1, 255)), draw(st.integers(0, 255))
    seq = draw(st.integers(0, 255))
    key = draw(st.binary(min_size=32, max_size=32))
    timestamp, link_id = draw(st.integers(0, 2**48 - 2)), draw(st.integers(0, 255))
    pair = []
    for _ in range(2):
        mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        mav.seq = seq
        if signed:
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = timestamp
            mav.signing.link_id = link_id
        pair.append(mav)
    return pair[0], pair[1]


@st.composite
def _case(
    draw: st.DrawFn, classes: list[type[mavlink.MAVLink_message]]
) -> tuple[type[mavlink.MAVLink_message], list[Any], mavlink.MAVLink, mavlink.MAVLink]:
    cls = draw(st.sampled_from(classes))
    values = draw(field_values(cls))
    return (cls, values, *_pair(draw, draw(st.booleans())))


def _check_same(
    cls: type[mavlink.MAVLink_message],
    values: list[Any],
    reference: mavlink.MAVLink,
    mav: mavlink.MAVLink,
) -> None:
    expected_msg, msg = cls(*values), cls(*values)
    expected = expected_msg.pack(reference)
    packet, unsigned = pack_message(mav, msg)
    assert packet == expected
    assert bytes(msg.get_msgbuf()) == expected
    assert unsigned == unsigned_packet(expected)
    assert mav.signing.timestamp == reference.signing.timestamp
    assert mav.seq == reference.seq  # packing leaves the sequence to the sender


@pytest.mark.untraced
@settings(max_examples=1500, deadline=None)
@given(_case(ALL_CLASSES))
def test_every_message_type_packs_as_pymavlink_packs_it(case: tuple[Any, ...]) -> None:
    _check_same(*case)


@settings(max_examples=500, deadline=None)  # some 40 for each of the 12 types
@given(_case(PER_TICK))
def test_the_per_tick_messages_pack_as_pymavlink_packs_them(case: tuple[Any, ...]) -> None:
    _check_same(*case)


def test_a_signed_packet_verifies_with_the_key_and_a_parser_accepts_it() -> None:
    """Independently of pymavlink's packing: the signature is SHA-256 over the key and the
    packet up to it (MAVLink 2 signing), and a signing receiver accepts the packet."""
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    key = hashlib.sha256(b"passphrase").digest()
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.timestamp, mav.signing.link_id = 1000, 3
    packet, unsigned = pack_message(mav, mav.attitude_encode(5, 0.0, 0.25, 0.0, 0.0, 1.5, 0.0))
    assert packet[2] == mavlink.MAVLINK_IFLAG_SIGNED and unsigned[2] == 0
    assert packet[-13] == 3 and int.from_bytes(packet[-12:-6], "little") == 1000
    assert packet[-6:] == hashlib.sha256(key + packet[:-6]).digest()[:6]
    assert mav.signing.timestamp == 1001
    receiver = mavlink.MAVLink(None)
    receiver.signing.secret_key = key
    (msg,) = receiver.parse_buffer(packet)
    assert msg.get_type() == "ATTITUDE" and msg.pitch == 0.25 and msg.time_boot_ms == 5
    (plain,) = mavlink.MAVLink(None).parse_buffer(unsigned)
    assert plain.get_type() == "ATTITUDE" and plain.pitchspeed == 1.5


@pytest.mark.parametrize(
    ("build", "error"),
    [
        (lambda m: m.heartbeat_encode(256, 0, 0, 0, 0), struct.error),
        (lambda m: m.named_value_float_encode(-1, b"x", 1.0), struct.error),
        (lambda m: m.hil_state_quaternion_encode(0, (1.0, 0.0), *[0] * 14), IndexError),
        (lambda m: m.attitude_encode(0, "0", 0, 0, 0, 0, 0), struct.error),
    ],
)
def test_a_value_out_of_its_wire_type_is_refused_as_pymavlink_refuses_it(
    build: Any, error: type[Exception]
) -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key, mav.signing.sign_outgoing = bytes(32), True
    with pytest.raises(error):
        build(mav).pack(mav)
    with pytest.raises(error):
        pack_message(mav, build(mav))
    assert mav.signing.timestamp == 0  # nothing signed
