"""Regression bounds on the chapter-5 results: the data file, its margin rule and its generator.

``tests/data/result_bounds.toml`` holds, for every controller, sea state 1-6 and
setting, the source values of four metrics (max and RMS depth error, max pitch
error, plane saturation) and whether the boat left the surface, beside the bound
a run must stay within:

    bound = max(REL * value, value + FLOOR[metric])

Two tables:

* ``suite``: seed 1 over ``chapter5.QUICK_DURATION_S`` (400 s) at every sea state,
  one row per case (``suite_cases``); sea states 1 and 6 are exactly the
  ``python -m tools.reproduce chapter5 --quick`` cases. Run by the default suite.
* ``full``: the full run's table (``chapter5.summary_rows`` of every seed over
  600 s), the numbers of docs/results.md's chapter-5 section. Run by the slow test.

The runs are deterministic, so the margin is not for noise: it is how far a change
may move a result before it counts as a regression. docs/testing.md measures it
against the spread between seeds.

Regenerate (after a change that is meant to move the results, with the docs table):

    .venv/bin/python -m tools.reproduce chapter5 --json out/chapter5.json
    .venv/bin/python -m tests.result_bounds --full out/chapter5.json

(without ``--full`` the full table's source is the docs' table as printed).
"""

from __future__ import annotations

import argparse
import math
import os
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Final

import tomli_w

from autopilot.depth_control import CONTROLLER_KINDS
from tools.reproduce import chapter5
from tools.reproduce.chapter5 import Case
from tools.reproduce.report import Row

PATH: Final = Path(__file__).resolve().parent / "data" / "result_bounds.toml"
DOCS: Final = Path(__file__).resolve().parents[1] / "docs" / "results.md"
METRICS: Final = (
    "max_depth_error_ft",
    "rms_depth_error_ft",
    "max_pitch_error_deg",
    "plane_saturation_pct",
)
REL: Final = 1.25
#: Absolute floors of the margin, in each metric's unit: where a value is ~0 (calm-sea
#: errors of 1e-6 ft, 0 % saturation) a change of a few rounding steps is not a regression.
FLOOR: Final[Mapping[str, float]] = {
    "max_depth_error_ft": 1e-4,
    "rms_depth_error_ft": 1e-4,
    "max_pitch_error_deg": 1e-3,
    "plane_saturation_pct": 0.1,
}
CONTROLLERS: Final = CONTROLLER_KINDS
SUITE_SEED: Final = chapter5.FIRST_SEED
SEA_STATES: Final = (1, 2, 3, 4, 5, 6)

Key = tuple[str, int, str]


def bound(metric: str, value: float) -> float:
    """The bound on ``metric`` for a source value (see the module docstring)."""
    return max(REL * value, value + FLOOR[metric])


def suite_cases(sea_states: Iterable[int] = SEA_STATES) -> list[Case]:
    """The default suite's cases: seed 1, ``QUICK_DURATION_S``, both settings."""
    return [
        Case(c, ss, setting, SUITE_SEED, chapter5.QUICK_DURATION_S)
        for setting in chapter5.SETTINGS
        for ss in sea_states
        for c in CONTROLLERS
    ]


def _untraced() -> None:
    """A pool worker's start: stop coverage.py's tracer if ``make test`` started one. It
    doubles the simulations' time (measured: 3.4-3.9 -> 7.3-8.0 s of CPU for one 400 s
    case); tests/test_reproduce_ch5_run.py measures the same code."""
    try:
        import coverage
    except ImportError:
        return
    current = coverage.Coverage.current()
    if current is not None:
        current.stop()


def run_cases(todo: Sequence[Case]) -> list[Row]:
    """The metrics rows of ``todo``, in parallel over the machine's cores, in order."""
    workers = min(len(todo), os.cpu_count() or 1)
    with ProcessPoolExecutor(max_workers=workers, initializer=_untraced) as pool:
        return [row for row, _ in pool.map(chapter5.run_case, todo)]


def key(row: Mapping[str, Any]) -> Key:
    """(setting, sea state, controller) of a run's row or a summary's."""
    return (setting_of(row), int(row["sea_state"]), row["controller"])


