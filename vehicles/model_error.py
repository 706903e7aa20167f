"""Model error: the truth a plant simulates as a perturbation of a vehicle description.

A scenario's ``[plant.model_error]`` table scales and/or offsets coefficients of
the vehicle the plant simulates, while the autopilot keeps the nominal
description as its design model:

    [plant.model_error]
    Z_w = { scale = 1.2 }              # any coefficient of (2.4) by its name
    U_kn = { offset = 2 }              # forward speed, knots
    servo_lag = { scale = 2 }          # hydroplane lag time constant (2.20)-(2.21)
    plane_effectiveness = { scale = 0.75 }

Each term maps a value v to ``v * scale + offset`` (scale 1 and offset 0 by
default). Keys, beyond the sixteen coefficients of (2.4) (vehicles.description.
Coefficients):

- ``heave_mass``: heave inertia (mass + added mass); the w' row of (2.4), which
  is the heave force divided by it, is divided by the new/old ratio.
- ``pitch_inertia``: the same for the Q' row.
- ``pitch_restoring``: M_theta, the hydrostatic restoring term.
- ``plane_effectiveness``: every plane coefficient (Z_bow, Z_stern, M_bow, M_stern).
- ``U_kn``: forward speed in knots. Velocity terms of (2.2)-(2.3) grow with U and
  plane terms with U^2, so the w and Q columns of A are scaled by U/U0 and the
  plane columns of B by (U/U0)^2; the restoring, tank and wave columns are not.
  The sea's encounter frequency and wave gains follow the new speed too
  (plant_sim.plant).
- ``servo_lag``: the planes' lag time constant, s; ``plane_rate_limit``: their
  slew-rate limit, deg/s; ``pump_rate``: the tank pump's rate, slug/s.

Terms apply in the order above (coefficients, composite terms, speed) whatever
their order in the table, so an error is one definite truth.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

from hil.config import ConfigError, from_mapping
from hil.units import M_PER_FT
from vehicles.description import Coefficients, Vehicle

#: One knot (1852 m/h) in ft/s.
FT_S_PER_KNOT = 1852.0 / 3600.0 / M_PER_FT

#: Composite terms and the coefficients each scales.
_ROWS = {
    "heave_mass": tuple(f.name for f in fields(Coefficients) if f.name.startswith("Z_")),
    "pitch_inertia": tuple(f.name for f in fields(Coefficients) if f.name.startswith("M_")),
}
_PLANE_COEFFICIENTS = ("Z_bow", "Z_stern", "M_bow", "M_stern")
_SPEED_TERMS = ("Z_w", "Z_q", "M_w", "M_q")
#: Terms on the actuators (applied by the plant to its actuator configuration).
ACTUATOR_TERMS = ("servo_lag", "plane_rate_limit", "pump_rate")

#: Every key a model error may name.
KEYS: tuple[str, ...] = (
    *(f.name for f in fields(Coefficients)),
    "heave_mass",
    "pitch_inertia",
    "pitch_restoring",
    "plane_effectiveness",
    "U_kn",
    *ACTUATOR_TERMS,
)


@dataclass(frozen=True)
class ErrorTerm:
    """v -> v * scale + offset."""

    scale: float = 1.0
    offset: float = 0.0

    def __post_init__(self) -> None:
        for name in ("scale", "offset"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")

    def __call__(self, value: float) -> float:
        return value * self.scale + self.offset


@dataclass(frozen=True)
class ModelError:
    """The error terms of a truth, (key, term) sorted by key (see the module doc);
    empty = nominal."""

    terms: tuple[tuple[str, ErrorTerm], ...] = ()

    def __post_init__(self) -> None:
        keys = [k for k, _ in self.terms]
        unknown = sorted(set(keys) - set(KEYS))
        if unknown:
            raise ValueError(f"unknown model error key(s) {unknown}; expected some of {list(KEYS)}")
        if len(set(keys)) != len(keys):
            raise ValueError(f"a model error key is given twice in {keys}")
        object.__setattr__(self, "terms", tuple(sorted(self.terms)))

    @classmethod
    def of(cls, terms: Mapping[str, ErrorTerm]) -> ModelError:
        return cls(tuple(terms.items()))

    def __bool__(self) -> bool:
        return bool(self.terms)

    def __contains__(self, key: object) -> bool:
        return any(k == key for k, _ in self.terms)

    def as_table(self) -> dict[str, dict[str, float]]:
        """The terms as a TOML/JSON table (the form a scenario gives them in)."""
        return {k: {"scale": t.scale, "offset": t.offset} for k, t in self.terms}

    def term(self, key: str) -> ErrorTerm:
        return dict(self.terms).get(key, _NOMINAL)


_NOMINAL = ErrorTerm()


def model_error_from_toml(table: Any, where: str = "model_error") -> ModelError:
    """A ModelError from ``{key = {scale = s, offset = o}, ...}``; unknown keys name the key."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table of key = {{ scale = s, offset = o }}")
    unknown = sorted(set(table) - set(KEYS))
    if unknown:
        raise ConfigError(
            f"{where}: unknown model error key(s) {unknown}; expected some of {list(KEYS)}"
        )
    terms = {}
    for key, value in table.items():
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}.{key}: expected a table {{ scale = s, offset = o }}")
        terms[key] = from_mapping(ErrorTerm, value, f"{where}.{key}")
    return ModelError.of(terms)


def apply_model_error(vehicle: Vehicle, error: ModelError) -> Vehicle:
    """The truth: ``vehicle`` with ``error``'s coefficient and speed terms applied.

    The actuator terms (ACTUATOR_TERMS) are the plant's to apply to its actuators.
    """
    if not error:
        return vehicle
    c = {f.name: getattr(vehicle.coefficients, f.name) for f in fields(Coefficients)}
    for name in c:
        c[name] = error.term(name)(c[name])
    for key, names in _ROWS.items():
        ratio = error.term(key)(1.0)
        if ratio <= 0.0:
            raise ValueError(f"model error {key} must leave a positive inertia, got x{ratio}")
        for name in names:
            c[name] /= ratio
    c["M_theta"] = error.term("pitch_restoring")(c["M_theta"])
    for name in _PLANE_COEFFICIENTS:
        c[name] = error.term("plane_effectiveness")(c[name])
    speed_kn = error.term("U_kn")(vehicle.speed_ft_s / FT_S_PER_KNOT)
    speed = speed_kn * FT_S_PER_KNOT
    if not speed > 0.0:
        raise ValueError(f"model error U_kn leaves a speed of {speed_kn} kn; it must stay > 0")
    if "U_kn" in error:
        ratio = speed / vehicle.speed_ft_s
        for name in _SPEED_TERMS:
            c[name] *= ratio
        for name in _PLANE_COEFFICIENTS:
            c[name] *= ratio**2
    else:
        speed = vehicle.speed_ft_s
    return replace(
        vehicle,
        name=f"{vehicle.name} (with model error)",
        speed_ft_s=speed,
        coefficients=Coefficients(**c),
    )
