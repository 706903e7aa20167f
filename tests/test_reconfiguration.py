"""Reconfiguration on faults: held inputs in the SMC's law, the servo observer, the plane
states, the depth-sensor monitor, and closed loops with the plant in process."""

from __future__ import annotations

import dataclasses
import itertools
import math
from functools import cache

import numpy as np
import pytest

from autopilot import vehicle
from autopilot.controller import InputLimits, Reference
from autopilot.core import DEPTH_DEGRADED
from autopilot.depth_control import DepthControlConfig, SubmarineSMCConfig, build_depth_controller
from autopilot.estimator import EstimatorConfig, KalmanEstimator, Measurement
from autopilot.modes import CRITICAL, INFO, WARNING
from autopilot.reconfiguration import (
    PlaneReconfiguration,
    ReconfigurationConfig,
    ServoObserver,
    ServoObserverConfig,
)
from autopilot.smc import Allocator, SMCConfig, StandardSMC
from hil.inprocess import RunRecord, simulate
from hil.scenario import inprocess_spec, load_scenario
from plant_sim.actuators import Servo
from plant_sim.events import ScheduledEvent
from vehicles import THESIS_SUBMARINE

DT = 0.02


# -- the law on the remaining columns ---------------------------------------------------------
def test_allocator_holds_an_input_and_solves_the_other_by_weighted_least_squares() -> None:
    G = THESIS_SUBMARINE.B[:2, :2]
    weights = np.array([1.0 / 0.066, 3.0 / 1.1e-3])
    alloc = Allocator(G, InputLimits.symmetric(0.5, 2), weights)
    wanted = np.array([0.3, -0.1])
    held = 0.17
    u = alloc(wanted, {0: held})
    assert u[0] == held
    # The free column's least-squares solution of W G u = W G wanted with u_0 held.
    M = np.diag(weights) @ G
    rhs = M @ wanted - M[:, 0] * held
    expected = float(M[:, 1] @ rhs / (M[:, 1] @ M[:, 1]))
    assert u[1] == pytest.approx(expected, rel=1e-9)
    # Through the general (lsq_linear) path too.
    alloc3 = Allocator(np.eye(3), InputLimits.symmetric(1.0, 3), np.ones(3))
    u3 = alloc3(np.array([0.2, 2.0, -0.3]), {1: 0.4})
    np.testing.assert_allclose(u3, [0.2, 0.4, -0.3], atol=1e-6)


def test_held_input_is_commanded_where_it_is_and_the_law_uses_the_other() -> None:
    model = vehicle.reduced_model(THESIS_SUBMARINE)
    limits = InputLimits.symmetric(THESIS_SUBMARINE.plane_limit_rad, 2)
    config = SMCConfig(lambda_diag=(0.05, 0.1), phi=(0.04, 6e-4), k_nom=(0.012, 1.8e-4))
    smc = StandardSMC(model, 0.1, config, limits)
    x, ref, theta = np.array([0.2, 0.001]), Reference.hold(np.zeros(2)), np.array([0.0])
    free = smc.step(x, ref, theta).u
    smc.reset()
    smc.hold_inputs({0: 0.1})
    held = smc.step(x, ref, theta).u
    assert held[0] == 0.1
    assert held[1] != free[1]
    assert smc.held_inputs == {0: 0.1}
    with pytest.raises(ValueError, match="no input 2"):
        smc.hold_inputs({2: 0.0})
    smc.hold_inputs({})
    assert smc.step(x, ref, theta).u[0] != 0.1


# -- the servo observer -------------------------------------------------------------------------
def _servo_run(jam_at_s: float | None, seconds: float = 60.0) -> tuple[list[bool], Servo]:
    """The plant's servo under a varied command, watched by the servo observer."""
    servo = Servo()
    obs = ServoObserver(ServoObserverConfig(), DT, THESIS_SUBMARINE.planes)
    rng = np.random.default_rng(3)
    flags, cmd = [], 0.0
    for k in range(round(seconds / DT)):
        t = k * DT
        if jam_at_s is not None and abs(t - jam_at_s) < DT / 2:
            servo.jam(math.radians(10.0))
        flags.append(obs.update(cmd, servo.position))
        if k % 50 == 0:
            cmd = float(rng.uniform(-0.5, 0.5))  # steps up to 57 deg: the rate limit acts
        servo.step(cmd, DT)
    return flags, servo


