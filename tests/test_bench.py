"""Smoke test of the benchmark harness: ``python -m tools.bench --smoke --json`` runs end
to end and writes every promised key as a number. No timing is asserted: the numbers
depend on the machine; the harness working is what is tested."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.inprocess import SimulationSpec
from hil.scenario import inprocess_spec
from plant_sim.plant import Plant
from plant_sim.waves import SeaConfig, WaveField
from tools.bench import Check, ss6_dive, variant
from tools.bench.floor import bare_closed_loop, feedback_gain
from tools.bench.realtime import Answers
from tools.bench.transports import bench_lockstep
from vehicles import THESIS_SUBMARINE

REPO = Path(__file__).resolve().parents[1]
KEYS = (
    "control_step_us_median",
    "control_step_us_p99",
    "lockstep_speedup",
    "transport_limit_ratio",
    "inprocess_speedup",
    "rt_missed_deadlines",
    "rt_jitter_p99_ms",
    "rt_latency_p99_ms",
    "peak_rss_mb",
)


def test_smoke_run_writes_every_key_as_a_number(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [sys.executable, "-m", "tools.bench", "--smoke", "--json", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,  # a bound on a hang, not a timing: a loaded host is slow
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(out.read_text())
    for key in KEYS:
        value = result[key]
        assert isinstance(value, int | float) and not isinstance(value, bool), key
        assert math.isfinite(value) and value >= 0, (key, value)
        assert isinstance(result["passed"][key], bool)
    # Every check is printed with its verdict.
    assert sum(line.startswith(("PASS", "FAIL")) for line in proc.stdout.splitlines()) == len(KEYS)
    for key in ("lockstep_ceiling_speedup", "inprocess_floor_speedup"):
        assert math.isfinite(result[key]) and result[key] > 0, key


def test_check_verdict_follows_its_sense() -> None:
    assert Check("k", "x", 90.0, "us", 100.0, "<=").passed
    assert not Check("k", "x", 110.0, "us", 100.0, "<=").passed
    assert Check("k", "x", 120.0, "x", 100.0, ">=").passed
    assert not Check("k", "x", math.nan, "x", 100.0, ">=").passed


def test_an_answer_goes_to_the_latest_open_request_before_it() -> None:
    answers = Answers()
    for at in (0.0, 0.02, 0.04):
        answers.request(at)
    answers.answer(0.001)  # the first request's
    answers.answer(0.0015)  # a second answer to it: nothing open before it
    answers.answer(0.045)  # the third's; the second stays unanswered
    answers.answer(0.05)
    assert answers.latencies_s == pytest.approx([0.001, 0.005])


def _dive_plant_config(duration_s: float) -> tuple[SimulationSpec, SeaConfig]:
    spec = inprocess_spec(variant(ss6_dive(), duration_s=duration_s))
    return spec, spec.plant.sea.events[0].sea


def test_the_floor_integrates_the_plants_own_physics() -> None:
    """With no feedback and the tank empty, the bare loop and the project's Plant (RK4 of
    (2.5), (5.9), the affine sea) follow the same trajectory: the floor does the same
    physics, only without the autopilot and the plant's bookkeeping."""
    spec, sea = _dive_plant_config(20.0)
    plant = Plant(dataclasses.replace(spec.plant, initial_depth_ft=30.0, initial_tank_slug=0.0))
    reference = []
    for _ in range(1000):
        reference.append(plant.truth().state.copy())
        plant.advance(np.zeros(3), 0.02)
    bare = bare_closed_loop(
        WaveField.from_config(sea), sea.sea_state, duration_s=20.0, rate_hz=50.0,
        initial_depth_ft=30.0, depth_ref_ft=30.0, gain=np.zeros((2, 4)), truth=THESIS_SUBMARINE,
    )  # fmt: skip
    assert bare.shape == (1000, 4)
    assert abs(reference[-1][3] - 30.0) > 1.0  # the sea moves the boat: not a trivial match
    np.testing.assert_allclose(bare, np.array(reference), rtol=0.0, atol=1e-9)


def test_the_floors_feedback_regulates_depth_in_calm_water() -> None:
    """The bare loop is a working regulator, not arithmetic on a diverging state."""
    _, sea = _dive_plant_config(2.0)
    calm = dataclasses.replace(sea, sea_state=0)
    states = bare_closed_loop(
        WaveField.from_config(calm), 0, duration_s=120.0, rate_hz=50.0,
        initial_depth_ft=0.0, depth_ref_ft=30.0, gain=feedback_gain(THESIS_SUBMARINE),
        truth=THESIS_SUBMARINE,
    )  # fmt: skip
    assert np.all(np.abs(states[-500:, 3] - 30.0) < 0.05)  # the last 10 s
    assert np.abs(states[:, 2]).max() < 0.15  # pitch, rad: the planes did not lose it


def test_lockstep_speed_is_the_loops_wall_time_not_the_logs_stamps(tmp_path: Path) -> None:
    """A lockstep run's logs are stamped with simulation time, so a speed taken from their
    span reads 1x whatever the run did. The loop's wall time is part of the whole call's,
    which this test times itself; 30 s simulated run faster than real time end to end on
    any host that runs the suite, so a span of simulation time would exceed it."""
    t0 = time.perf_counter()
    result, _rss = bench_lockstep(variant(ss6_dive(), duration_s=30.0), tmp_path)
    outside = time.perf_counter() - t0
    assert result.ok
    assert result.simulated_s == pytest.approx(30.0, abs=0.05)
    assert 0.0 < result.loop_wall_s < result.total_wall_s <= outside
    assert result.speedup > result.end_to_end_speedup
