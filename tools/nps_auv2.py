"""The NPS AUV II's heave/pitch model (2.4), derived from its published coefficients.

Source: Healey, A.J. and Lienard, D. (1993), "Multivariable sliding mode control for
autonomous diving and steering of unmanned underwater vehicles", IEEE J. Oceanic Eng.
18(3):327-339; the nondimensional coefficients, masses and dimensions as Fossen's MSS
toolbox gives them (github.com/cybergalactic/MSS, VESSELS/npsauv.m, revision of
2019-08-01). SI there (m, kg, N, s); this module turns them into the thesis's units.

Linearisation of the vertical-plane equations of npsauv.m (v = p = r = 0, phi = 0)
about level flight at u = U, w = q = theta = 0, planes at zero, the propeller at its
self-propulsion point (prop = 0.012 n / u = 1, where the thrust balances the drag:
epsilon = 0, so the Zqn, Zwn, Zdsn, Mqn, Mwn, Mdsn terms drop out):

    [m - r3 Z_wdot,  -r4 Z_qdot] [w']   [r2 Z_w U      r3 Z_q U + m U   0      ] [w    ]
    [-r4 M_wdot,  Iy - r5 M_qdot] [q'] = [r3 M_uw U     r4 M_uq U      -zG W   ] [q    ] + ...
                                                                                 [theta]

with r_k = rho/2 L^k; the planes enter as r2 U^2 [2 Z_db2, Z_ds] and r3 U^2 [2 M_db2,
M_ds] (dB moves the port and starboard bow planes together, each with the coefficient
*_db2), the wave loads as [Z, M] themselves. W = B, so the hull has no heave restoring
term, and x_G = 0. The cross-flow drag (Cz, Cm) is quadratic in w and q: no slope at
level flight. Multiplying by the inverse mass matrix gives (2.4)'s rows; the 2x2 inverse
matches the one npsauv.m prints (4.315e-5, -2.357e-6, 2.049e-5), which
tests/test_nps_auv2.py checks.

U = 1.5 m/s: 80 % of the top speed the propeller model allows (prop = 1 at its 1500
rpm limit is u = 157 rad/s x 0.012 = 1.88 m/s), at 1194 rpm.

The auxiliary tank: the NPS AUV II has none (it is ballasted before a mission). The
autopilot's trim needs one (autopilot.trim), so the vehicle file gives it a small
variable-ballast tank at the centre of gravity, as the thesis's is (its Z_tank /
Z_zwave = 32.0 and M_tank / M_zwave = 32.5 ft/s^2: one slug weighs g lbf there): the
tank column is g times the Z_wave column. An assumption, stated in the vehicle file.

Wave loads. Table 2.3 is the thesis's data (taken from its reference [2]), not a
result of (2.11)-(2.18); the full model of plant_sim.waves fitted by (2.19) does not
reproduce it for the thesis's hull (its mean and phase differ). So the AUV's table
is the thesis's scaled to the AUV's hull by the gains of (2.12), (2.13) and (2.16)
(plant_sim.waves.load_gains) at each vehicle's speed in head seas: a by z1, b by z2,
c by m1 and d by L z2 (the mean moment is the mean suction's, off the centre), i.e.
the same nondimensional C_Z1, C_Z2, C_M1 (Appendix A) and the same attenuation with
depth as [2]'s fit. An assumption: [2]'s hull and depth are not the AUV's.

Run ``python -m tools.nps_auv2`` to print the vehicle file's derived tables.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from hil.units import G_FT_S2, KG_M3_PER_SLUG_FT3, M_PER_FT, N_PER_LBF
from plant_sim.waves import load_gains
from vehicles import THESIS_SUBMARINE, Vehicle

Array = NDArray[np.float64]

# --- npsauv.m (MSS), SI ---------------------------------------------------------------
#: Length, m; water density, kg/m^3; gravity, m/s^2 (npsauv.m's own g).
LENGTH_M = 5.3
RHO_KG_M3 = 1000.0
G_NPSAUV = 9.8
#: Mass, kg (npsauv.m: m = 5454.54 / (rho/2 L^3)); weight = buoyancy, N.
MASS_KG = 5454.54
WEIGHT_N = 53400.0
#: Centre of gravity below the centre of buoyancy, m (x_G = x_B = z_B = 0).
Z_G_M = 0.061
#: Pitch moment of inertia, kg m^2.
IY_KG_M2 = 13587.0
#: Nondimensional hydrodynamic coefficients of the vertical plane (npsauv.m).
NONDIMENSIONAL = {
    "Zwdot": -2.4e-1,
    "Zqdot": -6.8e-3,
    "Zw": -3.0e-1,
    "Zq": -1.4e-1,
    "Zds": -7.3e-2,
    "Zdb2": -1.3e-2,
    "Mwdot": -6.8e-3,
    "Mqdot": -1.7e-2,
    "Muw": 1.0e-1,
    "Muq": -6.8e-2,
    "Mds": -4.1e-2,
    "Mdb2": 3.5e-3,
}
#: Plane limit, deg (npsauv.m's max_ui for delta_s and delta_b).
PLANE_LIMIT_DEG = 20.0
#: Linearisation speed, m/s (module docstring).
SPEED_M_S = 1.5


def _r(k: int) -> float:
    """rho/2 L^k, the dimensionalising factor of npsauv.m."""
    return RHO_KG_M3 / 2.0 * LENGTH_M**k


def mass_matrix() -> Array:
    """Rigid-body plus added mass of [w, q], SI (kg, kg m, kg m^2)."""
    c = NONDIMENSIONAL
    return np.array(
        [
            [MASS_KG - _r(3) * c["Zwdot"], -_r(4) * c["Zqdot"]],
            [-_r(4) * c["Mwdot"], IY_KG_M2 - _r(5) * c["Mqdot"]],
        ]
    )


def forces(speed_m_s: float) -> tuple[Array, Array]:
    """(F, G): [Z N, M N m] per [w m/s, q rad/s, theta rad] and per [dB rad, dS rad]."""
    c, u = NONDIMENSIONAL, speed_m_s
    f = np.array(
        [
            [_r(2) * c["Zw"] * u, _r(3) * c["Zq"] * u + MASS_KG * u, 0.0],
            [_r(3) * c["Muw"] * u, _r(4) * c["Muq"] * u, -Z_G_M * WEIGHT_N],
        ]
    )
    g = u**2 * np.array(
        [[_r(2) * 2.0 * c["Zdb2"], _r(2) * c["Zds"]], [_r(3) * 2.0 * c["Mdb2"], _r(3) * c["Mds"]]]
    )
    return f, g


def coefficients(speed_m_s: float = SPEED_M_S) -> dict[str, float]:
    """The sixteen entries of (2.4) in ft, slug, lbf, rad, s (vehicles.description names)."""
    m_inv = np.linalg.inv(mass_matrix())
    f, g = forces(speed_m_s)
    a, b = m_inv @ f, m_inv @ g  # SI: rows [w' m/s^2, q' rad/s^2]
    r = m_inv @ np.diag([N_PER_LBF, N_PER_LBF * M_PER_FT])  # per [lbf, lbf ft]
    tank = r[:, 0] * G_FT_S2  # one slug at the centre of gravity weighs g lbf
    # w row: m -> ft (divide by M_PER_FT) except where w itself is the column (w'/w).
    return {
        "Z_w": a[0, 0],
        "Z_q": a[0, 1] / M_PER_FT,
        "Z_theta": a[0, 2] / M_PER_FT,
        "Z_bow": b[0, 0] / M_PER_FT,
        "Z_stern": b[0, 1] / M_PER_FT,
        "Z_tank": tank[0] / M_PER_FT,
        "Z_zwave": r[0, 0] / M_PER_FT,
        "Z_mwave": r[0, 1] / M_PER_FT,
        "M_w": a[1, 0] * M_PER_FT,
        "M_q": a[1, 1],
        "M_theta": a[1, 2],
        "M_bow": b[1, 0],
        "M_stern": b[1, 1],
        "M_tank": tank[1],
        "M_zwave": r[1, 0],
        "M_mwave": r[1, 1],
    }


def hull() -> dict[str, float]:
    """Speed ft/s, length ft, displacement ft^3 (weight / (rho g)) and rho slug/ft^3."""
    return {
        "speed_ft_s": SPEED_M_S / M_PER_FT,
        "hull_length_ft": LENGTH_M / M_PER_FT,
        "displacement_ft3": WEIGHT_N / (RHO_KG_M3 * G_NPSAUV) / M_PER_FT**3,
        "rho_slug_ft3": RHO_KG_M3 / KG_M3_PER_SLUG_FT3,
    }


def scaled_sea_loads(
    vehicle: Vehicle, reference: Vehicle = THESIS_SUBMARINE
) -> dict[int, tuple[float, float, float, float]]:
    """``reference``'s Table 2.3 scaled to ``vehicle``'s hull (module docstring)."""
    head_seas = math.pi
    mine = load_gains(head_seas, vehicle.speed_ft_s, vehicle)
    theirs = load_gains(head_seas, reference.speed_ft_s, reference)
    length = vehicle.hull_length_ft / reference.hull_length_ft
    ratios = (mine.z1 / theirs.z1, mine.z2 / theirs.z2, mine.m1 / theirs.m1)
    ratios += (length * ratios[1],)
    return {
        code: tuple(float(v * k) for v, k in zip(abcd, ratios, strict=True))  # type: ignore[misc]
        for code, abcd in reference.sea_loads.items()
    }


def main() -> None:
    """Print the derived tables of vehicles/nps_auv2.toml."""
    from vehicles import load_vehicle

    print("# speed, hull (tools.nps_auv2.hull)")
    for key, value in hull().items():
        print(f"{key} = {value:.6g}")
    print("[coefficients]")
    for key, value in coefficients().items():
        print(f"{key} = {value:.6g}")
    print("[sea_loads]")
    for code, abcd in scaled_sea_loads(load_vehicle("nps_auv2")).items():
        print(f"{code} = [{', '.join(f'{v:.4g}' for v in abcd)}]")


if __name__ == "__main__":
    main()