def test_servo_observer_follows_a_healthy_servo_without_alarm() -> None:
    flags, _ = _servo_run(None)
    assert not any(flags)


def test_servo_observer_takes_a_faster_servo_for_healthy() -> None:
    obs = ServoObserver(ServoObserverConfig(), DT, THESIS_SUBMARINE.planes)
    position, rng = 0.0, np.random.default_rng(4)
    for k in range(round(30.0 / DT)):
        cmd = float(rng.uniform(-0.5, 0.5)) if k % 50 == 0 else position
        assert not obs.update(position, position)  # at the previous command at once
        position = cmd


def test_servo_observer_flags_a_jam_within_its_persistence() -> None:
    flags, _ = _servo_run(20.0)
    first = flags.index(True)
    assert not any(flags[: round(20.0 / DT)])
    assert first * DT - 20.0 <= (ServoObserverConfig().on_samples + 1) * DT + 1e-9


# -- plane states -------------------------------------------------------------------------------
def test_plane_states_lost_sent_to_its_mean_angle_then_back() -> None:
    config = ReconfigurationConfig()
    planes = PlaneReconfiguration(config, DT, THESIS_SUBMARINE)
    for _ in range(round(5 * config.lost_mean_s / DT)):  # long at 0.1 rad
        planes.update([0.1, 0.0], [0.1, 0.0])
    for _ in range(round(0.5 / DT)):  # then a swing to 0.2 rad
        planes.update([0.2, 0.0], [0.2, 0.0])
    d = planes.update([0.2, 0.0], [None, 0.0], ("lost", "ok"))
    assert d.states == ("lost", "ok")
    assert d.held == {0: pytest.approx(0.2)}  # from its last report, on the last command
    mean = d.commands[0]
    assert 0.1 < mean < 0.11  # its mean over lost_mean_s, not the swing
    for _ in range(round(8.0 / DT)):
        d = planes.update([mean, 0.0], [None, 0.0], ("lost", "ok"))
        assert d.commands == {0: mean}
    assert d.held[0] == pytest.approx(mean, abs=1e-4)
    d = planes.update([0.1, 0.0], [0.1, 0.0], ("ok", "ok"))
    assert d.states == ("ok", "ok") and not d.held and not d.commands


def test_plane_states_lost_sent_to_the_failsafe_angle_on_the_servo_model_then_back() -> None:
    config = ReconfigurationConfig(lost_plane_angle_deg=-2.0)
    planes = PlaneReconfiguration(config, DT, THESIS_SUBMARINE)
    d = planes.update([0.1, 0.0], [0.1, 0.0])
    assert d.states == ("ok", "ok") and not d.held
    d = planes.update([0.1, 0.0], [None, 0.0], ("lost", "ok"))
    assert d.states == ("lost", "ok")
    assert d.held == {0: pytest.approx(0.1)}  # from its last report, on the last command
    assert d.commands == {0: pytest.approx(math.radians(-2.0))}
    assert d.announcements[0][0] == WARNING and "Bow" in d.announcements[0][1]
    assert all(len(text) <= 50 for _, text in d.announcements)  # one STATUSTEXT
    # On its way on the lag (2.20)-(2.21) to the failsafe angle.
    held = [planes.update([d.commands[0], 0.0], [None, 0.0], ("lost", "ok"))]
    for _ in range(round(8.0 / DT)):
        held.append(planes.update([math.radians(-2.0), 0.0], [None, 0.0], ("lost", "ok")))
    angles = [0.1] + [h.held[0] for h in held]
    assert all(b < a for a, b in itertools.pairwise(angles))
    assert angles[-1] == pytest.approx(math.radians(-2.0), abs=math.radians(0.05))
    d = planes.update([0.1, 0.0], [0.1, 0.0], ("ok", "ok"))
    assert d.states == ("ok", "ok") and not d.held
    assert d.announcements[0][0] == INFO


