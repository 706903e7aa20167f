"""The one interface every controller of the project implements.

A controller runs at a fixed sample time ``dt``. Each tick it receives the
measured (or estimated) state of *its* model, the reference (desired state and
its derivative) and the known exogenous inputs, and returns the command it
wants applied, already clipped to the actuator limits it was configured with,
plus telemetry (sliding variables, gains, disturbance estimates, residuals)
for the ground station and the logs.

Chapter 3-4 controllers, chapter 5's depth/pitch controllers and the baselines
all plug into the autopilot process through this interface.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Reference:
    """Desired state ``x_d`` and its time derivative ``xdot_d`` (4.27), (5.10)."""

    x_d: Array
    xdot_d: Array

    @staticmethod
    def hold(x_d: Array) -> Reference:
        """A constant set point."""
        x = np.asarray(x_d, dtype=float)
        return Reference(x_d=x, xdot_d=np.zeros_like(x))


@dataclass
class ControlOutput:
    """A command and what the controller wants to report about it.

    ``telemetry`` keys are short snake_case names with their unit as suffix
    where they have one (``s_0``, ``k_0``, ``d_hat_0``, ``residual_norm``,
    ``fault``); values are floats so they map onto NAMED_VALUE_FLOAT.
    """

    u: Array
    telemetry: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class InputLimits:
    """Box limits on the command, in the controller's input units."""

    lower: Array
    upper: Array

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=float)
        hi = np.asarray(self.upper, dtype=float)
        if lo.shape != hi.shape or np.any(lo > hi):
            raise ValueError(f"invalid input limits {lo} .. {hi}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @staticmethod
    def symmetric(bound: Array | float, n: int | None = None) -> InputLimits:
        b = np.abs(np.asarray(bound, dtype=float))
        if n is not None and b.ndim == 0:
            b = np.full(n, float(b))
        return InputLimits(lower=-b, upper=b)

    def clip(self, u: Array) -> Array:
        # minimum/maximum: the same values as np.clip at a third of its call overhead.
        return np.minimum(np.maximum(u, self.lower), self.upper)

    def saturated(self, u_unclipped: Array) -> NDArray[np.bool_]:
        """Per input: the unclipped command lies outside its limits."""
        return (u_unclipped < self.lower) | (u_unclipped > self.upper)


class Controller(ABC):
    """Fixed-rate controller: ``reset()``, then ``step()`` once per sample."""

    dt: float

    @abstractmethod
    def reset(self) -> None:
        """Forget all internal state (integrators, observers, filters)."""

    @abstractmethod
    def step(self, x: Array, ref: Reference, known: Array | None = None) -> ControlOutput:
        """One tick: measured state ``x``, reference, known inputs -> command.

        The returned command is the one that will be applied until the next
        tick; controllers with observers use it as the input of their model.
        """


@dataclass
class DisturbanceEstimate:
    """What an observer tells a reconfiguring controller each tick.

    ``Rf`` is the extracted fault/disturbance term  R f  (or R_n d) of (4.25) /
    (5.4), an n-vector in state-derivative units. ``residual`` is r = y - y_hat
    (3.7). ``detected`` is the residual evaluation's verdict (3.19) after its
    persistence rule; ``isolated`` flags which residual components are over
    their threshold; ``level`` is the statistic the threshold is applied to,
    divided by the threshold. ``Rf`` and ``residual`` are float sequences: lists from
    this package's observers (their tick runs on plain floats), arrays from others.
    """

    Rf: Sequence[float]
    residual: Sequence[float]
    detected: bool
    isolated: tuple[bool, ...] = ()
    #: The residual's fault statistic over its threshold (>= 1: over it), nan if unknown.
    level: float = float("nan")


class DisturbanceObserver(ABC):
    """An observer that extracts R f for the controller (chapters 4 and 5)."""

    @abstractmethod
    def reset(self) -> None: ...

    @abstractmethod
    def update(
        self, y: Array, u_prev: Array, known_prev: Array | None = None
    ) -> DisturbanceEstimate:
        """One tick: the current measurement ``y`` and the input (and known
        input) applied over the interval that just ended. Returns the estimate
        valid at the current tick."""
