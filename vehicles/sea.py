"""The sea both processes agree on: sea-state bands and the wave spectrum's peak.

Table 2.2 (sea state -> significant wave height H_s), the Pierson-Moskowitz
peak of (2.6)-(2.8) and the encounter frequency at a heading and speed: the
autopilot schedules its wave filters and a-priori trim on them
(autopilot.sea_state), the plant simulator draws its sea from them
(plant_sim.waves).
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil import units

#: H_s band (m) of each sea state code, Table 2.2 (sea state 5 corrected to 2.5-4 m,
#: sea state 6 read as 4-6 m: the printed table's bands overlap).
SEA_STATE_BANDS_M: Mapping[int, tuple[float, float]] = MappingProxyType(
    {
        0: (0.0, 0.0),
        1: (0.0, 0.1),
        2: (0.1, 0.5),
        3: (0.5, 1.25),
        4: (1.25, 2.5),
        5: (2.5, 4.0),
        6: (4.0, 6.0),
    }
)
#: B H_s^2 of (2.8): B = 3.11 / H_s^2 (m^2, s^-4).
B_TIMES_HS2 = 3.11


def pm_peak_frequency(hs_m: float) -> float:
    """Modal frequency (4B/5)^(1/4) (rad/s) where the spectrum (2.8) peaks (either form)."""
    if not (np.isfinite(hs_m) and hs_m > 0.0):
        raise ValueError(f"a sea needs a finite H_s > 0 m for a spectral peak, got {hs_m!r}")
    return float((0.8 * B_TIMES_HS2 / hs_m**2) ** 0.25)


def cos_snapped(angle_rad: float) -> float:
    """cos with beam seas giving exactly 0 (else sgn(cos phi) of (2.16) flips on rounding)."""
    c = float(np.cos(angle_rad))
    return 0.0 if abs(c) < 1e-12 else c


def encounter_frequency(
    omega: ArrayLike, heading_rad: float, speed_ft_s: float
) -> NDArray[np.float64]:
    """w_e = |w - w^2 U cos(phi) / g| in rad/s (deep water, U in ft/s, g in ft/s^2)."""
    w = np.asarray(omega, dtype=float)
    return np.abs(w - w**2 * speed_ft_s * cos_snapped(heading_rad) / units.G_FT_S2)
