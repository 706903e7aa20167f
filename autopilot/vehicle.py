"""The vehicle's published heave/pitch model: the autopilot's design model.

Numbers of (2.4) in the thesis's units (ft, slug, lbf, rad, s), for

    x = [w, Q, theta]      heave velocity (ft/s, positive down), pitch rate
                           (rad/s), pitch (rad)
    u = [dB, dS, M_e]      bow plane (rad), stern plane (rad), auxiliary
                           tank content (slug)
    d = [Z_wave, M_wave]   wave heave force (lbf), pitch moment (lbf ft)

The numbers are read from the vehicle description (vehicles/thesis_submarine.toml),
which the plant simulator reads as its truth (perturbed by a scenario's
``[plant.model_error]``); the autopilot only ever uses them as its *design* model.

The reduced model (5.1) drops theta from the state (it is measured and enters
as a known input) and the tank from the inputs (set beforehand):

    x_n' = A_n x_n + B_n [dB, dS] + R_n d + F theta,   x_n = [w, Q].

(5.1) prints F as diag(0.0162, -0.003975); since it multiplies the scalar
theta it is the column [0.0162, -0.003975]^T, the theta column of (2.4).
"""

from __future__ import annotations

import numpy as np

from autopilot.linear_model import LinearModel
from vehicles import THESIS_SUBMARINE, description
from vehicles.description import BOW, STERN, TANK, THETA, H, Q, W

__all__ = ["BOW", "STERN", "TANK", "THETA", "H", "Q", "W"]

#: The vehicle this autopilot is designed for (vehicles/thesis_submarine.toml).
DESIGN_VEHICLE = THESIS_SUBMARINE

#: System matrix of (2.4) for x = [w, Q, theta].
A_THESIS = DESIGN_VEHICLE.A
#: Input matrix of (2.4) for u = [dB (rad), dS (rad), M_e (slug)].
B_THESIS = DESIGN_VEHICLE.B
#: Disturbance matrix of (2.4) for d = [Z_wave (lbf), M_wave (lbf ft)].
R_THESIS = DESIGN_VEHICLE.R
#: Forward speed of (2.4), ft/s.
U_THESIS = DESIGN_VEHICLE.speed_ft_s
#: Hydroplane mechanical limit, rad (section 2.4).
PLANE_LIMIT_RAD = DESIGN_VEHICLE.plane_limit_rad


def depth_rate(w: float, theta: float, speed: float = U_THESIS) -> float:
    """Depth kinematics (5.9) at the design speed unless given, ft/s."""
    return description.depth_rate(w, theta, speed)


def full_model() -> LinearModel:
    """(2.5): x = [w, Q, theta], u = [dB, dS, M_e], d = [Z_wave, M_wave]."""
    return LinearModel(A=A_THESIS, B=B_THESIS, R=R_THESIS)


def reduced_model() -> LinearModel:
    """(5.1): x_n = [w, Q], u = [dB, dS], known input theta, d = [Z_wave, M_wave]."""
    return LinearModel(
        A=A_THESIS[:2, :2],
        B=B_THESIS[:2, :2],
        F=A_THESIS[:2, 2:3],
        R=R_THESIS[:2, :],
    )


def tank_column() -> np.ndarray:
    """Effect of 1 slug of auxiliary-tank content on [w', Q'] (third column of (2.4))."""
    return np.array(B_THESIS[:2, 2])


#: Table 2.3: affine wave-load constants of this hull per sea state 1-6,
#: Z_wave ~ a v + b (lbf, v in ft), M_wave ~ c v + d (lbf ft) (2.19).
SEA_LOAD_TABLE = DESIGN_VEHICLE.sea_loads


def mean_wave_load(sea_state: int) -> np.ndarray:
    """Mean [Z_wave lbf, M_wave lbf ft] of Table 2.3 (b, d); zero in calm water."""
    if sea_state == 0:
        return np.zeros(2)
    if sea_state not in SEA_LOAD_TABLE:
        raise ValueError(f"sea state must be 0..6, got {sea_state}")
    _, b, _, d = SEA_LOAD_TABLE[sea_state]
    return np.array([b, d])
