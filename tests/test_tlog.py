"""TlogWriter / read_tlog: record format, exact stamps, durability, damaged tails."""

from __future__ import annotations

import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.mavlink import mavlink, mavutil
from hil.tlog import BATCHED_FLUSH_RECORDS, TlogWriter, read_tlog

WALL_LIKE_USEC = 1_700_000_000_123_457  # an epoch stamp whose float seconds are not exact


def _mav() -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=7, srcComponent=42)


def _messages(n: int) -> list[mavlink.MAVLink_message]:
    """Alternating HEARTBEAT and ATTITUDE with distinct contents."""
    out: list[mavlink.MAVLink_message] = []
    for i in range(n):
        if i % 2 == 0:
            out.append(mavlink.MAVLink_heartbeat_message(12, 3, 0, i, 4, 3))
        else:
            out.append(mavlink.MAVLink_attitude_message(i, 0.0, 0.001 * i, 0.0, 0.0, -0.5 * i, 0.0))
    return out


def _write(path: Path, n: int, stamps: list[int]) -> list[bytes]:
    mav = _mav()
    packets = []
    with TlogWriter(path) as log:
        for msg, stamp in zip(_messages(n), stamps, strict=True):
            log.write_messages(mav, [msg], stamp)
            packets.append(bytes(msg.get_msgbuf()))
    return packets


def test_records_are_stamp_then_packet_and_read_back_exactly(tmp_path: Path) -> None:
    path = tmp_path / "a.tlog"
    stamps = [0, 1, 20_000, 1_000_001, WALL_LIKE_USEC, WALL_LIKE_USEC + 3]
    packets = _write(path, len(stamps), stamps)

    raw = path.read_bytes()
    assert len(raw) == sum(8 + len(p) for p in packets)
    assert struct.unpack(">Q", raw[:8])[0] == 0
    assert raw[8 : 8 + len(packets[0])] == packets[0]

    result = read_tlog(path)
    records = list(result)
    assert [round(t * 1e6) for t, _ in records] == stamps
    assert [m.get_type() for _, m in records] == ["HEARTBEAT", "ATTITUDE"] * 3
    assert [bytes(m.get_msgbuf()) for _, m in records] == packets
    assert records[3][1].pitch == pytest.approx(0.003, rel=1e-6)
    assert records[3][1].pitchspeed == -1.5
    assert records[4][1].custom_mode == 4
    assert [m.get_seq() for _, m in records] == list(range(6))
    assert {(m.get_srcSystem(), m.get_srcComponent()) for _, m in records} == {(7, 42)}
    assert not result.truncated
    assert result.stopped_at_byte == len(raw)
    assert result.bad_records == 0


def test_pymavlinks_own_reader_reads_the_log(tmp_path: Path) -> None:
    """What mavlogdump/MAVExplorer use: mavutil.mavlink_connection(path)."""
    path = tmp_path / "b.tlog"
    stamps = [WALL_LIKE_USEC + 1000 * i for i in range(5)]
    packets = _write(path, 5, stamps)
    conn = mavutil.mavlink_connection(str(path))
    try:
        got = []
        while (msg := conn.recv_match()) is not None:
            got.append(msg)
    finally:
        conn.close()
    assert [bytes(m.get_msgbuf()) for m in got] == packets
    assert [m._timestamp for m in got] == pytest.approx([s / 1e6 for s in stamps], abs=1e-6)


def test_default_stamp_is_wall_time_and_clock_is_pluggable(tmp_path: Path) -> None:
    mav = _mav()
    before = time.time_ns() // 1000
    with TlogWriter(tmp_path / "wall.tlog") as log:
        log.write_messages(mav, _messages(1))
    after = time.time_ns() // 1000
    ((t, _),) = list(read_tlog(tmp_path / "wall.tlog"))
    assert before <= round(t * 1e6) <= after

    sim_usec = iter([5_000, 25_000])
    with TlogWriter(tmp_path / "sim.tlog", clock_usec=lambda: next(sim_usec)) as log:
        log.write_messages(mav, _messages(2))
    assert [round(t * 1e6) for t, _ in read_tlog(tmp_path / "sim.tlog")] == [5_000, 25_000]


