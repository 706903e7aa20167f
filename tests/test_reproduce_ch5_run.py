"""The chapter-5 reproduction's driver end to end: the process pool, the rows in order, the
figures, and the command line that prints the summary table and writes the JSON.

Shortened cases (260 s, just past the metrics' settling time) keep it cheap; the
numbers themselves are guarded by tests/test_result_bounds.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tools.reproduce import chapter5
from tools.reproduce.chapter5 import Case

ROOT = Path(__file__).resolve().parents[1]
SHORT_S = chapter5.SETTLE_S + 10.0
#: The two figure cases (sea states 1 and 6, seed 1) and one that gets no figure.
SHORT = [
    Case("approach2", 1, "thesis", 1, SHORT_S),
    Case("approach2", 6, "realistic", 1, SHORT_S),
    Case("pid", 3, "thesis", 2, SHORT_S),
]


@pytest.fixture
def short_cases(monkeypatch: pytest.MonkeyPatch) -> list[Case]:
    monkeypatch.setattr(chapter5, "cases", lambda quick: list(SHORT))
    return SHORT


def test_run_keeps_the_case_order_and_draws_the_sea_state_1_and_6_figures(
    short_cases: list[Case], tmp_path: Path
) -> None:
    rows = chapter5.run(figures=tmp_path, workers=2)
    assert [(r["controller"], r["sea_state"], r["setting"], r["seed"]) for r in rows] == [
        (c.controller, c.sea_state, c.setting, c.seed) for c in short_cases
    ]
    # The pool's rows are the in-process rows (deterministic cases).
    alone, _ = chapter5.run_case(short_cases[2])
    assert rows[2]["max_depth_error_ft"] == alone["max_depth_error_ft"]
    drawn = sorted(p.name for p in tmp_path.glob("*.png"))
    assert drawn == ["fig5_dive_ss1_thesis.png", "fig5_dive_ss6_realistic.png"]
    assert all(p.stat().st_size > 10_000 for p in tmp_path.glob("*.png"))
    assert rows[0]["thesis_reported"] == chapter5.THESIS_REPORTED[("approach2", 1)]
    assert rows[1]["thesis_reported"] == chapter5.THESIS_REPORTED[("approach2", 6)]
    assert rows[2]["thesis_reported"] == ""  # the thesis says nothing of PID


def test_run_case_keeps_the_traces_for_the_figures() -> None:
    row, traces = chapter5.run_case(SHORT[0], keep_trace=True)
    assert traces is not None
    n = traces["t"].size
    assert n == round(SHORT_S * chapter5.RATE_HZ)
    assert traces["planes_deg"].shape == (n, 2)
    for name in ("depth", "ref", "pitch_deg", "net_heave_load", "rf_0"):
        assert traces[name].shape == (n,), name
    assert abs(traces["depth"][-1] - chapter5.TARGET_DEPTH_FT) < 0.01
    assert row["submerged_after_settle"] is True


def test_the_cli_prints_the_summary_and_writes_every_row(tmp_path: Path) -> None:
    # The CLI in a child process with the short cases: -c imports the same modules.
    code = (
        "import sys\n"
        "from tools.reproduce import chapter5, __main__ as cli\n"
        "from tools.reproduce.chapter5 import Case\n"
        f"chapter5.cases = lambda quick: [Case('approach1', 6, 'thesis', s, {SHORT_S}) "
        "for s in (1, 2)]\n"
        "sys.exit(cli.main(sys.argv[1:]))\n"
    )
    out = tmp_path / "rows.json"
    done = subprocess.run(
        [sys.executable, "-c", code, "chapter5", "--quick", "--json", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
        check=True,
    )
    rows = json.loads(out.read_text())
    assert [r["seed"] for r in rows] == [1, 2]
    # One summary row for the two seeds: the worst maximum of the two.
    assert "submarine (thesis)" in done.stdout
    worst = max(r["max_depth_error_ft"] for r in rows)
    line = next(ln for ln in done.stdout.splitlines() if ln.startswith("| approach1"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert float(cells[3]) == pytest.approx(worst, rel=5e-4)
    assert f"wrote 2 rows to {out}" in done.stdout
