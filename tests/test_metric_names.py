"""One name, one meaning: one run scored by hil run, tools.analyze and tools.reproduce, and
every metric name the three emit defined in docs/metrics.md.

The run is chapter 5's approach-2 dive at sea state 6 (the thesis setting) as a HIL
scenario at chapter 5's 10 Hz, cut to 300 s with chapter 5's window (from 250 s): the
in-process run of that scenario is chapter 5's case bit for bit, so the HIL run's
numbers under a name must be tools.reproduce's up to what the transports change.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest

from hil.runner import SUMMARY, run_scenario
from hil.scenario import Scenario, load_scenario
from tools import analyze
from tools import telemetry as tm
from tools.reproduce import chapter5 as c5

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 300.0
CASE = c5.Case("approach2", 6, "thesis", seed=1, duration_s=DURATION_S)
#: The depth-autopilot metrics (tools.metrics.depth_run_metrics) every tool emits.
SHARED = (
    "max_depth_error_ft", "rms_depth_error_ft", "mean_depth_offset_ft", "max_pitch_error_deg",
    "rms_pitch_error_deg", "bow_saturation_pct", "stern_saturation_pct", "plane_saturation_pct",
    "bow_rate_rms_deg_s", "plane_rate_rms_deg_s", "bow_tv_deg_per_min", "plane_tv_deg_per_min",
    "bow_reversals_per_min", "plane_reversals_per_min", "bow_hf_power_ratio",
    "stern_hf_power_ratio", "plane_hf_power_ratio", "hf_power_ratio",
)  # fmt: skip


def chapter5_scenario() -> Scenario:
    full = load_scenario(REPO / "scenarios" / "ss6_dive.toml")
    run = dataclasses.replace(
        full.run, rate_hz=c5.RATE_HZ, duration_s=DURATION_S, settle_s=c5.SETTLE_S
    )
    return dataclasses.replace(full, run=run)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ch5_hil")
    outcome = run_scenario(chapter5_scenario(), out)
    assert outcome.ok, outcome.exit_codes
    return out


@pytest.fixture(scope="module")
def summary(run_dir: Path) -> dict:
    return json.loads((run_dir / SUMMARY).read_text())


@pytest.fixture(scope="module")
def analyzed(run_dir: Path) -> dict:
    return analyze.analyze_run(tm.load_run(run_dir))


@pytest.fixture(scope="module")
def reproduced() -> tuple[dict, list[dict]]:
    row, _ = c5.run_case(CASE)
    return row, c5.summary_rows([row])


# The first test of the module's HIL run: its setup untraced under coverage (tests/conftest.py).
@pytest.mark.untraced
def test_the_summary_states_its_window(summary: dict) -> None:
    assert summary["settle_s"] == c5.SETTLE_S
    assert summary["window_start_s"] == pytest.approx(c5.SETTLE_S)
    assert summary["window_end_s"] == pytest.approx(DURATION_S - 1.0 / c5.RATE_HZ)
    assert summary["hf_cutoff_hz"] > 0


@pytest.mark.untraced
def test_analyze_gives_the_runs_own_numbers(summary: dict, analyzed: dict) -> None:
    """tools.analyze reads the run's window from the folder: the very numbers of its summary."""
    assert analyzed["window_source"] == SUMMARY
    assert analyzed["depth_reference_source"] == "guidance_replay"
    window = ("settle_s", "window_start_s", "window_end_s", "hf_cutoff_hz")
    run = ("submerged_after_settle", "surfaced_after_settle", "ticks", "simulated_s")
    for key in (*SHARED, *window, *run):
        assert analyzed[key] == pytest.approx(summary[key], rel=1e-12, abs=1e-12), key


@pytest.mark.untraced
def test_analyze_window_can_be_overridden(run_dir: Path, summary: dict) -> None:
    whole = analyze.analyze_run(tm.load_run(run_dir), settle_s=0.0)
    assert whole["window_source"] == "--settle-s"
    assert whole["window_start_s"] == 0.0
    # The dive itself (30 ft from the surface) is in this window.
    assert whole["max_depth_error_ft"] > summary["max_depth_error_ft"]


@pytest.mark.untraced
def test_reproduce_gives_the_same_numbers_under_the_same_names(
    summary: dict, reproduced: tuple[dict, list[dict]]
) -> None:
    """The HIL run against chapter 5's in-process run of the same case: equal up to the
    transports (plane angles in 0.01 deg on CAN, sensor values in float32 on MAVLink)."""
    row, _ = reproduced
    for key in ("settle_s", "window_start_s", "window_end_s", "hf_cutoff_hz"):
        assert summary[key] == pytest.approx(row[key]), key
    assert summary["submerged_after_settle"] == row["submerged_after_settle"]
    for key in ("max_depth_error_ft", "rms_depth_error_ft", "mean_depth_offset_ft"):
        assert summary[key] == pytest.approx(row[key], abs=0.02), key
    for key in ("max_pitch_error_deg", "rms_pitch_error_deg"):
        assert summary[key] == pytest.approx(row[key], abs=0.05), key
    activity = ("bow_rate_rms_deg_s", "plane_rate_rms_deg_s")
    for key in (*activity, "bow_tv_deg_per_min", "plane_tv_deg_per_min"):
        assert summary[key] == pytest.approx(row[key], rel=0.02), key
    for key in ("bow_saturation_pct", "plane_saturation_pct"):
        assert summary[key] == pytest.approx(row[key], abs=0.5), key
    # The chattering measure was 40x apart between the tools (different Welch segments).
    for key in ("bow_hf_power_ratio", "plane_hf_power_ratio", "hf_power_ratio"):
        assert summary[key] == pytest.approx(row[key], rel=0.25, abs=2e-4), key


def glossary() -> set[str]:
    """Every name in the first column of a table of docs/metrics.md."""
    names: set[str] = set()
    for line in (REPO / "docs" / "metrics.md").read_text().splitlines():
        if line.startswith("| `"):
            names.update(re.findall(r"`([a-z0-9_]+)`", line.split("|")[1]))
    return names


def test_every_name_the_tools_emit_is_in_the_glossary(
    summary: dict, analyzed: dict, reproduced: tuple[dict, list[dict]]
) -> None:
    row, table = reproduced
    emitted = {
        "hil run": set(summary),
        "tools.analyze": set(analyzed),
        "tools.reproduce chapter5": set(row) | set(table[0]),
    }
    known = glossary()
    for tool, names in emitted.items():
        assert not names - known, f"{tool} emits names docs/metrics.md lacks: {names - known}"


def test_the_printed_summary_says_its_window(summary: dict) -> None:
    import io

    from hil.runner import print_summary

    out = io.StringIO()
    print_summary(summary, out)
    assert f"metrics over: {c5.SETTLE_S:g}-" in out.getvalue()
    assert "submerged_after_settle: True" in out.getvalue()
