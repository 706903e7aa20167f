"""Sea model: wave spectrum, wave field and wave loads on the hull (thesis section 2.3).

Units. The spectrum (2.6)/(2.8) is in SI as the thesis prints it: H_s in m,
omega in rad/s, S(omega) in m^2 s. Everything the plant sees is in the thesis's
units: wave amplitudes A_i are converted to ft (through hil.units), g is
hil.units.G_FT_S2 in the force model, so F_1i (2.14) is an acceleration in
ft/s^2, Z_wave is in lbf and M_wave in lbf ft. The elevation v(t) (2.9) is in
ft, and Table 2.3's a and c are per ft of elevation.

Spectrum. Two forms of the Pierson-Moskowitz spectrum S = A w^-5 exp(-B w^-4),
B = 3.11 / H_s^2:

* "printed" (the default, the thesis's setting): (2.8) exactly as printed,
  A = 8.1e-3. It lacks the g^2 of (2.6), so its zeroth moment m0 is g^2 (about
  96) times smaller than the standard one and its amplitudes about 10x smaller.
* "standard": A = 8.1e-3 g^2 (g in m/s^2), for which H_s = 4 sqrt(m0).

Sea states 0-6 (Table 2.2) are H_s bands; sea state 5's band is misprinted
("2.5-2.0") and is taken as 2.5-4 m, sea state 6 as 4-6 m. The H_s used for a
sea state defaults to its band's upper edge (a conservative design value).
Sea state 0 has no waves at all: no components, zero loads.

Components (2.9)-(2.10). The frequency range holding the bulk of the energy,
from the closed-form cumulative energy int_0^w S = (A / 4B) exp(-B w^-4)
(``ENERGY_FRACTIONS`` of m0), is cut into N bands of equal width dw. Each band
gets one uniformly random frequency inside it and a uniformly random phase
(numpy.random.default_rng(seed)); A_i = sqrt(2 S(w_i) dw) (2.10). The thesis
samples band centres; a random frequency per band avoids the exact repetition
of an even grid after 2 pi / dw, which would be shorter than a long run.

Heading and encounter frequency. phi is the heading relative to the waves,
180 deg = head seas (the default). With phi = 180 deg and U = 8.43 ft/s the
coefficients of (2.12), (2.13), (2.16) reproduce (2.18)'s 2.2772e5, 1.4552e4
and 1.7780e7 (the last printed without the sign sgn(cos phi) = -1 gives).
Component i is met at w_e,i = |w_i - w_i^2 U cos(phi) / g| (U, g in ft units)
and varies as sin(w_e,i t + phase_i). Note that w_e reaches several times the
largest w_i in head seas; the integration step must resolve it.

Phasors on the plant's time grid. The plant asks for the sea at the grid of its RK4
stages, t_m = m s with s = dt / 2. There each component's phasor
z_i = exp(i (w_e,i t_m + phase_i)) (sin and cos of (2.9)'s argument) follows from
the previous point's by one complex product with exp(i w_e,i s) (``GridPhasors``),
instead of a sine and a cosine per component and stage. Every ``ANCHOR_STEPS`` grid
points the phasors are set from the argument itself, reduced modulo 2 pi in
double-double arithmetic (``grid_arguments``), so the products' rounding does not
accumulate: over an hour the phasors stay within 1e-12 of the exact values
(tests/test_waves.py), closer than the direct sum in float64, whose argument
w_e t + phase alone is rounded by ~1e-11 rad at t = 3600 s. Any other time (a
caller off the grid) takes the direct sum.

Load models, both usable as the plant's disturbance function
(t s, x = [w, Q, theta, h]) -> [Z_wave lbf, M_wave lbf ft], Z positive down:

``load(t, x)`` gives the pair as floats (the plant's path, x any sequence);
calling the model gives it as an array.

* affine (2.19): Z = a v + b, M = c v + d with Table 2.3; no depth dependence.
  v is the elevation met by the vehicle (2.9), positive up; Table 2.3's signs
  are used as printed.
* full (2.11)-(2.17) with the Appendix A constants. (2.14) prints H_s in the
  attenuation where the vehicle's depth belongs: here
  F_1i(h) = A_i w_i^2 exp(-w_i^2 h / g), h >= 0 the depth in ft (clipped at 0),
  so first-order loads decay as exp(-k h) and the second-order product
  F_i F_j as exp(-(k_i + k_j) h), k = w^2 / g. Z2 <= 0 is the suction pulling
  the hull up.
"""

from __future__ import annotations

import bisect
import functools
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Literal, NamedTuple, Protocol, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil import units
from plant_sim.submarine import THETA, H
from vehicles import THESIS_SUBMARINE, Vehicle
from vehicles import sea as sea_state

