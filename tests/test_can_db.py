"""The vehicle DBC and its end-to-end protected codec (hil.can_db)."""

from __future__ import annotations

import hmac
import math
import re
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil import can_db
from hil.can_db import (
    BOW_STATUS,
    DATABASE,
    PLANE_CMD,
    STERN_STATUS,
    TRIM_CMD,
    TRIM_STATUS,
    Accepted,
    CanEncodeError,
    CommandWatchdog,
    CrcError,
    FrameEncoder,
    FrameValidator,
    LengthError,
    Rejected,
    RejectReason,
    UnknownFrameError,
    WatchdogEvent,
)
from hil.secoc import SecOcKey

MESSAGE_NAMES = sorted(m.name for m in DATABASE.messages)
PROTECTED_NAMES = [n for n in MESSAGE_NAMES if can_db.is_protected(n)]
PLANE = {"BowAngleCmd": 5.0, "SternAngleCmd": -7.5, "Mode": "POSITION"}


def _crc8_sae_j1850(data: bytes) -> int:
    """Bitwise reference: poly 0x1D, init 0xFF, final xor 0xFF, no reflection."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def _user_signals(name: str) -> list[cantools.database.can.Signal]:
    return [s for s in can_db.message(name).signals if s.name not in ("Counter", "Mac", "Crc")]


@st.composite
def physical_values(draw: st.DrawFn, name: str) -> dict[str, float]:
    values: dict[str, float] = {}
    for sig in _user_signals(name):
        if sig.choices:
            values[sig.name] = draw(st.sampled_from([int(k) for k in sig.choices]))
        elif sig.scale == 1:
            values[sig.name] = draw(st.integers(int(sig.minimum), int(sig.maximum)))
        else:
            values[sig.name] = draw(st.floats(sig.minimum, sig.maximum))
    return values


@st.composite
def frames(draw: st.DrawFn) -> can.Message:
    name = draw(st.sampled_from(PROTECTED_NAMES))
    return FrameEncoder().encode(name, draw(physical_values(name)))


def _with_data(frame: can.Message, data: bytes, arbitration_id: int | None = None) -> can.Message:
    return can.Message(
        arbitration_id=frame.arbitration_id if arbitration_id is None else arbitration_id,
        data=data,
        is_extended_id=False,
    )


# --- the DBC ---------------------------------------------------------------


def test_dbc_has_the_contracted_messages_nodes_ids_and_cycle_times() -> None:
    assert [n.name for n in DATABASE.nodes] == [
        "AUTOPILOT",
        "BOW_SERVO",
        "STERN_SERVO",
        "TRIM_PUMP",
    ]
    cycle_ms = {m.name: m.cycle_time for m in DATABASE.messages}
    assert cycle_ms == {
        PLANE_CMD: 20,
        BOW_STATUS: 20,
        STERN_STATUS: 20,
        TRIM_CMD: 100,
        TRIM_STATUS: 100,
        "AUTOPILOT_HEARTBEAT": 1000,
        "BOW_SERVO_HEARTBEAT": 1000,
        "STERN_SERVO_HEARTBEAT": 1000,
        "TRIM_PUMP_HEARTBEAT": 1000,
    }
    heartbeat_ids = sorted(can_db.frame_id(n) for n in can_db.HEARTBEATS.values())
    assert heartbeat_ids == [0x701, 0x702, 0x703, 0x704]
    assert all(not m.is_extended_frame and m.frame_id < 0x800 for m in DATABASE.messages)
    assert can_db.message(PLANE_CMD).senders == ["AUTOPILOT"]
    assert can_db.message(TRIM_STATUS).senders == ["TRIM_PUMP"]


def test_plane_commands_are_limited_to_30_deg_in_hundredths() -> None:
    for sig_name in ("BowAngleCmd", "SternAngleCmd"):
        sig = can_db.message(PLANE_CMD).get_signal_by_name(sig_name)
        assert (sig.minimum, sig.maximum, sig.scale, sig.length, sig.is_signed) == (
            -30,
            30,
            0.01,
            13,
            True,
        )
        assert sig.unit == "deg"


def test_enumerations_match_the_contract() -> None:
    mode = {0: "HOLD", 1: "POSITION", 2: "FAILSAFE"}
    state = {0: "BOOT", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE_OPERATIONAL"}
    for name in (PLANE_CMD, TRIM_CMD):
        choices = can_db.message(name).get_signal_by_name("Mode").choices
        assert {int(k): str(v) for k, v in choices.items()} == mode
    for name in can_db.HEARTBEATS.values():
        choices = can_db.message(name).get_signal_by_name("State").choices
        assert {int(k): str(v) for k, v in choices.items()} == state
    assert {m.value: m.name for m in can_db.CommandMode} == mode
    assert {m.value: m.name for m in can_db.NodeState} == state


def test_every_signal_is_commented_with_its_unit_and_fits_its_bits() -> None:
    for msg in DATABASE.messages:
        for sig in msg.signals:
            where = f"{msg.name}.{sig.name}"
            assert sig.comment, where
            assert (sig.unit or "no unit") in sig.comment.lower(), where
            # [min, max] inside the raw range: cantools' range check is the one that fires.
            raw_lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
            raw_hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
            assert raw_lo * sig.scale <= sig.minimum <= sig.maximum <= raw_hi * sig.scale, where


_TRIM_CRC = ' SG_ Crc : 56|8@1+ (1,0) [0|255] "" TRIM_PUMP'
_TRIM_MAC = ' SG_ Mac : 32|24@1+ (1,0) [0|16777215] "" TRIM_PUMP'


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        (_TRIM_CRC, _TRIM_CRC.replace("56|8", "56|4"), "TRIM_CMD: Crc must be the last of 8"),
        (_TRIM_MAC, _TRIM_MAC.replace("32|24", "32|16"), "TRIM_CMD: Mac must be bytes 4..6"),
        (_TRIM_MAC + "\n", "", "TRIM_CMD: a protected message is secured too"),
    ],
)
def test_database_check_refuses_a_dbc_off_the_secured_layout(
    old: str, new: str, match: str
) -> None:
    text = can_db.DBC_PATH.read_text()
    assert old in text
    with pytest.raises(can_db.DatabaseError, match=match):
        db = cantools.database.load_string(text.replace(old, new, 1), database_format="dbc")
        can_db._check_database(db)


def test_cantools_dump_reads_the_dbc() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(can_db.DBC_PATH)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    for name in MESSAGE_NAMES:
        assert f"Name:           {name}" in out
    assert "Id:             0x100" in out
    assert "Cycle time:     20 ms" in out


# --- encode / decode ---------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(data=st.data(), name=st.sampled_from(MESSAGE_NAMES))
def test_every_message_round_trips_within_resolution(data: st.DataObject, name: str) -> None:
    values = data.draw(physical_values(name))
    frame = FrameEncoder().encode(name, values)
    assert frame.arbitration_id == can_db.frame_id(name)
    assert len(frame.data) == can_db.message(name).length
    decoded_name, decoded = can_db.decode(frame)
    assert decoded_name == name
    for sig in _user_signals(name):
        assert decoded[sig.name] == pytest.approx(values[sig.name], abs=sig.scale / 2 + 1e-9)


def test_crc_covers_the_id_low_byte_first_and_every_byte_before_it() -> None:
    frame = FrameEncoder().encode(PLANE_CMD, PLANE)
    data = bytes(frame.data)
    assert data[-1] == _crc8_sae_j1850(bytes([0x00, 0x01]) + data[:-1])
    # The same payload under another ID gets another CRC.
    assert data[-1] != _crc8_sae_j1850(bytes([0x01, 0x01]) + data[:-1])


@settings(max_examples=300, deadline=None)
@given(can_id=st.integers(0, 0x7FF), payload=st.binary(max_size=8))
def test_table_driven_crc_is_crccheck_and_the_bitwise_definition(
    can_id: int, payload: bytes
) -> None:
    from crccheck.crc import Crc8SaeJ1850

    covered = can_id.to_bytes(2, "little") + payload
    assert can_db.e2e_crc(can_id, payload) == Crc8SaeJ1850.calc(covered)
    assert can_db.e2e_crc(can_id, payload) == _crc8_sae_j1850(covered)


@settings(max_examples=300, deadline=None)
@given(frame=frames(), bit=st.integers(min_value=0))
def test_crc_catches_every_single_bit_flip(frame: can.Message, bit: int) -> None:
    data = bytearray(frame.data)
    bit %= 8 * len(data)
    data[bit // 8] ^= 1 << (bit % 8)
    corrupted = _with_data(frame, bytes(data))
    with pytest.raises(CrcError):
        can_db.decode(corrupted)
    verdict = FrameValidator().validate(corrupted)
    assert isinstance(verdict, Rejected) and verdict.reason is RejectReason.CRC


def test_a_frame_copied_onto_another_id_fails_the_crc() -> None:
    bow = FrameEncoder().encode(
        BOW_STATUS,
        {
            "MeasuredAngle": 3.0,
            "Ok": 1,
            "Jammed": 0,
            "OverLimit": 0,
            "CmdTimeoutFailsafe": 0,
            "AwaitingCmd": 0,
            "BusIntrusion": 0,
            "RejectedFrames": 0,
        },
    )
    # Same length, so only the CRC can tell the bow servo's status from the stern's.
    assert can_db.message(BOW_STATUS).length == can_db.message(STERN_STATUS).length
    impostor = _with_data(bow, bytes(bow.data), arbitration_id=can_db.STERN_STATUS_ID)
    with pytest.raises(CrcError, match="STERN_STATUS"):
        can_db.decode(impostor)


@pytest.mark.parametrize("length_change", [-1, 1])
def test_wrong_length_is_rejected(length_change: int) -> None:
    frame = FrameEncoder().encode(PLANE_CMD, PLANE)
    data = bytes(frame.data)
    data = data[:-1] if length_change < 0 else data + b"\x00"
    bad = _with_data(frame, data)
    with pytest.raises(LengthError, match="the DBC says 8"):
        can_db.decode(bad)
    validator = FrameValidator()
    verdict = validator.validate(bad)
    assert isinstance(verdict, Rejected) and verdict.reason is RejectReason.LENGTH
    assert validator.rejections[RejectReason.LENGTH] == 1


def test_unknown_and_foreign_frames_are_ignored_by_the_validator() -> None:
    validator = FrameValidator(names=[PLANE_CMD])
    frame = FrameEncoder().encode(PLANE_CMD, PLANE)
    extended = can.Message(arbitration_id=frame.arbitration_id, data=frame.data)
    assert extended.is_extended_id
    with pytest.raises(UnknownFrameError):
        can_db.decode(can.Message(arbitration_id=0x555, data=b"", is_extended_id=False))
    assert validator.validate(can.Message(arbitration_id=0x555, is_extended_id=False)) is None
    assert validator.validate(extended) is None
    status = FrameEncoder().encode(TRIM_CMD, {"TankContentCmd": 1.0, "Mode": 1})
    assert validator.validate(status) is None
    assert validator.rejected_total == 0
    assert isinstance(validator.validate(frame), Accepted)


@pytest.mark.parametrize(
    ("name", "values", "error", "match"),
    [
        (PLANE_CMD, {**PLANE, "BowAngleCmd": 30.01}, CanEncodeError, "smaller than or equal to 30"),
        (PLANE_CMD, {**PLANE, "SternAngleCmd": -30.01}, CanEncodeError, "greater than or equal"),
        (PLANE_CMD, {**PLANE, "BowAngleCmd": float("nan")}, CanEncodeError, "finite"),
        (PLANE_CMD, {**PLANE, "BowAngleCmd": float("inf")}, CanEncodeError, "finite"),
        (PLANE_CMD, {**PLANE, "Mode": 3}, CanEncodeError, "Mode"),
        (PLANE_CMD, {**PLANE, "Mode": "SURFACE"}, CanEncodeError, "not one of"),
        (PLANE_CMD, {**PLANE, "Counter": 1}, CanEncodeError, "set by the encoder"),
        (PLANE_CMD, {"BowAngleCmd": 1.0, "Mode": 1}, CanEncodeError, "SternAngleCmd"),
        (PLANE_CMD, {**PLANE, "Rudder": 1.0}, CanEncodeError, "Rudder"),
        (TRIM_CMD, {"TankContentCmd": 3276.8, "Mode": 1}, CanEncodeError, "TankContentCmd"),
        ("PLANE_COMMAND", PLANE, can_db.UnknownMessageError, "no message"),
    ],
)
def test_bad_physical_values_raise_instead_of_clipping(
    name: str, values: dict[str, float], error: type[ValueError], match: str
) -> None:
    encoder = FrameEncoder()
    with pytest.raises(error, match=match):
        encoder.encode(name, values)
    # A refused frame does not use up a counter value.
    assert can_db.decode(encoder.encode(PLANE_CMD, PLANE))[1]["Counter"] == 0


# --- rolling counter ---------------------------------------------------------


def _plane_frames(n: int) -> list[can.Message]:
    encoder = FrameEncoder()
    return [encoder.encode(PLANE_CMD, PLANE) for _ in range(n)]


def test_in_order_counters_are_accepted_through_the_wrap() -> None:
    validator = FrameValidator()
    sent = _plane_frames(40)
    counters = []
    for frame in sent:
        verdict = validator.validate(frame)
        assert isinstance(verdict, Accepted)
        counters.append(verdict.values["Counter"])
    assert counters[:18] == [*range(16), 0, 1]
    assert validator.rejected_total == 0


def test_repeated_counter_is_rejected() -> None:
    validator = FrameValidator()
    first, second = _plane_frames(2)
    assert isinstance(validator.validate(first), Accepted)
    verdict = validator.validate(first)
    assert isinstance(verdict, Rejected) and verdict.reason is RejectReason.COUNTER_REPEAT
    assert isinstance(validator.validate(second), Accepted)
    assert validator.rejections[RejectReason.COUNTER_REPEAT] == 1


def test_skipped_counter_is_rejected_then_resynchronises() -> None:
    validator = FrameValidator()
    f0, _lost, f2, f3 = _plane_frames(4)
    assert isinstance(validator.validate(f0), Accepted)
    verdict = validator.validate(f2)
    assert isinstance(verdict, Rejected) and verdict.reason is RejectReason.COUNTER_SKIP
    assert isinstance(validator.validate(f3), Accepted)
    assert validator.rejections == {
        reason: int(reason is RejectReason.COUNTER_SKIP) for reason in RejectReason
    }


def test_wrap_from_15_to_0_is_in_order_but_15_to_1_is_a_skip() -> None:
    sent = _plane_frames(18)  # counters 0..15, 0, 1
    validator = FrameValidator()
    assert isinstance(validator.validate(sent[15]), Accepted)
    assert isinstance(validator.validate(sent[16]), Accepted)
    validator.reset(PLANE_CMD)
    assert isinstance(validator.validate(sent[15]), Accepted)
    verdict = validator.validate(sent[17])
    assert isinstance(verdict, Rejected) and verdict.reason is RejectReason.COUNTER_SKIP


def test_first_frame_after_start_or_reset_is_accepted_whatever_its_counter() -> None:
    sent = _plane_frames(12)
    validator = FrameValidator()
    assert isinstance(validator.validate(sent[7]), Accepted)
    assert isinstance(validator.validate(sent[3]), Rejected)
    validator.reset(PLANE_CMD)
    assert isinstance(validator.validate(sent[3]), Accepted)
    validator.reset()
    assert isinstance(validator.validate(sent[11]), Accepted)


def test_rejected_frames_count_saturates_at_255() -> None:
    validator = FrameValidator()
    frame = _plane_frames(1)[0]
    validator.validate(frame)
    for _ in range(300):
        validator.validate(frame)
    assert validator.rejected_total == 300
    assert validator.rejected_frames(BOW_STATUS) == 255
    assert validator.rejected_frames(TRIM_STATUS) == 127  # its 7-bit field


def _crafted(name: str, raw: dict[str, int]) -> can.Message:
    """A frame of raw signal values (unscaled) with a good CRC, as a buggy or hostile
    sender would make it."""
    msg = can_db.message(name)
    values = {s.name: 0 for s in msg.signals} | raw
    data = bytearray(msg.encode(values, scaling=False, strict=False))
    data[-1] = can_db.e2e_crc(msg.frame_id, data[:-1])
    return can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False)


@pytest.mark.parametrize(
    ("name", "raw", "signal"),
    [
        (BOW_STATUS, {"MeasuredAngle": 8191, "Ok": 1}, "MeasuredAngle"),  # 81.91 deg, Ok = 1
        (STERN_STATUS, {"MeasuredAngle": -4501, "Ok": 1}, "MeasuredAngle"),
        (PLANE_CMD, {"BowAngleCmd": 3001, "Mode": 1}, "BowAngleCmd"),
        (PLANE_CMD, {"Mode": 3}, "Mode"),
        (TRIM_CMD, {"Mode": 200}, "Mode"),
    ],
)
def test_values_outside_the_dbc_range_are_rejected_whatever_ok_says(
    name: str, raw: dict[str, int], signal: str
) -> None:
    validator = FrameValidator([name])
    verdict = validator.validate(_crafted(name, raw))
    assert isinstance(verdict, Rejected) and verdict.reason is RejectReason.RANGE
    assert signal in verdict.detail
    edge = _crafted(name, {k: (4500 if k == "MeasuredAngle" else v) for k, v in raw.items()})
    if name == BOW_STATUS:  # exactly the range's end is in range
        assert isinstance(FrameValidator([name]).validate(edge), Accepted)


def test_a_repeated_counter_with_other_data_is_an_intrusion() -> None:
    validator = FrameValidator([PLANE_CMD])
    genuine, spoofer = FrameEncoder(), FrameEncoder()
    assert isinstance(validator.validate(genuine.encode(PLANE_CMD, PLANE)), Accepted)
    same = validator.validate(_plane_frames(1)[0])  # counter 0 again, same data: a repeat
    assert isinstance(same, Rejected) and validator.intrusions == 0
    spoofer.encode(PLANE_CMD, PLANE)
    assert isinstance(validator.validate(spoofer.encode(PLANE_CMD, {**PLANE, "Mode": 2})), Accepted)
    other = validator.validate(genuine.encode(PLANE_CMD, PLANE))  # counter 1 again, other data
    assert isinstance(other, Rejected) and other.reason is RejectReason.COUNTER_REPEAT
    assert validator.intrusions == 1 and "PLANE_CMD" in (validator.last_intrusion or "")


# --- command watchdog ----------------------------------------------------------


def test_command_timeouts_are_five_cycles_as_the_dbc_states() -> None:
    # 15 cycles (the DBC's comment): 20 ms and 100 ms cycles.
    assert can_db.command_timeout_s(PLANE_CMD) == pytest.approx(0.3)
    assert can_db.command_timeout_s(TRIM_CMD) == pytest.approx(1.5)


def test_watchdog_times_out_and_recovers() -> None:
    dog = CommandWatchdog(0.25)  # binary-exact times below make the boundary exact
    assert dog.timed_out  # no command yet
    assert dog.poll(0.0) is None
    assert dog.feed(0.0) is WatchdogEvent.RECOVERED
    assert not dog.timed_out
    assert dog.feed(0.5) is None
    assert dog.poll(0.75) is None  # exactly the timeout: still fresh
    assert dog.poll(0.7500001) is WatchdogEvent.TIMED_OUT
    assert dog.timed_out
    assert dog.poll(2.0) is None  # reported once
    assert dog.feed(2.5) is WatchdogEvent.RECOVERED
    assert dog.poll(2.625) is None and not dog.timed_out


@pytest.mark.parametrize("timeout_s", [0.0, -1.0, float("nan"), float("inf")])
def test_watchdog_refuses_bad_timeouts(timeout_s: float) -> None:
    with pytest.raises(ValueError, match="timeout_s"):
        CommandWatchdog(timeout_s)


def test_watchdog_refuses_time_going_backwards() -> None:
    dog = CommandWatchdog(0.1)
    dog.feed(1.0)
    with pytest.raises(ValueError, match="backwards"):
        dog.poll(0.5)


@st.composite
def _signal_values(draw: st.DrawFn) -> tuple[str, dict[str, float | str]]:
    """A message and values for it: mostly in range, sometimes just outside or far out,
    a choice name, a signal left out or one too many."""
    msg = draw(st.sampled_from(can_db.DATABASE.messages))
    values: dict[str, float | str] = {}
    for sig in msg.signals:
        low, high = float(sig.minimum), float(sig.maximum)
        pick = draw(st.integers(0, 29))
        if pick == 0:
            values[sig.name] = draw(st.sampled_from([low - abs(sig.scale) * 1e-7, high + 1.0]))
        elif pick == 1 and sig.choices:
            values[sig.name] = str(draw(st.sampled_from(list(sig.choices.values()))))
        elif pick == 2 and draw(st.booleans()):
            continue  # left out
        else:
            values[sig.name] = draw(st.floats(low, high))
    if draw(st.integers(0, 9)) == 0:
        values["NotASignal"] = 0.0
    return msg.name, values


@given(_signal_values())
def test_the_layouts_packing_is_cantools_strict_encode_wherever_it_packs(
    case: tuple[str, dict[str, float | str]],
) -> None:
    """``FrameEncoder`` packs the values itself when they are plainly encodable: they must
    pass cantools' strict check, and the bytes must be those of its encode."""
    name, values = case
    msg = can_db.message(name)
    packed = can_db._layout(name).pack(values)
    if packed is None:
        return
    assert packed == msg.encode(values, scaling=True, padding=False, strict=True)


