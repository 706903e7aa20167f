"""What the autopilot knows of the sea: sea-state bands and their wave frequencies.

The operator tells the autopilot the sea state (as the thesis sets the trim
tank from it); the autopilot schedules what depends on the wave band on it:
the a-priori trim (Table 2.3 in autopilot.vehicle) and the wave filters of
the sliding-mode controllers. The definitions it shares with the plant
simulator's sea model (Table 2.2 and the Pierson-Moskowitz peak, (2.6)-(2.8))
are in vehicles.sea.
"""

from __future__ import annotations

import numpy as np

from vehicles.sea import (
    B_TIMES_HS2,
    SEA_STATE_BANDS_M,
    cos_snapped,
    encounter_frequency,
    pm_peak_frequency,
)

__all__ = [
    "B_TIMES_HS2",
    "SEA_STATE_BANDS_M",
    "cos_snapped",
    "encounter_frequency",
    "pm_peak_frequency",
]


def design_encounter_frequency(
    sea_state: int, speed_ft_s: float, heading_rad: float = np.pi
) -> float | None:
    """Encounter frequency (rad/s) of the spectral peak at the top of ``sea_state``'s band;
    None in calm water (sea state 0)."""
    if sea_state not in SEA_STATE_BANDS_M:
        raise ValueError(f"sea state must be 0..6, got {sea_state!r}")
    hs = SEA_STATE_BANDS_M[sea_state][1]
    if hs == 0.0:
        return None
    return float(encounter_frequency(pm_peak_frequency(hs), heading_rad, speed_ft_s))
