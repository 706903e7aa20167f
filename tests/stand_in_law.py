"""A stand-in for the reduced-model sliding-mode law under
``autopilot.depth_control.ReducedModelController``: it records what the wrapper asks of
it (unit tests of the wrapper alone: tests/test_depth_control_units.py,
tests/test_dynamics.py)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import SimpleNamespace

import numpy as np

from autopilot.controller import ControlOutput


class RecordingInner:
    """Stands in for the reduced-model SMC: records what the wrapper asks of it."""

    def __init__(self, dt: float = 0.1, held: Mapping[int, float] | None = None) -> None:
        self.dt = dt
        self.held_inputs: dict[int, float] = dict(held or {})
        self.calls: list[dict[str, object]] = []
        self.resets = 0
        self.held_asked: list[Mapping[int, float]] = []
        self.effectiveness: list[Sequence[float] | None] = []
        self.surface = SimpleNamespace(lambda_diag=np.array([0.05, 0.1]))  # (w, Q), 1/s
        self.slopes_asked: list[list[float] | None] = []

    def reset(self) -> None:
        self.resets += 1

    def hold_inputs(self, held: Mapping[int, float]) -> None:
        self.held_asked.append(held)

    def set_effectiveness(self, factors: Sequence[float] | None) -> None:
        self.effectiveness.append(factors)

    def set_surface_lambda(self, lambda_diag: Sequence[float] | None) -> None:
        self.slopes_asked.append(None if lambda_diag is None else list(lambda_diag))

    def step_floats(
        self,
        x: list[float],
        x_d: list[float],
        xdot_d: list[float],
        known: list[float] | None = None,
        *,
        measured_integral: tuple[list[float], list[float]] | None = None,
    ) -> ControlOutput:
        self.calls.append(
            {"x": x, "x_d": x_d, "xdot_d": xdot_d, "known": known, "integral": measured_integral}
        )
        return ControlOutput(u=np.array([0.01, -0.02]), telemetry={"s_0": 0.5})
