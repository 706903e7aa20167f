"""A run's verdict: what it was expected to do against what it did.

A scenario's ``[expect]`` table bounds any number in the run's summary (a metric or a
count), so each scenario is a regression test, as ArduPilot's autotest flies each of
its behaviours against bounds::

    [expect]
    max_depth_error_ft = { max = 1.2 }      # a bound
    plane_saturation_pct = { min = 0, max = 5 }
    failsafes = 1                           # exactly (counts)

The vehicle's own changes, the mode changes, disarms and failsafes no ground station
asked for (``tools.events``), fail a run unless the scenario expects them: each of
``UNSCRIPTED_COUNTS`` is bounded to 0 when ``[expect]`` does not bound it. A run is ``ok``
when every process exited 0, nothing unscripted happened and every expectation holds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

from hil.config import ConfigError

#: Counts of the summary that are 0 in a run that went as scripted, unless ``[expect]``
#: says otherwise (a fault scenario expects its failsafe).
UNSCRIPTED_COUNTS: Final = ("unscripted_mode_changes", "unscripted_disarms", "failsafes")


@dataclass(frozen=True)
class Expectation:
    """``metric`` of the summary within [``min``, ``max``] (None: unbounded on that side)."""

    metric: str
    min: float | None = None
    max: float | None = None

    def __post_init__(self) -> None:
        if not self.metric:
            raise ValueError("an expectation needs a metric name")
        for name in ("min", "max"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ValueError(f"expect.{self.metric}.{name} must be finite, got {v!r}")
        if self.min is None and self.max is None:
            raise ValueError(f"expect.{self.metric} needs min, max or a value")
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError(f"expect.{self.metric}: min {self.min} > max {self.max}")

    def check(self, value: Any) -> str | None:
        """None when ``value`` meets the bound, else why not (one line)."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"{self.metric}: not a number in the summary ({value!r})"
        if not math.isfinite(value):
            return f"{self.metric} = {value} is not finite"
        if self.min is not None and value < self.min:
            return f"{self.metric} = {value:.6g} below its expected minimum {self.min:g}"
        if self.max is not None and value > self.max:
            return f"{self.metric} = {value:.6g} above its expected maximum {self.max:g}"
        return None

    def as_dict(self) -> dict[str, Any]:
        return {"metric": self.metric, "min": self.min, "max": self.max}


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    return float(value)


def expectations_from_toml(table: Any, where: str = "expect") -> tuple[Expectation, ...]:
    """The ``[expect]`` table: ``name = number`` (exactly) or ``name = {min, max}``."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table, got {type(table).__name__}")
    out = []
    for metric, spec in table.items():
        key = f"{where}.{metric}"
        if isinstance(spec, Mapping):
            unknown = sorted(set(spec) - {"min", "max"})
            if unknown:
                raise ConfigError(f"{key}: unknown key(s) {unknown}; expected min and/or max")
            lo = _number(spec["min"], f"{key}.min") if "min" in spec else None
            hi = _number(spec["max"], f"{key}.max") if "max" in spec else None
        else:
            lo = hi = _number(spec, key)
        try:
            out.append(Expectation(str(metric), lo, hi))
        except ValueError as exc:
            raise ConfigError(f"{key}: {exc}") from exc
    return tuple(out)


@dataclass(frozen=True)
class Verdict:
    ok: bool
    #: One line per reason the run is not ok.
    failures: tuple[str, ...]
    #: Every expectation checked (the scenario's and the implicit zero counts).
    checks: tuple[dict[str, Any], ...]


def judge(summary: Mapping[str, Any], expectations: Sequence[Expectation]) -> Verdict:
    """The verdict on ``summary`` (exit codes, counts, metrics) against ``expectations``."""
    failures = [
        f"{name} exited with code {code}"
        for name, code in summary.get("exit_codes", {}).items()
        if code != 0
    ]
    given = {e.metric for e in expectations}
    implicit = [Expectation(name, 0, 0) for name in UNSCRIPTED_COUNTS if name not in given]
    checks = []
    for e in (*expectations, *implicit):
        why = e.check(summary.get(e.metric))
        checks.append({**e.as_dict(), "value": summary.get(e.metric), "ok": why is None})
        if why is not None:
            failures.append(why)
    return Verdict(ok=not failures, failures=tuple(failures), checks=tuple(checks))
