"""Compute cost of one control step, and how the per-step costs grow with model size.

The control step is what the autopilot process does per tick between the sample
and the bus: ``DepthAutopilot.tick`` (Kalman estimator, guidance, approach 2
controller (5.14), trim) plus encoding PLANE_CMD with ``hil.can_db.FrameEncoder``.
It is timed on realistic inputs: sensor samples and servo positions recorded
from the sea state 6 dive (realistic sensors: noise, no heave velocity), replayed
into a fresh autopilot, so the estimator and the controller work on the values
of a dive rather than on a vehicle at rest.
"""

from __future__ import annotations

import cProfile
import io
import pstats
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from autopilot.core import DepthAutopilot
from autopilot.linear_model import LinearModel
from autopilot.observers import LuenbergerObserver
from hil.can_db import PLANE_CMD, CommandMode, FrameEncoder
from hil.inprocess import SimulationSpec
from hil.scenario import Scenario, inprocess_spec
from hil.sensor_link import SensorSample, fresh_sample
from hil.units import rad_to_deg
from plant_sim.plant import Plant
from plant_sim.runtime import load_plant_config
from tools.bench import variant

#: What the control-step benchmark replays: the dive with the Kalman estimator.
KALMAN_REALISTIC = {"estimator": {"kind": "kalman"}}
REALISTIC_SENSORS = {"sensors": "realistic"}


@dataclass(frozen=True)
class Timing:
    """Per-call times, us."""

    median_us: float
    p99_us: float
    calls: int

    @classmethod
    def of(cls, samples_ns: np.ndarray) -> Timing:
        us = samples_ns / 1e3
        return cls(float(np.median(us)), float(np.percentile(us, 99)), int(us.size))


def control_spec(scenario: Scenario, ticks: int) -> SimulationSpec:
    """The dive as the control-step benchmark runs it: ``ticks`` control periods."""
    s = variant(
        scenario,
        duration_s=ticks / scenario.run.rate_hz,
        plant=REALISTIC_SENSORS,
        autopilot_core=KALMAN_REALISTIC,
    )
    return inprocess_spec(s)


def record_inputs(spec: SimulationSpec) -> list[tuple[SensorSample, np.ndarray]]:
    """The closed loop of ``spec`` run once: each tick's fresh sensor values and measured
    actuators [bow rad, stern rad, tank slug], the inputs of ``DepthAutopilot.tick``."""
    plant = Plant(spec.plant)
    ap = DepthAutopilot(spec.autopilot)
    ap.reset(spec.plant.initial_depth_ft)
    n = round(spec.duration_s / ap.dt)
    commands = sorted(spec.commands, key=lambda c: c.time_s)
    inputs = []
    for k in range(n):
        while commands and commands[0].time_s <= k * ap.dt + 1e-9:
            ap.set_depth_target(commands.pop(0).depth_ft)
        reading = fresh_sample(plant.sense(), round(k * ap.dt * 1e6))
        applied = plant.truth().actuators.copy()
        out = ap.tick(reading, applied)
        inputs.append((reading, applied))
        plant.advance(np.append(out.planes_rad, out.tank_slug), ap.dt)
    return inputs


def control_step_fn(spec: SimulationSpec) -> Callable[[SensorSample, np.ndarray], object]:
    """One control step of a fresh autopilot: tick, then the PLANE_CMD frame."""
    ap = DepthAutopilot(spec.autopilot)
    ap.reset(spec.plant.initial_depth_ft)
    for c in spec.commands[:1]:  # the dive's target, as set before the replayed ticks
        ap.set_depth_target(c.depth_ft)
    encoder = FrameEncoder()

    def step(reading: SensorSample, applied: np.ndarray) -> object:
        out = ap.tick(reading, applied)
        bow, stern = (rad_to_deg(float(a)) for a in out.planes_rad)
        return encoder.encode(
            PLANE_CMD, {"BowAngleCmd": bow, "SternAngleCmd": stern, "Mode": CommandMode.POSITION}
        )

    return step


@dataclass(frozen=True)
class StepTiming:
    """The control step over several rounds: the fastest round's ``best`` (median and
    p99) is the headline, ``round_medians_us`` says how much the machine moved."""

    best: Timing
    round_medians_us: tuple[float, ...]


