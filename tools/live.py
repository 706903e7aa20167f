"""A live rerun tap on a HIL run: the same entities and "sim_time" timeline as the offline
recording (tools.rrd), streamed while the run goes on.

Three sources, each mapped onto the simulation clock as ``tools.telemetry`` says:

- the vehicle's GCS stream (``on_mavlink``, fed by the runner's ground station):
  ``telemetry.gcs_points`` and STATUSTEXT events, timed by ``telemetry.GcsClock``
  with the monotonic wall clock as the record stamp (exact for messages with
  ``time_boot_ms``, within a message period for the others);
- the CAN bus (``on_can``, a python-can listener on a bus client of the tap's own,
  ``listen_can``): ``telemetry.can_points``, at the frame's stamp (the sender's,
  on the run's log time base) minus the offset of the latest truth tick (record
  stamp - sample time, as ``telemetry.ClockMap`` maps the offline log: constant
  in lockstep). Frames that come before the first truth tick wait for it;
- the plant's truth .tlog (``poll_truth``), tailed as it grows: only complete
  records are read, decoded with ``hil.sensor_link.decode_truth`` one tick at a
  time, timed by HIL_STATE_QUATERNION ``time_usec``.

Sinks (``open_stream``): a file (``save``: no viewer), a viewer the user runs
(``connect``: loopback URLs only), or a spawned viewer (``spawn``: needs a display;
its server is bound to 127.0.0.1). The default blueprint goes with the sink.

The 3D scene (hull, planes and sea surface, as tools.rrd draws it) is logged live too,
a frame as soon as its truth tick is in. Not streamed live (the offline recording has
them): the plane-limit lines, and the y ranges that keep the legends off the data.
"""

from __future__ import annotations

import logging
import os
import socket
import sys
import threading
import time
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any, Final, Literal
from urllib.parse import urlsplit

import can
import numpy as np
import rerun as rr

from hil.can_db import FrameError, decode
from hil.can_transport import BusPoller, CanConfig, close_bus, open_bus
from hil.mavlink import mavlink
from hil.net import is_loopback, url_port
from hil.sensor_link import decode_truth
from tools import scene
from tools import telemetry as tm
from tools.rrd import (
    APPLICATION_ID,
    TIMELINE,
    blueprint,
    frame_ticks,
    send_hull,
    send_scene,
)
from vehicles import DEFAULT_VEHICLE, Vehicle, load_vehicle

_log = logging.getLogger(__name__)

#: 3D frames per second of simulated time (as tools.rrd draws them by default).
SCENE_HZ = 5.0

SinkKind = Literal["save", "connect", "spawn"]
#: Port rerun's viewer listens on by default (rr.spawn's).
VIEWER_PORT: Final = 9876
_STAMP_BYTES: Final = 8
_V1_HEADER: Final = 6
_V2_HEADER: Final = 10
_CRC_BYTES: Final = 2


#: How long a viewer or server given to ``connect`` has to answer (connect, then its
#: first HTTP/2 bytes), and how long ``LiveTap.close`` waits for the stream to drain, s.
ANSWER_TIMEOUT_S: Final = 3.0
CLOSE_TIMEOUT_S: Final = 10.0
#: The HTTP/2 client connection preface and an empty SETTINGS frame (RFC 9113 3.4, 6.5):
#: a gRPC server answers them with its own SETTINGS frame.
_HTTP2_PREFACE: Final = (
    b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
)


class LiveSinkError(ValueError):
    """A rerun sink that cannot be used (a non-loopback URL, no display to spawn on)."""


class RerunNotAnsweringError(LiveSinkError):
    """The viewer or server at a ``connect`` URL did not answer within ANSWER_TIMEOUT_S."""


