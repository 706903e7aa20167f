"""What the run logs say, as time series on the simulation clock: shared by the rerun
recorder (tools.rrd), a live tap, and the log analysis (tools.analyze).

Sources and their clocks (all mapped onto the simulation clock, s):

- truth.tlog: one ``TruthRow`` per plant tick (``hil.sensor_link.decode_truth``),
  timed by HIL_STATE_QUATERNION ``time_usec``;
- gcs.tlog (or a MAVProxy .tlog of this vehicle): messages with ``time_boot_ms``
  give the vehicle's clock; the others (STATUSTEXT, HEARTBEAT, ...) get the
  record stamp plus the offset seen at the last message that had one (the
  first one's for the records before it: ``GcsClock``), which is exact in
  lockstep (stamps are the run's start plus sim time) and within a message
  period in real time;
- can.log (candump -L): the senders' stamps, on the time base of the run's
  tlogs (docs/metrics.md, "Time base": in lockstep the run's start plus the
  simulated time, in real time the wall clock). Each frame's simulation time is
  its stamp minus the offset (record stamp - sample time) of the last truth tick
  stamped at or before it (``ClockMap``, "truth_stamps"): exact in lockstep,
  within a tick's jitter in real time. Logs whose CAN stamps do not share the
  tlogs' clock (older runs; a lockstep run on a kernel bus, which stamps frames
  on arrival: ``can_shares_the_tlogs_clock``): the k-th BOW_STATUS is tick k,
  at k / rate_hz s, and the other frames are interpolated ("status_ticks");
  else stamps relative to the first frame ("relative_wall").

Entity paths and units (internal: ft, slug, rad shown as deg) are fixed here;
``gcs_points``, ``truth_points`` and ``can_points`` turn one record into
``(entity path, value)`` pairs.
"""

from __future__ import annotations

import io
import json
import math
import tomllib
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import can
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from hil.can_db import BOW_STATUS_ID
from hil.mavlink import mavlink
from hil.sensor_link import TruthRow, decode_truth
from hil.tlog import TlogReadResult, read_tlog
from hil.units import m_to_ft, rad_to_deg
from vehicles import DEFAULT_VEHICLE, Vehicle, load_vehicle
from vehicles import TANK as TANK_INPUT

Array = NDArray[np.float64]
Point = tuple[str, float]

# -- entity paths -----------------------------------------------------------------------------
DEPTH: Final = "/vehicle/depth_ft"
DEPTH_REPORTED: Final = "/vehicle/depth_reported_ft"
DEPTH_REF: Final = "/vehicle/depth_ref_ft"
DEPTH_TARGET: Final = "/vehicle/depth_target_ft"
DEPTH_ERR: Final = "/vehicle/depth_err_ft"
PITCH: Final = "/vehicle/pitch_deg"
PITCH_REPORTED: Final = "/vehicle/pitch_reported_deg"
PITCH_RATE: Final = "/vehicle/pitch_rate_deg_s"
PITCH_ERR: Final = "/vehicle/pitch_err_deg"
HEAVE: Final = "/vehicle/heave_ft_s"
HULL: Final = "/vehicle/3d"
SURFACE: Final = "/sea/surface"
ELEVATION: Final = "/sea/elevation_ft"
PLANE_LIMITS: Final = "/planes/limits"
TANK: Final = "/trim/tank_slug"
TANK_CMD: Final = "/trim/tank_cmd_slug"
TANK_REPORTED: Final = "/trim/tank_reported_slug"
FAULT: Final = "/fdi/fault"
RESIDUAL: Final = "/fdi/residual"
EVENTS: Final = "/events"
D_EST: Final = "/disturbance/estimate"
D_TRUE: Final = "/disturbance/true"
D_NET_TRUE: Final = "/disturbance/net_true"
PLANES: Final = ("bow", "stern")


def plane_path(plane: str, what: str) -> str:
    """``/planes/<bow|stern>/<what>_deg``; what: cmd, meas (CAN), true (plant), servo (PWM)."""
    return f"/planes/{plane}/{what}_deg"


_DEG: Final = rad_to_deg(1.0)
_MM_PER_M: Final = 1000.0

