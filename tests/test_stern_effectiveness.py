"""The stern's loss of effectiveness (autopilot.stern_effectiveness): the estimate against
the closed form of its weighted sums on synthetic residuals, the relative test and its
persistence (3.19), the quiet-stern guard, the allocation on effective inputs, and the
in-process sea state 6 scenario with its fault-free twin."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from autopilot import vehicle
from autopilot.controller import InputLimits, Reference
from autopilot.core import STERN_INEFFECTIVE, DepthAutopilot
from autopilot.modes import WARNING
from autopilot.smc import SMCConfig, StandardSMC
from autopilot.stern_effectiveness import SternEffectivenessConfig, SternEffectivenessMonitor
from hil.scenario import inprocess_spec, load_scenario
from plant_sim.plant import Plant
from tools.faults import _without_faults
from vehicles import THESIS_SUBMARINE

DT = 0.02
V = THESIS_SUBMARINE
A, B = V.A[:2, :3], V.B[:2, :3]
CONFIG = SternEffectivenessConfig(settle_s=10.0, learn_s=10.0)


def _trajectory(k_of_t, stern_deg: float, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Estimates x = [w, Q, theta, h] and inputs u = [dB, dS, 0] per tick whose central
    differences obey x_n' = A x + B diag(1, k(t), 1) u exactly: w and Q sinusoids, the
    stern a square wave of +-stern_deg (|phi| constant), theta and dB solved for."""
    n = round(seconds / DT)
    t = np.arange(n + 1) * DT
    w = 0.3 * np.sin(0.4 * t)
    q = 0.004 * np.cos(0.25 * t)
    ds = math.radians(stern_deg) * np.where(np.sin(0.7 * t) >= 0, 1.0, -1.0)
    x = np.zeros((n + 1, 4))
    u = np.zeros((n + 1, 3))
    x[:, 0], x[:, 1] = w, q
    u[:, 1] = ds
    solve = np.array([[A[0, 2], B[0, 0]], [A[1, 2], B[1, 0]]])  # [theta, dB] columns
    for i in range(1, n):
        xdot = (x[i + 1, :2] - x[i - 1, :2]) / (2 * DT)
        rhs = xdot - A[:, :2] @ x[i, :2] - k_of_t(t[i]) * B[:, 1] * ds[i]
        x[i, 2], u[i, 0] = np.linalg.solve(solve, rhs)
    return x[1:n], u[1:n]


def _feed(monitor: SternEffectivenessMonitor, x: np.ndarray, u: np.ndarray) -> list[bool]:
    return [monitor.update(xi.tolist(), ui.tolist()) for xi, ui in zip(x, u, strict=True)]


def _expected_k_hat(u: np.ndarray, k: np.ndarray, memory_s: float) -> np.ndarray:
    """k_hat after each residual from the weighted sums written out: r = (k - 1) b_S dS
    by (1), rows weighted as the monitor's."""
    w = np.array(CONFIG.row_weights)
    phi = (w * B[:, 1])[None, :] * u[:, 1:2]
    r = (k - 1.0)[:, None] * phi
    lam = math.exp(-DT / memory_s)
    s_pr = s_pp = 0.0
    out = []
    for pr, pp in zip((phi * r).sum(1), (phi * phi).sum(1), strict=True):
        s_pr = lam * s_pr + (1 - lam) * pr
        s_pp = lam * s_pp + (1 - lam) * pp
        out.append(1.0 + s_pr / s_pp)
    return np.array(out)


def test_k_hat_is_the_effectiveness_on_exact_residuals() -> None:
    for k in (1.0, 0.6, 0.3):
        monitor = SternEffectivenessMonitor(CONFIG, DT, V)
        x, u = _trajectory(lambda _t, k=k: k, 5.0, 30.0)
        _feed(monitor, x, u)
        assert monitor.k_hat == pytest.approx(k, abs=1e-6)


def test_relative_test_detects_a_step_when_the_closed_form_says() -> None:
    step_s = 60.0
    monitor = SternEffectivenessMonitor(CONFIG, DT, V)
    x, u = _trajectory(lambda t: 0.5 if t >= step_s else 1.0, 5.0, 250.0)
    flags = _feed(monitor, x, u)
    assert monitor.k_ref == pytest.approx(1.0, abs=1e-6)  # learnt before the step
    # The residual of tick i is evaluated one tick later (central difference).
    mid_t = (np.arange(1, len(x) - 1) + 1) * DT
    k_hat = _expected_k_hat(u[1:-1], np.where(mid_t >= step_s, 0.5, 1.0), CONFIG.memory_s)
    below = np.nonzero(k_hat <= CONFIG.ratio_threshold)[0]
    on = round(CONFIG.on_s / DT)
    expected_tick = below[0] + on - 1 + 2  # residual index -> tick (two ticks to start)
    first = flags.index(True)
    assert abs(first - expected_tick) <= 1
    # k_hat = 1 - 0.5 (1 - a) / (1 - b a), a = e^(-t/memory) since the step, b the sums'
    # start-up e^(-step/memory): it reaches the threshold c at a = (c - 0.5) / (0.5 - (1 - c) b).
    c, b = CONFIG.ratio_threshold, math.exp(-step_s / CONFIG.memory_s)
    a = (c - 0.5) / (0.5 - (1.0 - c) * b)
    assert first * DT - step_s == pytest.approx(
        -CONFIG.memory_s * math.log(a) + CONFIG.on_s, abs=0.1
    )
    assert monitor.estimate == pytest.approx(
        min(max(float(np.mean(k_hat[below[0] : below[0] + on])), 0.5), 1.0), abs=1e-3
    )


