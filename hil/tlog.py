"""Telemetry logs (.tlog) as MAVProxy, QGroundControl, mavlogdump and MAVExplorer read them.

A record is an 8-byte big-endian stamp in microseconds followed by one raw
MAVLink packet. ``TlogWriter`` stamps each record with the time the caller
gives, else its clock: wall time (microseconds since the epoch) by default, or in
lockstep runs the run's wall-clock start plus the simulation clock, so that their
logs are deterministic and share the time base of the run's other logs.

Durability: records are flushed to the operating system once
``flush_every_records`` records (default 1) are waiting, or when
``flush_interval_s`` has passed since the last flush, checked at the end of each
call (so with batching, records written just before an idle spell wait for the
next call or ``close``). ``write`` writes one record; ``write_messages`` writes a
batch (the simulator's truth records of one tick) with one write call and at
most one flush at its end, so the truth log costs one flush per tick, not one
per record. With the default, every record has reached the operating system
when the call that wrote it returns: a record per ``write``, a whole tick per
``write_messages``. A crash during a call can lose that call's records, never an
earlier call's. Lockstep runs batch more (``BATCHED_FLUSH_RECORDS``): the same records,
fewer write calls.
What was flushed survives a crash of the process (not of the machine: there is
no fsync). A crash can cut the last record short; ``read_tlog`` reads up to the
damage and says where it stopped.

``read_tlog`` parses with pymavlink's sequential tlog reader
(``mavutil.mavlogfile``, what ``mavutil.mavlink_connection(path)`` opens apart
from its memory-mapped index, ``mavmmaplog``, which raises AttributeError on a
log whose truncated last record is the first of its message type), without the
bookkeeping its base class keeps for a live link (``_LogFile``). Stamps are read
from the file itself, so they are exact to the microsecond.
"""

from __future__ import annotations

import math
import os
import struct
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Final, NamedTuple

from hil.mavlink import mavlink, mavutil, pack_message

_STAMP: Final = struct.Struct(">Q")
#: ``flush_every_records`` of a lockstep run's logs: they are read once the run is over, so
#: they flush on ``flush_interval_s`` (or a full buffer) rather than at every tick's records,
#: which cost each process a write call per tick on the lockstep path. A crash of the
#: process can lose the records of the last interval (0.5 s of wall time by default).
BATCHED_FLUSH_RECORDS: Final = 1 << 16
_MAX_STAMP_USEC: Final = 2**64 - 1


def wall_clock_usec() -> int:
    """Microseconds since the Unix epoch."""
    return time.time_ns() // 1000


def _check_stamp(time_usec: int) -> int:
    if isinstance(time_usec, bool) or not isinstance(time_usec, int):
        raise ValueError(f"time_usec must be an integer (microseconds), got {time_usec!r}")
    if not 0 <= time_usec <= _MAX_STAMP_USEC:
        raise ValueError(f"time_usec must be in 0..2**64-1, got {time_usec}")
    return time_usec


