"""Parameter registry: the tunables a ground station reads and writes.

Every tunable of the autopilot (controller gains, guidance limits, failsafe
settings) is a named parameter with a range, a unit and a description, in the
internal units of the thesis (ft, slug, lbf, rad, s). The registry is what the
MAVLink parameter protocol serves (``autopilot.gcs_link``) and what a
MAVProxy-style parameter file loads into; it knows nothing about the wire.

Names follow ArduPilot's rules: at most 16 characters of ``[A-Z0-9_]`` (the
size of PARAM_VALUE.param_id). Values are kept as ``float`` for ``"float"``
parameters and as ``int`` for ``"int"``, ``"bool"`` (0/1) and ``"enum"`` ones.
Indexes are the registration order and never change, so a ground station's
cached list stays valid for the life of the process.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

ParamKind = Literal["float", "int", "bool", "enum"]
ParamValue = float | int
OnChange = Callable[[ParamValue], None]

_NAME_RE = re.compile(r"[A-Z0-9_]{1,16}")
_KINDS = ("float", "int", "bool", "enum")


class ParameterError(ValueError):
    """A parameter definition or a use of the registry that is wrong."""


class UnknownParameterError(ParameterError, KeyError):
    """A name or index that is not in the registry."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its name, default, closed range [minimum, maximum], kind and meaning.

    ``choices`` (value -> label) is required for ``"enum"`` and names the only
    values accepted; ``"bool"`` accepts 0 and 1. ``unit`` uses the internal
    units (``"ft"``, ``"rad"``, ``"s"``, ``""`` for dimensionless).
    """

    name: str
    default: float
    minimum: float
    maximum: float
    kind: ParamKind = "float"
    unit: str = ""
    description: str = ""
    choices: Mapping[int, str] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME_RE.fullmatch(self.name):
            raise ParameterError(
                f"parameter name {self.name!r} must be 1-16 characters of [A-Z0-9_]"
            )
        if self.kind not in _KINDS:
            raise ParameterError(f"{self.name}: kind {self.kind!r} is not one of {_KINDS}")
        if not all(math.isfinite(v) for v in (self.default, self.minimum, self.maximum)):
            raise ParameterError(f"{self.name}: default and range must be finite")
        if self.minimum > self.maximum:
            raise ParameterError(f"{self.name}: minimum {self.minimum} > maximum {self.maximum}")
        if self.kind == "bool" and (self.minimum, self.maximum) != (0, 1):
            raise ParameterError(f"{self.name}: a bool parameter has the range [0, 1]")
        if self.kind == "enum":
            if not self.choices:
                raise ParameterError(f"{self.name}: an enum parameter needs choices")
            object.__setattr__(self, "choices", dict(self.choices))
        elif self.choices is not None:
            raise ParameterError(f"{self.name}: only enum parameters have choices")
        reason = self.refusal(self.default)
        if reason is not None:
            raise ParameterError(f"{self.name}: default {reason}")

    @property
    def is_integer(self) -> bool:
        """Integer-valued (sent as MAV_PARAM_TYPE_INT32 on the wire)."""
        return self.kind != "float"

    def refusal(self, value: float) -> str | None:
        """Why ``value`` cannot be this parameter's value, or None if it can."""
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return f"{value!r} is not a number"
        if not math.isfinite(value):
            return f"{value} is not finite"
        if self.is_integer and value != int(value):
            return f"{value} is not an integer"
        if not self.minimum <= value <= self.maximum:
            return f"{value:g} is out of range [{self.minimum:g}, {self.maximum:g}]"
        if self.choices is not None and int(value) not in self.choices:
            named = ", ".join(f"{k} {v}" for k, v in sorted(self.choices.items()))
            return f"{value:g} is not one of: {named}"
        return None

    def coerce(self, value: float) -> ParamValue:
        """The stored form of an acceptable value (int for integer kinds)."""
        return int(value) if self.is_integer else float(value)


@dataclass(frozen=True)
class SetResult:
    """Outcome of a set: the value in force afterwards (None for an unknown name)."""

    accepted: bool
    value_now: ParamValue | None
    reason: str = ""


