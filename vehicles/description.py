"""A vehicle's description as data: the heave/pitch model (2.4), actuators, hull data.

One TOML file per vehicle (``vehicles/<name>.toml``) names every coefficient of
(2.4) and where it comes from. Both processes read it: the autopilot as its
design model, the plant simulator as the truth (which a scenario's model error
may perturb, vehicles.model_error). Units are the thesis's: ft, slug, lbf, rad,
s; plane limits in deg (as configured).

    x = [w, Q, theta]      heave velocity (ft/s, positive down), pitch rate
                           (rad/s), pitch (rad)
    u = [dB, dS, M_e]      bow plane (rad), stern plane (rad), auxiliary
                           tank content (slug)
    d = [Z_wave, M_wave]   wave heave force (lbf), pitch moment (lbf ft)
    x' = A x + B u + R d   (2.5)
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.config import ConfigError, from_mapping, load_toml

Array = NDArray[np.float64]

#: Indices into the vehicle state [w, Q, theta, h] (the plant's and the estimate's).
W, Q, THETA, H = 0, 1, 2, 3
#: Indices into the input vector [dB, dS, M_e].
BOW, STERN, TANK = 0, 1, 2

#: Where the vehicle files live.
VEHICLE_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Coefficients:
    """The entries of (2.4): ``Z_*`` of the w' row, ``M_*`` of the Q' row, each named
    for what it multiplies (w, q, theta; bow, stern, tank; zwave, mwave)."""

    Z_w: float
    Z_q: float
    Z_theta: float
    Z_bow: float
    Z_stern: float
    Z_tank: float
    Z_zwave: float
    Z_mwave: float
    M_w: float
    M_q: float
    M_theta: float
    M_bow: float
    M_stern: float
    M_tank: float
    M_zwave: float
    M_mwave: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"coefficient {f.name} must be finite, got {value!r}")


@dataclass(frozen=True)
class Planes:
    """Hydroplane servos (section 2.4): limit, lag (2.20)-(2.21), rate limit."""

    limit_deg: float
    #: Pole of (2.20)-(2.21) at ``filter_step_s`` per step.
    filter_pole: float
    filter_step_s: float
    rate_limit_deg_s: float

    def __post_init__(self) -> None:
        if not 0.0 < self.filter_pole < 1.0:
            raise ValueError(f"planes.filter_pole must lie in (0, 1), got {self.filter_pole!r}")
        for name in ("limit_deg", "filter_step_s", "rate_limit_deg_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"planes.{name} must be positive and finite, got {value!r}")

    @property
    def time_constant_s(self) -> float:
        """Time constant of the continuous lag equal to (2.20)-(2.21) at its step, s."""
        return -self.filter_step_s / math.log(self.filter_pole)


@dataclass(frozen=True)
class Tank:
    """The auxiliary (trim) tank, input M_e of (2.4)."""

    pump_rate_slug_s: float
    limit_slug: float


@dataclass(frozen=True)
class WaveLoadConstants:
    """Hull constants of the wave loads (2.12)-(2.16) (Appendix A)."""

    C_M1: float
    C_Z1: float
    C_Z2: float
    rho_slug_ft3: float


@dataclass(frozen=True)
class Vehicle:
    """One vehicle: its model (2.4) at speed ``speed_ft_s`` and its actuators."""

    name: str
    source: str
    speed_ft_s: float
    hull_length_ft: float
    displacement_ft3: float
    coefficients: Coefficients
    planes: Planes
    tank: Tank
    wave_load_constants: WaveLoadConstants
    #: Table 2.3: sea state -> (a, b, c, d) of Z = a v + b, M = c v + d (2.19).
    sea_loads: Mapping[int, tuple[float, float, float, float]] = field(
        default_factory=lambda: MappingProxyType({})
    )
    #: The autopilot's tuning for this vehicle: a table of ``[autopilot.core]``'s form
    #: (control, estimator, trim, guidance ...) under which a configuration's own
    #: ``core`` table is laid (autopilot.runtime.config_from_mapping); empty: the
    #: code's defaults, which are the thesis submarine's tuning.
    tuning: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_ft_s) and self.speed_ft_s > 0.0):
            raise ValueError(f"speed_ft_s must be positive and finite, got {self.speed_ft_s!r}")

    @functools.cached_property
    def A(self) -> Array:
        """System matrix of (2.4) for x = [w, Q, theta]."""
        c = self.coefficients
        return _frozen([[c.Z_w, c.Z_q, c.Z_theta], [c.M_w, c.M_q, c.M_theta], [0.0, 1.0, 0.0]])

    @functools.cached_property
    def B(self) -> Array:
        """Input matrix of (2.4) for u = [dB rad, dS rad, M_e slug]."""
        c = self.coefficients
        return _frozen(
            [[c.Z_bow, c.Z_stern, c.Z_tank], [c.M_bow, c.M_stern, c.M_tank], [0.0, 0.0, 0.0]]
        )

    @functools.cached_property
    def R(self) -> Array:
        """Disturbance matrix of (2.4) for d = [Z_wave lbf, M_wave lbf ft]."""
        c = self.coefficients
        return _frozen([[c.Z_zwave, c.Z_mwave], [c.M_zwave, c.M_mwave], [0.0, 0.0]])

    @property
    def plane_limit_rad(self) -> float:
        return float(np.deg2rad(self.planes.limit_deg))


def _frozen(rows: list[list[float]]) -> Array:
    m = np.array(rows)
    m.setflags(write=False)
    return m


def depth_rate(w: float, theta: float, speed: float) -> float:
    """Depth kinematics (5.9): h' = w cos(theta) - U sin(theta), ft/s."""
    return float(w * math.cos(theta) - speed * math.sin(theta))


