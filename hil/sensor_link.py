"""The sensor link between the plant simulator and the autopilot, and the truth log's records.

The simulator emulates the depth sensor and the attitude sensor as MAVLink
components, following PX4's simulator convention. Per simulator tick, in this
order (``encode_sensors``):

1. ATTITUDE, when the pitch is fresh: ``time_boot_ms`` = sim clock in ms, pitch
   (rad), pitchspeed (rad/s, NaN if the rate has dropped out); roll and yaw 0
   (the model is longitudinal).
2. ODOMETRY, only when the heave velocity w is measured (the thesis's ideal
   full-state case): child frame MAV_FRAME_BODY_FRD, ``vz`` = w in m/s (w is
   the body-axis heave velocity, positive down); every field it does not
   measure is NaN (covariances: NaN first element, the MAVLink "unknown").
3. HIL_SENSOR, always, last: ``time_usec`` is the tick's clock and its arrival
   completes the tick. ``abs_pressure`` in hPa, ``ygyro`` = pitch rate (rad/s,
   body y axis), the other fields 0; ``fields_updated`` has the
   HIL_SENSOR_UPDATED_ABS_PRESSURE / _YGYRO bits only for values fresh this tick.

A channel that has dropped out (None) is not sent or not flagged; a held
(not fresh) value is not flagged either. ``SensorDecoder`` turns the messages
back into one ``SensorSample`` per tick in internal units (pressure stays in Pa:
the autopilot converts it to depth with its own density parameter), with None
for every value not fresh this tick, and drops (and counts) what is not
plausible (``SensorLimits``): a sample whose time does not move forward by at
most ``max_step_s``, values out of range or not finite, and values that change
faster than a real vehicle's can. Nothing received raises.

Ground truth never goes to the autopilot: ``encode_truth`` makes the records of
the simulator's own truth log, HIL_STATE_QUATERNION (the standard ground-truth
message, for MAVLink tools) plus NAMED_VALUE_FLOATs that carry every value in
float32 precision (HIL_STATE_QUATERNION's altitude is in whole mm and its
vertical speed in whole cm/s). ``decode_truth`` reads them back.

Units: MAVLink is SI; internal values are ft, slug, lbf, rad (the thesis's).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields
from typing import Final, Protocol

import numpy as np

from hil.mavlink import MAX_PACKET_BYTES, mavlink
from hil.units import (
    CM_PER_M,
    KG_PER_SLUG,
    M_PER_FT,
    MM_PER_M,
    N_PER_LBF,
    PA_PER_HPA,
    ft_to_m,
    m_to_ft,
    rad_to_deg,
)
from vehicles import BOW, STERN, TANK, THESIS_SUBMARINE, THETA, H, Q, W, depth_rate


class SensorReading(Protocol):
    """What the plant's sensors read in a tick (plant_sim.sensors.SensorReading); a
    protocol, so this link, below both processes, imports neither."""

    pressure_pa: float | None
    pitch_rad: float | None
    pitch_rate_rad_s: float | None
    heave_velocity_ft_s: float | None
    pressure_fresh: bool
    pitch_fresh: bool
    pitch_rate_fresh: bool
    heave_velocity_fresh: bool


class TruthSample(Protocol):
    """Ground truth at one instant (plant_sim.plant.TruthSample), internal units."""

    time_s: float
    state: np.ndarray  # [w ft/s, Q rad/s, theta rad, h ft]
    elevation_ft: float
    wave_load: np.ndarray  # [Z_wave lbf, M_wave lbf ft]
    actuators: np.ndarray  # measured [bow rad, stern rad, tank slug]
    at_surface: bool


Message = mavlink.MAVLink_message


_INT16_MAX: Final = 2**15 - 1
_INT32_MAX: Final = 2**31 - 1
_UINT32_MAX: Final = 2**32 - 1

#: The longest datagram of the link: one tick, ATTITUDE + ODOMETRY + HIL_SENSOR at most
#: (``MavEndpoint.send_all`` packs a tick into one datagram); longer ones are dropped unread.
MAX_TICK_DATAGRAM: Final = 3 * MAX_PACKET_BYTES

PRESSURE_BIT: Final = mavlink.HIL_SENSOR_UPDATED_ABS_PRESSURE
PITCH_RATE_BIT: Final = mavlink.HIL_SENSOR_UPDATED_YGYRO
_NAN4: Final = (math.nan, math.nan, math.nan, math.nan)
# 21-entry upper-triangle covariances; NaN first element means "unknown".
_UNKNOWN_COVARIANCE: Final = (math.nan,) + (0.0,) * 20


#: The latest sample time whose ms still fit the uint32 ``time_boot_ms`` fields.
MAX_TIME_USEC: Final = _UINT32_MAX * 1000 + 999


def _time_boot_ms(time_usec: int) -> int:
    """The sim clock in ms for the uint32 ``time_boot_ms`` fields; checks ``time_usec``."""
    if isinstance(time_usec, bool) or not isinstance(time_usec, int) or time_usec < 0:
        raise ValueError(f"time_usec must be a non-negative integer, got {time_usec!r}")
    ms = time_usec // 1000
    if ms > _UINT32_MAX:
        raise ValueError(
            f"time_usec {time_usec} is past the uint32 ms range of time_boot_ms (49.7 days): "
            "use the simulation clock (time since start), not wall time"
        )
    return ms


# -- plant side -------------------------------------------------------------------------------
def fresh_sample(reading: SensorReading, time_usec: int) -> SensorSample:
    """What of ``reading`` reaches the autopilot: the values sampled this tick, None for
    the held ones (a 20 Hz pressure sensor on a 50 Hz loop gives a depth on two ticks in
    five). The sensor link carries this (``encode_sensors``), and the in-process loop
    (hil.inprocess) hands it to the core, so that both see the same readings."""
    return SensorSample(
        time_usec,
        reading.pressure_pa if reading.pressure_fresh else None,
        reading.pitch_rad if reading.pitch_fresh else None,
        reading.pitch_rate_rad_s if reading.pitch_rate_fresh else None,
        reading.heave_velocity_ft_s if reading.heave_velocity_fresh else None,
    )


def encode_sensors(
    mav: mavlink.MAVLink, reading: SensorReading, time_usec: int
) -> list[mavlink.MAVLink_message]:
    """The tick's sensor messages (module docstring), HIL_SENSOR last; not yet packed."""
    time_ms = _time_boot_ms(time_usec)
    fresh = fresh_sample(reading, time_usec)
    pressure, pitch = fresh.pressure_pa, fresh.pitch_rad
    rate, heave = fresh.pitch_rate_rad_s, fresh.heave_velocity_ft_s
    messages: list[Message] = []
    if pitch is not None:
        pitchspeed = math.nan if rate is None else rate
        messages.append(mav.attitude_encode(time_ms, 0.0, pitch, 0.0, 0.0, pitchspeed, 0.0))
    if heave is not None:
        messages.append(
            mav.odometry_encode(
                time_usec,
                mavlink.MAV_FRAME_LOCAL_NED,
                mavlink.MAV_FRAME_BODY_FRD,
                math.nan,
                math.nan,
                math.nan,
                _NAN4,
                math.nan,
                math.nan,
                ft_to_m(heave),
                math.nan,
                math.nan,
                math.nan,
                _UNKNOWN_COVARIANCE,
                _UNKNOWN_COVARIANCE,
            )
        )
    updated = (PRESSURE_BIT if pressure is not None else 0) | (
        PITCH_RATE_BIT if rate is not None else 0
    )
    abs_pressure_hpa = 0.0 if pressure is None else pressure / PA_PER_HPA
    messages.append(
        mav.hil_sensor_encode(
            time_usec,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0 if rate is None else rate,
            0.0,
            0.0,
            0.0,
            0.0,
            abs_pressure_hpa,
            0.0,
            0.0,
            0.0,
            updated,
        )
    )
    return messages