#: NAMED_VALUE_FLOAT name -> (entity path, factor from the name's internal unit).
NAMED: Final[dict[str, tuple[str, float]]] = {
    "s_0": ("/smc/s_0", 1.0),
    "s_1": ("/smc/s_1", 1.0),
    "k_0": ("/smc/k_0", 1.0),
    "k_1": ("/smc/k_1", 1.0),
    "rf_0": (f"{D_EST}/heave", 1.0),
    "rf_1": (f"{D_EST}/pitch", 1.0),
    "fault": (FAULT, 1.0),
    "residual": (RESIDUAL, 1.0),
    "depth_err": (DEPTH_ERR, 1.0),
    "pitch_err": (PITCH_ERR, _DEG),
    "depth_ref": (DEPTH_REF, 1.0),
    "tgt_dep_ft": (DEPTH_TARGET, 1.0),
    "tank_cmd": (TANK_CMD, 1.0),
    "tank_slug": (TANK_REPORTED, 1.0),
    "bow_meas": ("/planes/bow/reported_deg", _DEG),
    "stern_meas": ("/planes/stern/reported_deg", _DEG),
}
#: PWM of SERVO_OUTPUT_RAW (autopilot.gcs_link.plane_to_pwm): 1500 us +- 400 us over +-30 deg.
_PWM_MID_US: Final = 1500.0
_DEG_PER_US: Final = 30.0 / 400.0


def named_path(name: str) -> str:
    """Entity of a NAMED_VALUE_FLOAT; names this module does not know go under /named."""
    return NAMED[name][0] if name in NAMED else f"/named/{name}"


def gcs_points(msg: Any) -> list[Point]:
    """The vehicle link's values in one message (internal units, angles in deg)."""
    kind = msg.get_type()
    if kind == "NAMED_VALUE_FLOAT":
        path, scale = NAMED.get(msg.name, (named_path(msg.name), 1.0))
        return [(path, float(msg.value) * scale)]
    if kind == "ATTITUDE":
        return [(PITCH_REPORTED, float(msg.pitch) * _DEG)]
    if kind == "GLOBAL_POSITION_INT":
        # relative_alt: mm above the surface, negative under water.
        return [(DEPTH_REPORTED, -m_to_ft(msg.relative_alt / _MM_PER_M))]
    if kind == "SERVO_OUTPUT_RAW":
        return [
            (plane_path(p, "servo"), (pwm - _PWM_MID_US) * _DEG_PER_US)
            for p, pwm in zip(PLANES, (msg.servo1_raw, msg.servo2_raw), strict=True)
        ]
    return []


def plant_vehicle(plant_file: Mapping[str, Any]) -> Vehicle:
    """The vehicle a run's plant.toml (as parsed) simulated (its ``[plant] vehicle``)."""
    return load_vehicle(str(plant_file.get("plant", {}).get("vehicle", DEFAULT_VEHICLE)))


def true_disturbance(row: TruthRow, design: Vehicle) -> tuple[Array, Array]:
    """(R d, R d + B_tank M_e) of ``design``'s (2.4) for the row's wave loads: [heave
    ft/s^2, pitch rad/s^2]. ``design``: the vehicle whose model the autopilot's estimate
    is on (the run's nominal vehicle).

    The first is the wave load alone; the second adds the tank's weight, which is
    what the SMCs' estimate rf_i holds (their reduced model (5.1) has no tank input).
    """
    load = design.R[:2] @ np.array([row.z_wave_lbf, row.m_wave_lbf_ft])
    return load, load + design.B[:2, TANK_INPUT] * row.tank_slug


def truth_points(row: TruthRow, design: Vehicle) -> list[Point]:
    """The plant's ground truth of one tick (the disturbance on ``design``'s model)."""
    d, d_net = true_disturbance(row, design)
    return [
        (DEPTH, row.depth_ft),
        (PITCH, row.theta_rad * _DEG),
        (PITCH_RATE, row.q_rad_s * _DEG),
        (HEAVE, row.w_ft_s),
        (ELEVATION, row.elevation_ft),
        (plane_path("bow", "true"), row.bow_rad * _DEG),
        (plane_path("stern", "true"), row.stern_rad * _DEG),
        (TANK, row.tank_slug),
        (f"{D_TRUE}/heave", float(d[0])),
        (f"{D_TRUE}/pitch", float(d[1])),
        (f"{D_NET_TRUE}/heave", float(d_net[0])),
        (f"{D_NET_TRUE}/pitch", float(d_net[1])),
    ]