def test_reported_jam_is_held_and_released_with_the_flag() -> None:
    planes = PlaneReconfiguration(ReconfigurationConfig(), DT, THESIS_SUBMARINE)
    planes.update([0.0, 0.0], [0.0, 0.0])
    d = planes.update([0.0, 0.0], [0.0, 0.2], ("ok", "jammed"))
    assert d.states == ("ok", "jammed") and d.held == {1: 0.2}
    # Held at 0.2 and commanded there: released when the servo says so.
    d = planes.update([0.0, 0.2], [0.0, 0.2], ("ok", "ok"))
    assert d.states == ("ok", "ok") and not d.held


def test_disabled_reconfiguration_keeps_every_plane() -> None:
    planes = PlaneReconfiguration(ReconfigurationConfig(enabled=False), DT, THESIS_SUBMARINE)
    d = planes.update([0.0, 0.0], [0.3, None], ("jammed", "lost"))
    assert d.states == ("ok", "ok") and not d.held


# -- closed loops ---------------------------------------------------------------------------------
SCENARIO = "scenarios/ss6_bow_jam.toml"
RATE_HZ = 10.0


@cache
def _closed_loop(
    faults: tuple[ScheduledEvent, ...],
    enabled: bool = True,
    duration_s: float = 150.0,
    depth_monitor: bool = False,
) -> RunRecord:
    """The sea state 6 hold of SCENARIO at 10 Hz (a fifth of the ticks) with ``faults``."""
    spec = inprocess_spec(load_scenario(SCENARIO))
    core = dataclasses.replace(
        spec.autopilot,
        rate_hz=RATE_HZ,
        faults=dataclasses.replace(spec.autopilot.faults, enabled=enabled),
        estimator=dataclasses.replace(spec.autopilot.estimator, depth_monitor=depth_monitor),
    )
    plant = dataclasses.replace(spec.plant, faults=faults)
    return simulate(dataclasses.replace(spec, autopilot=core, plant=plant, duration_s=duration_s))


def _depth_error(rec: RunRecord, start: float) -> np.ndarray:
    m = rec.t >= start
    return np.abs(rec.state[m, vehicle.H] - rec.depth_ref_ft[m])


JAM = (ScheduledEvent(30.0, None, "bow", "jam", math.radians(10.0)),)


def test_no_fault_no_reconfiguration() -> None:
    rec = _closed_loop(())
    assert not np.any(rec.telemetry["planes_held"] > 0)
    assert not np.any(rec.telemetry["depth_degraded"] > 0)


@pytest.mark.untraced
def test_bow_jam_leaves_the_allocation_and_the_depth_is_held() -> None:
    rec = _closed_loop(JAM)
    held = rec.telemetry["planes_held"] > 0
    first = rec.t[np.argmax(held)]
    assert 30.0 <= first <= 31.0
    after = rec.t > first + 0.5
    # The bow is commanded where it sits, not into saturation.
    np.testing.assert_allclose(rec.planes_cmd_rad[after, 0], math.radians(10.0), atol=1e-3)
    # Kept in the allocation (the thesis's controller), the bow is asked for what it
    # cannot give: commanded into its limit for much of the jam.
    kept = _closed_loop(JAM, enabled=False)
    limit = THESIS_SUBMARINE.plane_limit_rad - 1e-3
    assert np.mean(np.abs(kept.planes_cmd_rad[after, 0]) >= limit) > 0.2
    assert not np.any(np.abs(rec.planes_cmd_rad[after, 1]) > THESIS_SUBMARINE.plane_limit_rad)
    assert _depth_error(rec, 30.0).max() < 2.5


