"""Heave/pitch dynamics of the submarine near the surface (thesis chapter 2).

The linear model (2.4)-(2.5) (numbers in autopilot.vehicle), in the thesis's
units (ft, slug, lbf, rad, s):

    x = [w, Q, theta]           heave velocity (ft/s, positive down), pitch
                                rate (rad/s, bow up positive), pitch (rad)
    u = [dB, dS, M_e]           bow plane (rad), stern plane (rad),
                                auxiliary-tank content (slug)
    d = [Z_wave, M_wave]        wave heave force (lbf), pitch moment (lbf ft)

    x' = A x + B u + R d        (2.5), with the numbers of (2.4)

plus the depth kinematics (5.9)  h' = w cos(theta) - U sin(theta),  h the depth
of the hull's axis in ft (positive down). The plant state is [w, Q, theta, h].

Free surface: the hull cannot rise above h = 0. When a step would take it
above, the depth is held at 0 and the vertical velocity is removed
(w = U tan(theta), an inelastic contact). This is what makes the thesis's
"the submarine cannot leave the sea surface" (Fig 5.2) a possible outcome.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot import vehicle
from autopilot.vehicle import depth_rate

Array = NDArray[np.float64]

#: Indices into the plant state vector [w, Q, theta, h] and the input vector.
W, Q, THETA, H = vehicle.W, vehicle.Q, vehicle.THETA, vehicle.H
BOW, STERN, TANK = vehicle.BOW, vehicle.STERN, vehicle.TANK

#: A disturbance model: (time s, plant state) -> d = [Z_wave lbf, M_wave lbf ft].
DisturbanceFn = Callable[[float, Array], Array]


@dataclass(frozen=True)
class SubmarineParams:
    """Configuration of the plant; defaults are the thesis's vehicle."""

    speed_ft_s: float = vehicle.U_THESIS
    free_surface: bool = True
    #: Depth of the hull axis at which it breaks the surface (ft).
    surface_depth_ft: float = 0.0


class Submarine:
    """The heave/pitch plant with depth kinematics, integrated by fixed-step RK4.

    Pure and deterministic: the state lives in the caller's array; ``step``
    returns a new one. The disturbance is a function of time and state so
    that depth-dependent wave loads are evaluated at RK4's stage points.
    """

    def __init__(
        self,
        params: SubmarineParams | None = None,
        A: Array = vehicle.A_THESIS,
        B: Array = vehicle.B_THESIS,
        R: Array = vehicle.R_THESIS,
    ) -> None:
        self.params = params or SubmarineParams()
        self.A = np.array(A, dtype=float)
        self.B = np.array(B, dtype=float)
        self.R = np.array(R, dtype=float)

    @staticmethod
    def initial_state(depth_ft: float = 0.0, theta_rad: float = 0.0) -> Array:
        """At rest (w = Q = 0) at the given depth and pitch."""
        x = np.zeros(4)
        x[THETA] = theta_rad
        x[H] = depth_ft
        return x

    def derivative(self, x: Array, u: Array, d: Array) -> Array:
        """[w', Q', theta', h'] from (2.5) and (5.9)."""
        dx = np.empty(4)
        dx[:3] = self.A @ x[:3] + self.B @ u + self.R @ d
        dx[H] = depth_rate(x[W], x[THETA], self.params.speed_ft_s)
        return dx

    def step(
        self,
        x: Array,
        u: Array,
        disturbance: DisturbanceFn,
        t: float,
        dt: float,
    ) -> Array:
        """Advance ``x`` from ``t`` to ``t + dt`` with ``u`` held (ZOH), RK4."""
        u = np.asarray(u, dtype=float)
        k1 = self.derivative(x, u, disturbance(t, x))
        x2 = x + 0.5 * dt * k1
        k2 = self.derivative(x2, u, disturbance(t + 0.5 * dt, x2))
        x3 = x + 0.5 * dt * k2
        k3 = self.derivative(x3, u, disturbance(t + 0.5 * dt, x3))
        x4 = x + dt * k3
        k4 = self.derivative(x4, u, disturbance(t + dt, x4))
        x_next = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if self.params.free_surface:
            x_next = apply_free_surface(
                x_next, self.params.speed_ft_s, self.params.surface_depth_ft
            )
        return x_next

    def at_surface(self, x: Array) -> bool:
        return bool(self.params.free_surface and x[H] <= self.params.surface_depth_ft + 1e-9)


def apply_free_surface(x: Array, speed: float, surface_depth: float = 0.0) -> Array:
    """Hold the hull at the surface: no depth above it, no upward velocity there."""
    if x[H] >= surface_depth:
        return x
    y = x.copy()
    y[H] = surface_depth
    if depth_rate(y[W], y[THETA], speed) < 0.0:
        y[W] = speed * np.tan(y[THETA])
    return y


def no_disturbance(_t: float, _x: Array) -> Array:
    return np.zeros(2)
