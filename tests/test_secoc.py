"""SecOC-style CAN authentication (hil.secoc) and the keyed codec of hil.can_db."""

from __future__ import annotations

import hmac
import os
import stat
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil import can_db
from hil.can_db import (
    BOW_STATUS,
    DATABASE,
    PLANE_CMD,
    Accepted,
    FrameEncoder,
    FrameValidator,
    Rejected,
    RejectReason,
)
from hil.secoc import (
    FV_EPOCH,
    MAX_EPOCHS,
    FreshnessVerifier,
    KeyFileError,
    SecOcKey,
    Verdict,
    candidate,
    generate_key,
    load_key,
    window_epochs,
    write_key_file,
)

KEY = SecOcKey(bytes(range(32)))
PLANE = {"BowAngleCmd": 5.0, "SternAngleCmd": -7.5, "Mode": "POSITION"}
CYCLE_S = can_db.cycle_time_s(PLANE_CMD)
PROTECTED_IDS = [m.frame_id for m in DATABASE.messages if can_db.is_protected(m.name)]


# --- the MAC and the key ------------------------------------------------------------------


def test_mac_is_truncated_hmac_sha256_over_id_data_and_full_freshness() -> None:
    authentic = bytes([1, 2, 3, 4])
    expected = hmac.digest(
        bytes(range(32)),
        bytes([0x00, 0x01]) + authentic + (0x1234).to_bytes(8, "big"),
        "sha256",
    )[:3]
    assert KEY.mac(0x100, authentic, 0x1234) == expected
    # Every input matters: the ID, the data, the freshness beyond its transmitted LSBs.
    assert KEY.mac(0x101, authentic, 0x1234) != expected
    assert KEY.mac(0x100, bytes([1, 2, 3, 5]), 0x1234) != expected
    assert KEY.mac(0x100, authentic, 0x1234 + FV_EPOCH) != expected
    assert SecOcKey(bytes(32)).mac(0x100, authentic, 0x1234) != expected


def test_the_key_never_shows_in_repr_or_str() -> None:
    key = generate_key()
    for text in (repr(key), str(key), f"{key}", repr([key])):
        assert "secret" in text and key._key.hex() not in text


def test_key_file_round_trip_mode_0600(tmp_path: Path) -> None:
    path = write_key_file(tmp_path / "can.key")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    key = load_key(path)
    assert key._key == bytes.fromhex(path.read_text())
    os.chmod(path, 0o644)
    write_key_file(path)  # a new key, and the mode made 0600 again
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_key(path)._key != key._key