def can_points(name: str, values: dict[str, float]) -> list[Point]:
    """Plane and tank commands and measurements of one decoded frame (DBC units: deg, slug)."""
    if name == "PLANE_CMD":
        return [
            (plane_path("bow", "cmd"), values["BowAngleCmd"]),
            (plane_path("stern", "cmd"), values["SternAngleCmd"]),
        ]
    if name in ("BOW_STATUS", "STERN_STATUS"):
        return [(plane_path(name.split("_")[0].lower(), "meas"), values["MeasuredAngle"])]
    if name == "TRIM_CMD":
        return [(f"{TANK_CMD}_can", values["TankContentCmd"])]
    if name == "TRIM_STATUS":
        return [(f"{TANK}_can", values["TankContent"])]
    return []


#: STATUSTEXT severity (MAV_SEVERITY 0..7) -> rerun TextLog level.
_LEVELS: Final = ("CRITICAL", "CRITICAL", "CRITICAL", "ERROR", "WARN", "INFO", "INFO", "DEBUG")


def statustext(msg: Any) -> tuple[str, str] | None:
    """(rerun level, text) of a STATUSTEXT, else None."""
    if msg.get_type() != "STATUSTEXT":
        return None
    return _LEVELS[min(int(msg.severity), len(_LEVELS) - 1)], str(msg.text)


# -- clocks -----------------------------------------------------------------------------------
class GcsClock:
    """Simulation time (s) of vehicle-link records (module docstring). ``offset_s``: the
    offset for records before the first one with ``time_boot_ms`` (None: they are at 0 s,
    the vehicle's start: it has sent nothing timed yet)."""

    def __init__(self, offset_s: float | None = None) -> None:
        self.offset_s = offset_s

    @staticmethod
    def first_offset(records: Iterable[tuple[float, Any]]) -> float | None:
        """The offset the first record with ``time_boot_ms`` gives, for a whole log."""
        for stamp_s, msg in records:
            boot_ms = getattr(msg, "time_boot_ms", None)
            if boot_ms is not None:
                return boot_ms / 1000.0 - stamp_s
        return None

    def time_s(self, stamp_s: float, msg: Any) -> float:
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None:
            self.offset_s = boot_ms / 1000.0 - stamp_s
            return boot_ms / 1000.0
        return 0.0 if self.offset_s is None else stamp_s + self.offset_s


@dataclass(frozen=True)
class ClockMap:
    """Log stamps (s since the epoch) onto the simulation clock, from pairs of (record
    stamp, sample time) of one log (the truth's ticks): a stamp's simulation time is
    the stamp minus the offset of the last pair stamped at or before it (the first
    pair's before the first), rounded to the microsecond (the logs' resolution)."""

    stamps_s: Array
    offsets_s: Array
    #: How far outside the pairs' stamps a stamp may be and still be on their clock, s.
    MARGIN_S = 10.0

    @classmethod
    def from_pairs(cls, stamps_s: Iterable[float], times_s: Iterable[float]) -> ClockMap:
        st = np.asarray(list(stamps_s), dtype=float)
        return cls(st, st - np.asarray(list(times_s), dtype=float))

    def covers(self, stamps_s: Array) -> bool:
        """Whether ``stamps_s`` (their median) are on this clock, not another one."""
        if not (self.stamps_s.size and stamps_s.size):
            return False
        mid = float(np.median(stamps_s))
        return self.stamps_s[0] - self.MARGIN_S <= mid <= self.stamps_s[-1] + self.MARGIN_S

    def sim_times(self, stamps_s: Array) -> Array:
        k = np.clip(np.searchsorted(self.stamps_s, stamps_s, side="right") - 1, 0, None)
        return np.round((stamps_s - self.offsets_s[k]) * 1e6) / 1e6