# -- autopilot side ---------------------------------------------------------------------------
@dataclass(frozen=True)
class SensorSample:
    """One simulator tick's fresh sensor values in internal units; None: nothing new."""

    time_usec: int
    pressure_pa: float | None
    pitch_rad: float | None
    pitch_rate_rad_s: float | None
    heave_velocity_ft_s: float | None

    @property
    def time_s(self) -> float:
        return self.time_usec / 1e6


def _valid_pressure(p: float) -> bool:
    return math.isfinite(p) and p > 0.0


# pi as a float32 field carries it (a little above pi), so a pitch of +-pi passes.
_PI_ON_THE_WIRE: Final = float(np.float32(math.pi))


def _valid_pitch(theta: float) -> bool:
    return math.isfinite(theta) and abs(theta) <= _PI_ON_THE_WIRE


CHANNELS: Final = ("pressure", "pitch", "pitch_rate", "heave_velocity")
#: Consecutive samples, each a plausible step after the one before, that move the decoder
#: to a timeline that jumped forward (a plant that stalled and resumed).
RESYNC_SAMPLES: Final = 5


@dataclass(frozen=True)
class SensorLimits:
    """What a sensor sample may plausibly hold; beyond it a value is rejected and counted.

    Ranges: 0 < pressure <= ``max_pressure_pa`` (1e7 Pa: about 1000 m of sea water);
    |pitch| <= pi; |pitch rate| <= ``max_pitch_rate_rad_s`` (35 rad/s, a MEMS gyro's
    2000 deg/s full scale); |heave velocity| <= ``max_heave_ft_s``. Rates of change
    against the previous value of the channel received: |dp/dt| <=
    ``max_pressure_rate_pa_s`` (1e6 Pa/s: 100 m/s of depth, far beyond any
    submarine, while a forged 60 ft step in one 20 ms tick is 9e6 Pa/s) and |dtheta/dt|
    <= the pitch-rate bound. A value that jumps is rejected and the next one is
    judged against it, so a genuine step costs one sample and a lone spike two.
    Time: each sample at most ``max_step_s`` after the last accepted one, strictly
    later, and within ``MAX_TIME_USEC``; ``RESYNC_SAMPLES`` consecutive plausible
    samples after a forward jump are accepted as the new timeline.
    """

    max_pressure_pa: float = 1e7
    max_pressure_rate_pa_s: float = 1e6
    max_pitch_rate_rad_s: float = 35.0
    max_heave_ft_s: float = 100.0
    max_step_s: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"SensorLimits.{f.name} must be positive, got {value!r}")