@pytest.mark.parametrize(
    ("content", "mode", "match"),
    [
        ("ab" * 32, 0o640, "mode 0640 lets others read it"),
        ("ab" * 31, 0o600, "not 32 bytes of hex"),
        ("zz" * 32, 0o600, "not 32 bytes of hex"),
        (None, 0o600, "cannot read it"),
    ],
)
def test_bad_key_files_give_one_line_errors_naming_the_file_not_the_key(
    tmp_path: Path, content: str | None, mode: int, match: str
) -> None:
    path = tmp_path / "can.key"
    if content is not None:
        path.write_text(content)
        os.chmod(path, mode)
    with pytest.raises(KeyFileError, match=match) as info:
        load_key(path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message
    assert content is None or content not in message


# --- freshness ------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(last=st.none() | st.integers(0, 2**40), lsb=st.integers(0, FV_EPOCH - 1))
def test_candidate_is_the_smallest_newer_freshness_with_those_lsbs(
    last: int | None, lsb: int
) -> None:
    fv = candidate(last, lsb)
    floor = 0 if last is None else last + 1
    assert fv % FV_EPOCH == lsb and floor <= fv < floor + FV_EPOCH


def test_window_grows_with_the_time_since_the_last_frame_and_is_bounded() -> None:
    assert window_epochs(0.0, CYCLE_S) == 1
    assert window_epochs(CYCLE_S, CYCLE_S) == 2  # one cycle: margin for a faster sender
    assert window_epochs(1.0, CYCLE_S) == 1 + 13  # 50 cycles * 4 / 16 frames per epoch
    assert window_epochs(1e6, CYCLE_S) == MAX_EPOCHS
    assert window_epochs(None, CYCLE_S) == MAX_EPOCHS  # nothing accepted yet


def _frames(encoder: FrameEncoder, n: int) -> list[can.Message]:
    return [encoder.encode(PLANE_CMD, PLANE) for _ in range(n)]


def test_keyed_frames_are_accepted_in_order_and_across_lost_ones() -> None:
    sent = _frames(FrameEncoder(KEY), 300)
    validator = FrameValidator([PLANE_CMD], KEY)
    t = 0.0
    for k, frame in enumerate(sent):
        t += CYCLE_S
        if k % 40 < 25:  # 15 of every 40 lost: beyond the 4-bit counter's reach
            assert isinstance(validator.validate(frame, t), Accepted), k
    assert validator.rejected_total == 0 and validator.intrusions == 0


def test_a_receiver_started_late_finds_the_freshness() -> None:
    sent = _frames(FrameEncoder(KEY), 2000)  # the sender ran 40 s before the receiver
    validator = FrameValidator([PLANE_CMD], KEY)
    assert isinstance(validator.validate(sent[1999], 0.0), Accepted)


def test_replays_are_rejected_whenever_they_come() -> None:
    sent = _frames(FrameEncoder(KEY), 40)
    validator = FrameValidator([PLANE_CMD], KEY)
    for k in range(30):
        validator.validate(sent[k], k * CYCLE_S)
    for old in (29, 28, 20, 14):  # the last one, older ones, one from another epoch
        verdict = validator.validate(sent[old], 30 * CYCLE_S)
        assert isinstance(verdict, Rejected) and verdict.reason is RejectReason.REPLAY, old
    validator.reset()  # a command timeout forgets the E2E counter, never the freshness
    verdict = validator.validate(sent[29], 100.0)
    assert isinstance(verdict, Rejected) and verdict.reason is RejectReason.REPLAY
    verdict = validator.validate(sent[3], 100.0)  # beyond the one epoch classified as replay
    assert isinstance(verdict, Rejected) and verdict.reason in (
        RejectReason.REPLAY,
        RejectReason.MAC,
    )
    assert isinstance(validator.validate(sent[35], 100.0), Accepted)
    assert validator.intrusions == 6


def test_frames_without_the_key_or_with_another_key_are_rejected_as_mac_failures() -> None:
    validator = FrameValidator([PLANE_CMD], KEY)
    for encoder in (FrameEncoder(), FrameEncoder(generate_key())):
        for frame in _frames(encoder, 5):
            verdict = validator.validate(frame, 0.0)
            assert isinstance(verdict, Rejected) and verdict.reason is RejectReason.MAC
    assert validator.intrusions == 10 and validator.rejections[RejectReason.MAC] == 10


def test_keyless_receivers_still_read_keyed_frames() -> None:
    """The rule for a bus without SecOC (docs/can_security.md): a receiver without a key
    checks the E2E protection only, so loggers and cantools read a secured bus."""
    validator = FrameValidator([PLANE_CMD])
    assert all(isinstance(validator.validate(f), Accepted) for f in _frames(FrameEncoder(KEY), 20))


def test_verifier_counts_freshness_from_the_authentic_frames_only() -> None:
    verifier = FreshnessVerifier(CYCLE_S)
    authentic = bytes(4)
    assert verifier.verify(KEY, 0x100, authentic, 5, b"\x00\x00\x00", 0.0).verdict is Verdict.MAC
    assert verifier.last is None
    mac = KEY.mac(0x100, authentic, 5)
    assert verifier.verify(KEY, 0x100, authentic, 5, mac, 0.0).freshness == 5
    assert verifier.verify(KEY, 0x100, authentic, 5, mac, 0.1).verdict is Verdict.REPLAY
    assert verifier.last == 5


# --- fuzzing the keyed validator -------------------------------------------------------


@settings(max_examples=500, deadline=None)
@given(
    can_id=st.sampled_from([*PROTECTED_IDS, 0x000, 0x7FF]),
    payload=st.binary(min_size=0, max_size=8),
    good_crc=st.booleans(),
    extended=st.booleans(),
    now_s=st.none() | st.floats(-1e9, 1e9),
)
def test_generated_frames_never_raise_and_are_never_accepted_without_the_key(
    can_id: int, payload: bytes, good_crc: bool, extended: bool, now_s: float | None
) -> None:
    data = bytearray(payload)
    if good_crc and data:  # the CRC is no secret: a forger computes it
        data[-1] = can_db.e2e_crc(can_id, bytes(data[:-1]))
    frame = can.Message(arbitration_id=can_id, data=data, is_extended_id=extended)
    validator = FrameValidator(key=generate_key())
    verdict = validator.validate(frame, now_s)
    assert not isinstance(verdict, Accepted)
    if isinstance(verdict, Rejected) and verdict.reason is RejectReason.MAC:
        assert validator.intrusions == 1


@settings(max_examples=200, deadline=None)
@given(flip=st.integers(0, 8 * 7 - 1))
def test_any_flipped_bit_of_an_authentic_frame_is_caught(flip: int) -> None:
    """A flipped bit with the CRC recomputed (a forger's edit): the MAC catches it."""
    encoder = FrameEncoder(KEY)
    validator = FrameValidator([BOW_STATUS], KEY)
    values = {
        "MeasuredAngle": 3.0, "Ok": 1, "Jammed": 0, "OverLimit": 0, "CmdTimeoutFailsafe": 0,
        "AwaitingCmd": 0, "BusIntrusion": 0, "RejectedFrames": 0,
    }  # fmt: skip
    assert isinstance(validator.validate(encoder.encode(BOW_STATUS, values), 0.0), Accepted)
    data = bytearray(encoder.encode(BOW_STATUS, values).data)
    data[flip // 8] ^= 1 << (flip % 8)
    data[-1] = can_db.e2e_crc(can_db.BOW_STATUS_ID, bytes(data[:-1]))
    edited = can.Message(arbitration_id=can_db.BOW_STATUS_ID, data=data, is_extended_id=False)
    verdict = validator.validate(edited, CYCLE_S)
    assert isinstance(verdict, Rejected) and verdict.reason in (
        RejectReason.MAC,
        RejectReason.RANGE,
    )