Array = NDArray[np.float64]
SpectrumForm = Literal["printed", "standard"]
LoadModel = Literal["affine", "full"]


class SeaConfigError(ValueError):
    """A sea configuration that does not describe a valid sea."""


# --- Spectrum (2.6), (2.8) ---------------------------------------------------

#: Phillips constant of (2.6)/(2.8).
PHILLIPS = 8.1e-3
#: B H_s^2 of (2.8), m^2 s^-4.
B_TIMES_HS2 = sea_state.B_TIMES_HS2
#: Fractions of m0 below the lowest and the highest band edge: the band range
#: leaves out the nearly energy-free low-frequency flank and the long w^-5 tail.
ENERGY_FRACTIONS = (1e-3, 0.995)

_SPECTRUM_A: Mapping[str, float] = MappingProxyType(
    {"printed": PHILLIPS, "standard": PHILLIPS * units.G_M_S2**2}
)


def _spectrum_a(form: str) -> float:
    try:
        return _SPECTRUM_A[form]
    except KeyError:
        raise ValueError(f"spectrum form {form!r} is not one of {list(_SPECTRUM_A)}") from None


def _check_hs(hs_m: float) -> float:
    if not np.isfinite(hs_m) or hs_m < 0.0:
        raise ValueError(f"significant wave height must be finite and >= 0 m, got {hs_m!r}")
    return float(hs_m)


def pm_spectrum(omega: ArrayLike, hs_m: float, form: SpectrumForm = "printed") -> Array:
    """S(omega) in m^2 s of (2.8) ("printed") or with (2.6)'s g^2 ("standard").

    ``omega`` in rad/s, >= 0 (S(0) = 0, the limit); vectorised.
    """
    a = _spectrum_a(form)
    hs = _check_hs(hs_m)
    w = np.asarray(omega, dtype=float)
    if np.any(~np.isfinite(w)) or np.any(w < 0.0):
        raise ValueError("omega must be finite and >= 0 rad/s")
    s = np.zeros_like(w)
    if hs == 0.0:
        return s
    pos = w > 0.0
    wp = w[pos]
    s[pos] = a * wp**-5 * np.exp(-B_TIMES_HS2 / hs**2 * wp**-4)
    return s


def spectral_moment0(hs_m: float, form: SpectrumForm = "printed") -> float:
    """m0 = int_0^inf S = A / (4 B) in m^2 (closed form); H_s = 4 sqrt(m0) for "standard"."""
    hs = _check_hs(hs_m)
    return _spectrum_a(form) * hs**2 / (4.0 * B_TIMES_HS2)


def pm_cumulative_energy(omega: ArrayLike, hs_m: float, form: SpectrumForm = "printed") -> Array:
    """int_0^omega S = m0 exp(-B omega^-4) in m^2, the closed form used to choose the bands."""
    hs = _check_hs(hs_m)
    w = np.asarray(omega, dtype=float)
    m0 = spectral_moment0(hs, form)
    if hs == 0.0:
        return np.zeros_like(w)
    with np.errstate(divide="ignore"):
        return m0 * np.exp(-B_TIMES_HS2 / hs**2 * w**-4.0)


def pm_energy_quantile(fraction: ArrayLike, hs_m: float) -> Array:
    """The omega (rad/s) below which ``fraction`` of m0 lies (inverse of the cumulative energy).

    The same for both forms, which differ only by a constant factor.
    """
    hs = _check_hs(hs_m)
    p = np.asarray(fraction, dtype=float)
    if hs == 0.0:
        raise ValueError("a sea with H_s = 0 has no energy to take quantiles of")
    if np.any(~((p > 0.0) & (p < 1.0))):
        raise ValueError(f"energy fractions must lie in (0, 1), got {fraction!r}")
    return (B_TIMES_HS2 / hs**2 / -np.log(p)) ** 0.25


def pm_peak_frequency(hs_m: float) -> float:
    """Modal frequency (4B/5)^(1/4) in rad/s where S peaks (either form)."""
    return sea_state.pm_peak_frequency(_check_hs(hs_m))


def frequency_bands(hs_m: float, n_bands: int) -> Array:
    """N + 1 edges (rad/s) of N equal bands spanning ``ENERGY_FRACTIONS`` of the energy."""
    if n_bands < 1:
        raise ValueError(f"need at least one frequency band, got {n_bands}")
    lo, hi = pm_energy_quantile(ENERGY_FRACTIONS, hs_m)
    return np.linspace(lo, hi, n_bands + 1)


encounter_frequency = sea_state.encounter_frequency
_cos_snapped = sea_state.cos_snapped


# --- Sea states (Table 2.2) and the affine loads (Table 2.3) -----------------

SEA_STATE_BANDS_M = sea_state.SEA_STATE_BANDS_M