@given(st.sampled_from(can_db.DATABASE.messages), st.binary(min_size=8, max_size=8))
def test_the_layouts_unpacking_is_cantools_decode(
    msg: cantools.database.can.Message, data: bytes
) -> None:
    """Any 8 bytes of any message: the same values as cantools' decode, of the same types."""
    ours = can_db._layout(msg.name).unpack(data)
    theirs = msg.decode(data, decode_choices=False, scaling=True)
    assert list(ours) == list(theirs)
    assert [(type(v), v) for v in ours.values()] == [(type(v), v) for v in theirs.values()]


# --- exact layouts, texts and edges (written against the mutants of hil/can_db.py) --------

#: The DBC read by the tests themselves, not through hil.can_db.
OWN_DB = cantools.database.load_file(can_db.DBC_PATH)
KEY_BYTES = bytes(range(32))
KEY = SecOcKey(KEY_BYTES)


def _exact(text: str) -> str:
    """A pytest ``match`` pattern for exactly ``text``."""
    return f"^{re.escape(text)}$"


def _reference_mac(key: bytes, can_id: int, authentic: bytes, freshness: int) -> bytes:
    """The DBC's comment: the first 24 bits of HMAC-SHA256 over the CAN ID (two bytes,
    low first), data bytes 0..3 and the full freshness value (8 bytes, big-endian)."""
    covered = can_id.to_bytes(2, "little") + authentic + freshness.to_bytes(8, "big")
    return hmac.digest(key, covered, "sha256")[:3]