@dataclass(frozen=True)
class ParamFileProblem:
    """A line of a parameter file that was not applied, and why."""

    line: int
    text: str
    reason: str

    def __str__(self) -> str:
        return f"line {self.line}: {self.text!r}: {self.reason}"


class ParameterRegistry:
    """Named parameters in registration order, with range checks and change hooks."""

    def __init__(self) -> None:
        self._specs: list[ParamSpec] = []
        self._index: dict[str, int] = {}
        self._values: list[ParamValue] = []
        self._hooks: list[OnChange | None] = []

    def register(self, spec: ParamSpec, on_change: OnChange | None = None) -> ParamValue:
        """Add ``spec`` at the next index with its default value; returns that value.

        ``on_change(new_value)`` runs before each accepted change takes effect;
        raising ValueError from it refuses the change. It is not called for
        the default.
        """
        if spec.name in self._index:
            raise ParameterError(f"parameter {spec.name} is already registered")
        self._index[spec.name] = len(self._specs)
        self._specs.append(spec)
        self._values.append(spec.coerce(spec.default))
        self._hooks.append(on_change)
        return self._values[-1]

    def __len__(self) -> int:
        return len(self._specs)

    @property
    def count(self) -> int:
        return len(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __iter__(self) -> Iterator[ParamSpec]:
        """The specs in index order."""
        return iter(list(self._specs))

    def index_of(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise UnknownParameterError(f"unknown parameter {name!r}") from None

    def by_index(self, index: int) -> ParamSpec:
        if not 0 <= index < len(self._specs):
            raise UnknownParameterError(
                f"parameter index {index} outside 0..{len(self._specs) - 1}"
            )
        return self._specs[index]

    def spec(self, name: str) -> ParamSpec:
        return self._specs[self.index_of(name)]

    def get(self, name: str) -> ParamValue:
        return self._values[self.index_of(name)]

    def set(self, name: str, value: float) -> SetResult:
        """Change ``name`` to ``value`` unless it is refused; never raises for bad input."""
        i = self._index.get(name)
        if i is None:
            return SetResult(False, None, f"unknown parameter {name!r}")
        spec, old = self._specs[i], self._values[i]
        reason = spec.refusal(value)
        if reason is not None:
            return SetResult(False, old, f"{name}: {reason}")
        new = spec.coerce(value)
        hook = self._hooks[i]
        if hook is not None:
            try:
                hook(new)
            except ValueError as exc:
                return SetResult(False, old, f"{name}: {exc}")
        self._values[i] = new
        return SetResult(True, new)

    def apply_text(self, text: str) -> list[ParamFileProblem]:
        """Apply a MAVProxy-style parameter file's lines; returns what was not applied.

        One ``NAME VALUE`` per line (a comma also separates, as Mission
        Planner writes), ``#`` starts a comment, blank lines are skipped.
        Unknown names and refused values are reported; every other line is
        applied in file order.
        """
        problems: list[ParamFileProblem] = []
        for number, raw in enumerate(text.splitlines(), start=1):
            line = raw.split("#", 1)[0].replace(",", " ").strip()
            if not line:
                continue
            fields = line.split()
            if len(fields) != 2:
                problems.append(ParamFileProblem(number, raw, "expected NAME VALUE"))
                continue
            name, text_value = fields
            try:
                value = float(text_value)
            except ValueError:
                problems.append(ParamFileProblem(number, raw, f"{text_value!r} is not a number"))
                continue
            result = self.set(name, value)
            if not result.accepted:
                problems.append(ParamFileProblem(number, raw, result.reason))
        return problems

    def load(self, path: str | Path) -> list[ParamFileProblem]:
        """Apply the parameter file at ``path`` (see apply_text)."""
        p = Path(path)
        if not p.is_file():
            raise ParameterError(f"parameter file not found: {p}")
        return self.apply_text(p.read_text(encoding="utf-8"))

    def dump_text(self) -> str:
        """Every parameter as ``NAME VALUE`` lines that apply_text reads back exactly."""
        lines = ["# NAME VALUE (internal units: ft, slug, lbf, rad, s)"]
        for spec, value in zip(self._specs, self._values, strict=True):
            # repr() round-trips a float exactly; integers stay integers.
            lines.append(f"{spec.name:<16} {value!r}")
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.dump_text(), encoding="utf-8")