class AffineConstants(NamedTuple):
    """(2.19): Z = a v + b (a lbf/ft, b lbf), M = c v + d (c lbf ft/ft, d lbf ft)."""

    a: float
    b: float
    c: float
    d: float


#: The row of Table 2.3 for sea state 0 (no waves): all zeros.
CALM = AffineConstants(0.0, 0.0, 0.0, 0.0)


def affine_constants(vehicle: Vehicle, sea_state: int) -> AffineConstants:
    """(a, b, c, d) of (2.19) for ``vehicle``'s hull at ``sea_state`` (its Table 2.3)."""
    sea_state_band(sea_state)
    if sea_state == 0:
        return CALM
    if sea_state not in vehicle.sea_loads:
        raise SeaConfigError(f"vehicle {vehicle.name!r} has no sea_loads for sea state {sea_state}")
    return AffineConstants(*vehicle.sea_loads[sea_state])


def sea_state_band(code: int) -> tuple[float, float]:
    """(lowest, highest) H_s in m of sea state ``code`` (Table 2.2)."""
    if isinstance(code, bool) or code not in SEA_STATE_BANDS_M:
        raise SeaConfigError(f"sea state must be one of {list(SEA_STATE_BANDS_M)}, got {code!r}")
    return SEA_STATE_BANDS_M[code]


# --- The load gains of (2.12)-(2.16), from the hull constants (Appendix A) ------


class LoadGains(NamedTuple):
    """Coefficients multiplying the F_1i sums in (2.12), (2.13), (2.16) (cf. (2.18)).

    z1 in slug (x ft/s^2 -> lbf), z2 in slug s^2/ft (x (ft/s^2)^2 -> lbf),
    m1 in slug ft (x ft/s^2 -> lbf ft), including sgn(cos phi).
    """

    z1: float
    z2: float
    m1: float


def load_gains(
    heading_rad: float, speed_ft_s: float, vehicle: Vehicle = THESIS_SUBMARINE
) -> LoadGains:
    """(2.12), (2.13), (2.16) at heading phi and speed U for ``vehicle``'s hull: its
    displacement, length and wave-load constants (the thesis's: Appendix A)."""
    k = vehicle.wave_load_constants
    sin_phi = float(np.sin(heading_rad))
    cos_phi = _cos_snapped(heading_rad)
    mass = vehicle.displacement_ft3 * k.rho_slug_ft3
    z1 = k.C_Z1 * mass * (1.5 * sin_phi**2 + 1.0) * (1.0 - 0.02 * speed_ft_s * cos_phi)
    z2 = (
        mass
        * (3.0 + sin_phi**2)
        / (units.G_FT_S2 * 10.0 ** abs(sin_phi))
        * k.C_Z2
        * (1.0 - 0.04 * speed_ft_s * cos_phi)
    )
    m1 = (
        k.C_M1
        * vehicle.hull_length_ft
        * mass
        * (1.0 - 0.02 * speed_ft_s * cos_phi)
        * np.sign(cos_phi)
    )
    return LoadGains(z1=z1, z2=z2, m1=float(m1))


# --- Configuration -----------------------------------------------------------