def _plane_bytes_0_to_3(counter: int) -> bytes:
    """PLANE (5.0 deg, -7.5 deg, POSITION) laid out by hand from the DBC's little-endian
    signals: BowAngleCmd 0|13 (500 hundredths), SternAngleCmd 13|13 (-750 as 13-bit
    two's complement), Mode 26|2, Counter 28|4."""
    raw = 500 | ((1 << 13) - 750) << 13 | 1 << 26 | counter << 28
    return raw.to_bytes(4, "little")


def test_keyless_plane_frames_are_the_hand_computed_bytes() -> None:
    encoder = FrameEncoder()
    for counter in range(17):
        frame = encoder.encode(PLANE_CMD, PLANE)
        head = _plane_bytes_0_to_3(counter % 16) + b"\x00\x00\x00"  # Mac = 0 without a key
        assert bytes(frame.data) == head + bytes([_crc8_sae_j1850(b"\x00\x01" + head)])
        assert frame.arbitration_id == 0x100 and frame.is_extended_id is False


def test_trim_command_leaves_its_unused_bits_zero() -> None:
    """TRIM_CMD: TankContentCmd 0|16 (-1.5 slug = -15 tenths), Mode 16|8, Counter 24|4;
    bits 28..31 belong to no signal and stay 0 (no padding with ones)."""
    encoder = FrameEncoder()
    for counter in range(2):
        frame = encoder.encode(TRIM_CMD, {"TankContentCmd": -1.5, "Mode": "POSITION"})
        head = bytes([0xF1, 0xFF, 0x01, counter]) + b"\x00\x00\x00"
        assert bytes(frame.data) == head + bytes([_crc8_sae_j1850(b"\x01\x01" + head)])


