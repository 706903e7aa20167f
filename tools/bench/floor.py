"""The interpreter's floor under the in-process benchmark.

``bare_closed_loop`` closes the barest loop of the scenario's size that CPython can
run: the heave/pitch plant (2.5) with the depth kinematics (5.9), integrated by one
RK4 step per control period (as the plant does at 50 Hz), the affine wave loads
(2.19) of the sea's elevation (2.9), and, as the controller, a linear state feedback
clipped to the planes' limit. The elevation depends on time alone, so it is summed
over the N components for every RK4 stage time of the run beforehand, in blocks of
vectorised numpy (``_elevations``); the loop itself is float arithmetic. Nothing
else: no estimator, observer, fault detection, SMC, allocation, trim, guidance, servo
dynamics, free-surface clamp, telemetry, events or input checks, and each tick's
state kept in a preallocated array.

Its speed is a ceiling, measured in the same run as ``hil.inprocess.simulate``: the
project's loop does all of this and the whole autopilot besides, so the gap between
the two is what the autopilot and the plant's bookkeeping cost, and what is left of
a tick's budget under a speed target, once the floor is paid, is what any CPython
autopilot would have to fit in.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_continuous_are

from hil.scenario import Scenario, inprocess_spec
from plant_sim.waves import WaveField, affine_constants
from vehicles import Vehicle

Array = NDArray[np.float64]

#: LQR weights of the floor's feedback: the depth error (1/ft^2) and each plane
#: (1/rad^2). The hull's own poles are 0, -0.028 and -0.037 +- 0.044j 1/s; gains
#: placing all four at -0.04..-0.8 1/s saturated the planes on the 30 ft step and
#: lost the depth even in calm water, where these hold it within 0.15 rad of pitch
#: (tests/test_bench.py).
DEPTH_WEIGHT = 0.1
PLANE_WEIGHT = 1.0


def feedback_gain(truth: Vehicle) -> Array:
    """LQR K (2x4) of [w, Q, theta, h] for u = [dB, dS] = -K e.

    The model is ``truth``'s (2.5) with the tank held, and (5.9) linearised at
    theta = 0: h' = w - U theta.
    """
    a = np.zeros((4, 4))
    a[:3, :3] = truth.A
    a[3] = [1.0, 0.0, -truth.speed_ft_s, 0.0]
    b = np.zeros((4, 2))
    b[:3] = truth.B[:, :2]
    q = np.diag([0.0, 0.0, 0.0, DEPTH_WEIGHT])
    r = PLANE_WEIGHT * np.eye(2)
    return np.linalg.solve(r, b.T @ solve_continuous_are(a, b, q, r))


def bare_closed_loop(
    field: WaveField,
    sea_state: int,
    *,
    duration_s: float,
    rate_hz: float,
    initial_depth_ft: float,
    depth_ref_ft: float,
    gain: Array,
    truth: Vehicle,
) -> Array:
    """States [w, Q, theta, h] (ft/s, rad/s, rad, ft) at each tick's start, (n, 4), of
    the vehicle ``truth`` under its affine loads (2.19)."""
    n = round(duration_s * rate_hz)
    dt = 1.0 / rate_hz
    half, sixth = 0.5 * dt, dt / 6.0
    elevation = _elevations(field, n, dt).tolist()
    za, zb, ma, mb = affine_constants(truth, sea_state)
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = truth.A.tolist()
    (b00, b01, _), (b10, b11, _), (b20, b21, _) = truth.B.tolist()
    (r00, r01), (r10, r11), (r20, r21) = truth.R.tolist()
    (k00, k01, k02, k03), (k10, k11, k12, k13) = np.asarray(gain, dtype=float).tolist()
    limit = truth.plane_limit_rad
    speed_ft_s = truth.speed_ft_s
    sin, cos = math.sin, math.cos

    def rates(
        w: float, q: float, th: float, fw: float, fq: float, ft: float
    ) -> tuple[float, float, float, float]:
        return (
            a00 * w + a01 * q + a02 * th + fw,
            a10 * w + a11 * q + a12 * th + fq,
            a20 * w + a21 * q + a22 * th + ft,
            w * cos(th) - speed_ft_s * sin(th),
        )

    def forcing(v: float, bow: float, stern: float) -> tuple[float, float, float]:
        z, m = za * v + zb, ma * v + mb
        return (
            b00 * bow + b01 * stern + r00 * z + r01 * m,
            b10 * bow + b11 * stern + r10 * z + r11 * m,
            b20 * bow + b21 * stern + r20 * z + r21 * m,
        )

    out = np.empty((n, 4))
    w = q = th = 0.0
    h = initial_depth_ft
    for k in range(n):
        out[k] = (w, q, th, h)
        e_h = h - depth_ref_ft
        bow = min(limit, max(-limit, -(k00 * w + k01 * q + k02 * th + k03 * e_h)))
        stern = min(limit, max(-limit, -(k10 * w + k11 * q + k12 * th + k13 * e_h)))
        f0 = forcing(elevation[2 * k], bow, stern)
        f1 = forcing(elevation[2 * k + 1], bow, stern)
        f2 = forcing(elevation[2 * k + 2], bow, stern)
        d1 = rates(w, q, th, *f0)
        d2 = rates(w + half * d1[0], q + half * d1[1], th + half * d1[2], *f1)
        d3 = rates(w + half * d2[0], q + half * d2[1], th + half * d2[2], *f1)
        d4 = rates(w + dt * d3[0], q + dt * d3[1], th + dt * d3[2], *f2)
        w += sixth * (d1[0] + 2.0 * d2[0] + 2.0 * d3[0] + d4[0])
        q += sixth * (d1[1] + 2.0 * d2[1] + 2.0 * d3[1] + d4[1])
        th += sixth * (d1[2] + 2.0 * d2[2] + 2.0 * d3[2] + d4[2])
        h += sixth * (d1[3] + 2.0 * d2[3] + 2.0 * d3[3] + d4[3])
    return out


def _elevations(field: WaveField, n: int, dt: float, block: int = 4096) -> Array:
    """v(j dt / 2) of (2.9), ft, for j = 0 .. 2n: every stage time of n RK4 steps."""
    times = 0.5 * dt * np.arange(2 * n + 1)
    return np.concatenate(
        [field.elevation_ft(times[i : i + block]) for i in range(0, times.size, block)]
    )


@dataclass(frozen=True)
class FloorResult:
    simulated_s: float
    #: Wall time of each repeat, s; the speed quoted is the fastest's.
    wall_s: tuple[float, ...]

    @property
    def speedup(self) -> float:
        return self.simulated_s / min(self.wall_s)


def bench_floor(scenario: Scenario, repeats: int = 3) -> FloorResult:
    """``bare_closed_loop`` on the scenario's first sea, rate, length and depths
    (the last mission depth, held from the start), timed ``repeats`` times."""
    spec = inprocess_spec(scenario)
    sea = spec.plant.sea.events[0].sea
    truth = spec.plant.truth_vehicle()
    field = WaveField.from_config(sea, truth)
    targets = [c.depth_ft for c in spec.commands]
    kwargs = {
        "duration_s": spec.duration_s,
        "rate_hz": scenario.run.rate_hz,
        "initial_depth_ft": spec.plant.initial_depth_ft,
        "depth_ref_ft": targets[-1] if targets else spec.plant.initial_depth_ft,
        "gain": feedback_gain(truth),
        "truth": truth,
    }
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        bare_closed_loop(field, sea.sea_state, **kwargs)
        walls.append(time.perf_counter() - t0)
    return FloorResult(simulated_s=spec.duration_s, wall_s=tuple(walls))
