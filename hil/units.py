"""Unit conversion: the one place where the thesis's units meet SI.

Internally the project follows the thesis (ft, slug, lbf, rad, s). Devices and
MAVLink speak SI (m, Pa, deg for people). Every conversion goes through here.
"""

from __future__ import annotations

import math

FT_PER_M = 1.0 / 0.3048
M_PER_FT = 0.3048
G_M_S2 = 9.80665
G_FT_S2 = G_M_S2 * FT_PER_M
#: 1 slug/ft^3 in kg/m^3.
KG_M3_PER_SLUG_FT3 = 515.378818
#: Standard atmosphere, Pa.
P_ATM_PA = 101325.0


def ft_to_m(x: float) -> float:
    return x * M_PER_FT


def m_to_ft(x: float) -> float:
    return x * FT_PER_M


def rad_to_deg(x: float) -> float:
    return math.degrees(x)


def deg_to_rad(x: float) -> float:
    return math.radians(x)


def depth_to_pressure_pa(
    depth_ft: float, density_kg_m3: float, p_surface_pa: float = P_ATM_PA
) -> float:
    """Absolute pressure at ``depth_ft`` below the surface (hydrostatic)."""
    return p_surface_pa + density_kg_m3 * G_M_S2 * ft_to_m(depth_ft)


def pressure_to_depth_ft(
    p_pa: float, density_kg_m3: float, p_surface_pa: float = P_ATM_PA
) -> float:
    """Depth from absolute pressure as ArduSub does it: (p - p_surface) / (rho g)."""
    return m_to_ft((p_pa - p_surface_pa) / (density_kg_m3 * G_M_S2))


#: 1 slug in kg and 1 lbf in N, from the constants above:
#: 1 slug = (slug/ft^3 in kg/m^3) * (1 ft^3 in m^3); 1 lbf = 1 slug * 1 ft/s^2.
KG_PER_SLUG = KG_M3_PER_SLUG_FT3 * M_PER_FT**3
N_PER_LBF = KG_PER_SLUG * M_PER_FT
#: SI prefixes of MAVLink's fixed-point fields (hPa pressures, mm positions, cm/s speeds).
PA_PER_HPA = 100.0
MM_PER_M = 1000.0
CM_PER_M = 100.0
