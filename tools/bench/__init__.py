"""Performance benchmarks of the HIL autopilot, each measured beside its target.

    python -m tools.bench [--quick] [--smoke] [--json PATH]

What is measured (docs/performance.md has the method and the numbers):

- ``tools.bench.step``: the control step (DepthAutopilot.tick + PLANE_CMD encoding),
  and how the plant's step and an observer's update grow with their size;
- ``tools.bench.transports``: lockstep HIL speed over the real transports, the raw
  CAN + UDP ping-pong rate that bounds it, the in-process speed of the same
  scenario, the processes' peak RSS, and lockstep speed against the control rate;
- ``tools.bench.realtime``: the real-time mode's missed deadlines, loop jitter and
  sensor-to-servo-command latency, with and without a ground station streaming;
- ``tools.bench.floor``: the in-process floor, a bare closed loop of the same plant
  with no autopilot, reported beside the in-process speed as its limit.

This package holds what they share: the result type and the scenario variants.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.scenario import Scenario, load_scenario

REPO = Path(__file__).resolve().parents[2]
SS6_DIVE = REPO / "scenarios" / "ss6_dive.toml"


@dataclass(frozen=True)
class Check:
    """One measured number and its target: ``passed`` is ``compare(value, target)``."""

    key: str
    label: str
    value: float
    unit: str
    target: float
    #: ">=" or "<=": the direction the value must be on.
    sense: str

    def __post_init__(self) -> None:
        if self.sense not in _COMPARE:
            raise ValueError(f"sense must be one of {sorted(_COMPARE)}, got {self.sense!r}")

    @property
    def passed(self) -> bool:
        return math.isfinite(self.value) and _COMPARE[self.sense](self.value, self.target)

    def line(self) -> str:
        verdict = "PASS" if self.passed else "FAIL"
        return (
            f"{verdict}  {self.label:<52} {self.value:>12.4g} {self.unit:<8}"
            f" (target {self.sense} {self.target:g})"
        )


_COMPARE: Mapping[str, Callable[[float, float], bool]] = {
    ">=": lambda v, t: v >= t,
    "<=": lambda v, t: v <= t,
}


def ss6_dive() -> Scenario:
    """The sea state 6 dive every benchmark runs (scenarios/ss6_dive.toml)."""
    return load_scenario(SS6_DIVE)


def variant(
    scenario: Scenario,
    *,
    duration_s: float | None = None,
    rate_hz: float | None = None,
    plant: Mapping[str, Any] | None = None,
    autopilot_core: Mapping[str, Any] | None = None,
) -> Scenario:
    """``scenario`` with its run length or control rate changed, and tables merged in
    (``plant`` into [plant], ``autopilot_core`` into [autopilot.core], one level deep).

    The variant has no ``[expect]``: the scenario's bounds were measured on the
    scenario as written (a 60 s cut of the 600 s dive ends mid-dive, its planes
    saturated), and a benchmark needs the run, not its verdict."""
    duration = scenario.run.duration_s if duration_s is None else duration_s
    run = dataclasses.replace(
        scenario.run,
        duration_s=duration,
        rate_hz=scenario.run.rate_hz if rate_hz is None else rate_hz,
        # the metrics window must stay inside a shortened run
        settle_s=min(scenario.run.settle_s, 0.5 * duration),
    )
    autopilot = dict(scenario.autopilot)
    if autopilot_core:
        autopilot["core"] = _merged(autopilot.get("core", {}), autopilot_core)
    return dataclasses.replace(
        scenario,
        run=run,
        plant=_merged(scenario.plant, plant or {}),
        autopilot=autopilot,
        expect=(),
    )


def _merged(base: Mapping[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        old = out.get(key)
        out[key] = (
            {**old, **value} if isinstance(old, Mapping) and isinstance(value, Mapping) else value
        )
    return out