@dataclass(frozen=True)
class SeaConfig:
    """One sea: its state, spectrum, load model and random draw.

    ``hs_m`` None uses the upper edge of the sea state's band; otherwise it must
    lie in the band (lo, hi] (0 for sea state 0). ``heading_deg`` is phi, the
    heading relative to the waves (180 = head seas); ``speed_ft_s`` is U for the
    encounter frequency and the gains of (2.12)-(2.16), None: the simulated vehicle's
    (the plant fills it in, plant_sim.plant.truth_sea); ``c_m2`` is C_M2 of (2.17),
    which Appendix A does not give (0 matches (2.18), which has no M2 term).
    """

    sea_state: int = 1
    hs_m: float | None = None
    spectrum: SpectrumForm = "printed"
    load_model: LoadModel = "affine"
    n_components: int = 100
    seed: int = 0
    heading_deg: float = 180.0
    speed_ft_s: float | None = None
    c_m2: float = 0.0

    def __post_init__(self) -> None:
        lo, hi = sea_state_band(self.sea_state)
        if self.hs_m is not None:
            if not (np.isfinite(self.hs_m) and self.hs_m >= 0.0):
                raise SeaConfigError(f"hs_m must be finite and >= 0 m, got {self.hs_m!r}")
            in_band = self.hs_m == 0.0 if self.sea_state == 0 else lo < self.hs_m <= hi
            if not in_band:
                raise SeaConfigError(
                    f"hs_m = {self.hs_m} m is outside sea state {self.sea_state}'s band "
                    f"({lo}, {hi}] m"
                )
        if self.spectrum not in _SPECTRUM_A:
            raise SeaConfigError(f"spectrum {self.spectrum!r} is not one of {list(_SPECTRUM_A)}")
        if self.load_model not in ("affine", "full"):
            raise SeaConfigError(f"load_model {self.load_model!r} is not 'affine' or 'full'")
        if isinstance(self.n_components, bool) or self.n_components < 1:
            raise SeaConfigError(f"n_components must be >= 1, got {self.n_components!r}")
        if isinstance(self.seed, bool) or self.seed < 0:
            raise SeaConfigError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not np.isfinite(self.heading_deg):
            raise SeaConfigError(f"heading_deg must be finite, got {self.heading_deg!r}")
        if self.speed_ft_s is not None and not (
            np.isfinite(self.speed_ft_s) and self.speed_ft_s >= 0.0
        ):
            raise SeaConfigError(f"speed_ft_s must be finite and >= 0, got {self.speed_ft_s!r}")
        if not np.isfinite(self.c_m2):
            raise SeaConfigError(f"c_m2 must be finite, got {self.c_m2!r}")

    @property
    def significant_height_m(self) -> float:
        """The H_s (m) this sea uses."""
        return sea_state_band(self.sea_state)[1] if self.hs_m is None else self.hs_m

    @property
    def heading_rad(self) -> float:
        return units.deg_to_rad(self.heading_deg)

    def at_speed(self, vehicle: Vehicle) -> SeaConfig:
        """This sea with ``speed_ft_s`` filled in from ``vehicle`` when not given."""
        if self.speed_ft_s is not None:
            return self
        return replace(self, speed_ft_s=vehicle.speed_ft_s)

    @property
    def speed(self) -> float:
        """U of the encounter frequency and the gains, ft/s (the sea must be at_speed)."""
        if self.speed_ft_s is None:
            raise SeaConfigError("the sea's speed_ft_s is not set: take it at_speed(vehicle)")
        return self.speed_ft_s


# --- Wave field (2.9)-(2.10) ---------------------------------------------------


