"""Robustness to model error: every controller flying a truth that differs from its model.

The chapter-5 dive in the thesis's setting (tools.reproduce.chapter5: ideal
sensors, printed spectrum, affine loads, a-priori trim from the nominal model),
seed 1 over 400 s, at sea states 1, 4 and 6, with the plant's truth perturbed by
each of ``ERRORS`` (vehicles.model_error; the ``model_error`` axis of
campaigns/model_error.toml) while every controller keeps the
nominal description as its design model. Run in process, in parallel over the
cores: ``python -m tools.reproduce robustness``.

The printed table has one row per model error and sea state and one column per
controller: max depth error (ft) / max pitch error (deg) / plane saturation (%)
after the dive has settled, marked "surfaced" when the hull broke the surface
after settling, and "abandoned" when the autopilot gave the dive up: its depth
reference left the commanded 30 ft in the window (the reconfiguration held both
planes as faulty and surfaced the boat, autopilot.reconfiguration). The errors are
against that reference, so an abandoned dive's small depth error is no success.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from autopilot.depth_control import CONTROLLER_KINDS
from hil.inprocess import RunRecord, simulate
from tools.campaign.spec import load_campaign
from tools.reproduce import chapter5
from tools.reproduce.report import Row
from vehicles.model_error import ModelError, model_error_from_toml

#: The same table over seeds 1-5 as a campaign; its ``model_error`` axis is where the
#: table's model errors are written, so that the two cannot drift apart.
CAMPAIGN_FILE = Path(__file__).resolve().parents[2] / "campaigns" / "model_error.toml"


def _errors(path: Path = CAMPAIGN_FILE) -> dict[str, ModelError]:
    """The model errors of the table (issue 17), by label ("nominal" is none): the
    ``model_error`` axis of ``path``, in its order."""
    axis = next(a for a in load_campaign(path).axes if a.name == "model_error")
    return {
        str(label): model_error_from_toml(
            overrides["plant.model_error"], f"{path.name}: model_error {label!r}"
        )
        for label, overrides in axis.levels()
    }


ERRORS: dict[str, ModelError] = _errors()
SEA_STATES = (1, 4, 6)
SEED = 1


@dataclass(frozen=True)
class Case:
    controller: str
    sea_state: int
    error: str
    duration_s: float = chapter5.QUICK_DURATION_S


def cases(
    controllers: Sequence[str] = CONTROLLER_KINDS,
    sea_states: Sequence[int] = SEA_STATES,
    errors: Sequence[str] = tuple(ERRORS),
    duration_s: float = chapter5.QUICK_DURATION_S,
) -> list[Case]:
    return [Case(c, ss, e, duration_s) for ss in sea_states for e in errors for c in controllers]


def run_case(case: Case) -> Row:
    """One case: chapter 5's spec with the truth perturbed; its metrics row."""
    base = chapter5.Case(case.controller, case.sea_state, "thesis", SEED, case.duration_s)
    spec = chapter5.spec_for(base)
    error = ERRORS[case.error]
    spec = dataclasses.replace(spec, plant=dataclasses.replace(spec.plant, model_error=error))
    rec = simulate(spec)
    m = chapter5.metrics_row(base, rec)
    return {
        "controller": case.controller,
        "sea_state": case.sea_state,
        "model_error": case.error,
        "model_error_table": error.as_table(),
        "seed": SEED,
        "duration_s": case.duration_s,
        **{k: m[k] for k in METRICS},
        "dive_abandoned": dive_abandoned(rec),
    }


#: How far the reference may be from the target in the window, ft: the guidance
#: settles on it exactly (0 in every nominal case).
ABANDON_TOLERANCE_FT = 0.01


def dive_abandoned(rec: RunRecord) -> bool:
    """Whether the depth reference left the dive's target after it settled (see the
    module doc)."""
    window = rec.t >= chapter5.SETTLE_S
    gap = abs(rec.depth_ref_ft[window] - chapter5.TARGET_DEPTH_FT)
    return bool(gap.size and float(gap.max()) > ABANDON_TOLERANCE_FT)


#: The metrics of the table.
METRICS = (
    "max_depth_error_ft",
    "max_pitch_error_deg",
    "plane_saturation_pct",
    "submerged_after_settle",
)


def run(
    figures: Path | None = None,
    quick: bool = False,
    workers: int | None = None,
    todo: Sequence[Case] | None = None,
) -> list[Row]:
    """Every case (``todo``, default all), in parallel over the cores; rows in order.

    ``figures`` and ``quick`` are the reproduction's common options: there are no
    figures, and the table is always the quick one (seed 1, 400 s)."""
    del figures, quick
    jobs = list(cases() if todo is None else todo)
    n = workers or min(len(jobs), os.cpu_count() or 1)
    if n > 1:
        with ProcessPoolExecutor(max_workers=n) as pool:
            return list(pool.map(run_case, jobs))
    return [run_case(c) for c in jobs]


def _cell(r: Row) -> str:
    text = (
        f"{r['max_depth_error_ft']:.3g} / {r['max_pitch_error_deg']:.3g} / "
        f"{r['plane_saturation_pct']:.3g}"
    )
    marks = [] if r["submerged_after_settle"] else ["surfaced"]
    marks += ["abandoned"] if r["dive_abandoned"] else []
    return " ".join([text, *marks])


def summary_rows(rows: list[Row]) -> list[Row]:
    """One row per (sea state, model error); a column per controller (see module doc)."""
    table: dict[tuple[int, str], Row] = {}
    for r in rows:
        key = (r["sea_state"], r["model_error"])
        row = table.setdefault(
            key, {"case": f"robustness, sea state {key[0]}", "model_error": key[1]}
        )
        row[r["controller"]] = _cell(r)
    return list(table.values())
