"""Auxiliary (trim) tank: the third input of (2.4), M_e in slug.

The thesis sets the tank content beforehand from the sea state (5.1: "computing
the auxiliary tank content M_e a priori separate from hydroplane inputs"). The
mean wave suction is far beyond what the planes can hold: at sea state 6,
Table 2.3's b = -11000 lbf gives R[0, 0] b = -0.034 ft/s^2 of heave, and
cancelling it with the planes alone would take more than 1 rad of bow plane.
The tank carries that mean load.

Modes:
- ``none``: no trim (M_e = 0): what a controller "designed on the nominal plant,
  disturbances ignored" has.
- ``a_priori``: M_e from the operator's sea state and the vehicle's Table 2.3 mean load,
  cancelling the mean heave acceleration: M_e = -R[0] d_mean / B[0, 2].
- ``adaptive``: starts from the a-priori value and is driven slowly by the
  mean of the controller's disturbance estimate (a low-pass filter with a time
  constant of minutes, far below the wave band), so a wrong sea-state guess or a
  change of sea is trimmed out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from autopilot import vehicle
from vehicles import Vehicle

TrimMode = Literal["none", "a_priori", "adaptive"]


@dataclass(frozen=True)
class TrimConfig:
    mode: TrimMode = "a_priori"
    #: Sea state the operator expects (0-6); selects Table 2.3's mean load.
    sea_state: int = 0
    #: Low-pass time constant of the adaptive trim, s.
    time_constant_s: float = 120.0
    #: Tank content limit, +-slug.
    limit_slug: float = 500.0

    def __post_init__(self) -> None:
        if self.mode not in ("none", "a_priori", "adaptive"):
            raise ValueError(f"trim mode must be none, a_priori or adaptive, got {self.mode!r}")
        if self.sea_state not in range(7):
            raise ValueError(f"trim sea_state must be 0..6, got {self.sea_state!r}")
        if not (math.isfinite(self.time_constant_s) and self.time_constant_s > 0):
            raise ValueError(f"trim time_constant_s must be positive, got {self.time_constant_s}")
        if not (math.isfinite(self.limit_slug) and self.limit_slug > 0):
            raise ValueError(f"trim limit_slug must be positive, got {self.limit_slug}")


def a_priori_tank(sea_state: int, design: Vehicle) -> float:
    """Tank content (slug) cancelling the mean heave load of ``sea_state`` (the design
    vehicle's Table 2.3)."""
    d_mean = vehicle.mean_wave_load(design, sea_state)
    return -float(design.R[vehicle.W] @ d_mean) / vehicle.tank_gain(design)


class Trim:
    """Tank-content command, updated once per control tick."""

    def __init__(self, config: TrimConfig, design: Vehicle) -> None:
        self.config = config
        self.design = design
        self._tank_gain = vehicle.tank_gain(design)  # ft/s^2 per slug
        self.reset()

    def reset(self) -> None:
        cfg = self.config
        self._command = 0.0 if cfg.mode == "none" else a_priori_tank(cfg.sea_state, self.design)
        self._command = float(np.clip(self._command, -cfg.limit_slug, cfg.limit_slug))

    @property
    def command(self) -> float:
        """Current tank-content command, slug."""
        return self._command

    def update(self, net_heave_load_ft_s2: float | None, dt: float) -> float:
        """One tick. ``net_heave_load_ft_s2``: the estimated heave acceleration of the
        load the tank does not cancel (wave load plus the tank's weight), ft/s^2.

        Adaptive mode integrates it slowly into the tank content (an integral
        controller with time constant ``time_constant_s``, minutes: far below the
        wave band, so only the mean load moves the tank). Other modes, and missing
        or non-finite estimates, leave the command where it is.
        """
        cfg = self.config
        if (
            cfg.mode == "adaptive"
            and net_heave_load_ft_s2 is not None
            and math.isfinite(net_heave_load_ft_s2)
        ):
            self._command -= dt / cfg.time_constant_s * net_heave_load_ft_s2 / self._tank_gain
            self._command = min(max(self._command, -cfg.limit_slug), cfg.limit_slug)
        return self._command
