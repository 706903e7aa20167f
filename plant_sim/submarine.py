"""Heave/pitch dynamics of the submarine near the surface (thesis chapter 2).

The linear model (2.4)-(2.5) (numbers in the vehicle description, vehicles/), in the thesis's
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

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vehicles import THESIS_SUBMARINE, Vehicle, depth_rate
from vehicles.description import BOW, STERN, TANK, THETA, H, Q, W

Array = NDArray[np.float64]

__all__ = ["BOW", "STERN", "TANK", "THETA", "H", "Q", "W"]

#: A disturbance model: (time s, plant state [w, Q, theta, h]) -> d = (Z_wave lbf,
#: M_wave lbf ft), any pair (the sea's ``load`` gives floats; an array also works).
DisturbanceFn = Callable[[float, Sequence[float]], Sequence[float]]


@dataclass(frozen=True)
class SubmarineParams:
    """Configuration of the hull's surface contact (its model is the vehicle's)."""

    free_surface: bool = True
    #: Depth of the hull axis at which it breaks the surface (ft).
    surface_depth_ft: float = 0.0


class Submarine:
    """The heave/pitch plant with depth kinematics, integrated by fixed-step RK4.

    Pure and deterministic: the state lives in the caller's array; ``step``
    returns a new one. The disturbance is a function of time and state so
    that depth-dependent wave loads are evaluated at RK4's stage points.

    The arithmetic is plain Python floats: on a 3-state model numpy's per-call
    overhead is most of the cost of a matrix product, and float arithmetic does
    not depend on the BLAS build (whose kernels may fuse or reorder the sums).
    """

    def __init__(
        self,
        params: SubmarineParams | None = None,
        vehicle: Vehicle = THESIS_SUBMARINE,
        A: Array | None = None,
        B: Array | None = None,
        R: Array | None = None,
    ) -> None:
        """The hull of ``vehicle`` (its (2.4) and speed U); A, B, R override its matrices."""
        self.params = params or SubmarineParams()
        self.speed_ft_s = vehicle.speed_ft_s
        self.A = _matrix("A", vehicle.A if A is None else A, (3, 3))
        self.B = _matrix("B", vehicle.B if B is None else B, (3, 3))
        self.R = _matrix("R", vehicle.R if R is None else R, (3, 2))
        # Rows of (2.5) as float tuples, row i giving x'_i for i = w, Q, theta:
        # (A_i0, A_i1, A_i2, R_i0, R_i1) and (B_i0, B_i1, B_i2).
        self._ar_rows = tuple(
            tuple(a + r) for a, r in zip(self.A.tolist(), self.R.tolist(), strict=True)
        )
        self._b_rows = tuple(tuple(row) for row in self.B.tolist())

    @staticmethod
    def initial_state(depth_ft: float = 0.0, theta_rad: float = 0.0) -> Array:
        """At rest (w = Q = 0) at the given depth and pitch."""
        x = np.zeros(4)
        x[THETA] = theta_rad
        x[H] = depth_ft
        return x

    def derivative(self, x: Array, u: Array, d: Array) -> Array:
        """[w', Q', theta', h'] from (2.5) and (5.9)."""
        return np.array(
            self._rates(
                np.asarray(x, dtype=float).tolist(),
                self._forced(np.asarray(u, dtype=float).tolist()),
                np.asarray(d, dtype=float).tolist(),
            )
        )

    def _forced(self, u: Sequence[float]) -> list[float]:
        """B u of (2.5) for u = [dB rad, dS rad, M_e slug] (floats): constant over a step
        (ZOH)."""
        u_bow, u_stern, u_tank = u
        return [b0 * u_bow + b1 * u_stern + b2 * u_tank for b0, b1, b2 in self._b_rows]

    def _rates(self, x: Sequence[float], forced: list[float], d: Sequence[float]) -> list[float]:
        """[w', Q', theta', h']: x' = A x + B u + R d (2.5), then h' = w cos(theta) -
        U sin(theta) of (5.9); ``forced`` = B u. Written out: this runs four times a step."""
        w, q, theta = x[W], x[Q], x[THETA]
        z_wave, m_wave = d
        (a00, a01, a02, r00, r01), (a10, a11, a12, r10, r11), (a20, a21, a22, r20, r21) = (
            self._ar_rows
        )
        f0, f1, f2 = forced
        return [
            (a00 * w + a01 * q + a02 * theta) + f0 + (r00 * z_wave + r01 * m_wave),
            (a10 * w + a11 * q + a12 * theta) + f1 + (r10 * z_wave + r11 * m_wave),
            (a20 * w + a21 * q + a22 * theta) + f2 + (r20 * z_wave + r21 * m_wave),
            w * math.cos(theta) - self.speed_ft_s * math.sin(theta),
        ]

    def step(
        self,
        x: Array,
        u: Array,
        disturbance: DisturbanceFn,
        t: float,
        dt: float,
    ) -> Array:
        """Advance ``x`` from ``t`` to ``t + dt`` with ``u`` held (ZOH), RK4.

        The disturbance sees each stage state as a list of floats [w, Q, theta, h].
        """
        x_floats = np.asarray(x, dtype=float).tolist()
        u_floats = np.asarray(u, dtype=float).tolist()
        return np.array(self.step_floats(x_floats, u_floats, disturbance, t, dt))

    def step_floats(
        self,
        x: list[float],
        u: Sequence[float],
        disturbance: DisturbanceFn,
        t: float,
        dt: float,
    ) -> list[float]:
        """``step`` on floats: ``x`` [w, Q, theta, h] and ``u`` [dB, dS, M_e], the next
        state as a new list (the plant's per-step path, no array made)."""
        forced = self._forced(u)
        rates = self._rates
        half = 0.5 * dt
        w, q, th, h = x
        k1 = rates(x, forced, disturbance(t, x))
        x2 = [w + half * k1[0], q + half * k1[1], th + half * k1[2], h + half * k1[3]]
        k2 = rates(x2, forced, disturbance(t + half, x2))
        x3 = [w + half * k2[0], q + half * k2[1], th + half * k2[2], h + half * k2[3]]
        k3 = rates(x3, forced, disturbance(t + half, x3))
        x4 = [w + dt * k3[0], q + dt * k3[1], th + dt * k3[2], h + dt * k3[3]]
        k4 = rates(x4, forced, disturbance(t + dt, x4))
        sixth = dt / 6.0
        x_next = [
            xi + sixth * (a + 2.0 * b + 2.0 * c + d)
            for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)
        ]
        if self.params.free_surface:
            x_next = surface_floats(x_next, self.speed_ft_s, self.params.surface_depth_ft)
        return x_next

    def at_surface(self, x: Sequence[float]) -> bool:
        return bool(self.params.free_surface and x[H] <= self.params.surface_depth_ft + 1e-9)