@pytest.mark.parametrize("cut", [1, 5, 8, 12, 20])
def test_truncated_tail_is_read_up_to_the_damage(tmp_path: Path, cut: int) -> None:
    path = tmp_path / "cut.tlog"
    stamps = list(range(0, 7_000, 1_000))
    packets = _write(path, len(stamps), stamps)
    raw = path.read_bytes()
    intact = len(raw) - (8 + len(packets[-1]))
    path.write_bytes(raw[: intact + cut])

    result = read_tlog(path)
    records = list(result)
    assert [bytes(m.get_msgbuf()) for _, m in records] == packets[:-1]
    assert result.truncated
    assert result.stopped_at_byte == intact
    assert result.size_bytes == intact + cut


def test_truncated_record_that_is_the_first_of_its_type(tmp_path: Path) -> None:
    """pymavlink's memory-mapped reader fails on this log; read_tlog does not."""
    path = tmp_path / "first.tlog"
    packets = _write(path, 2, [0, 1])  # HEARTBEAT, then the only ATTITUDE
    raw = path.read_bytes()
    path.write_bytes(raw[: 8 + len(packets[0]) + 8 + 10])
    result = read_tlog(path)
    assert [m.get_type() for _, m in result] == ["HEARTBEAT"]
    assert result.truncated
    assert result.stopped_at_byte == 8 + len(packets[0])


def test_damaged_record_in_the_middle_is_skipped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "crc.tlog"
    packets = _write(path, 5, [10, 20, 30, 40, 50])
    raw = bytearray(path.read_bytes())
    crc_at = sum(8 + len(p) for p in packets[:3]) - 1  # last CRC byte of record 3
    raw[crc_at] ^= 0xFF
    path.write_bytes(bytes(raw))
    result = read_tlog(path)
    records = list(result)
    assert [round(t * 1e6) for t, _ in records] == [10, 20, 40, 50]
    assert result.bad_records == 1
    assert not result.truncated


@settings(max_examples=40, deadline=None)
@given(flips=st.lists(st.tuples(st.integers(0, 10**6), st.integers(1, 255)), max_size=4))
def test_reader_reads_what_pymavlinks_reader_reads_damage_and_all(
    tmp_path_factory: pytest.TempPathFactory, flips: list[tuple[int, int]]
) -> None:
    """read_tlog drops mavfile's live-link bookkeeping, nothing of mavlogfile's parsing:
    on any damage (bytes flipped anywhere) it yields the messages that
    mavutil.mavlogfile yields."""
    path = tmp_path_factory.mktemp("flip") / "f.tlog"
    _write(path, 12, [1000 * i for i in range(12)])
    raw = bytearray(path.read_bytes())
    for at, mask in flips:
        raw[at % len(raw)] ^= mask
    path.write_bytes(bytes(raw))
    conn = mavutil.mavlogfile(str(path))
    theirs = []
    while (msg := conn.recv_msg()) is not None:
        if msg.get_type() != "BAD_DATA":
            theirs.append(bytes(msg.get_msgbuf()))
    conn.close()
    assert [bytes(m.get_msgbuf()) for m in read_tlog(path).messages()] == theirs


def test_empty_log(tmp_path: Path) -> None:
    path = tmp_path / "empty.tlog"
    TlogWriter(path).close()
    result = read_tlog(path)
    assert list(result) == []
    assert not result.truncated


