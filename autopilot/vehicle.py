"""The vehicle's published heave/pitch model: the autopilot's design model.

Numbers of (2.4) in the thesis's units (ft, slug, lbf, rad, s), for

    x = [w, Q, theta]      heave velocity (ft/s, positive down), pitch rate
                           (rad/s), pitch (rad)
    u = [dB, dS, M_e]      bow plane (rad), stern plane (rad), auxiliary
                           tank content (slug)
    d = [Z_wave, M_wave]   wave heave force (lbf), pitch moment (lbf ft)

The plant simulator uses the same numbers as its truth model by default; the
autopilot only ever uses them as its *design* model, so a vehicle whose real
coefficients differ is a matter of configuration, not of code.

The reduced model (5.1) drops theta from the state (it is measured and enters
as a known input) and the tank from the inputs (set beforehand):

    x_n' = A_n x_n + B_n [dB, dS] + R_n d + F theta,   x_n = [w, Q].

(5.1) prints F as diag(0.0162, -0.003975); since it multiplies the scalar
theta it is the column [0.0162, -0.003975]^T, the theta column of (2.4).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.linear_model import LinearModel

#: Indices into the vehicle state [w, Q, theta, h] the autopilot estimates.
W, Q, THETA, H = 0, 1, 2, 3
#: Indices into the input vector [dB, dS, M_e].
BOW, STERN, TANK = 0, 1, 2

#: System matrix of (2.4) for x = [w, Q, theta].
A_THESIS = np.array(
    [
        [-2.45313e-2, 1.5174, 1.62e-2],
        [3.3720e-4, -7.71345e-2, -0.003975],
        [0.0, 1.0, 0.0],
    ]
)
#: Input matrix of (2.4) for u = [dB (rad), dS (rad), M_e (slug)].
B_THESIS = np.array(
    [
        [4.6192185e-2, -7.9592688e-2, 9.8e-5],
        [4.79688e-4, -2.184535e-3, -7.14e-8],
        [0.0, 0.0, 0.0],
    ]
)
#: Disturbance matrix of (2.4) for d = [Z_wave (lbf), M_wave (lbf ft)].
R_THESIS = np.array(
    [
        [3.06e-6, -2.2e-9],
        [-2.20e-9, 5.42e-10],
        [0.0, 0.0],
    ]
)
for _m in (A_THESIS, B_THESIS, R_THESIS):
    _m.setflags(write=False)

#: Forward speed of (2.4), ft/s.
U_THESIS = 8.43
#: Hydroplane mechanical limit, rad (section 2.4).
PLANE_LIMIT_RAD = float(np.deg2rad(30.0))


def depth_rate(w: float, theta: float, speed: float = U_THESIS) -> float:
    """Depth kinematics (5.9): h' = w cos(theta) - U sin(theta), ft/s."""
    return float(w * math.cos(theta) - speed * math.sin(theta))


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
#: A fit of (2.18) for this vehicle [2], so it is vehicle data.
SEA_LOAD_TABLE: dict[int, tuple[float, float, float, float]] = {
    1: (-2000.0, -5.0, 1.65e5, 230.0),
    2: (-15000.0, -90.0, 1.20e6, 8000.0),
    3: (-28000.0, -300.0, 2.25e6, 3.20e4),
    4: (-48000.0, -4000.0, 3.90e6, 1.65e5),
    5: (-48000.0, -6700.0, 3.80e6, 1.70e5),
    6: (-47000.0, -11000.0, 3.70e6, 2.80e5),
}


def mean_wave_load(sea_state: int) -> np.ndarray:
    """Mean [Z_wave lbf, M_wave lbf ft] of Table 2.3 (b, d); zero in calm water."""
    if sea_state == 0:
        return np.zeros(2)
    if sea_state not in SEA_LOAD_TABLE:
        raise ValueError(f"sea state must be 0..6, got {sea_state}")
    _, b, _, d = SEA_LOAD_TABLE[sea_state]
    return np.array([b, d])