def _readonly(a: ArrayLike) -> Array:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class WaveField:
    """N sinusoidal components met by the vehicle; arrays are read-only.

    omega: wave frequency w_i (rad/s); omega_e: encounter frequency (rad/s);
    amplitude_ft: A_i (ft); phase: phase_i (rad).
    """

    omega: Array
    omega_e: Array
    amplitude_ft: Array
    phase: Array

    def __post_init__(self) -> None:
        arrays = {name: _readonly(getattr(self, name)) for name in self.__dataclass_fields__}
        shapes = {a.shape for a in arrays.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 1:
            raise ValueError(f"wave field arrays must be 1-D of one length, got shapes {shapes}")
        if np.any(arrays["omega"] < 0.0) or np.any(arrays["omega_e"] < 0.0):
            raise ValueError("wave and encounter frequencies must be >= 0")
        for name, a in arrays.items():
            object.__setattr__(self, name, a)

    @classmethod
    def from_config(cls, cfg: SeaConfig, vehicle: Vehicle = THESIS_SUBMARINE) -> WaveField:
        """Draw the components of ``cfg``'s sea (empty for H_s = 0), met at ``cfg``'s
        speed or, when it gives none, ``vehicle``'s."""
        cfg = cfg.at_speed(vehicle)
        hs = cfg.significant_height_m
        if hs == 0.0:
            empty = np.empty(0)
            return cls(empty, empty, empty, empty)
        edges = frequency_bands(hs, cfg.n_components)
        rng = np.random.default_rng(cfg.seed)
        omega = rng.uniform(edges[:-1], edges[1:])
        phase = rng.uniform(0.0, 2.0 * np.pi, cfg.n_components)
        amplitude_m = np.sqrt(2.0 * pm_spectrum(omega, hs, cfg.spectrum) * np.diff(edges))
        return cls(
            omega=omega,
            omega_e=encounter_frequency(omega, cfg.heading_rad, cfg.speed),
            amplitude_ft=units.m_to_ft(amplitude_m),
            phase=phase,
        )

    @property
    def wavenumber_per_ft(self) -> Array:
        """Deep-water wavenumber k_i = w_i^2 / g, 1/ft (the depth attenuation rate)."""
        return self.omega**2 / units.G_FT_S2

    def arguments(self, t: ArrayLike) -> Array:
        """w_e,i t + phase_i in rad, shape t.shape + (N,); a new array."""
        if _is_scalar(t):  # the simulator's path: the same products without the outer's overhead
            arg = t * self.omega_e
        else:
            arg = np.multiply.outer(np.asarray(t, dtype=float), self.omega_e)
        arg += self.phase
        return arg

    def elevation_ft(self, t: ArrayLike) -> Array:
        """v(t) = sum A_i sin(w_e,i t + phase_i) (2.9), ft; t scalar or array (s)."""
        arg = self.arguments(t)
        return np.sin(arg, out=arg).dot(self.amplitude_ft)


def _is_scalar(t: ArrayLike) -> bool:
    # np.float64 is a float; a 0-d array takes the array path (and gives a 0-d array).
    return isinstance(t, float | int)


#: Values kept per function of time alone, off the grid. One RK4 step asks for t,
#: t + dt/2 (twice) and t + dt, and the plant's truth for the time the step ended on.
_TIME_MEMO_SIZE = 4
_T = TypeVar("_T")


def _memo_by_time(fn: Callable[[float], _T]) -> Callable[[float], _T]:
    """``fn`` of a scalar time memoised by exact time (repeats give the very same value)."""
    return functools.lru_cache(maxsize=_TIME_MEMO_SIZE)(fn)


# --- Phasors on a fixed time grid ----------------------------------------------

#: Grid points between two anchors of ``GridPhasors``: the recurrence's rounding grows
#: by ~2e-16 per product, so 1000 products stay below 1e-12 (tests/test_waves.py).
ANCHOR_STEPS = 1000
#: Grid points whose phasors ``GridPhasors`` keeps.
_RECENT = 4
#: A time within this many float64 ulps (relative 2^-52) of a grid point is that point.
GRID_ULPS = 16
_GRID_RELATIVE = GRID_ULPS * 2.0**-52
#: 2 pi as a double-double (hi + lo) and Veltkamp's splitting constant 2^27 + 1.
_TWO_PI_HI = 6.283185307179586
_TWO_PI_LO = 2.4492935982947064e-16
_SPLIT = 134217729.0


def _two_product(a: Array | float, b: Array | float) -> tuple[Array, Array]:
    """(p, e) with p = fl(a b) and a b = p + e exactly (Dekker's product, element-wise)."""
    p = np.multiply(a, b)
    ca, cb = np.multiply(_SPLIT, a), np.multiply(_SPLIT, b)
    a_hi = ca - (ca - a)
    b_hi = cb - (cb - b)
    a_lo, b_lo = np.subtract(a, a_hi), np.subtract(b, b_hi)
    return p, ((a_hi * b_hi - p) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo


def grid_arguments(omega_e: Array, phase: Array, step_s: float, m: int) -> Array:
    """w_e,i (m s) + phase_i reduced modulo 2 pi into about [-pi, 3 pi), rad.

    The product w_e,i m s is formed in double-double arithmetic and reduced with
    2 pi in double-double, so the result is within a few ulps of pi of the exact
    argument of the real time m s at any m < 2^53 (the float64 product alone is off
    by ~|w_e t| 1e-16).
    """
    p1, e1 = _two_product(omega_e, float(step_s))
    p2, e2 = _two_product(p1, float(m))
    n = np.round(p2 / _TWO_PI_HI)
    q, eq = _two_product(n, _TWO_PI_HI)
    # p2 - q is exact (Sterbenz: q is within a factor 2 of p2, or 0).
    return (p2 - q) + ((e2 + m * e1) - eq - n * _TWO_PI_LO) + phase


class GridPhasors:
    """Unit phasors z_i = exp(i (w_e,i t_m + phase_i)) of a wave field on t_m = m s.

    ``at(m)`` is a pure function of m: the phasors at the anchor m - m % ANCHOR_STEPS
    (``grid_arguments``), rotated by exp(i w_e,i s) once per grid point after it. The
    plant's RK4 asks for m, m + 1, m + 1, m + 2, ...: one complex product per
    component and grid point (a new array each time; the caller must not modify it).
    """

    def __init__(self, field: WaveField, step_s: float) -> None:
        if not (np.isfinite(step_s) and step_s > 0):
            raise ValueError(f"grid step must be positive, got {step_s!r}")
        self.step_s = float(step_s)
        self._omega_e, self._phase = field.omega_e, field.phase
        theta = grid_arguments(field.omega_e, np.zeros_like(field.phase), self.step_s, 1)
        self._rotation = np.cos(theta) + 1j * np.sin(theta)
        self._m: int | None = None
        self._z = self._rotation
        #: The last grid points' phasors (a caller stepping back a little, e.g. the
        #: plant's truth after an RK4 step, finds them here), oldest first.
        self._recent: dict[int, NDArray[np.complex128]] = {}

    def index(self, t: float) -> int | None:
        """The grid index of t (s), or None when t is not on the grid (within GRID_ULPS)."""
        step = self.step_s
        m = round(t / step)
        return m if abs(t - m * step) <= _GRID_RELATIVE * max(abs(t), step) else None

    def _anchor(self, m: int) -> NDArray[np.complex128]:
        arg = grid_arguments(self._omega_e, self._phase, self.step_s, m)
        return np.cos(arg) + 1j * np.sin(arg)

    def at(self, m: int) -> NDArray[np.complex128]:
        """z at grid point m (cos of (2.9)'s argument in .real, sin in .imag)."""
        if m != self._m:
            z = self._recent.get(m)
            if z is None:
                if self._m is not None and m == self._m + 1 and m % ANCHOR_STEPS:
                    z = self._z * self._rotation
                else:  # a jump: from the anchor, as the walk would have come
                    base = m - m % ANCHOR_STEPS
                    z = self._anchor(base)
                    for _ in range(m - base):
                        z = z * self._rotation
                self._recent[m] = z
                if len(self._recent) > _RECENT:
                    del self._recent[next(iter(self._recent))]
            self._m, self._z = m, z
        return self._z


# --- Load models -------------------------------------------------------------


class WaveLoads(Protocol):
    """A disturbance function of the plant that also knows the elevation at the vehicle."""

    def __call__(self, t: float, x: Array) -> Array: ...

    def load(self, t: float, x: Sequence[float]) -> tuple[float, float]: ...

    def elevation_at(self, t: float) -> float: ...

    def elevation_ft(self, t: ArrayLike) -> Array: ...


class _FieldLoads(ABC):
    """What both load models share: the wave field's phasors at a scalar time, by
    recurrence on the grid of step ``grid_step_s`` (s) when one is given, else by the
    direct sum (memoised by time), and the elevation (2.9) from them."""

    def __init__(self, field: WaveField, grid_step_s: float | None = None) -> None:
        self.field = field
        self._grid = (
            None if grid_step_s is None or not field.omega.size else GridPhasors(field, grid_step_s)
        )
        self._direct = _memo_by_time(self._direct_phasors)
        self._elevation_m: int | None = None
        self._elevation = 0.0

    def _direct_phasors(self, t: float) -> NDArray[np.complex128]:
        """exp(i (w_e,i t + phase_i)) at a scalar time t (s), by a cosine and a sine each."""
        arg = self.field.arguments(t)
        return np.cos(arg) + 1j * np.sin(arg)

    def phasors(self, t: float) -> NDArray[np.complex128]:
        """exp(i (w_e,i t + phase_i)) at a scalar time t (s): cos of (2.9)'s argument in
        .real, sin in .imag; not to be modified."""
        if self._grid is not None:
            m = self._grid.index(t)
            if m is not None:
                return self._grid.at(m)
        return self._direct(t)

    def elevation_ft(self, t: ArrayLike) -> Array:
        """v(t) of (2.9) at the vehicle, ft; t scalar or array (s)."""
        if _is_scalar(t):
            return np.float64(self.elevation_at(float(t)))
        return self.field.elevation_ft(t)

    def elevation_at(self, t: float) -> float:
        """v(t) of (2.9) at a scalar time t (s), ft; kept for the last grid point asked
        (an RK4 step asks for each of its midpoint and end twice)."""
        grid = self._grid
        if grid is not None:
            m = grid.index(t)
            if m is not None:
                if m != self._elevation_m:
                    self._elevation = float(grid.at(m).imag @ self.field.amplitude_ft)
                    self._elevation_m = m
                return self._elevation
        return float(self.field.elevation_ft(t))

    def __call__(self, t: float, x: Array) -> Array:
        """[Z_wave lbf, M_wave lbf ft] at time t and state x = [w, Q, theta, h]."""
        return np.array(self.load(t, x))

    @abstractmethod
    def load(self, t: float, x: Sequence[float]) -> tuple[float, float]:
        """(Z_wave lbf, M_wave lbf ft) at time t (s) and state x = [w, Q, theta, h]."""


class AffineWaveLoads(_FieldLoads):
    """(2.19): Z = a v + b, M = c v + d with the vehicle's Table 2.3; no depth dependence."""

    def __init__(
        self, field: WaveField, constants: AffineConstants, grid_step_s: float | None = None
    ) -> None:
        super().__init__(field, grid_step_s)
        self.constants = constants

    def load(self, t: float, x: Sequence[float]) -> tuple[float, float]:
        """(Z_wave lbf, M_wave lbf ft) at time t; ``x`` is unused (no depth dependence)."""
        a, b, c, d = self.constants
        v = self.elevation_at(t)
        return a * v + b, c * v + d


class LoadParts(NamedTuple):
    """The four terms of (2.11) and (2.15): z in lbf, m in lbf ft."""

    z1: float
    z2: float
    m1: float
    m2: float


class FullWaveLoads(_FieldLoads):
    """(2.11)-(2.17) with depth attenuation F_1i(h) = A_i w_i^2 exp(-k_i h).

    The double sum of (2.13) is the square of the single sum of F_1i sin(...),
    so it is evaluated in O(N). The sums of F_1i(h) sin and F_1i(h) cos are the
    imaginary and real parts of one complex sum, sum (F_1i(0) z_i) exp(-k_i h), with
    the phasors z_i of the components (``GridPhasors``): F_1i(0) z_i is formed once
    per time, the attenuation once per RK4 stage (its depth).
    """

    def __init__(
        self,
        field: WaveField,
        cfg: SeaConfig,
        vehicle: Vehicle,
        grid_step_s: float | None = None,
    ) -> None:
        super().__init__(field, grid_step_s)
        self.gains = load_gains(cfg.heading_rad, cfg.speed, vehicle)
        self._m2_per_rad = -cfg.c_m2 * vehicle.hull_length_ft
        self._f_surface = field.amplitude_ft * field.omega**2
        self._minus_k = -field.wavenumber_per_ft
        self._weighted_t: float | None = None
        self._weighted = np.zeros((field.omega.size, 2))
        self._attenuation = np.empty(field.omega.size)

    def _surface_phasors(self, t: float) -> Array:
        """F_1i(0) exp(i (w_e,i t + phase_i)) at a scalar time t (s) as an (N, 2) array of
        (real, imaginary) pairs, kept for the last t."""
        if t != self._weighted_t:
            self._weighted = (self._f_surface * self.phasors(t)).view(np.float64).reshape(-1, 2)
            self._weighted_t = t
        return self._weighted

    def _sums(self, t: float, h: float) -> tuple[float, float]:
        """(sum F_1i(h) sin(...), sum F_1i(h) cos(...)) at time t (s), depth h (ft): the
        attenuation exp(-k_i h) in place, then one real product with the (N, 2) pairs
        (numpy's per-call cost, not the N multiplications, is what a call costs)."""
        e = self._attenuation
        np.multiply(self._minus_k, max(h, 0.0), out=e)
        np.exp(e, out=e)
        real, imag = (e @ self._surface_phasors(t)).tolist()
        return imag, real

    def _terms(self, t: float, x: Sequence[float]) -> tuple[float, float, float, float]:
        """(Z1 (2.12), Z2 (2.13), M1 (2.16), M2 (2.17)) at time t and state x."""
        s, c = self._sums(float(t), float(x[H]))
        gains = self.gains
        z2 = -gains.z2 * s**2
        return gains.z1 * s, z2, gains.m1 * c, self._m2_per_rad * float(x[THETA]) * z2

    def parts(self, t: float, x: Sequence[float]) -> LoadParts:
        """Z1 (2.12), Z2 (2.13), M1 (2.16), M2 (2.17) at time t and state x = [w, Q, theta, h]."""
        return LoadParts(*self._terms(t, x))

    def load(self, t: float, x: Sequence[float]) -> tuple[float, float]:
        """(Z_wave = Z1 + Z2 lbf, M_wave = M1 + M2 lbf ft)."""
        z1, z2, m1, m2 = self._terms(t, x)
        return z1 + z2, m1 + m2


def make_wave_loads(
    cfg: SeaConfig, vehicle: Vehicle = THESIS_SUBMARINE, grid_step_s: float | None = None
) -> WaveLoads:
    """The load model ``cfg.load_model`` names on ``vehicle``'s hull, on the wave field
    ``cfg`` draws (at the vehicle's speed unless ``cfg`` gives one); with phasors on the
    time grid of step ``grid_step_s`` (s) when given (``GridPhasors``)."""
    cfg = cfg.at_speed(vehicle)
    field = WaveField.from_config(cfg, vehicle)
    if cfg.load_model == "affine":
        return AffineWaveLoads(field, affine_constants(vehicle, cfg.sea_state), grid_step_s)
    return FullWaveLoads(field, cfg, vehicle, grid_step_s)


# --- Scheduled sea-state changes ---------------------------------------------


@dataclass(frozen=True)
class SeaEvent:
    """From ``start_s`` on, the sea is ``sea``."""

    start_s: float = 0.0
    sea: SeaConfig = SeaConfig()


@dataclass(frozen=True)
class SeaScheduleConfig:
    """Sea-state changes in time order and the cross-fade (s) into each new sea."""

    events: tuple[SeaEvent, ...] = (SeaEvent(),)
    crossfade_s: float = 10.0


class SeaSchedule:
    """Sea states switched at scheduled times, cross-faded linearly so the loads do not step.

    Event k's loads apply from its start; over [start_k, start_k + crossfade_s]
    the output moves linearly from event k-1's loads to event k's. The first
    event also applies before its start. The elevation is blended the same way.
    """

    def __init__(
        self,
        events: Sequence[tuple[float, SeaConfig]],
        crossfade_s: float = 10.0,
        vehicle: Vehicle = THESIS_SUBMARINE,
        grid_step_s: float | None = None,
    ) -> None:
        """``grid_step_s``: the step (s) of the time grid the loads are asked on most
        (the plant's RK4 stages, dt / 2), on which the phasors recur (``GridPhasors``)."""
        if not events:
            raise SeaConfigError("a sea schedule needs at least one event")
        starts = [float(s) for s, _ in events]
        if not all(np.isfinite(starts)):
            raise SeaConfigError(f"event start times must be finite, got {starts}")
        gaps = np.diff(starts)
        if np.any(gaps <= 0.0):
            raise SeaConfigError(f"event start times must increase strictly, got {starts}")
        if not (np.isfinite(crossfade_s) and crossfade_s >= 0.0):
            raise SeaConfigError(f"crossfade_s must be finite and >= 0, got {crossfade_s!r}")
        if gaps.size and crossfade_s > gaps.min():
            raise SeaConfigError(
                f"crossfade_s = {crossfade_s} s exceeds the shortest gap between events, "
                f"{gaps.min()} s"
            )
        self._starts = np.array(starts)
        self._start_list = starts
        self.crossfade_s = float(crossfade_s)
        self.loads: list[WaveLoads] = [
            make_wave_loads(cfg, vehicle, grid_step_s) for _, cfg in events
        ]
        self._single = self.loads[0] if len(self.loads) == 1 else None

    @classmethod
    def from_config(
        cls,
        cfg: SeaScheduleConfig,
        vehicle: Vehicle = THESIS_SUBMARINE,
        grid_step_s: float | None = None,
    ) -> SeaSchedule:
        """The schedule ``cfg`` describes, on ``vehicle``'s hull (``grid_step_s``: see
        ``__init__``)."""
        return cls([(e.start_s, e.sea) for e in cfg.events], cfg.crossfade_s, vehicle, grid_step_s)

    def weights(self, t: ArrayLike) -> tuple[NDArray[np.intp], Array]:
        """(k, alpha) per t: event k is active, output (1 - alpha) L_{k-1} + alpha L_k.

        Vectorised; ``_weight`` is the same for one scalar t.
        """
        tt = np.asarray(t, dtype=float)
        k = np.maximum(np.searchsorted(self._starts, tt, side="right") - 1, 0)
        if self.crossfade_s == 0.0:
            return k, np.ones_like(tt)
        alpha = np.clip((tt - self._starts[k]) / self.crossfade_s, 0.0, 1.0)
        return k, np.where(k == 0, 1.0, alpha)

    def active(self, t: float) -> int:
        """Index of the event whose sea holds (or is fading in) at time t."""
        return int(self.weights(t)[0])

    def _weight(self, t: float) -> tuple[int, float]:
        """``weights`` for one scalar t, without numpy: this runs for every RK4 stage."""
        k = max(bisect.bisect_right(self._start_list, t) - 1, 0)
        alpha = 1.0
        if k > 0 and self.crossfade_s > 0.0:
            alpha = min(max((t - self._start_list[k]) / self.crossfade_s, 0.0), 1.0)
        return k, alpha

    def load(self, t: float, x: Sequence[float]) -> tuple[float, float]:
        """(Z_wave lbf, M_wave lbf ft) of the active sea, cross-faded after a switch:
        alpha L_k + (1 - alpha) L_(k-1) (alpha = 1: L_k alone)."""
        if self._single is not None:  # one sea: no schedule to look up
            return self._single.load(t, x)
        k, alpha = self._weight(t)
        z, m = self.loads[k].load(t, x)
        if alpha < 1.0:
            z_prev, m_prev = self.loads[k - 1].load(t, x)
            z, m = alpha * z + (1.0 - alpha) * z_prev, alpha * m + (1.0 - alpha) * m_prev
        return z, m

    def __call__(self, t: float, x: Array) -> Array:
        """[Z_wave lbf, M_wave lbf ft] of ``load`` as an array."""
        return np.array(self.load(t, x))

    def elevation_at(self, t: float) -> float:
        """Elevation at the vehicle (ft) at a scalar time t (s), blended like the loads."""
        k, alpha = self._weight(t)
        v = self.loads[k].elevation_at(t)
        if alpha < 1.0:
            v = alpha * v + (1.0 - alpha) * self.loads[k - 1].elevation_at(t)
        return v

    def elevation_ft(self, t: ArrayLike) -> Array:
        """Elevation at the vehicle (ft), blended like the loads; t scalar or array (s)."""
        if _is_scalar(t):
            return np.float64(self.elevation_at(float(t)))
        k, alpha = self.weights(t)
        v = np.zeros_like(alpha)
        for j, loads in enumerate(self.loads):
            weight = np.where(k == j, alpha, 0.0) + np.where(k == j + 1, 1.0 - alpha, 0.0)
            if np.any(weight != 0.0):
                v = v + weight * loads.elevation_ft(t)
        return v