class TlogWriter:
    """.tlog writer (replaces an existing file); a context manager that flushes and closes."""

    def __init__(
        self,
        path: str | Path,
        *,
        clock_usec: Callable[[], int] = wall_clock_usec,
        flush_every_records: int = 1,
        flush_interval_s: float = 0.5,
    ) -> None:
        if isinstance(flush_every_records, bool) or not (
            isinstance(flush_every_records, int) and flush_every_records >= 1
        ):
            raise ValueError(
                f"flush_every_records must be a positive integer, got {flush_every_records!r}"
            )
        if not (math.isfinite(flush_interval_s) and flush_interval_s >= 0.0):
            raise ValueError(
                f"flush_interval_s must be finite and non-negative, got {flush_interval_s!r}"
            )
        self.path = Path(path)
        self._clock = clock_usec
        self._flush_every = flush_every_records
        self._flush_interval_s = flush_interval_s
        self._file = self.path.open("wb")
        self._unflushed = 0
        self._last_flush = time.monotonic()
        self.records = 0

    @property
    def closed(self) -> bool:
        return self._file.closed

    def write(
        self, packet: mavlink.MAVLink_message | bytes | bytearray, time_usec: int | None = None
    ) -> None:
        """Write one record: a packed message (``get_msgbuf()``) or raw packet bytes."""
        self.write_records([packet], time_usec)

    def write_messages(
        self,
        mav: mavlink.MAVLink,
        messages: Iterable[mavlink.MAVLink_message],
        time_usec: int | None = None,
    ) -> None:
        """Pack ``messages`` with ``mav`` (its ids and sequence) and write them as one batch.

        For messages that are logged without being sent (the simulator's truth).
        All are stamped ``time_usec`` (None: the clock, read per record). A message
        that fails to pack raises before any record of the call is written.
        """
        packets: list[mavlink.MAVLink_message | bytes | bytearray] = []
        for msg in messages:
            packets.append(pack_message(mav, msg)[0])  # msg.pack(mav), byte for byte
            # What MAVLink.send does after packing, so the log's sequence numbers run on.
            mav.seq = (mav.seq + 1) % 256
        self.write_records(packets, time_usec)

    def write_records(
        self, packets: list[mavlink.MAVLink_message | bytes | bytearray], time_usec: int | None
    ) -> None:
        """Write ``packets`` (packed messages or raw packet bytes) as one batch: checked
        first, then one write call, then a flush if the policy says so."""
        if self._file.closed:
            raise ValueError(f"{self.path}: TlogWriter is closed")
        records = []
        for packet in packets:
            buf = packet.get_msgbuf() if isinstance(packet, mavlink.MAVLink_message) else packet
            if not isinstance(buf, bytes | bytearray) or not buf:
                raise ValueError(
                    "packet must be a packed MAVLink message (sent, received, or packed with "
                    f"msg.pack(mav)) or non-empty bytes, got {packet!r}"
                )
            stamp = _check_stamp(self._clock() if time_usec is None else time_usec)
            records.append(_STAMP.pack(stamp) + bytes(buf))
        # One write call per batch: a crash cuts at most the last record short.
        self._file.write(b"".join(records))
        self.records += len(records)
        self._unflushed += len(records)
        now = time.monotonic()
        if self._unflushed >= self._flush_every or now - self._last_flush >= self._flush_interval_s:
            self.flush()

    def flush(self) -> None:
        self._file.flush()
        self._unflushed = 0
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if not self._file.closed:
            self.flush()
            self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class _LogFile(mavutil.mavlogfile):
    """``mavutil.mavlogfile`` without what ``mavfile.post_message`` keeps for a live link
    (a copy of the last message of each type and system, packet-loss counts, the
    uptime), which a reader of whole logs does not use and which was a third of the
    read: 7.4-7.8 -> 4.7-4.9 s (3 runs each) for the 300 000 records of a 600 s truth
    log. What ``mavlogfile`` itself keeps stays: the state its timestamp
    resynchronisation after a damaged record reads (``pre_message``)."""

    def post_message(self, msg: mavlink.MAVLink_message) -> None:
        msg._timestamp = self._timestamp
        msg._link = self._link
        self._last_message = msg
        if msg.get_type() != "BAD_DATA":
            self._last_timestamp = msg._timestamp


class TlogRecord(NamedTuple):
    timestamp_s: float
    message: mavlink.MAVLink_message


class TlogReadResult:
    """The records of a .tlog; iterating yields ``TlogRecord(timestamp_s, message)``.

    After (or during) an iteration: ``stopped_at_byte`` is the end of the last
    good record, ``size_bytes`` the file's size, ``truncated`` whether bytes
    after the last good record could not be read as one (a damaged tail), and
    ``bad_records`` how many damaged packets were skipped on the way.
    ``timestamp_s`` is ``stamp_usec / 1e6``; ``round(timestamp_s * 1e6)`` gives the
    stamp back exactly for stamps below 2**52 us (the year 2112 as wall time).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"tlog not found: {self.path}")
        self.stopped_at_byte = 0
        self.size_bytes = self.path.stat().st_size
        self.bad_records = 0

    @property
    def truncated(self) -> bool:
        return self.stopped_at_byte < self.size_bytes

    def __iter__(self) -> Iterator[TlogRecord]:
        self.stopped_at_byte = 0
        self.bad_records = 0
        self.size_bytes = self.path.stat().st_size
        if self.size_bytes == 0:
            return
        conn = _LogFile(str(self.path))
        try:
            while (msg := conn.recv_msg()) is not None:
                if msg.get_type() == "BAD_DATA":
                    self.bad_records += 1
                    continue
                end = conn.f.tell()
                start = end - len(msg.get_msgbuf()) - _STAMP.size
                (stamp,) = _STAMP.unpack(os.pread(conn.f.fileno(), _STAMP.size, start))
                self.stopped_at_byte = end
                yield TlogRecord(stamp / 1e6, msg)
        finally:
            conn.close()

    def messages(self) -> list[mavlink.MAVLink_message]:
        """All good messages, in order (reads the whole file)."""
        return [record.message for record in self]


def read_tlog(path: str | Path) -> TlogReadResult:
    """The records of the .tlog at ``path`` (see ``TlogReadResult``)."""
    return TlogReadResult(path)