def test_keyed_frames_carry_the_truncated_mac_of_the_full_freshness() -> None:
    encoder = FrameEncoder(KEY)
    for freshness in range(18):  # 16 and 17 carry counters 0 and 1 but other MACs
        data = bytes(encoder.encode(PLANE_CMD, PLANE).data)
        authentic = _plane_bytes_0_to_3(freshness % 16)
        assert data[:4] == authentic
        assert data[4:7] == _reference_mac(KEY_BYTES, 0x100, authentic, freshness)
        assert data[7] == _crc8_sae_j1850(b"\x00\x01" + data[:7])
    encoder.reset()
    assert bytes(encoder.encode(PLANE_CMD, PLANE).data)[4:7] == _reference_mac(
        KEY_BYTES, 0x100, _plane_bytes_0_to_3(0), 0
    )


def test_the_crc_table_is_the_register_after_each_byte() -> None:
    def register(byte: int) -> int:  # poly 0x1D from a zero register, no final xor
        reg = byte
        for _ in range(8):
            reg = ((reg << 1) ^ 0x1D) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
        return reg

    assert can_db._crc8_table() == tuple(register(b) for b in range(256))


@pytest.mark.filterwarnings("ignore:cantools.database.diagnostics.Database is deprecated")
def test_the_database_loads_strictly_and_only_as_a_can_database(tmp_path: Path) -> None:
    assert [m.name for m in can_db._load_database(can_db.DBC_PATH).messages] == [
        m.name for m in OWN_DB.messages
    ]
    overlapping = tmp_path / "overlapping.dbc"
    text = can_db.DBC_PATH.read_text()
    overlapping.write_text(text.replace("SG_ Mode : 26|2@1+", "SG_ Mode : 25|2@1+", 1))
    with pytest.raises(cantools.database.UnsupportedDatabaseFormatError, match="overlapping"):
        can_db._load_database(overlapping)
    diagnostics = tmp_path / "ecu.cdd"
    diagnostics.write_text(
        '<?xml version="1.0" encoding="utf-8"?><CANDELA dtdvers="1.0"><ECUDOC>'
        "<DATATYPES></DATATYPES><ECU><VAR><DIAGINST></DIAGINST></VAR></ECU></ECUDOC></CANDELA>"
    )
    with pytest.raises(can_db.DatabaseError, match=_exact(f"{diagnostics} is not a CAN database")):
        can_db._load_database(diagnostics)


