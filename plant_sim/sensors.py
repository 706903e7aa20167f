"""Sensors of the plant: absolute-pressure depth sensor, attitude sensor (AHRS), heave.

The thesis assumes the whole state [w, Q, theta] and the depth are measured
exactly (chapter 5). The ``ideal`` preset reproduces that. The ``realistic``
preset drops the heave velocity w (no such sensor on a submarine; it must be
estimated) and adds the errors of a marine-grade depth sensor and AHRS. Its
numbers are assumptions of this project, not the thesis's:

    pressure: sigma 50 Pa (~5 mm of sea water), bias 30 Pa (~3 mm),
              quantisation 10 Pa, 20 Hz
    pitch:    sigma 0.02 deg, bias 0.05 deg, 50 Hz
    Q:        sigma 2e-4 rad/s, bias 1e-4 rad/s (gyro after calibration), 50 Hz

Each channel is a sample-and-hold: a new sample at t = 0, 1/rate, 2/rate, ...
(taken at the first tick at or after that time, from the state at that tick),
the last sample held between; no rate means every tick. A sample is
truth + configured bias + fault bias step + white Gaussian noise, then rounded
to the quantisation step. Faults per channel: stuck (repeats the value it
reported when the fault began), bias step, dropout (None).

Each channel draws from its own numpy Generator, spawned from the suite's seed,
so the same seed gives the same readings and a fault on one channel does not
change another channel's noise.

The pressure model is hydrostatic: p = p_surface + rho g h (hil.units).
Configuration angles are in deg, converted once here; readings are in rad.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.units import P_ATM_PA, deg_to_rad, depth_to_pressure_pa
from plant_sim.submarine import THETA, H, Q, W

Array = NDArray[np.float64]

#: Tolerance on tick times when deciding whether a sample instant has come, s.
TIME_EPS_S = 1e-9


class SensorError(ValueError):
    """A sensor configuration, time or state the sensor cannot accept."""


def _check_non_negative(owner: str, names: tuple[str, ...], obj: object) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"{owner}.{name} must be non-negative and finite, got {value!r}")


def _check_rate(owner: str, rate_hz: float | None) -> None:
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f"{owner}.rate_hz must be positive (or omitted), got {rate_hz!r}")


@dataclass(frozen=True)
class PressureSensorConfig:
    """Absolute-pressure depth sensor, Pa. Zero errors and no rate: ideal."""

    density_kg_m3: float = 1025.0
    surface_pressure_pa: float = P_ATM_PA
    noise_sigma_pa: float = 0.0
    bias_pa: float = 0.0
    #: Quantisation step, Pa (0: none).
    quantum_pa: float = 0.0
    #: Output rate, Hz (None: every tick).
    rate_hz: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.density_kg_m3) and self.density_kg_m3 > 0.0):
            raise ValueError(f"density_kg_m3 must be positive, got {self.density_kg_m3!r}")
        _check_non_negative(
            "PressureSensorConfig", ("surface_pressure_pa", "noise_sigma_pa", "quantum_pa"), self
        )
        if not math.isfinite(self.bias_pa):
            raise ValueError(f"PressureSensorConfig.bias_pa must be finite, got {self.bias_pa!r}")
        _check_rate("PressureSensorConfig", self.rate_hz)


@dataclass(frozen=True)
class AttitudeSensorConfig:
    """Pitch and pitch-rate sensor (AHRS); deg and deg/s. Zero errors and no rate: ideal."""

    pitch_noise_sigma_deg: float = 0.0
    pitch_bias_deg: float = 0.0
    pitch_rate_noise_sigma_deg_s: float = 0.0
    pitch_rate_bias_deg_s: float = 0.0
    #: Output rate of both channels, Hz (None: every tick).
    rate_hz: float | None = None

    def __post_init__(self) -> None:
        _check_non_negative(
            "AttitudeSensorConfig", ("pitch_noise_sigma_deg", "pitch_rate_noise_sigma_deg_s"), self
        )
        for name in ("pitch_bias_deg", "pitch_rate_bias_deg_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"AttitudeSensorConfig.{name} must be finite")
        _check_rate("AttitudeSensorConfig", self.rate_hz)


@dataclass(frozen=True)
class SensorConfig:
    """The sensor suite; the defaults are the ``ideal`` preset."""

    depth: PressureSensorConfig = field(default_factory=PressureSensorConfig)
    attitude: AttitudeSensorConfig = field(default_factory=AttitudeSensorConfig)
    #: Whether the heave velocity w is measured (exactly, every tick), as the thesis assumes.
    heave_velocity_available: bool = True
    seed: int = 0


def sensor_preset(name: str) -> SensorConfig:
    """``"ideal"`` (the thesis's full exact state) or ``"realistic"`` (see module doc)."""
    if name == "ideal":
        return SensorConfig()
    if name == "realistic":
        return SensorConfig(
            depth=PressureSensorConfig(
                noise_sigma_pa=50.0, bias_pa=30.0, quantum_pa=10.0, rate_hz=20.0
            ),
            attitude=AttitudeSensorConfig(
                pitch_noise_sigma_deg=0.02,
                pitch_bias_deg=0.05,
                pitch_rate_noise_sigma_deg_s=math.degrees(2e-4),
                pitch_rate_bias_deg_s=math.degrees(1e-4),
                rate_hz=50.0,
            ),
            heave_velocity_available=False,
        )
    raise SensorError(f"unknown sensor preset {name!r}; expected 'ideal' or 'realistic'")


@dataclass(frozen=True)
class SensorReading:
    """One tick's readings; None where the channel gives nothing (absent or dropped out).

    The ``*_fresh`` flags say which values were sampled this tick (the rest are held).
    """

    time_s: float
    pressure_pa: float | None
    pitch_rad: float | None
    pitch_rate_rad_s: float | None
    heave_velocity_ft_s: float | None
    pressure_fresh: bool
    pitch_fresh: bool
    pitch_rate_fresh: bool
    heave_velocity_fresh: bool


class SensorChannel:
    """One measured quantity: sample-and-hold with noise, bias, quantisation and faults."""

    def __init__(
        self,
        truth: Callable[[Sequence[float]], float],
        noise_sigma: float,
        bias: float,
        quantum: float,
        rate_hz: float | None,
        rng: np.random.Generator,
    ) -> None:
        self._truth = truth
        self._noise_sigma = noise_sigma
        self._bias = bias
        self._quantum = quantum
        self._rate_hz = rate_hz
        self._rng = rng
        self._last_index = -1
        self._held: float | None = None
        self._stuck = False
        self._stuck_value: float | None = None
        self._dropout = False
        self._bias_step = 0.0

    # -- faults ---------------------------------------------------------------
    def set_stuck(self) -> None:
        """Repeat the value reported when the fault begins (or the next sample, if none yet)."""
        self._stuck = True
        self._stuck_value = self._held

    def clear_stuck(self) -> None:
        self._stuck = False
        self._stuck_value = None

    def set_dropout(self) -> None:
        """No readings (None) until cleared and the next sample arrives."""
        self._dropout = True
        self._held = None

    def clear_dropout(self) -> None:
        self._dropout = False

    def set_bias_step(self, offset: float) -> None:
        """Add ``offset`` (channel units) to every sample from now on."""
        if not math.isfinite(offset):
            raise SensorError(f"bias step must be finite, got {offset!r}")
        self._bias_step = float(offset)

    def clear_bias_step(self) -> None:
        self._bias_step = 0.0

    # -- sampling -------------------------------------------------------------
    def _is_sample_tick(self, t: float) -> bool:
        if self._rate_hz is None:
            return True
        index = math.floor(t * self._rate_hz + TIME_EPS_S)
        if index > self._last_index:
            self._last_index = index
            return True
        return False

    def _measure(self, x: Sequence[float]) -> float:
        # Noise is drawn at every sample instant, faulty or not, so the stream
        # (and thus the run) does not depend on when faults happen. A noiseless
        # channel draws nothing: N(0, 0) is exactly 0, and its generator serves
        # this channel alone.
        noise = self._rng.normal(0.0, self._noise_sigma) if self._noise_sigma > 0.0 else 0.0
        value = self._truth(x) + self._bias + self._bias_step + noise
        if self._quantum > 0.0:
            value = self._quantum * round(value / self._quantum)
        return value

    def sample(self, t: float, x: Sequence[float]) -> tuple[float | None, bool]:
        """(value or None, fresh) at tick time ``t`` for plant state ``x`` = [w, Q, theta, h]."""
        if not self._is_sample_tick(t):
            return self._held, False
        value = self._measure(x)
        if self._dropout:
            self._held = None
            return None, False
        if self._stuck:
            if self._stuck_value is None:
                self._stuck_value = value
            value = self._stuck_value
        self._held = value
        return value, True


class SensorSuite:
    """Depth (pressure), pitch, pitch rate and (optionally) heave velocity.

    ``sample(t, x_true)`` is called once per simulator tick with the plant state
    x_true = [w, Q, theta, h] (plant_sim.submarine indices); ticks must not go back in time.
    """

    def __init__(self, config: SensorConfig | None = None) -> None:
        self.config = config or SensorConfig()
        self.reset()

    def reset(self) -> None:
        """Clear faults and held samples and restart the noise from the seed."""
        cfg = self.config
        rng_depth, rng_pitch, rng_rate = (
            np.random.default_rng(s) for s in np.random.SeedSequence(cfg.seed).spawn(3)
        )
        d, a = cfg.depth, cfg.attitude
        self.depth = SensorChannel(
            truth=lambda x: depth_to_pressure_pa(
                float(x[H]), d.density_kg_m3, d.surface_pressure_pa
            ),
            noise_sigma=d.noise_sigma_pa,
            bias=d.bias_pa,
            quantum=d.quantum_pa,
            rate_hz=d.rate_hz,
            rng=rng_depth,
        )
        self.pitch = SensorChannel(
            truth=lambda x: float(x[THETA]),
            noise_sigma=deg_to_rad(a.pitch_noise_sigma_deg),
            bias=deg_to_rad(a.pitch_bias_deg),
            quantum=0.0,
            rate_hz=a.rate_hz,
            rng=rng_pitch,
        )
        self.pitch_rate = SensorChannel(
            truth=lambda x: float(x[Q]),
            noise_sigma=deg_to_rad(a.pitch_rate_noise_sigma_deg_s),
            bias=deg_to_rad(a.pitch_rate_bias_deg_s),
            quantum=0.0,
            rate_hz=a.rate_hz,
            rng=rng_rate,
        )
        self._last_t = -math.inf

    def sample(self, t: float, x_true: ArrayLike) -> SensorReading:
        state = np.asarray(x_true, dtype=float)
        if state.shape != (4,):
            raise SensorError(f"x_true must be 4 finite values [w, Q, theta, h], got {state!r}")
        return self.sample_floats(t, state.tolist())

    def sample_floats(self, t: float, x: list[float]) -> SensorReading:
        """``sample`` on the state as a list of 4 floats (Plant.sense: the plant's own),
        no array made: numpy's per-element overhead would dominate on 4 values."""
        if not math.isfinite(t):
            raise SensorError(f"sample time must be finite, got {t!r}")
        if t < self._last_t:
            raise SensorError(f"sample time went back from {self._last_t!r} s to {t!r} s")
        if len(x) != 4 or not all(map(math.isfinite, x)):
            raise SensorError(f"x_true must be 4 finite values [w, Q, theta, h], got {x!r}")
        self._last_t = t
        pressure, pressure_fresh = self.depth.sample(t, x)
        pitch, pitch_fresh = self.pitch.sample(t, x)
        rate, rate_fresh = self.pitch_rate.sample(t, x)
        heave = x[W] if self.config.heave_velocity_available else None
        return SensorReading(
            time_s=t,
            pressure_pa=pressure,
            pitch_rad=pitch,
            pitch_rate_rad_s=rate,
            heave_velocity_ft_s=heave,
            pressure_fresh=pressure_fresh,
            pitch_fresh=pitch_fresh,
            pitch_rate_fresh=rate_fresh,
            heave_velocity_fresh=heave is not None,
        )
