"""Closed-loop helpers shared by the controller tests: a controller on the truth plant.

The planes go through the plant's own servo model (plant_sim.actuators: lag
(2.20)-(2.21), 10 deg/s rate limit, +-30 deg travel), so the controllers are
tested against the actuators they will meet in the HIL runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from hypothesis import strategies as st

from autopilot import vehicle
from autopilot.controller import Controller, Reference
from plant_sim.actuators import ActuatorSet
from plant_sim.submarine import H, Submarine, SubmarineParams, W, no_disturbance
from vehicles import THESIS_SUBMARINE

DT = 0.1
LIMIT = THESIS_SUBMARINE.plane_limit_rad
#: Half the bow plane's full-deflection heave acceleration (ft/s^2), as a heave force (lbf).
HALF_BOW_HEAVE_LBF = 0.5 * THESIS_SUBMARINE.B[W, vehicle.BOW] * LIMIT / THESIS_SUBMARINE.R[W, 0]

RefFn = Callable[[float], Reference]

#: Vehicle states [w ft/s, Q rad/s, theta rad, h ft] anywhere a controller may meet them.
VEHICLE_STATES = st.tuples(
    st.floats(-5.0, 5.0),
    st.floats(-0.3, 0.3),
    st.floats(-0.8, 0.8),
    st.floats(0.0, 500.0),
)


@dataclass
class Run:
    t: np.ndarray  # s, one per tick
    x: np.ndarray  # plant state at each tick (before the command)
    u: np.ndarray  # commands, rad
    h_d: np.ndarray  # reference depth, ft


def smooth_depth_step(h0: float, dh: float, t0: float, duration: float) -> RefFn:
    """Half-cosine depth ramp h0 -> h0 + dh over [t0, t0 + duration]; theta_d = 0, w_d = h_d'."""

    def ref(t: float) -> Reference:
        s = float(np.clip((t - t0) / duration, 0.0, 1.0))
        moving = 0.0 < s < 1.0
        h = h0 + dh * (1.0 - np.cos(np.pi * s)) / 2.0
        rate = dh * np.pi / (2.0 * duration) * np.sin(np.pi * s) if moving else 0.0
        acc = dh * (np.pi / duration) ** 2 / 2.0 * np.cos(np.pi * s) if moving else 0.0
        return Reference(x_d=np.array([rate, 0.0, 0.0, h]), xdot_d=np.array([acc, 0.0, 0.0, rate]))

    return ref


def hold_depth(h: float) -> RefFn:
    ref = Reference.hold(np.array([0.0, 0.0, 0.0, h]))
    return lambda _t: ref


def heave_load(z_lbf: float, t_on: float = 20.0) -> Callable[[float, np.ndarray], np.ndarray]:
    """A constant heave force (positive down) switched on at t_on."""
    return lambda t, _x: np.array([z_lbf if t >= t_on else 0.0, 0.0])


def simulate(
    ctrl: Controller,
    ref: RefFn,
    t_end: float,
    x0: np.ndarray,
    disturbance: Callable[[float, np.ndarray], np.ndarray] = no_disturbance,
) -> Run:
    """Controller -> plant servos (lag, rate and travel limits) -> hull (2.4), (5.9), at ctrl.dt."""
    plant = Submarine(SubmarineParams())
    actuators = ActuatorSet()
    n = round(t_end / ctrl.dt)
    xs, us, hd = np.empty((n, 4)), np.empty((n, 2)), np.empty(n)
    x = np.array(x0, dtype=float)
    for k in range(n):
        t = k * ctrl.dt
        r = ref(t)
        u = ctrl.step(x, r).u
        xs[k], us[k], hd[k] = x, u, r.x_d[H]
        applied = actuators.step(np.append(u, 0.0), ctrl.dt)
        x = plant.step(x, applied, disturbance, t, ctrl.dt)
    return Run(t=np.arange(n) * ctrl.dt, x=xs, u=us, h_d=hd)


def tail(run: Run, seconds: float) -> slice:
    return slice(len(run.t) - round(seconds / DT), None)