def test_an_unknown_message_name_lists_the_known_ones() -> None:
    known = sorted(m.name for m in OWN_DB.messages)
    text = f"no message 'PLANE_COMMAND' in vehicle.dbc; known: {known}"
    with pytest.raises(can_db.UnknownMessageError, match=_exact(text)):
        can_db.message("PLANE_COMMAND")


def _reid(text: str, old: int, new: int) -> str:
    """The DBC text with message ``old`` moved to ID ``new`` (its BO_, SG_ comments, BA_, VAL_)."""
    return re.sub(rf"\b(BO_|SG_|VAL_) {old}\b", lambda m: f"{m.group(1)} {new}", text)


def _db(text: str, *, strict: bool = True) -> cantools.database.can.Database:
    db = cantools.database.load_string(text, database_format="dbc", strict=strict)
    assert isinstance(db, cantools.database.can.Database)
    return db


_DBC = can_db.DBC_PATH.read_text()


def test_database_check_passes_the_dbc_and_an_11_bit_id_at_its_top() -> None:
    can_db._check_database(_db(_DBC))
    can_db._check_database(_db(_reid(_DBC, 256, 0x7FF)))
    # A range of one value fits its bits too.
    can_db._check_database(_mode("(1,0) [1|1]"))


def _edited(attribute: str, value: object) -> cantools.database.can.Database:
    db = _db(_DBC)
    setattr(db.get_message_by_name(PLANE_CMD), attribute, value)
    return db


def _edited_signal(attribute: str, value: object) -> cantools.database.can.Database:
    """PLANE_CMD's BowAngleCmd with ``attribute`` set, what a DBC's text cannot say."""
    db = _db(_DBC)
    setattr(db.get_message_by_name(PLANE_CMD).get_signal_by_name("BowAngleCmd"), attribute, value)
    return db


def _bow(layout: str) -> cantools.database.can.Database:
    """The DBC with BowAngleCmd's ``start|length@order (scale,offset) [min|max]`` replaced."""
    return _db(_DBC.replace("0|13@1- (0.01,0) [-30|30]", layout))


def _mode(layout: str) -> cantools.database.can.Database:
    """The DBC with PLANE_CMD Mode's ``(scale,offset) [min|max]`` replaced."""
    return _db(_DBC.replace("SG_ Mode : 26|2@1+ (1,0) [0|2]", f"SG_ Mode : 26|2@1+ {layout}"))


#: What the DBC check says of a signal the layout cannot pack.
_NOT_PLAIN = "signals must be integers with a range and a positive scale"


