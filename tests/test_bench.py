"""Smoke test of the benchmark harness: ``python -m tools.bench --smoke --json`` runs end
to end and writes every promised key as a number. No timing is asserted: the numbers
depend on the machine; the harness working is what is tested."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tools.bench import Check
from tools.bench.realtime import Answers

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
        timeout=60,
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
