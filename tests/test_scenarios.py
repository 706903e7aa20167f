"""Every shipped scenario is a regression test: it carries ``[expect]`` bounds, and a run
of it (python -m hil run, real processes and sockets) meets them. The short ones run in
the suite; the long ones are marked ``slow`` (``make test-scenarios`` runs them all)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.runner import SUMMARY
from hil.scenario import load_scenario
from hil.verdict import UNSCRIPTED_COUNTS

REPO = Path(__file__).resolve().parents[1]
#: sitl.toml is ``hil sitl``'s default: a vehicle for a ground station to fly by hand,
#: disarmed in MANUAL until someone does, with nothing of its own to expect.
SCENARIOS = sorted(p for p in (REPO / "scenarios").glob("*.toml") if p.stem != "sitl")
#: Scenarios up to this simulated length run in the default suite, s.
SHORT_S = 150.0
#: What every scenario bounds: the depth and pitch errors and the planes' saturation.
BOUNDED = ("max_depth_error_ft", "rms_depth_error_ft", "max_pitch_error_deg")


def _is_short(path: Path) -> bool:
    return load_scenario(path).run.duration_s <= SHORT_S


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_every_scenario_states_what_it_expects(path: Path) -> None:
    expected = {e.metric for e in load_scenario(path).expect}
    missing = [m for m in BOUNDED if m not in expected]
    assert not missing, f"{path.name}: no [expect] bound on {missing}"


def _run_and_check(path: Path, out: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "hil", "run", str(path), "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    summary = json.loads((out / SUMMARY).read_text())
    assert done.returncode == 0 and summary["ok"], (summary["verdict"], done.stderr[-2000:])
    checked = {c["metric"] for c in summary["expectations"]}
    assert set(BOUNDED) | set(UNSCRIPTED_COUNTS) <= checked


# calm_hold is a long hold whose code the other tests cover: untraced under coverage
# (tests/conftest.py).
@pytest.mark.parametrize(
    "path",
    [
        pytest.param(p, marks=pytest.mark.untraced) if p.stem == "calm_hold" else p
        for p in SCENARIOS
        if _is_short(p)
    ],
    ids=lambda p: p.stem,
)
def test_short_scenario_meets_its_expectations(path: Path, tmp_path: Path) -> None:
    _run_and_check(path, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in SCENARIOS if not _is_short(p)], ids=lambda p: p.stem)
def test_long_scenario_meets_its_expectations(path: Path, tmp_path: Path) -> None:
    _run_and_check(path, tmp_path)