def test_no_fault_no_alarm_and_a_quiet_stern_is_not_judged() -> None:
    monitor = SternEffectivenessMonitor(CONFIG, DT, V)
    x, u = _trajectory(lambda _t: 1.0, 5.0, 120.0)
    assert not any(_feed(monitor, x, u))
    quiet = SternEffectivenessMonitor(CONFIG, DT, V)  # 1 deg < min_stern_rms_deg
    x, u = _trajectory(lambda t: 0.2 if t >= 30.0 else 1.0, 1.0, 120.0)
    assert not any(_feed(quiet, x, u))
    assert quiet.k_ref is None and not quiet.excited


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="ratio_threshold"):
        SternEffectivenessConfig(ratio_threshold=0.9, release_ratio=0.85)
    with pytest.raises(ValueError, match="memory_s"):
        SternEffectivenessConfig(memory_s=0.0)
    with pytest.raises(ValueError, match="min_effectiveness"):
        SternEffectivenessConfig(min_effectiveness=0.0)


def test_effective_inputs_scale_the_command_and_the_box() -> None:
    model = vehicle.reduced_model(V)
    limits = InputLimits.symmetric(V.plane_limit_rad, 2)
    config = SMCConfig(lambda_diag=(0.05, 0.1), phi=(0.04, 6e-4), k_nom=(0.012, 1.8e-4))
    nominal, weak = (StandardSMC(model, 0.1, config, limits) for _ in range(2))
    weak.set_effectiveness((1.0, 0.5))
    x, ref, theta = np.array([0.01, 0.0001]), Reference.hold(np.zeros(2)), np.array([0.0])
    u0 = nominal.step(x, ref, theta).u
    u1 = weak.step(x, ref, theta).u
    assert np.all(np.abs(u0) < limits.upper)  # unsaturated: v = u0, u = v / factors
    np.testing.assert_allclose(u1, [u0[0], 2.0 * u0[1]], rtol=1e-12)
    big = np.array([3.0, 0.05])  # saturating: the stern's effective box is half its range
    assert abs(weak.step(big, ref, theta).u[1]) <= V.plane_limit_rad + 1e-12
    with pytest.raises(ValueError, match="effectiveness"):
        weak.set_effectiveness((1.0, 0.0))


def _run(
    fault: bool, reconfigure: bool = False
) -> tuple[np.ndarray, np.ndarray, list[tuple[float, int, str]]]:
    """scenarios/ss6_stern_loe.toml in process (the plant and the core as
    hil.inprocess.simulate steps them), with the core's announcements."""
    scenario = load_scenario("scenarios/ss6_stern_loe.toml")
    if not fault:
        scenario = _without_faults(scenario)
    spec = inprocess_spec(scenario)
    if reconfigure:
        faults = dataclasses.replace(
            spec.autopilot.faults,
            stern_effectiveness=SternEffectivenessConfig(reconfigure=True),
        )
        spec = dataclasses.replace(
            spec, autopilot=dataclasses.replace(spec.autopilot, faults=faults)
        )
    plant, core = Plant(spec.plant), DepthAutopilot(spec.autopilot)
    core.reset(spec.plant.initial_depth_ft)
    n = round(spec.duration_s / core.dt)
    flags, errors, events = np.zeros(n, bool), np.zeros(n), []
    for i in range(n):
        truth = plant.truth()
        out = core.tick(plant.sense(), truth.actuators)
        flags[i] = out.telemetry["stern_ineffective"] > 0
        errors[i] = truth.state[vehicle.H] - out.reference.x_d[vehicle.H]
        events += [(i * core.dt, sev, text) for sev, text in out.events]
        plant.advance([*out.planes_rad.tolist(), out.tank_slug], core.dt)
    return flags, errors, events


@pytest.mark.untraced
def test_ss6_stern_loss_is_detected_and_its_twin_raises_nothing() -> None:
    flags, _, events = _run(fault=True)
    first = np.argmax(flags) * DT
    assert flags.any() and 120.0 < first < 180.0  # measured 153.86 s (33.9 s after 120 s)
    said = [(severity, text) for _, severity, text in events if STERN_INEFFECTIVE in text]
    assert said == [(WARNING, STERN_INEFFECTIVE)]  # detect and announce (reconfigure off)
    flags, _, events = _run(fault=False)
    assert not flags.any() and not events


def test_reconfiguring_says_so() -> None:
    flags, _, events = _run(fault=True, reconfigure=True)
    said = [text for _, _, text in events if STERN_INEFFECTIVE in text]
    assert said[0] == f"{STERN_INEFFECTIVE}: reconfigured" and len(said[0]) <= 50
    assert flags.any()