@pytest.mark.parametrize(
    ("db", "text"),
    [
        pytest.param(
            lambda: _db(_reid(_DBC, 256, 0x80000100)),
            "vehicle.dbc: PLANE_CMD: only classic CAN with 11-bit IDs is supported",
            id="extended",
        ),
        pytest.param(
            lambda: _edited("frame_id", 0x800),
            "vehicle.dbc: PLANE_CMD: only classic CAN with 11-bit IDs is supported",
            id="12-bit",
        ),
        pytest.param(
            lambda: _edited("is_fd", True),
            "vehicle.dbc: PLANE_CMD: only classic CAN with 11-bit IDs is supported",
            id="fd",
        ),
        pytest.param(
            lambda: _db(_DBC.replace("SG_ Mode : 26|2@1+", "SG_ Mode : 26|2@0+"), strict=False),
            "vehicle.dbc: PLANE_CMD: signals must be little-endian",
            id="big-endian",
        ),
        pytest.param(
            lambda: _mode("(1,0) [0|4]"),
            "vehicle.dbc: PLANE_CMD.Mode: its range does not fit 2 bits",
            id="range-above-the-bits",
        ),
        pytest.param(
            lambda: _bow("0|13@1- (0.01,0) [-41|30]"),
            "vehicle.dbc: PLANE_CMD.BowAngleCmd: its range does not fit 13 bits",
            id="range-below-the-bits",
        ),
        pytest.param(
            lambda: _bow("0|13@1- (0.01,0) [-30|40.96]"),
            "vehicle.dbc: PLANE_CMD.BowAngleCmd: its range does not fit 13 bits",
            id="signed-range-above-the-bits",
        ),
        pytest.param(
            lambda: _mode("(1,0) [0|0]"),
            f"vehicle.dbc: PLANE_CMD.Mode: {_NOT_PLAIN}",
            id="no-range",
        ),
        *(
            pytest.param(db, f"vehicle.dbc: PLANE_CMD.BowAngleCmd: {_NOT_PLAIN}", id=name)
            for name, db in (
                ("negative-scale", lambda: _bow("0|13@1- (-0.01,0) [-30|30]")),
                ("zero-scale", lambda: _bow("0|13@1- (0,0) [-30|30]")),
                ("float-signal", lambda: _edited_signal("is_float", True)),
                ("no-minimum", lambda: _edited_signal("minimum", None)),
            )
        ),
        pytest.param(
            lambda: _db(_DBC.replace(_TRIM_CRC + "\n", "", 1)),
            "vehicle.dbc: TRIM_CMD: needs both Counter and Crc, or none",
            id="no-crc",
        ),
        pytest.param(
            lambda: _db(_DBC.replace(" SG_ Counter : 24|4@1+", " SG_ Counter : 24|3@1+", 1)),
            "vehicle.dbc: TRIM_CMD: Counter must have 4 bits",
            id="3-bit-counter",
        ),
        pytest.param(
            lambda: _db(_DBC.replace('VAL_ 257 Mode 0 "HOLD"', 'VAL_ 257 Mode 0 "STOP"')),
            "vehicle.dbc: TRIM_CMD: VAL_ of Mode differ from CommandMode",
            id="mode-names",
        ),
        pytest.param(
            lambda: _db(_DBC.replace('VAL_ 1793 State 0 "BOOT" 4', 'VAL_ 1793 State 0 "BOOT" 3')),
            "vehicle.dbc: AUTOPILOT_HEARTBEAT: VAL_ of State differ from NodeState",
            id="state-values",
        ),
        pytest.param(
            lambda: _db(_reid(_DBC, 1794, 0x708)),
            "BOW_SERVO_HEARTBEAT must be sent by BOW_SERVO on 0x700 + 2",
            id="heartbeat-id",
        ),
        pytest.param(
            lambda: _db(
                _DBC.replace(
                    "BO_ 1795 STERN_SERVO_HEARTBEAT: 8 STERN_SERVO",
                    "BO_ 1795 STERN_SERVO_HEARTBEAT: 8 BOW_SERVO",
                )
            ),
            "STERN_SERVO_HEARTBEAT must be sent by STERN_SERVO on 0x700 + 3",
            id="heartbeat-sender",
        ),
        pytest.param(
            lambda: _db(_DBC.replace("TRIM_PUMP_HEARTBEAT", "PUMP_HEARTBEAT")),
            "TRIM_PUMP_HEARTBEAT must be sent by TRIM_PUMP on 0x700 + 4",
            id="heartbeat-missing",
        ),
    ],
)
def test_database_check_names_what_the_dbc_breaks(
    db: Callable[[], cantools.database.can.Database], text: str
) -> None:
    with pytest.raises(can_db.DatabaseError, match=_exact(text)):
        can_db._check_database(db())


_LOGGER = """
BO_ 512 LOGGER_STATUS: 2 AUTOPILOT
 SG_ Depth : 0|16@1+ (0.1,0) [0|1000] "ft" BOW_SERVO
"""