def bench_control_step(scenario: Scenario, ticks: int, rounds: int = 3) -> StepTiming:
    """Median and p99 of the control step over ``ticks`` replayed ticks of the dive.

    A first replay, untimed, pays for the warm-up (first calls, allocator, caches)
    that a process running for minutes pays once. Then ``rounds`` timed replays,
    each into a fresh autopilot; the round with the lowest median is the result, as
    ``timeit`` takes the best of its repeats: on a shared machine the slower rounds
    measure the neighbours (on this 2-vCPU machine whole rounds run ~1.8x slower
    while the host is busy), so all the rounds' medians are reported beside it.
    """
    if rounds < 1:
        raise ValueError(f"rounds must be at least 1, got {rounds}")
    spec = control_spec(scenario, ticks)
    inputs = record_inputs(spec)
    _replay(control_step_fn(spec), inputs)
    timings = [Timing.of(_replay(control_step_fn(spec), inputs)) for _ in range(rounds)]
    return StepTiming(
        best=min(timings, key=lambda t: t.median_us),
        round_medians_us=tuple(t.median_us for t in timings),
    )


def _replay(
    step: Callable[[SensorSample, np.ndarray], object],
    inputs: list[tuple[SensorSample, np.ndarray]],
) -> np.ndarray:
    """Per-call times of ``step`` over ``inputs``, ns."""
    times = np.empty(len(inputs))
    clock = time.perf_counter_ns
    for k, (reading, applied) in enumerate(inputs):
        t0 = clock()
        step(reading, applied)
        times[k] = clock() - t0
    return times


def profile_control_step(scenario: Scenario, ticks: int, top: int = 15) -> str:
    """cProfile of the replayed control step: the ``top`` functions by own time."""
    spec = control_spec(scenario, ticks)
    inputs = record_inputs(spec)
    step = control_step_fn(spec)
    prof = cProfile.Profile()
    prof.enable()
    for reading, applied in inputs:
        step(reading, applied)
    prof.disable()
    return _top(prof, top)


def _top(prof: cProfile.Profile, top: int) -> str:
    out = io.StringIO()
    pstats.Stats(prof, stream=out).strip_dirs().sort_stats("tottime").print_stats(top)
    return out.getvalue()


def _time_calls(fn: Callable[[], object], calls: int) -> Timing:
    times = np.empty(calls)
    clock = time.perf_counter_ns
    for k in range(calls):
        t0 = clock()
        fn()
        times[k] = clock() - t0
    return Timing.of(times)


def plant_step_vs_components(
    scenario: Scenario, components: tuple[int, ...], calls: int
) -> dict[int, Timing]:
    """Plant.advance over one control period against the sea's number of wave components
    (the waves' loads are a sum over the components at every integration step)."""
    dt = 1.0 / scenario.run.rate_hz
    result = {}
    for n in components:
        plant = Plant(
            load_plant_config(variant(scenario, plant={"sea": {"n_components": n}}).plant_table())
        )
        command = np.array([0.1, -0.1, plant.truth().actuators[2]])
        result[n] = _time_calls(lambda p=plant, c=command: p.advance(c, dt), calls)
    return result


def observer_step_vs_order(
    orders: tuple[int, ...], calls: int, dt: float = 0.02, seed: int = 0
) -> dict[int, Timing]:
    """One LuenbergerObserver update (3.6)-(3.10) against the model order n: a random
    n-state model with one input, the full state measured (C = I, as the thesis's
    observers), and L = A + diag(1 ... n) so that A - L C has the poles -1 ... -n."""
    rng = np.random.default_rng(seed)
    result = {}
    for n in orders:
        A = rng.standard_normal((n, n)) - 2.0 * np.eye(n)
        model = LinearModel(A=A, B=rng.standard_normal((n, 1)))
        obs = LuenbergerObserver(model, A + np.diag(np.arange(1.0, n + 1.0)), dt)
        y, u = np.zeros(n), np.zeros(1)
        result[n] = _time_calls(lambda o=obs, y=y, u=u: o.update(y, u), calls)
    return result