@pytest.mark.parametrize("batch", [1, 10])  # a record per call, and a tick's records per call
def test_what_a_call_wrote_reaches_the_os_before_a_crash(tmp_path: Path, batch: int) -> None:
    """A child process writes 20 calls of ``batch`` records each and dies without closing;
    nothing written is lost (one flush per call: durability at call granularity)."""
    path = tmp_path / "crash.tlog"
    script = (
        "import os, sys\n"
        "from hil.mavlink import mavlink\n"
        "from hil.tlog import TlogWriter\n"
        "mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)\n"
        "log = TlogWriter(sys.argv[1])\n"
        "for call in range(20):\n"
        f"    records = [mavlink.MAVLink_heartbeat_message(12, 3, 0, {batch} * call + i, 4, 3)\n"
        f"               for i in range({batch})]\n"
        "    log.write_messages(mav, records, 20_000 * call)\n"
        "os._exit(3)\n"
    )
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-c", script, str(path)], cwd=root, timeout=60, check=False
    )
    assert done.returncode == 3
    result = read_tlog(path)
    records = list(result)
    n = 20 * batch
    assert not result.truncated
    assert [m.custom_mode for _, m in records] == list(range(n))
    assert [round(t * 1e6) for t, _ in records] == [20_000 * (i // batch) for i in range(n)]
    assert [m.get_seq() for _, m in records] == [i % 256 for i in range(n)]


def test_a_message_that_cannot_be_packed_writes_nothing_of_its_batch(tmp_path: Path) -> None:
    path = tmp_path / "bad_batch.tlog"
    mav = _mav()
    with TlogWriter(path) as log:
        log.write_messages(mav, _messages(2), 0)
        broken = mavlink.MAVLink_heartbeat_message(12, 3, 0, "not a number", 4, 3)  # type: ignore[arg-type]
        with pytest.raises(struct.error):
            log.write_messages(mav, [*_messages(1), broken], 1)
        assert log.records == 2
    assert [round(t * 1e6) for t, _ in read_tlog(path)] == [0, 0]


def test_batched_flushing_policy(tmp_path: Path) -> None:
    path = tmp_path / "batch.tlog"
    mav = _mav()
    log = TlogWriter(path, flush_every_records=3, flush_interval_s=3600.0)
    try:
        log.write_messages(mav, _messages(2), 0)
        assert path.stat().st_size == 0
        log.write_messages(mav, _messages(1), 0)
        on_disk = path.stat().st_size
        assert on_disk > 0
        log.write_messages(mav, _messages(1), 0)
        assert path.stat().st_size == on_disk
    finally:
        log.close()
    assert len(list(read_tlog(path))) == 4


def test_a_lockstep_log_flushes_on_its_interval_and_holds_the_same_bytes(tmp_path: Path) -> None:
    """BATCHED_FLUSH_RECORDS (a lockstep run's logs): a tick's records stay in the writer
    until the interval passes or the log closes, and the file is the one a writer that
    flushes every call gives."""
    per_call, batched = tmp_path / "per_call.tlog", tmp_path / "batched.tlog"
    ticks = [_messages(10) for _ in range(3)]
    with TlogWriter(per_call) as log:
        mav = _mav()
        for k, tick in enumerate(ticks):
            log.write_messages(mav, tick, k)
    log = TlogWriter(batched, flush_every_records=BATCHED_FLUSH_RECORDS, flush_interval_s=3600.0)
    try:
        mav = _mav()
        for k, tick in enumerate(ticks):
            log.write_messages(mav, tick, k)
            assert batched.stat().st_size == 0
    finally:
        log.close()
    assert batched.read_bytes() == per_call.read_bytes()
    assert len(list(read_tlog(batched))) == 30


def test_bad_input_is_refused(tmp_path: Path) -> None:
    with TlogWriter(tmp_path / "bad.tlog") as log:
        unpacked = mavlink.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3)
        with pytest.raises(ValueError, match="packed"):
            log.write(unpacked, 0)
        with pytest.raises(ValueError, match="packed"):
            log.write(b"", 0)
        packed = _mav()
        unpacked.pack(packed)
        for stamp in (-1, 2**64, 1.5, True):
            with pytest.raises(ValueError, match="time_usec"):
                log.write(unpacked, stamp)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="closed"):
        log.write(unpacked, 0)
    with pytest.raises(ValueError, match="flush_every_records"):
        TlogWriter(tmp_path / "x.tlog", flush_every_records=0)
    with pytest.raises(ValueError, match="flush_interval_s"):
        TlogWriter(tmp_path / "y.tlog", flush_interval_s=float("nan"))
    with pytest.raises(ValueError, match="not found"):
        read_tlog(tmp_path / "missing.tlog")