def check_connect_url(url: str) -> str:
    """``url`` as ``rerun+http://<loopback>:PORT/proxy`` exactly (no user, query, fragment
    or backslash, which rerun's own parser reads otherwise); else LiveSinkError."""
    parts = urlsplit(url)
    port = url_port(parts)
    exact = (
        parts.scheme == "rerun+http"
        and parts.hostname is not None
        and port is not None
        and parts.path == "/proxy"
        and not (parts.query or parts.fragment or parts.username or parts.password)
        and "\\" not in url
    )
    if not exact:
        raise LiveSinkError(f"expected rerun+http://127.0.0.1:PORT/proxy, got {url!r}")
    if not is_loopback(parts.hostname):
        raise LiveSinkError(
            f"refusing to stream to {parts.hostname!r}: only loopback viewers "
            "(127.0.0.1, localhost) are allowed"
        )
    return url


def check_answers(url: str, timeout_s: float = ANSWER_TIMEOUT_S) -> None:
    """RerunNotAnsweringError unless the server at ``url`` (checked) accepts a connection
    and answers an HTTP/2 preface within ``timeout_s``: rerun's client would otherwise
    wait for it without end when the run closes the stream."""
    parts = urlsplit(check_connect_url(url))
    address = (parts.hostname or "", url_port(parts) or 0)
    try:
        with socket.create_connection(address, timeout=timeout_s) as conn:
            conn.settimeout(timeout_s)
            conn.sendall(_HTTP2_PREFACE)
            if not conn.recv(1):
                raise OSError("it closed the connection")
    except OSError as exc:
        raise RerunNotAnsweringError(
            f"no rerun viewer or server answered at {url} within {timeout_s:g} s ({exc})"
        ) from None


def open_stream(kind: SinkKind, target: str | Path | None = None) -> rr.RecordingStream:
    """A recording stream with the default blueprint, sent to one sink.

    ``save``: ``target`` is the .rrd path; ``connect``: ``target`` is the viewer's
    URL (``check_connect_url``); ``spawn``: a viewer on 127.0.0.1:VIEWER_PORT (rerun's
    rr.spawn, with its server bound to loopback rather than rerun's default of every interface).
    """
    rec = rr.RecordingStream(APPLICATION_ID, send_properties=False)
    if kind == "save":
        if target is None or Path(target).suffix != ".rrd":
            raise LiveSinkError(f"a rerun recording must be a .rrd file, got {target!r}")
        rec.save(target, default_blueprint=blueprint())
    elif kind == "connect":
        url = str(target)
        check_answers(url)
        try:
            rec.connect_grpc(url, default_blueprint=blueprint())
        except RuntimeError as exc:  # rerun's own URL parser, after ours
            raise LiveSinkError(f"rerun cannot connect to {url!r}: {exc}") from None
    elif kind == "spawn":
        if sys.platform.startswith("linux") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        ):
            raise LiveSinkError(
                "no display to spawn a rerun viewer on (DISPLAY, WAYLAND_DISPLAY unset): "
                "use --rerun-save FILE.rrd or --rerun-connect"
            )
        import rerun_bindings

        # rr.spawn's own call, plus --bind: the viewer's server would listen on every interface.
        rerun_bindings.spawn(
            port=VIEWER_PORT,
            extra_args=["--bind", "127.0.0.1"],
            extra_env=[("RERUN_APP_ONLY", "true")],
        )
        rec.connect_grpc(
            f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy", default_blueprint=blueprint()
        )
    else:
        raise LiveSinkError(f"sink must be save, connect or spawn, got {kind!r}")
    return rec


def tlog_record_length(buf: bytes | bytearray, start: int) -> int | None:
    """Length (stamp included) of the .tlog record at ``buf[start:]``, or None if the bytes
    there do not hold its header yet. Raises ValueError on a bad MAVLink start byte."""
    head = start + _STAMP_BYTES
    if len(buf) < head + _V2_HEADER:
        return None
    magic, payload = buf[head], buf[head + 1]
    if magic == mavlink.PROTOCOL_MARKER_V1:
        return _STAMP_BYTES + _V1_HEADER + payload + _CRC_BYTES
    if magic == mavlink.PROTOCOL_MARKER_V2:
        signed = buf[head + 2] & mavlink.MAVLINK_IFLAG_SIGNED
        signature = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0
        return _STAMP_BYTES + _V2_HEADER + payload + _CRC_BYTES + signature
    raise ValueError(f"not a MAVLink packet at byte {head}: start byte {magic:#04x}")


