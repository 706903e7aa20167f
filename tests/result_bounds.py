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

Some cases are chaotic in the rounding: a change of summation order, with no change
of behaviour, moves their results by tens of percent. The generator finds them by
flying each suite case ``ENSEMBLE`` more times, run k (k = 1 .. ENSEMBLE) with its
depth target moved by k x ``NUDGE_FT``, its sea's encounter speed scaled by
1 + k x ``NUDGE_SPEED`` and its significant wave height by 1 - k x ``NUDGE_HS``; a case
that any of these moves by more than ``CHAOS_REL`` (or its metric's floor) is marked
``chaotic``, and its source values are the worst over the nominal run and the nudged
ones, so that the bound is on what the code does to that trajectory's family rather
than on one member of it. The full table's rows of the suite's chaotic cases are
flown ``FULL_ENSEMBLE`` more times, every seed nudged by the same k, and bounded by
the worst of their summaries the same way. The nudges sample that family; they do
not bound it.

Regenerate (after a change that is meant to move the results, with the docs table):

    .venv/bin/python -m tools.reproduce chapter5 --json out/chapter5.json
    .venv/bin/python -m tests.result_bounds --full out/chapter5.json

(without ``--full`` the full table's source is the docs' table as printed; with
``--keep-full`` it stays as the data file has it, e.g. to regenerate the suite table
alone).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Final

import tomli_w

from autopilot.depth_control import CONTROLLER_KINDS
from hil.inprocess import DepthCommand, simulate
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

#: The nudged runs per suite case when generating, per chaotic full-table row (each of
#: its 20 seeds), the nudges of the depth target (ft), of the sea's encounter speed and
#: of its significant wave height (relative), and the relative move that makes a case
#: chaotic: a fifth of the margin (docs/testing.md measured them).
ENSEMBLE: Final = 8
FULL_ENSEMBLE: Final = 4
NUDGE_FT: Final = 1e-9
NUDGE_SPEED: Final = 1e-12
NUDGE_HS: Final = 1e-12
CHAOS_REL: Final = 0.05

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


def run_cases(todo: Sequence[Case], nudges: Sequence[int] = (0,)) -> list[Row]:
    """The metrics rows of ``todo``, each case nudged by each k of ``nudges``
    (``_nudged_row``; 0: the case itself), in parallel over the machine's cores, in
    order (case by case, then by k)."""
    runs = [(case, k) for case in todo for k in nudges]
    workers = min(len(runs), os.cpu_count() or 1)
    with ProcessPoolExecutor(max_workers=workers, initializer=_untraced) as pool:
        return list(pool.map(_nudged_row, runs))


def _nudged_row(run: tuple[Case, int]) -> Row:
    """The case with its depth target moved by k x NUDGE_FT, the speed its sea meets the
    hull at scaled by 1 + k x NUDGE_SPEED and its significant wave height by
    1 - k x NUDGE_HS (down: the band's upper edge is the default height). Each alone
    leaves some chaotic cases where they are (docs/testing.md)."""
    case, k = run
    if k == 0:
        return chapter5.run_case(case)[0]
    spec = chapter5.spec_for(case)
    commands = tuple(DepthCommand(c.time_s, c.depth_ft + k * NUDGE_FT) for c in spec.commands)
    speed = spec.plant.truth_vehicle().speed_ft_s * (1.0 + k * NUDGE_SPEED)
    events = tuple(
        dataclasses.replace(
            e,
            sea=dataclasses.replace(
                e.sea,
                speed_ft_s=speed,
                hs_m=e.sea.significant_height_m * (1.0 - k * NUDGE_HS),
            ),
        )
        for e in spec.plant.sea.events
    )
    plant = dataclasses.replace(spec.plant, sea=dataclasses.replace(spec.plant.sea, events=events))
    nudged = dataclasses.replace(spec, commands=commands, plant=plant)
    return chapter5.metrics_row(case, simulate(nudged))


def ensemble_row(nominal: Row, nudged: Sequence[Row]) -> Row:
    """The suite entry's row of a case: ``nominal``, or, if a nudged run moved a metric
    by more than CHAOS_REL of it (or its floor), the worst of all the runs per metric,
    ``submerged_after_settle`` only if every run left the surface, and ``chaotic``."""
    moved = any(
        abs(r[m] - nominal[m]) > max(CHAOS_REL * abs(nominal[m]), FLOOR[m])
        or r["submerged_after_settle"] != nominal["submerged_after_settle"]
        for r in nudged
        for m in METRICS
    )
    if not moved:
        return dict(nominal)
    every = [nominal, *nudged]
    worst = {m: max(r[m] for r in every) for m in METRICS}
    submerged = all(r["submerged_after_settle"] for r in every)
    return {**nominal, **worst, "submerged_after_settle": submerged, "chaotic": True}


def ensemble_rows(cases: Sequence[Case]) -> list[Row]:
    """``ensemble_row`` of every case, from one nominal and ENSEMBLE nudged runs each."""
    per = ENSEMBLE + 1
    rows = run_cases(cases, range(per))
    runs = [rows[i : i + per] for i in range(0, len(rows), per)]
    return [ensemble_row(first, rest) for first, *rest in runs]


def full_ensemble_rows(full: Sequence[Row], chaotic: Iterable[Key]) -> list[Row]:
    """The full table's rows, each of a ``chaotic`` key as ``ensemble_row`` makes it from
    the row and FULL_ENSEMBLE nudged summaries: run k flies every seed of the row's cell
    nudged by k (``_nudged_row``) and summarises them as the table does."""
    chosen = set(chaotic)
    todo = [
        c for c in chapter5.cases(quick=False) if (c.setting, c.sea_state, c.controller) in chosen
    ]
    nudges = range(1, FULL_ENSEMBLE + 1)
    rows = run_cases(todo, nudges)
    summaries = [
        {key(r): r for r in chapter5.summary_rows(rows[i :: len(nudges)])}
        for i in range(len(nudges))
    ]
    return [
        ensemble_row(r, [s[key(r)] for s in summaries]) if key(r) in chosen else dict(r)
        for r in full
    ]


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
        **({"chaotic": True} if row.get("chaotic") else {}),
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
        "--suite",
        type=Path,
        help="the suite cases' rows as JSON (default: run them now, each with its nudged runs)",
    )
    parser.add_argument(
        "--keep-full", action="store_true", help="keep the data file's full table as it is"
    )
    args = parser.parse_args(argv)
    if args.keep_full:
        full = [{**e, **e["source"]} for e in load()["full"].values()]
    elif args.full is not None:
        full = chapter5.summary_rows(json.loads(args.full.read_text()))
    else:
        full = documented_rows()
    suite = json.loads(args.suite.read_text()) if args.suite else ensemble_rows(suite_cases())
    if not args.keep_full:
        full = full_ensemble_rows(full, [key(r) for r in suite if r.get("chaotic")])
    write(suite, full)
    print(f"wrote {len(suite)} suite and {len(full)} full-table bounds to {PATH}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