class SensorDecoder:
    """Assembles the sensor link's messages into ``SensorSample``s, one per tick.

    ``feed(msg)`` returns the tick's sample when its HIL_SENSOR arrives, else
    None. An ATTITUDE or ODOMETRY that does not belong to the HIL_SENSOR that
    follows it (its tick's HIL_SENSOR was lost) is dropped and counted in
    ``orphaned``. The pitch rate comes from HIL_SENSOR's ygyro only (ATTITUDE's
    pitchspeed is for ground stations). A HIL_SENSOR whose time is not plausible
    (``SensorLimits``) gives no sample and counts in ``rejected["time"]``
    (``resyncs``: timelines followed after a jump). Implausible values (out of
    range, not finite, too fast a change, an ODOMETRY velocity not in the body FRD
    frame) become None and are counted per channel in ``rejected``. Other message
    types are ignored.
    """

    def __init__(self, limits: SensorLimits | None = None) -> None:
        self.limits = limits if limits is not None else SensorLimits()
        self.reset()

    def reset(self) -> None:
        self._attitude: Message | None = None
        self._odometry: Message | None = None
        self._last_usec: int | None = None
        #: A forward jump being followed: (its latest time, how many samples so far).
        self._jump: tuple[int, int] | None = None
        #: Per rate-checked channel, the last value received in range and its time (us).
        self._previous: dict[str, tuple[float, int]] = {}
        self.rejected: dict[str, int] = dict.fromkeys((*CHANNELS, "time"), 0)
        self.resyncs = 0
        self.orphaned = 0
        self.samples = 0

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def feed(self, msg: Message) -> SensorSample | None:
        kind = msg.get_type()
        if kind == "ATTITUDE":
            self._attitude = self._replace_pending(self._attitude, msg)
        elif kind == "ODOMETRY":
            self._odometry = self._replace_pending(self._odometry, msg)
        elif kind == "HIL_SENSOR":
            return self._complete(msg)
        return None

    def _replace_pending(self, pending: Message | None, msg: Message) -> Message:
        if pending is not None:
            self.orphaned += 1
        return msg

    def _checked(self, channel: str, value: float, valid: bool) -> float | None:
        if valid:
            return float(value)
        self.rejected[channel] += 1
        return None

    def _rate_checked(
        self, channel: str, value: float | None, time_usec: int, max_rate: float
    ) -> float | None:
        """``value`` (already range-checked) unless it changed faster than ``max_rate``
        per s since the channel's previous value in range."""
        if value is None:
            return None
        previous = self._previous.get(channel)
        self._previous[channel] = (value, time_usec)
        if previous is None or previous[1] >= time_usec:
            return value
        rate = abs(value - previous[0]) / ((time_usec - previous[1]) / 1e6)
        return self._checked(channel, value, rate <= max_rate)

    def _time_ok(self, time_usec: int) -> bool:
        """The sample's time is plausible (``SensorLimits``); counts what is not."""
        max_step = round(self.limits.max_step_s * 1e6)
        last = self._last_usec
        if not 0 <= time_usec <= MAX_TIME_USEC:
            ok = False
        elif last is None or 0 < time_usec - last <= max_step:
            ok = True
        elif time_usec > last:
            # A forward jump: followed, and taken once it runs on plausibly for long enough.
            jump = self._jump
            count = jump[1] + 1 if jump is not None and 0 < time_usec - jump[0] <= max_step else 1
            self._jump = (time_usec, count)
            ok = count >= RESYNC_SAMPLES
            self.resyncs += ok
        else:
            ok = False
        if ok:
            self._last_usec = time_usec
            self._jump = None
        else:
            self.rejected["time"] += 1
        return ok

    def _complete(self, sensor: Message) -> SensorSample | None:
        time_usec = int(sensor.time_usec)
        attitude, odometry = self._attitude, self._odometry
        self._attitude = self._odometry = None
        if not self._time_ok(time_usec):
            return None
        if attitude is not None and attitude.time_boot_ms != time_usec // 1000:
            self.orphaned += 1
            attitude = None
        if odometry is not None and odometry.time_usec != time_usec:
            self.orphaned += 1
            odometry = None

        limits = self.limits
        pressure = pitch = rate = heave = None
        if sensor.fields_updated & PRESSURE_BIT:
            p = sensor.abs_pressure * PA_PER_HPA
            in_range = _valid_pressure(p) and p <= limits.max_pressure_pa
            pressure = self._rate_checked(
                "pressure",
                self._checked("pressure", p, in_range),
                time_usec,
                limits.max_pressure_rate_pa_s,
            )
        if sensor.fields_updated & PITCH_RATE_BIT:
            q = sensor.ygyro
            rate = self._checked(
                "pitch_rate", q, math.isfinite(q) and abs(q) <= limits.max_pitch_rate_rad_s
            )
        if attitude is not None:
            pitch = self._rate_checked(
                "pitch",
                self._checked("pitch", attitude.pitch, _valid_pitch(attitude.pitch)),
                time_usec,
                limits.max_pitch_rate_rad_s,
            )
        if odometry is not None:
            body_frd = odometry.child_frame_id == mavlink.MAV_FRAME_BODY_FRD
            vz = m_to_ft(odometry.vz)
            plausible = body_frd and math.isfinite(vz) and abs(vz) <= limits.max_heave_ft_s
            heave = self._checked("heave_velocity", vz, plausible)
        self.samples += 1
        return SensorSample(time_usec, pressure, pitch, rate, heave)