def can_shares_the_tlogs_clock(plant_config: dict[str, Any]) -> bool:
    """Whether a run's candump stamps are on its tlogs' clock, from its plant.toml: in
    real time both are the wall clock; in lockstep only the embedded UDP bus carries the
    senders' stamps (a kernel bus stamps frames on arrival, on the wall clock). A log
    without a plant.toml: assumed so (``ClockMap.covers`` still checks the stamps)."""
    if plant_config.get("clock", "lockstep") != "lockstep" or "can" not in plant_config:
        return True
    return plant_config["can"].get("interface") == "udp"


def can_sim_times(
    stamps_s: Array,
    ids: NDArray[np.int64],
    rate_hz: float | None,
    clock: ClockMap | None = None,
) -> tuple[Array, str]:
    """Simulation time of each candump frame, and how it was mapped ("truth_stamps",
    "status_ticks" or "relative_wall"): see the module docstring."""
    if clock is not None and clock.covers(stamps_s):
        return clock.sim_times(stamps_s), "truth_stamps"
    status = np.nonzero(ids == BOW_STATUS_ID)[0]
    if rate_hz is not None and status.size >= 2:
        ticks = np.arange(status.size) / rate_hz
        span = stamps_s[status]
        # Extrapolate the first and last tick's slope beyond the status frames.
        slope_lo = (ticks[1] - ticks[0]) / max(span[1] - span[0], 1e-9)
        slope_hi = (ticks[-1] - ticks[-2]) / max(span[-1] - span[-2], 1e-9)
        t = np.interp(stamps_s, span, ticks)
        lo, hi = stamps_s < span[0], stamps_s > span[-1]
        t[lo] = ticks[0] + (stamps_s[lo] - span[0]) * slope_lo
        t[hi] = ticks[-1] + (stamps_s[hi] - span[-1]) * slope_hi
        return t, "status_ticks"
    return stamps_s - (stamps_s[0] if stamps_s.size else 0.0), "relative_wall"