def test_biased_depth_sensor_is_distrusted_and_announced() -> None:
    bias = (ScheduledEvent(60.0, None, "depth_sensor", "bias_step", 3000.0),)
    rec = _closed_loop(bias, depth_monitor=True)
    degraded = rec.telemetry["depth_degraded"] > 0
    assert not np.any(degraded[rec.t < 60.0])
    assert np.any(degraded)
    assert rec.t[np.argmax(degraded)] - 60.0 < 3.0
    # On dead reckoning the truth stays nearer the target than the biased reading (1 ft).
    assert np.sqrt(np.mean(_depth_error(rec, 60.0) ** 2)) < 0.9


def test_depth_monitor_stuck_sensor_flags_once_the_boat_pitches() -> None:
    est = KalmanEstimator(DT, EstimatorConfig(depth_monitor=True))
    est.reset(np.array([0.0, 0.0, 0.0, 30.0]))
    trusted = []
    # The boat pitches +-0.5 deg (10 s period); the depth reading stays at 30 ft.
    for k in range(round(8.0 / DT)):
        theta = math.radians(0.5) * math.sin(2 * math.pi * k * DT / 10.0)
        meas = Measurement(depth_ft=30.0, pitch_rad=theta, pitch_rate_rad_s=0.0)
        trusted.append(est.update(meas, np.zeros(3)).depth_trusted)
    assert trusted[0] and not trusted[-1]
    # Calm and level, an exact constant reading is believed.
    est.reset(np.array([0.0, 0.0, 0.0, 30.0]))
    calm = Measurement(depth_ft=30.0, pitch_rad=0.0, pitch_rate_rad_s=0.0)
    assert all(est.update(calm, np.zeros(3)).depth_trusted for _ in range(round(8.0 / DT)))


def test_depth_sensor_event_text_fits_a_statustext() -> None:
    assert len(DEPTH_DEGRADED) <= 50
    assert CRITICAL < WARNING  # MAVLink: lower is more severe


# -- the lockup watchdog -------------------------------------------------------------------------
def test_watchdog_reports_a_stall_and_its_length() -> None:
    import time

    from autopilot.watchdog import LoopWatchdog

    # A timeout fifty times the healthy loop's period: a loaded host's late sleeps are
    # not a stall.
    dog = LoopWatchdog(0.5)
    dog.start()
    try:
        for _ in range(5):  # a healthy loop at 100 Hz
            time.sleep(0.01)
            assert dog.kick() is None
        deadline = time.monotonic() + 5.0
        while dog.stalls == 0 and time.monotonic() < deadline:
            time.sleep(0.01)  # the loop is stuck
        stall = dog.kick()
    finally:
        dog.stop()
    assert dog.stalls == 1
    assert stall is not None and stall > 0.5
    assert dog.stats()["longest_s"] == stall


# -- the servo-loss action -----------------------------------------------------------------------
def _core_ticks(faults: ReconfigurationConfig, reports: tuple) -> tuple[list, object]:
    from autopilot.core import AutopilotConfig, DepthAutopilot
    from hil.sensor_link import SensorSample
    from hil.units import depth_to_pressure_pa

    core = DepthAutopilot(AutopilotConfig(rate_hz=50.0, faults=faults))
    core.reset(30.0)
    sample = SensorSample(
        time_usec=0,
        pressure_pa=depth_to_pressure_pa(30.0, 1025.0),
        pitch_rad=0.0,
        pitch_rate_rad_s=0.0,
        heave_velocity_ft_s=0.0,
    )
    events = list(core.tick(sample, np.zeros(3)).events)
    for _ in range(3):
        events += core.tick(sample, np.zeros(3), reports).events
    return events, core