# -- truth log --------------------------------------------------------------------------------
@dataclass(frozen=True)
class TruthRow:
    """One tick of ground truth from the truth log, internal units; NaN/None where missing."""

    time_s: float
    w_ft_s: float
    q_rad_s: float
    theta_rad: float
    depth_ft: float
    elevation_ft: float
    z_wave_lbf: float
    m_wave_lbf_ft: float
    bow_rad: float
    stern_rad: float
    tank_slug: float
    at_surface: bool | None


@dataclass(frozen=True)
class _TruthValue:
    """A NAMED_VALUE_FLOAT of the truth log: its name (<= 10 chars), row field and SI scale."""

    name: str
    row_field: str
    si_per_internal: float


_PER_RAD_DEG: Final = rad_to_deg(1.0)
TRUTH_VALUES: Final = (
    _TruthValue("depth_m", "depth_ft", M_PER_FT),
    _TruthValue("w_m_s", "w_ft_s", M_PER_FT),
    _TruthValue("elev_m", "elevation_ft", M_PER_FT),
    _TruthValue("Zwave_N", "z_wave_lbf", N_PER_LBF),
    _TruthValue("Mwave_Nm", "m_wave_lbf_ft", N_PER_LBF * M_PER_FT),
    _TruthValue("bow_deg", "bow_rad", _PER_RAD_DEG),
    _TruthValue("stern_deg", "stern_rad", _PER_RAD_DEG),
    _TruthValue("tank_kg", "tank_slug", KG_PER_SLUG),
    _TruthValue("at_surface", "at_surface", 1.0),
)
_BY_NAME: Final = {v.name: v for v in TRUTH_VALUES}
#: (row field, name field, SI scale) per TRUTH_VALUES entry: what encode_truth needs per tick.
_TRUTH_FIELDS: Final = tuple(
    (v.row_field, v.name.encode("ascii"), v.si_per_internal) for v in TRUTH_VALUES
)