# -- reading ----------------------------------------------------------------------------------
class CandumpReadResult:
    """The frames of a candump -L log; iterating yields ``can.Message`` (wall-time stamps).

    Like ``hil.tlog.TlogReadResult``: after an iteration ``stopped_at_byte`` is
    the end of the last good line and ``truncated`` says whether anything after
    it could not be read (a line python-can cannot parse, or a last line cut
    short without its newline). Reading stops at the first damaged line.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"candump log not found: {self.path}")
        self.size_bytes = self.path.stat().st_size
        self.stopped_at_byte = 0

    @property
    def truncated(self) -> bool:
        return self.stopped_at_byte < self.size_bytes

    def __iter__(self) -> Iterator[can.Message]:
        self.stopped_at_byte = 0
        self.size_bytes = self.path.stat().st_size
        with self.path.open("rb") as f:
            for raw in f:
                if not raw.endswith(b"\n"):
                    return
                try:
                    frames = list(can.CanutilsLogReader(io.StringIO(raw.decode("ascii"))))
                except (ValueError, IndexError, UnicodeDecodeError):
                    return
                self.stopped_at_byte += len(raw)
                yield from frames


def read_candump(path: str | Path) -> CandumpReadResult:
    return CandumpReadResult(path)


def with_progress(
    log: TlogReadResult | CandumpReadResult, min_bytes: int = 4_000_000
) -> Iterator[Any]:
    """Iterate ``log`` with a tqdm bar on stderr (bytes read) when it is at least ``min_bytes``."""
    with tqdm(
        total=log.size_bytes,
        unit="B",
        unit_scale=True,
        desc=log.path.name,
        disable=log.size_bytes < min_bytes,
        leave=False,
    ) as bar:
        for item in log:
            bar.update(log.stopped_at_byte - bar.n)
            yield item


# -- accumulation -----------------------------------------------------------------------------
class SeriesSet:
    """Scalar time series by entity path, filled a record at a time (non-finite values dropped)."""

    def __init__(self) -> None:
        self._t: dict[str, list[float]] = defaultdict(list)
        self._v: dict[str, list[float]] = defaultdict(list)

    def add(self, t: float, points: Iterable[Point]) -> None:
        for path, value in points:
            if math.isfinite(value):
                self._t[path].append(t)
                self._v[path].append(value)

    def paths(self) -> list[str]:
        return sorted(self._t)

    def get(self, path: str) -> tuple[Array, Array]:
        """(times s, values) of ``path``, sorted by time (empty if never seen)."""
        t = np.asarray(self._t.get(path, []), dtype=float)
        v = np.asarray(self._v.get(path, []), dtype=float)
        order = np.argsort(t, kind="stable")
        return t[order], v[order]

    def __contains__(self, path: str) -> bool:
        return path in self._t


def fault_edges(texts: Iterable[tuple[float, str]]) -> tuple[Array, NDArray[np.bool_]]:
    """The autopilot's actuator-fault flag from its STATUSTEXTs: raised by "Fault detected...",
    lowered by "... fault cleared"; (times s, flag after each event)."""
    t: list[float] = []
    flag: list[bool] = []
    for time_s, text in texts:
        low = text.lower()
        if low.startswith("fault detected"):
            t.append(time_s)
            flag.append(True)
        elif "fault cleared" in low:
            t.append(time_s)
            flag.append(False)
    return np.asarray(t, dtype=float), np.asarray(flag, dtype=bool)


@dataclass(frozen=True)
class Event:
    """Something that happened in a run, on the simulation clock: ``kind`` is "mode",
    "arm", "disarm", "fault" (a "Fault detected..."), "detected" (another "... detected",
    a disturbance the observer reconfigured for), "cleared" (a "... cleared"),
    "failsafe" (a STATUSTEXT that names one) or "text" (any other STATUSTEXT)."""

    time_s: float
    kind: str
    text: str
    level: str = "INFO"


def _text_kind(text: str) -> str:
    low = text.lower()
    if low.startswith("fault detected"):
        return "fault"
    if "detected" in low:
        return "detected"
    if "cleared" in low:
        return "cleared"
    return "failsafe" if "failsafe" in low else "text"


def run_events(gcs: Iterable[tuple[float, float, Any]]) -> list[Event]:
    """The vehicle's events in its GCS log: every STATUSTEXT, and the mode changes and
    arming changes its HEARTBEATs show (the first heartbeat's mode counts as a change)."""
    from autopilot.modes import MODES

    events: list[Event] = []
    mode: int | None = None
    armed: bool | None = None
    for t, _, msg in gcs:
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            level, text = statustext(msg)  # type: ignore[misc]
            events.append(Event(t, _text_kind(text), text, level))
        elif kind == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_SUBMARINE:
            if msg.custom_mode != mode:
                mode = int(msg.custom_mode)
                events.append(Event(t, "mode", f"mode {MODES.get(mode, str(mode))}"))
            now_armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if now_armed != armed:
                if armed is not None or now_armed:
                    events.append(Event(t, "arm" if now_armed else "disarm",
                                        "armed" if now_armed else "disarmed"))  # fmt: skip
                armed = now_armed
    return events


# -- a run directory --------------------------------------------------------------------------
@dataclass(frozen=True)
class LogInfo:
    """How far a log could be read: a truncated one stops at ``stopped_at_byte``."""

    name: str
    records: int
    size_bytes: int
    stopped_at_byte: int
    truncated: bool
    bad_records: int = 0


@dataclass
class RunLogs:
    """A run's logs on the simulation clock (any of them may be missing).

    ``gcs``: (sim time s, record stamp s, message); ``can_t``: sim time of each of
    ``can_frames`` and ``can_clock`` how it was mapped (``can_sim_times``).
    """

    directory: Path
    truth: list[TruthRow] = field(default_factory=list)
    gcs: list[tuple[float, float, Any]] = field(default_factory=list)
    can_frames: list[can.Message] = field(default_factory=list)
    can_t: Array = field(default_factory=lambda: np.empty(0))
    can_clock: str = "none"
    rate_hz: float | None = None
    plant: dict[str, Any] = field(default_factory=dict)
    plant_status: dict[str, Any] = field(default_factory=dict)
    #: The runner's summary.json ({} if there is none).
    summary: dict[str, Any] = field(default_factory=dict)
    logs: dict[str, LogInfo] = field(default_factory=dict)

    @property
    def vehicle(self) -> Vehicle:
        """The vehicle the run simulated (plant.toml; the default vehicle without one)."""
        return plant_vehicle(self.plant)


class RunDirError(ValueError):
    """A log directory with nothing this module can read."""


_NOT_GCS: Final = ("truth.tlog", "sensors.tlog")
#: The truth log's message that carries each tick's sample time (the last of a tick's).
TRUTH_TICK: Final = "HIL_STATE_QUATERNION"


def _pick(directory: Path, preferred: str, pattern: str, exclude: tuple[str, ...]) -> Path | None:
    if (directory / preferred).is_file():
        return directory / preferred
    others = sorted(
        p for p in directory.glob(pattern) if p.name not in exclude and ".stderr" not in p.name
    )
    return others[0] if others else None


def read_json(path: Path) -> dict[str, Any]:
    """The JSON object in ``path``; {} if it is missing, unreadable or not an object."""
    try:
        value = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return value if isinstance(value, dict) else {}


def _tlog_records(path: Path) -> tuple[list[tuple[float, Any]], LogInfo]:
    log = read_tlog(path)
    records = [(r.timestamp_s, r.message) for r in with_progress(log)]
    info = LogInfo(
        path.name, len(records), log.size_bytes, log.stopped_at_byte, log.truncated,
        log.bad_records,
    )  # fmt: skip
    return records, info


def load_run(directory: str | Path) -> RunLogs:
    """Read a run directory (hil.runner's layout: truth.tlog, gcs.tlog, can.log,
    plant.toml, plant_status.json), or a directory with just a ground station's
    .tlog and/or a candump .log, or one .tlog file (a ground-station log)."""
    path = Path(directory)
    if path.is_file():
        gcs_path, truth_path, can_path, path = path, None, None, path.parent
    elif path.is_dir():
        truth_path = path / "truth.tlog" if (path / "truth.tlog").is_file() else None
        gcs_path = _pick(path, "gcs.tlog", "*.tlog", _NOT_GCS)
        can_path = _pick(path, "can.log", "*.log", ())
    else:
        raise RunDirError(f"no such log directory or file: {path}")
    if truth_path is None and gcs_path is None and can_path is None:
        raise RunDirError(f"{path}: no truth.tlog, ground-station .tlog or candump .log in it")
    run = RunLogs(directory=path)
    if (path / "plant.toml").is_file():
        run.plant = tomllib.loads((path / "plant.toml").read_text())
    run.plant_status = read_json(path / "plant_status.json")
    run.summary = read_json(path / "summary.json")
    rate = run.plant.get("rate_hz", run.plant_status.get("rate_hz"))
    run.rate_hz = float(rate) if isinstance(rate, int | float) and rate > 0 else None
    truth_clock: ClockMap | None = None
    if truth_path is not None:
        records, run.logs["truth"] = _tlog_records(truth_path)
        run.truth = decode_truth(m for _, m in records)
        ticks = [(st, m.time_usec / 1e6) for st, m in records if m.get_type() == TRUTH_TICK]
        truth_clock = ClockMap.from_pairs((st for st, _ in ticks), (t for _, t in ticks))
    if gcs_path is not None:
        records, run.logs["gcs"] = _tlog_records(gcs_path)
        clock = GcsClock(GcsClock.first_offset(records))
        run.gcs = [(clock.time_s(stamp, m), stamp, m) for stamp, m in records]
    if can_path is not None:
        log = read_candump(can_path)
        run.can_frames = list(with_progress(log))
        run.logs["can"] = LogInfo(
            can_path.name, len(run.can_frames), log.size_bytes, log.stopped_at_byte,
            log.truncated,
        )  # fmt: skip
        stamps = np.array([f.timestamp for f in run.can_frames], dtype=float)
        ids = np.array([f.arbitration_id for f in run.can_frames], dtype=np.int64)
        if not can_shares_the_tlogs_clock(run.plant):
            truth_clock = None
        run.can_t, run.can_clock = can_sim_times(stamps, ids, run.rate_hz, truth_clock)
    return run