def test_no_plane_left_surfaces_on_the_tank() -> None:
    events, core = _core_ticks(ReconfigurationConfig(), ("lost", "lost"))
    assert (CRITICAL, "No hydroplane left: surfacing on the trim tank") in events
    assert core.tank_command == -core.config.trim.limit_slug
    assert core.guidance.target_ft == 0.0
    # By parameter: only announced.
    events, core = _core_ticks(ReconfigurationConfig(servo_loss_action="none"), ("lost", "lost"))
    assert not any(sev == CRITICAL for sev, _ in events)
    assert core.tank_command != -core.config.trim.limit_slug
    # One plane left is not a servo loss.
    events, core = _core_ticks(ReconfigurationConfig(), ("lost", "ok"))
    assert not any(sev == CRITICAL for sev, _ in events)


def test_one_plane_left_steepens_the_pitch_surface_and_gives_it_back() -> None:
    """The pitch surface s_Q = Q_tilde + Lambda_Q theta_tilde of (5.5) takes the degraded
    slope while a plane is held; the degraded pitch reference is (5.9)'s
    theta_d = c h_tilde / U (h_d' = 0). Values by hand on the thesis's U = 8.43 ft/s."""
    # 0.3, not the default: the configured value is the one used.
    config = DepthControlConfig(smc=SubmarineSMCConfig(degraded_pitch_lambda=0.3))
    ctl = build_depth_controller(config, DT, THESIS_SUBMARINE)
    w, q, theta, h = 0.05, 0.001, 0.02, 31.0
    x = np.array([w, q, theta, h])
    ref = Reference(x_d=np.array([0.0, 0.0, 0.0, 30.0]), xdot_d=np.zeros(4))

    ctl.hold_inputs({})
    s_free = ctl.step(x, ref, np.array([0.0])).telemetry["s_1"]
    assert s_free == pytest.approx(q + 0.1 * theta)  # lambda_diag[1] = 0.1, theta_d = 0

    ctl.reset()
    ctl.hold_inputs({0: math.radians(10.0)})
    out = ctl.step(x, ref, np.array([0.0]))
    theta_d = 0.09 * (31.0 - 30.0) / 8.43  # c = 0.09 1/s: 0.010676 rad
    assert out.telemetry["pitch_ref_rad"] == pytest.approx(theta_d)
    assert out.telemetry["s_1"] == pytest.approx(q + 0.3 * (theta - theta_d))

    ctl.hold_inputs({})  # the bow back: the configured slope again
    assert ctl.step(x, ref, np.array([0.0])).telemetry["s_1"] == pytest.approx(q + 0.1 * theta)


def test_a_switched_surface_commands_as_one_built_with_that_slope() -> None:
    """set_surface_lambda rebuilds the law (4.41)'s Lambda term: a law switched to
    (0.05, 0.3) commands what one configured with (0.05, 0.3) does, on the same held bow."""
    model = vehicle.reduced_model(THESIS_SUBMARINE)
    limits = InputLimits.symmetric(THESIS_SUBMARINE.plane_limit_rad, 2)
    base = SMCConfig(lambda_diag=(0.05, 0.1), phi=(0.04, 6e-4), k_nom=(0.012, 1.8e-4))
    switched = StandardSMC(model, DT, base, limits)
    switched.set_surface_lambda((0.05, 0.3))
    built = StandardSMC(model, DT, dataclasses.replace(base, lambda_diag=(0.05, 0.3)), limits)
    x, ref, theta = np.array([0.2, 0.001]), Reference.hold(np.zeros(2)), np.array([0.01])
    for smc in (switched, built):
        smc.hold_inputs({0: 0.1})
    for _ in range(5):  # the internal integral too
        a, b = switched.step(x, ref, theta), built.step(x, ref, theta)
        assert a.u.tolist() == pytest.approx(b.u.tolist())
        assert a.telemetry["s_1"] == pytest.approx(b.telemetry["s_1"])
    switched.set_surface_lambda(None)
    assert switched.surface.lambda_diag.tolist() == [0.05, 0.1]
    with pytest.raises(ValueError, match="non-negative"):
        switched.set_surface_lambda((0.05, -0.3))
    with pytest.raises(ValueError, match="degraded_pitch_lambda"):
        SubmarineSMCConfig(degraded_pitch_lambda=0.0)
