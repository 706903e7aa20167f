"""The vehicle's published heave/pitch model: the autopilot's design model.

Numbers of (2.4) in the thesis's units (ft, slug, lbf, rad, s), for

    x = [w, Q, theta]      heave velocity (ft/s, positive down), pitch rate
                           (rad/s), pitch (rad)
    u = [dB, dS, M_e]      bow plane (rad), stern plane (rad), auxiliary
                           tank content (slug)
    d = [Z_wave, M_wave]   wave heave force (lbf), pitch moment (lbf ft)

The numbers are read from the vehicle description the autopilot is configured
for (``AutopilotConfig.vehicle``, vehicles/<name>.toml), which the plant simulator
reads as its truth (perturbed by a scenario's ``[plant.model_error]``); the
autopilot only ever uses them as its *design* model.

The reduced model (5.1) drops theta from the state (it is measured and enters
as a known input) and the tank from the inputs (set beforehand):

    x_n' = A_n x_n + B_n [dB, dS] + R_n d + F theta,   x_n = [w, Q].

(5.1) prints F as diag(0.0162, -0.003975); since it multiplies the scalar
theta it is the column [0.0162, -0.003975]^T, the theta column of (2.4).
"""

from __future__ import annotations

import numpy as np

from autopilot.linear_model import LinearModel
from vehicles import DEFAULT_VEHICLE, Vehicle, description
from vehicles.description import BOW, STERN, TANK, THETA, H, Q, W

__all__ = ["BOW", "DEFAULT_VEHICLE", "STERN", "TANK", "THETA", "H", "Q", "Vehicle", "W"]


def depth_rate(w: float, theta: float, speed: float) -> float:
    """Depth kinematics (5.9) at forward speed ``speed`` (ft/s), ft/s."""
    return description.depth_rate(w, theta, speed)


def full_model(vehicle: Vehicle) -> LinearModel:
    """(2.5): x = [w, Q, theta], u = [dB, dS, M_e], d = [Z_wave, M_wave]."""
    return LinearModel(A=vehicle.A, B=vehicle.B, R=vehicle.R)


def reduced_model(vehicle: Vehicle) -> LinearModel:
    """(5.1): x_n = [w, Q], u = [dB, dS], known input theta, d = [Z_wave, M_wave]."""
    A, B, R = vehicle.A, vehicle.B, vehicle.R
    return LinearModel(A=A[:2, :2], B=B[:2, :2], F=A[:2, 2:3], R=R[:2, :])


def tank_gain(vehicle: Vehicle) -> float:
    """Heave acceleration of 1 slug of auxiliary-tank content, ft/s^2 (B[w, M_e] of (2.4))."""
    return float(vehicle.B[W, TANK])


def mean_wave_load(vehicle: Vehicle, sea_state: int) -> np.ndarray:
    """Mean [Z_wave lbf, M_wave lbf ft] of the vehicle's Table 2.3 (b, d) (2.19); zero in
    calm water."""
    if sea_state == 0:
        return np.zeros(2)
    if sea_state not in range(1, 7):
        raise ValueError(f"sea state must be 0..6, got {sea_state}")
    if sea_state not in vehicle.sea_loads:
        raise ValueError(f"vehicle {vehicle.name!r} has no sea_loads for sea state {sea_state}")
    _, b, _, d = vehicle.sea_loads[sea_state]
    return np.array([b, d])