def _matrix(name: str, m: Array, shape: tuple[int, int]) -> Array:
    out = np.array(m, dtype=float)
    if out.shape != shape:
        raise ValueError(f"{name} of (2.4) must have shape {shape}, got {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} of (2.4) must be finite")
    return out


def apply_free_surface(x: Array, speed: float, surface_depth: float = 0.0) -> Array:
    """Hold the hull at the surface: no depth above it, no upward velocity there."""
    if x[H] >= surface_depth:
        return x
    return np.array(surface_floats(np.asarray(x, dtype=float).tolist(), speed, surface_depth))


def surface_floats(x: list[float], speed: float, surface_depth: float = 0.0) -> list[float]:
    """``apply_free_surface`` on a state of floats; ``x`` itself when below the surface,
    else a new list."""
    if x[H] >= surface_depth:
        return x
    y = list(x)
    y[H] = surface_depth
    if depth_rate(y[W], y[THETA], speed) < 0.0:
        # numpy's tan, not math's: they differ in the last bit for 0.5 % of angles here,
        # and this is the surface condition every run so far was computed with.
        y[W] = speed * float(np.tan(y[THETA]))
    return y


def no_disturbance(_t: float, _x: Sequence[float]) -> tuple[float, float]:
    return 0.0, 0.0