def setting_of(row: Mapping[str, Any]) -> str:
    """A row's setting: ``setting`` in run rows, ``case`` "submarine (thesis)" in summaries."""
    if "setting" in row:
        return row["setting"]
    return row["case"].removeprefix("submarine (").removesuffix(")")


def bounds_entry(row: Mapping[str, Any]) -> dict[str, Any]:
    """A data-file entry from a result row (a run's or a summary's)."""
    source = {m: float(row[m]) for m in METRICS}
    return {
        "setting": setting_of(row),
        "sea_state": int(row["sea_state"]),
        "controller": row["controller"],
        "submerged_after_settle": bool(row["submerged_after_settle"]),
        "source": source,
        "bound": {m: bound(m, v) for m, v in source.items()},
    }


def load(path: Path = PATH) -> dict[str, dict[Key, dict[str, Any]]]:
    """The data file's tables, each keyed by (setting, sea state, controller)."""
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    return {table: {key(e): e for e in data[table]} for table in ("suite", "full")}


def violations(entry: Mapping[str, Any], row: Mapping[str, Any]) -> list[str]:
    """What of ``row`` breaks ``entry``'s bounds (empty: within them)."""
    where = "{} sea state {} {}".format(*key(entry))
    out = [
        f"{where}: {m} = {row[m]:.6g} > bound {entry['bound'][m]:.6g} "
        f"(source {entry['source'][m]:.6g})"
        for m in METRICS
        if not (math.isfinite(row[m]) and row[m] <= entry["bound"][m])
    ]
    if entry["submerged_after_settle"] and not row["submerged_after_settle"]:
        out.append(f"{where}: no longer leaves the surface")
    return out


def documented_rows(path: Path = DOCS) -> list[Row]:
    """The chapter-5 tables of docs/results.md as rows (setting, sea state, controller,
    the metrics as floats, ``submerged_after_settle`` as bool), in the docs' order."""
    text = path.read_text(encoding="utf-8")
    chapter = text.split("## Chapter 5", 1)[1].split("\n## ", 1)[0]
    rows: list[Row] = []
    for setting in chapter5.SETTINGS:
        section = chapter.split(f"### {setting} setting", 1)[1].split("\n### ", 1)[0]
        lines = [ln for ln in section.splitlines() if ln.startswith("|")]
        header = [c.strip() for c in lines[0].strip("|").split("|")]
        for line in lines[2:]:
            cells = dict(zip(header, (c.strip() for c in line.strip("|").split("|")), strict=True))
            row: Row = {"setting": setting, "sea_state": int(cells["sea_state"])}
            row["controller"] = cells["controller"]
            row["submerged_after_settle"] = {"yes": True, "no": False}[
                cells["submerged_after_settle"]
            ]
            row |= {m: float(cells[m]) for m in METRICS}
            rows.append(row)
    return rows


def write(suite_rows: Sequence[Row], full_rows: Sequence[Row], path: Path = PATH) -> None:
    header = (
        "# Regression bounds on the chapter-5 results: tests/result_bounds.py says what each\n"
        "# table is, the margin rule and how to regenerate this file; docs/testing.md why.\n"
        f"# bound = max({REL} x source, source + floor); floors: "
        + ", ".join(f"{m} {v:g}" for m, v in FLOOR.items())
        + "\n"
    )
    body = {
        "suite": [bounds_entry(r) for r in suite_rows],
        "full": [bounds_entry(r) for r in full_rows],
    }
    path.write_text(header + tomli_w.dumps(body), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    import json

    parser = argparse.ArgumentParser(prog="python -m tests.result_bounds", description=__doc__)
    parser.add_argument(
        "--full",
        type=Path,
        help="the full run's JSON (chapter5 --json; default: docs/results.md's table)",
    )
    parser.add_argument(
        "--suite", type=Path, help="the suite cases' rows as JSON (default: run them now)"
    )
    args = parser.parse_args(argv)
    if args.full is not None:
        full = chapter5.summary_rows(json.loads(args.full.read_text()))
    else:
        full = documented_rows()
    suite = json.loads(args.suite.read_text()) if args.suite else run_cases(suite_cases())
    write(suite, full)
    print(f"wrote {len(suite)} suite and {len(full)} full-table bounds to {PATH}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
