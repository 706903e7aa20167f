"""The chapter-5 reproduction's driver end to end: the campaign engine, the rows in the
campaign's order, the rows kept and reused in an output directory, the figures, and the
command line that prints the summary table and writes the JSON.

Narrowed campaigns of shortened runs (260 s, just past the metrics' settling time) keep
it cheap; the numbers themselves are guarded by tests/test_result_bounds.py.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tools.campaign.spec import Campaign
from tools.reproduce import chapter5

ROOT = Path(__file__).resolve().parents[1]
SHORT_S = chapter5.SETTLE_S + 10.0


def narrowed(values: dict[str, tuple[Any, ...]], duration_s: float = SHORT_S) -> Campaign:
    """thesis_ch5.toml with the given axes cut to ``values`` and shortened runs."""
    full = chapter5.campaign()
    axes = []
    for a in full.axes:
        if a.name in values and a.variants is not None:
            kept = {k: v for k, v in a.variants.items() if k in values[a.name]}
            a = dataclasses.replace(a, variants=kept)
        elif a.name in values:
            a = dataclasses.replace(a, range=None, values=values[a.name])
        axes.append(a)
    fixed = {**full.fixed, "run.duration_s": duration_s}
    return dataclasses.replace(full, name="ch5_test", axes=tuple(axes), fixed=fixed)


#: Approach 2 in both settings at sea states 1 and 6, seed 1: every figure case.
FIGURES = {"controller": ("approach2",), "sea_state": (1, 6), "seed": (1,)}


@pytest.fixture
def figure_campaign(monkeypatch: pytest.MonkeyPatch) -> Campaign:
    c = narrowed(FIGURES)
    monkeypatch.setattr(chapter5, "campaign", lambda quick=False, seeds=None: c)
    return c


def test_run_keeps_the_campaign_order_and_draws_the_sea_state_1_and_6_figures(
    figure_campaign: Campaign, tmp_path: Path
) -> None:
    rows = chapter5.run(figures=tmp_path / "fig", workers=2, out=tmp_path / "rows")
    expected = [("thesis", 1), ("thesis", 6), ("realistic", 1), ("realistic", 6)]
    assert [(r["setting"], r["sea_state"]) for r in rows] == expected
    assert {(r["controller"], r["seed"]) for r in rows} == {("approach2", 1)}
    # The engine's rows are the in-process case's (deterministic cases).
    alone, _ = chapter5.run_case(chapter5.Case("approach2", 6, "realistic", 1, SHORT_S))
    assert {k: rows[3][k] for k in alone} == alone
    drawn = sorted(p.name for p in (tmp_path / "fig").glob("*.png"))
    assert drawn == sorted(f"fig5_dive_ss{ss}_{s}.png" for s in chapter5.SETTINGS for ss in (1, 6))
    assert all(p.stat().st_size > 10_000 for p in (tmp_path / "fig").glob("*.png"))
    assert rows[0]["thesis_reported"] == chapter5.THESIS_REPORTED[("approach2", 1)]
    # A second run into the same directory flies nothing and gives the same rows.
    again = chapter5.run(workers=2, out=tmp_path / "rows")
    assert json.dumps(again) == json.dumps(rows)  # (nan == nan only as text)


def test_run_case_keeps_the_traces_for_the_figures() -> None:
    row, traces = chapter5.run_case(chapter5.Case("approach2", 1, "thesis", 1, SHORT_S), True)
    assert traces is not None
    n = traces["t"].size
    assert n == round(SHORT_S * chapter5.RATE_HZ)
    assert traces["planes_deg"].shape == (n, 2)
    for name in ("depth", "ref", "pitch_deg", "net_heave_load", "rf_0"):
        assert traces[name].shape == (n,), name
    assert abs(traces["depth"][-1] - chapter5.TARGET_DEPTH_FT) < 0.01
    assert row["submerged_after_settle"] is True


def test_the_cli_prints_the_summary_with_p95_and_writes_every_row(tmp_path: Path) -> None:
    # The CLI in a child process with a narrowed campaign: -c imports the same modules.
    code = (
        "import sys\n"
        "from tools.reproduce import chapter5, __main__ as cli\n"
        "from tests.test_reproduce_ch5_run import narrowed\n"
        "c = narrowed({'setting': ('thesis',), 'controller': ('approach1',), "
        "'sea_state': (6,), 'seed': (1, 2)})\n"
        "chapter5.campaign = lambda quick=False, seeds=None: c\n"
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
    # One summary row for the two seeds: the worst maximum, and its 95th percentile.
    assert "submarine (thesis)" in done.stdout
    values = sorted(r["max_depth_error_ft"] for r in rows)
    lines = done.stdout.splitlines()
    header = next(ln for ln in lines if ln.startswith("| controller"))
    line = next(ln for ln in lines if ln.startswith("| approach1"))
    cells = dict(
        zip(
            [c.strip() for c in header.strip("|").split("|")],
            [c.strip() for c in line.strip("|").split("|")],
            strict=True,
        )
    )
    assert float(cells["max_depth_error_ft"]) == pytest.approx(values[1], rel=5e-4)
    p95 = values[0] + 0.95 * (values[1] - values[0])  # linear interpolation, 2 samples
    assert float(cells["p95_max_depth_error_ft"]) == pytest.approx(p95, rel=5e-4)
    assert f"wrote 2 rows to {out}" in done.stdout