def vehicle_from_mapping(data: Mapping[str, Any], where: str = "vehicle") -> Vehicle:
    """A Vehicle from a parsed vehicle file; unknown keys are errors naming the key."""
    rest = dict(data)
    tuning = rest.pop("tuning", {})
    if not isinstance(tuning, Mapping):
        raise ConfigError(f"{where}.tuning: expected a table of [autopilot.core]'s form")
    loads = rest.pop("sea_loads", {})
    if not isinstance(loads, Mapping):
        raise ConfigError(f"{where}.sea_loads: expected a table of sea state = [a, b, c, d]")
    table: dict[int, tuple[float, float, float, float]] = {}
    for code, abcd in loads.items():
        if not (str(code).isdigit() and 1 <= int(code) <= 6):
            raise ConfigError(f"{where}.sea_loads: sea state {code!r} is not one of 1..6")
        values = tuple(abcd) if isinstance(abcd, list) else ()
        if len(values) != 4 or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in values
        ):
            raise ConfigError(f"{where}.sea_loads.{code}: expected 4 finite numbers [a, b, c, d]")
        table[int(code)] = tuple(float(v) for v in values)  # type: ignore[assignment]
    vehicle = from_mapping(Vehicle, rest, where)
    return replace(
        vehicle,
        sea_loads=MappingProxyType(dict(sorted(table.items()))),
        tuning=MappingProxyType(copy.deepcopy(dict(tuning))),
    )


@functools.cache
def load_vehicle(name_or_path: str) -> Vehicle:
    """The vehicle ``vehicles/<name>.toml``, or the file at a path ending in .toml."""
    path = Path(name_or_path) if name_or_path.endswith(".toml") else None
    if path is None:
        path = VEHICLE_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            known = sorted(p.stem for p in VEHICLE_DIR.glob("*.toml"))
            raise ConfigError(f"unknown vehicle {name_or_path!r}; expected one of {known}")
    return vehicle_from_mapping(load_toml(path), f"vehicle {path.name}")