def _internal_truth(truth: TruthSample) -> dict[str, float]:
    """The truth's values by TruthRow field, internal units (at_surface as 0/1)."""
    return {
        "depth_ft": float(truth.state[H]),
        "w_ft_s": float(truth.state[W]),
        "elevation_ft": float(truth.elevation_ft),
        "z_wave_lbf": float(truth.wave_load[0]),
        "m_wave_lbf_ft": float(truth.wave_load[1]),
        "bow_rad": float(truth.actuators[BOW]),
        "stern_rad": float(truth.actuators[STERN]),
        "tank_slug": float(truth.actuators[TANK]),
        "at_surface": float(truth.at_surface),
    }


def _clip(value: float, limit: int) -> int:
    # A diverged run must still log: saturate rather than fail to pack.
    return min(max(round(value), -limit), limit)


def encode_truth(
    mav: mavlink.MAVLink,
    truth: TruthSample,
    time_usec: int,
    speed_ft_s: float = THESIS_SUBMARINE.speed_ft_s,
) -> list[mavlink.MAVLink_message]:
    """The truth log's records for one tick, HIL_STATE_QUATERNION last; not yet packed.

    HIL_STATE_QUATERNION: attitude from pitch alone (roll = yaw = 0), pitchspeed,
    ``alt`` in mm = -depth (negative below the surface), ``vz`` in cm/s = the
    vertical velocity down, h' of (5.9) at ``speed_ft_s``; the rest 0. Before it,
    one NAMED_VALUE_FLOAT per ``TRUTH_VALUES`` entry (SI): depth_m, w_m_s, elev_m
    (wave elevation), Zwave_N, Mwave_Nm, bow_deg, stern_deg (measured plane
    angles), tank_kg (measured tank content), at_surface (0/1).
    """
    time_ms = _time_boot_ms(time_usec)
    state_array = np.asarray(truth.state, dtype=float)
    # Floats from here on: numpy's per-element overhead would dominate on 4 values.
    state = state_array.tolist()
    if state_array.shape != (4,) or not all(map(math.isfinite, state)):
        raise ValueError(
            f"truth.state must be 4 finite values [w, Q, theta, h], got {state_array!r}"
        )
    values = _internal_truth(truth)
    messages: list[Message] = [
        mav.named_value_float_encode(time_ms, name, values[row_field] * si_per_internal)
        for row_field, name, si_per_internal in _TRUTH_FIELDS
    ]
    theta = state[THETA]
    quaternion = (math.cos(theta / 2.0), 0.0, math.sin(theta / 2.0), 0.0)
    alt_mm = _clip(-ft_to_m(state[H]) * MM_PER_M, _INT32_MAX)
    h_rate = depth_rate(state[W], theta, speed_ft_s)
    vz_cm_s = _clip(ft_to_m(h_rate) * CM_PER_M, _INT16_MAX)
    messages.append(
        mav.hil_state_quaternion_encode(
            time_usec,
            quaternion,
            0.0,
            state[Q],
            0.0,
            0,
            0,
            alt_mm,
            0,
            0,
            vz_cm_s,
            0,
            0,
            0,
            0,
            0,
        )
    )
    return messages


def decode_truth(messages: Iterable[Message]) -> list[TruthRow]:
    """Rows of the truth log, one per HIL_STATE_QUATERNION, with its tick's named values.

    Named values of another tick, or with names not in ``TRUTH_VALUES``, are
    ignored; other message types (a log may also hold the link's traffic) too.
    """
    rows: list[TruthRow] = []
    pending: dict[str, Message] = {}
    for msg in messages:
        kind = msg.get_type()
        if kind == "NAMED_VALUE_FLOAT" and msg.name in _BY_NAME:
            pending[msg.name] = msg
        elif kind == "HIL_STATE_QUATERNION":
            time_usec = int(msg.time_usec)
            named = {
                _BY_NAME[n].row_field: m.value / _BY_NAME[n].si_per_internal
                for n, m in pending.items()
                if m.time_boot_ms == time_usec // 1000
            }
            pending.clear()
            q0, _, q2, _ = msg.attitude_quaternion
            surface = named.pop("at_surface", None)
            values = {
                f.name: named.get(f.name, math.nan)
                for f in fields(TruthRow)
                if f.name not in ("time_s", "q_rad_s", "theta_rad", "at_surface")
            }
            rows.append(
                TruthRow(
                    time_s=time_usec / 1e6,
                    q_rad_s=float(msg.pitchspeed),
                    theta_rad=2.0 * math.atan2(q2, q0),
                    at_surface=None if surface is None else surface >= 0.5,
                    **values,
                )
            )
    return rows