class TlogTail:
    """The complete records appended to a growing .tlog since the last ``read``.

    A record cut short (the writer has not written all of it yet) waits for the
    next ``read``. Damaged packets are skipped and counted; a bad start byte
    (the stream cannot be resynchronised) ends the tail (``damaged``).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: IO[bytes] | None = None
        self._buf = bytearray()
        self._mav = mavlink.MAVLink(None)
        self.bad_records = 0
        self.damaged = False

    def read(self) -> list[Any]:
        """The messages of the complete records that arrived since the last call."""
        return [msg for _, msg in self.read_records()]

    def read_records(self) -> list[tuple[float, Any]]:
        """(stamp s, message) of the complete records that arrived since the last call."""
        if self.damaged:
            return []
        if self._file is None:
            if not self.path.is_file():
                return []
            self._file = self.path.open("rb")
        self._buf += self._file.read()
        messages = []
        start = 0
        while True:
            try:
                length = tlog_record_length(self._buf, start)
            except ValueError:
                self.damaged = True
                break
            if length is None or len(self._buf) < start + length:
                break
            packet = self._buf[start + _STAMP_BYTES : start + length]
            stamp_s = int.from_bytes(self._buf[start : start + _STAMP_BYTES], "big") / 1e6
            start += length
            try:
                messages.append((stamp_s, self._mav.decode(packet)))
            except mavlink.MAVError:
                self.bad_records += 1
        del self._buf[:start]
        return messages

    def close(self) -> None:
        if self._file is not None:
            self._file.close()


class LiveTap:
    """Streams a running HIL session to ``rec`` (module docstring); thread-safe."""

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec
        self._lock = threading.Lock()
        self._clock = tm.GcsClock()
        self._tail: TlogTail | None = None
        self._design: Vehicle = load_vehicle(DEFAULT_VEHICLE)  # the truth log's (plant.toml)
        self._truth_pending: list[Any] = []
        # Log stamp - simulation time of the latest truth tick (None before the first),
        # and the CAN frames that came before it.
        self._offset: tm.ClockMap | None = None
        self._can_pending: list[can.Message] = []
        self._bus: can.BusABC | None = None
        self._poller: BusPoller | None = None
        self.counts = {"mavlink": 0, "can": 0, "can_damaged": 0, "truth": 0}
        # Truth rows so far, for the 3D scene; rows before _next_frame are looked at. The
        # run's sea along the hull, once read (a 1-tuple: its field may be None).
        self._truth_rows: list[Any] = []
        self._sea: tuple[scene.SurfaceField | None] | None = None
        self._next_frame = 0

    # -- logging ----------------------------------------------------------------------------
    def _send(self, timed: Iterable[tuple[float, list[tm.Point]]]) -> None:
        series = tm.SeriesSet()
        for t, points in timed:
            series.add(t, points)
        for path in series.paths():
            t, v = series.get(path)
            self.rec.send_columns(
                path,
                indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                columns=rr.Scalars.columns(scalars=v),
            )

    def on_mavlink(self, msg: Any) -> None:
        """One message of the vehicle's GCS stream."""
        t = self._clock.time_s(time.monotonic(), msg)
        with self._lock:
            self.counts["mavlink"] += 1
            self._send([(t, tm.gcs_points(msg))])
            if (event := tm.statustext(msg)) is not None:
                level, text = event
                self.rec.send_columns(
                    tm.EVENTS,
                    indexes=[rr.TimeColumn(TIMELINE, duration=[t])],
                    columns=rr.TextLog.columns(text=[text], level=[level]),
                )

    # -- CAN --------------------------------------------------------------------------------
    def listen_can(self, cfg: CanConfig) -> None:
        """Join the bus ``cfg`` names as one more client and feed ``on_can`` from it."""
        if self._bus is not None:
            raise ValueError("the tap already listens to a CAN bus")
        self._bus = open_bus(cfg)
        self._poller = BusPoller(self._bus, [self.on_can])

    def on_can(self, frame: can.Message) -> None:
        """One frame of the bus, logged at its stamp on the simulation clock."""
        with self._lock:
            self._can_pending.append(frame)
            if self._offset is not None:
                self._flush_can()

    def _flush_can(self) -> None:
        assert self._offset is not None
        stamps = np.array([f.timestamp for f in self._can_pending], dtype=float)
        timed = []
        for frame, time_s in zip(self._can_pending, self._offset.sim_times(stamps), strict=True):
            try:
                name, values = decode(frame)
            except FrameError:
                self.counts["can_damaged"] += 1
                continue
            timed.append((float(time_s), tm.can_points(name, values)))
        self.counts["can"] += len(self._can_pending)
        self._send(timed)
        self._can_pending = []

    # -- truth ------------------------------------------------------------------------------
    def poll_truth(self, path: str | Path) -> int:
        """Log the plant ticks appended to the truth .tlog at ``path``; how many."""
        if self._tail is None or self._tail.path != Path(path):
            if self._tail is not None:
                self._tail.close()
            self._tail = TlogTail(path)
            self._design = tm.plant_vehicle(self._plant_file())
        rows = []
        offset = None
        for stamp_s, msg in self._tail.read_records():
            self._truth_pending.append(msg)
            # A tick's named values come before its HIL_STATE_QUATERNION (decode_truth).
            if msg.get_type() == tm.TRUTH_TICK:
                rows += decode_truth(self._truth_pending)
                self._truth_pending = []
                offset = tm.ClockMap.from_pairs([stamp_s], [msg.time_usec / 1e6])
        with self._lock:
            if offset is not None:
                self._offset = offset
                if self._can_pending:
                    self._flush_can()
            self.counts["truth"] += len(rows)
            self._send((row.time_s, tm.truth_points(row, self._design)) for row in rows)
            self._truth_rows.extend(rows)
            self._send_scene()
        return len(rows)

    def _plant_file(self) -> dict[str, Any]:
        """The plant.toml next to the truth log (the runner writes it before the start),
        parsed; empty when there is none."""
        assert self._tail is not None
        plant_toml = self._tail.path.parent / "plant.toml"
        return tomllib.loads(plant_toml.read_text()) if plant_toml.is_file() else {}

    def _send_scene(self) -> None:
        """The 3D frames of the truth rows so far (as tools.rrd draws them); the sea comes
        from the plant.toml next to the truth log (the runner writes it before the start)."""
        if not self._truth_rows:
            return
        if self._sea is None:
            self._sea = (scene.sea_along_hull(self._plant_file().get("plant")),)
            send_hull(self.rec)
        # The rows since the last call, after the last one looked at (whose slot they
        # follow): a long run does not rescan its whole truth per poll.
        start = max(self._next_frame - 1, 0)
        t = np.array([r.time_s for r in self._truth_rows[start:]])
        ticks = frame_ticks(t, SCENE_HZ, t0_s=self._truth_rows[0].time_s) + start
        ready = ticks[ticks >= self._next_frame]
        if ready.size:
            send_scene(self.rec, self._truth_rows, ready, self._sea[0])
        self._next_frame = len(self._truth_rows)

    # -- end --------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop listening, log what is left (the last truth records and CAN frames; frames
        with no truth tick to time them are dropped), flush and disconnect the stream.
        Idempotent."""
        poller, self._poller = self._poller, None
        if poller is not None:
            try:
                poller.stop()
            finally:
                assert self._bus is not None
                if (failure := close_bus(self._bus)) is not None:
                    _log.warning("CAN shutdown failed: %s", failure)
        if self._tail is not None:
            self.poll_truth(self._tail.path)
            self._tail.close()
            self._tail = None
        with self._lock:
            if self._can_pending and self._offset is not None:
                self._flush_can()
            self._send_scene()
        # A viewer that stopped answering would hold the flush (and the run's end) forever.
        closer = threading.Thread(target=self._drain, daemon=True, name="rerun-close")
        closer.start()
        closer.join(CLOSE_TIMEOUT_S)
        if closer.is_alive():
            _log.warning(
                "the rerun stream did not drain within %g s (viewer not answering): "
                "the rest of the live view is dropped",
                CLOSE_TIMEOUT_S,
            )
            rr.unregister_shutdown()  # rerun's exit hook would wait for it too

    def _drain(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