@pytest.fixture
def with_unprotected_message(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """The DBC plus LOGGER_STATUS, a message without Counter, Mac and Crc and without a
    cycle time (a plain status a logger might read)."""
    db = _db(_DBC.replace('\n\nCM_ "', _LOGGER + '\n\nCM_ "', 1))
    can_db._check_database(db)
    monkeypatch.setattr(can_db, "DATABASE", db)
    yield "LOGGER_STATUS"
    for cached in (can_db.is_protected, can_db.signal_ranges, can_db._ranges, can_db._layout):
        cached.cache_clear()


def test_an_unprotected_message_is_encoded_and_accepted_as_it_is(
    with_unprotected_message: str,
) -> None:
    name = with_unprotected_message
    assert not can_db.is_protected(name)
    encoder = FrameEncoder(KEY)
    frames = [encoder.encode(name, {"Depth": 12.3}) for _ in range(2)]
    assert [bytes(f.data) for f in frames] == [b"\x7b\x00"] * 2  # 123 tenths, no counter
    validator = FrameValidator([name], key=KEY)
    for frame in frames:  # no counter, so no repeat
        verdict = validator.validate(frame, 0.0)
        assert verdict == Accepted(name, {"Depth": pytest.approx(12.3)})
    with pytest.raises(CanEncodeError) as refused:
        encoder.encode(name, {"Depth": 1.0, "Counter": 1})
    # Not a signal of this message: cantools refuses it, not the encoder's reserved check.
    assert isinstance(refused.value.__cause__, cantools.database.EncodeError)
    with pytest.raises(
        can_db.DatabaseError, match=_exact(f"message {name} has no GenMsgCycleTime")
    ):
        can_db.cycle_time_s(name)


def _own_signal(name: str, signal: str) -> cantools.database.can.Signal:
    return OWN_DB.get_message_by_name(name).get_signal_by_name(signal)


def test_the_layout_packs_every_signal_at_its_range_edges_and_nothing_else() -> None:
    layout = can_db._layout(PLANE_CMD)
    for edge in ("minimum", "maximum"):
        values = {s.name: getattr(s, edge) for s in OWN_DB.get_message_by_name(PLANE_CMD).signals}
        packed = layout.pack(values)
        assert packed == OWN_DB.get_message_by_name(PLANE_CMD).encode(values, strict=True), edge
    full = {s.name: 0 for s in OWN_DB.get_message_by_name(PLANE_CMD).signals}
    assert layout.pack(full) == bytes(8)
    assert layout.pack({**full, "Mode": "HOLD"}) is None
    assert layout.pack({k: v for k, v in full.items() if k != "Mode"}) is None
    assert layout.pack({**full, "Rudder": 0}) is None
    assert layout.pack({**{k: v for k, v in full.items() if k != "Mode"}, "Rudder": 0}) is None
    high = _own_signal(PLANE_CMD, "BowAngleCmd").maximum
    assert layout.pack({**full, "BowAngleCmd": high + 0.01}) is None
    assert layout.pack({**full, "BowAngleCmd": math.nan}) is None


_OFFSETS = """VERSION ""
BS_:
BU_: AUTOPILOT BOW_SERVO
BO_ 512 OFFSETS: 2 AUTOPILOT
 SG_ Temp : 0|12@1- (0.5,-40) [-1000|900] "degC" BOW_SERVO
 SG_ Level : 12|4@1+ (2,3) [3|33] "" BOW_SERVO
"""


@given(st.floats(-1000.0, 900.0), st.integers(3, 33), st.binary(min_size=2, max_size=2))
def test_the_layout_is_cantools_for_scales_and_offsets_of_either_kind(
    temp: float, level: int, data: bytes
) -> None:
    """A message the vehicle's DBC does not have: a float scale with an offset and an
    integer scale with an integer offset (cantools' other conversion), both directions."""
    msg = _db(_OFFSETS).get_message_by_name("OFFSETS")
    layout = can_db._Layout(msg)
    values = {"Temp": temp, "Level": level}
    assert layout.pack(values) == msg.encode(values, strict=True)
    ours, theirs = layout.unpack(data), msg.decode(data, decode_choices=False)
    assert [(type(v), v) for v in ours.values()] == [(type(v), v) for v in theirs.values()]


def test_a_plain_frame_is_packed_without_cantools_and_a_name_with_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The layout packs what it can: cantools' encode is there for the rest (a VAL_ name);
    a number-only signal's conversion is ``round`` itself, a scaled one cantools'."""
    fields = {f[0]: f[6] for f in can_db._Layout(can_db.message(PLANE_CMD)).fields}
    assert fields["Mode"] is round and fields["Counter"] is round
    bow = can_db.message(PLANE_CMD).get_signal_by_name("BowAngleCmd")
    assert fields["BowAngleCmd"] == bow.conversion.numeric_scaled_to_raw

    def refused(*_args: object, **_kwargs: object) -> bytes:
        raise cantools.database.EncodeError("cantools was asked")

    monkeypatch.setattr(can_db.message(PLANE_CMD), "encode", refused)
    plain = {"BowAngleCmd": 1.5, "SternAngleCmd": -2.0, "Mode": 1}
    assert FrameEncoder().encode(PLANE_CMD, plain).arbitration_id == 0x100
    with pytest.raises(CanEncodeError, match="cantools was asked"):
        FrameEncoder().encode(PLANE_CMD, {**plain, "Mode": "HOLD"})


def test_the_layout_unpacks_signed_fields_at_their_edges() -> None:
    """BowAngleCmd is 13 bits signed at 0.01 deg: raw 4095 and -4096 are 40.95 and -40.96."""
    layout = can_db._layout(PLANE_CMD)
    assert layout.unpack((4095).to_bytes(8, "little"))["BowAngleCmd"] == pytest.approx(40.95)
    assert layout.unpack((4096).to_bytes(8, "little"))["BowAngleCmd"] == pytest.approx(-40.96)
    assert layout.unpack((0x1FFF).to_bytes(8, "little"))["BowAngleCmd"] == pytest.approx(-0.01)
    stern = layout.unpack((0x1FFF << 13).to_bytes(8, "little"))
    assert stern["SternAngleCmd"] == pytest.approx(-0.01) and stern["BowAngleCmd"] == 0


def test_received_values_may_round_half_a_step_past_the_range() -> None:
    """Mode of PLANE_CMD: [0, 2] in steps of 1, so [-0.5, 2.5] passes (binary-exact edges)."""
    sig = _own_signal(PLANE_CMD, "Mode")
    low, high = sig.minimum - sig.scale / 2, sig.maximum + sig.scale / 2
    assert (low, high) == (-0.5, 2.5)
    assert can_db.out_of_range(PLANE_CMD, {"Mode": low}) is None
    assert can_db.out_of_range(PLANE_CMD, {"Mode": high}) is None
    assert can_db.out_of_range(PLANE_CMD, {"Mode": 2.5000001}) == (
        "PLANE_CMD.Mode = 2.5 outside the DBC's range"
    )
    assert can_db.out_of_range(PLANE_CMD, {"Mode": -0.75}) == (
        "PLANE_CMD.Mode = -0.75 outside the DBC's range"
    )


def test_a_choice_name_for_a_signal_the_message_lacks_is_refused() -> None:
    text = "PLANE_CMD.Rudder: 'HOLD' is not one of []"
    with pytest.raises(CanEncodeError, match=_exact(text)):
        FrameEncoder().encode(PLANE_CMD, {**PLANE, "Rudder": "HOLD"})


def test_frames_that_are_not_standard_data_frames_are_named() -> None:
    frame = FrameEncoder().encode(PLANE_CMD, PLANE)
    remote = can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8)
    error = can.Message(arbitration_id=0x100, is_extended_id=False, is_error_frame=True)
    validator = FrameValidator([PLANE_CMD])
    for odd in (remote, error):
        with pytest.raises(UnknownFrameError, match=_exact(f"not a standard data frame: {odd}")):
            can_db.decode(odd)
        assert validator.validate(odd) is None
    with pytest.raises(UnknownFrameError, match=_exact("no message with ID 0x555")):
        can_db.decode(_with_data(frame, bytes(frame.data), arbitration_id=0x555))
    assert validator.rejected_total == 0


def test_a_dlc_that_disagrees_with_the_data_is_a_length_error() -> None:
    frame = FrameEncoder().encode(PLANE_CMD, PLANE)
    short_dlc = can.Message(arbitration_id=0x100, data=frame.data, dlc=7, is_extended_id=False)
    text = "PLANE_CMD: 8 data bytes (DLC 7), the DBC says 8"
    with pytest.raises(LengthError, match=_exact(text)):
        can_db.decode(short_dlc)
    assert FrameValidator().validate(short_dlc) == Rejected(PLANE_CMD, RejectReason.LENGTH, text)


def test_a_bad_crc_is_reported_with_the_expected_one() -> None:
    data = bytearray(FrameEncoder().encode(PLANE_CMD, PLANE).data)
    good = _crc8_sae_j1850(b"\x00\x01" + bytes(data[:7]))
    data[7] = good ^ 0x5A
    bad = can.Message(arbitration_id=0x100, data=data, is_extended_id=False)
    text = f"PLANE_CMD: CRC 0x{good ^ 0x5A:02X}, expected 0x{good:02X}"
    with pytest.raises(CrcError, match=_exact(text)):
        can_db.decode(bad)
    assert FrameValidator().validate(bad) == Rejected(PLANE_CMD, RejectReason.CRC, text)


def test_rejections_name_the_message_and_say_why() -> None:
    raw = {"MeasuredAngle": 8191, "Ok": 1}
    assert FrameValidator([BOW_STATUS]).validate(_crafted(BOW_STATUS, raw)) == Rejected(
        BOW_STATUS, RejectReason.RANGE, "BOW_STATUS.MeasuredAngle = 81.91 outside the DBC's range"
    )
    validator = FrameValidator([PLANE_CMD])
    f0, _f1, f2, f3 = _plane_frames(4)
    assert validator.validate(f0) == Accepted(PLANE_CMD, _plane_fields(bytes(f0.data), 0))
    assert validator.validate(f0) == Rejected(
        PLANE_CMD, RejectReason.COUNTER_REPEAT, "counter 0 again"
    )
    assert validator.validate(f2) == Rejected(
        PLANE_CMD, RejectReason.COUNTER_SKIP, "counter 2 after 0"
    )
    # The skip resynchronised on counter 2: it is now the last one, and a repeat.
    assert validator.validate(f2) == Rejected(
        PLANE_CMD, RejectReason.COUNTER_REPEAT, "counter 2 again"
    )
    verdict = validator.validate(f3)
    assert isinstance(verdict, Accepted) and verdict.name == PLANE_CMD


def test_intrusions_are_counted_and_the_last_one_is_described() -> None:
    validator = FrameValidator([PLANE_CMD])
    assert validator.last_intrusion is None and validator.intrusions == 0
    genuine, spoofer = FrameEncoder(), FrameEncoder()
    validator.validate(genuine.encode(PLANE_CMD, PLANE))
    for _ in range(2):  # counter 0 again with other data, twice
        validator.validate(spoofer.encode(PLANE_CMD, {**PLANE, "Mode": 2}))
        spoofer.reset()
    assert validator.intrusions == 2
    assert validator.last_intrusion == "PLANE_CMD: a repeated counter with other data"


def test_resetting_a_message_never_seen_is_harmless_and_an_unknown_one_is_refused() -> None:
    validator = FrameValidator([PLANE_CMD])
    validator.reset(TRIM_CMD)
    validator.reset(PLANE_CMD)
    with pytest.raises(can_db.UnknownMessageError):
        validator.reset("PLANE_COMMAND")


def _plane_fields(data: bytes, counter: int) -> dict[str, object]:
    return {
        "BowAngleCmd": pytest.approx(5.0),
        "SternAngleCmd": pytest.approx(-7.5),
        "Mode": 1,
        "Counter": counter,
        "Mac": int.from_bytes(data[4:7], "little"),
        "Crc": data[7],
    }


def test_a_keyed_validator_accepts_the_genuine_frames_and_names_replays_and_forgeries() -> None:
    genuine, forger = FrameEncoder(KEY), FrameEncoder(SecOcKey(bytes(32)))
    validator = FrameValidator([PLANE_CMD], key=KEY)
    assert validator.authenticating
    f0, f1, f2 = (genuine.encode(PLANE_CMD, PLANE) for _ in range(3))
    assert validator.validate(f0, 0.0) == Accepted(PLANE_CMD, _plane_fields(bytes(f0.data), 0))
    assert validator.validate(f0, 0.01) == Rejected(
        PLANE_CMD, RejectReason.REPLAY, "freshness 0 already accepted"
    )
    assert (validator.intrusions, validator.last_intrusion) == (1, "PLANE_CMD: a replayed frame")
    assert validator.validate(f1, 0.02) == Accepted(PLANE_CMD, _plane_fields(bytes(f1.data), 1))
    forger.encode(PLANE_CMD, PLANE)
    forger.encode(PLANE_CMD, PLANE)
    forged = forger.encode(PLANE_CMD, PLANE)  # freshness 2, a good CRC, another key's MAC
    assert validator.validate(forged, 0.04) == Rejected(
        PLANE_CMD, RejectReason.MAC, "no freshness in the window verifies the MAC"
    )
    assert (validator.intrusions, validator.last_intrusion) == (2, "PLANE_CMD: a MAC failure")
    assert isinstance(validator.validate(f2, 0.06), Accepted)
    validator.reset()  # the freshness survives a reset: f2 stays a replay
    verdict = validator.validate(f2, 0.08)
    assert isinstance(verdict, Rejected) and verdict.reason is RejectReason.REPLAY
    assert validator.rejections == {
        reason: {RejectReason.REPLAY: 2, RejectReason.MAC: 1}.get(reason, 0)
        for reason in RejectReason
    }


def test_the_freshness_window_grows_with_the_time_since_the_last_accepted_frame() -> None:
    """hil.secoc's window: 1 + ceil(4 frames per 20 ms cycle elapsed / 16) epochs of 16
    freshness values past the last accepted one. Freshness 80 (counter 0) is 5 epochs on."""
    encoder = FrameEncoder(KEY)
    sent = [encoder.encode(PLANE_CMD, PLANE) for _ in range(81)]
    soon, later, clockless = (FrameValidator([PLANE_CMD], key=KEY) for _ in range(3))
    for validator in (soon, later, clockless):
        assert isinstance(
            validator.validate(sent[0], None if validator is clockless else 0.0), Accepted
        )
    verdict = soon.validate(sent[80], 0.02)  # 4 frames: 2 epochs, freshness 16 and 32
    assert isinstance(verdict, Rejected) and verdict.reason is RejectReason.MAC
    assert isinstance(later.validate(sent[80], 0.4), Accepted)  # 80 frames: 6 epochs, up to 96
    assert isinstance(clockless.validate(sent[80]), Accepted)  # no clock: the widest window


def test_the_watchdog_states_are_booleans_and_a_nan_time_is_refused() -> None:
    dog = CommandWatchdog(0.1)
    assert dog.timed_out is True
    dog.feed(0.0)
    assert dog.timed_out is False
    with pytest.raises(ValueError, match=_exact("time must be finite, got nan")):
        dog.poll(float("nan"))
