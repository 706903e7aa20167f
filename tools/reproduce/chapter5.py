"""Chapter 5: the depth and pitch autopilot on the submarine, sea states 1-6.

Every controller of autopilot.depth_control flies the thesis's dive (from the
surface to 30 ft, Fig 5.1) in two settings:

* ``thesis``: ideal sensors (the full exact state), the printed spectrum (2.8),
  the affine loads (2.19) with Table 2.3, the tank trimmed a priori from the sea
  state (5.1): the thesis's own setting;
* ``realistic``: the realistic sensor preset (pressure depth, AHRS; heave
  velocity estimated by the Kalman filter), the full wave model (2.11)-(2.18)
  with depth attenuation, the tank starting at its a-priori value and trimmed
  adaptively (the full model's mean suction differs from Table 2.3's b).

The standard SMC is designed on the nominal plant with the disturbances ignored:
no trim tank (its content is 0 and stays 0). Every other controller starts with
the tank at its a-priori content (the boat was trimmed before diving).

Choices the thesis leaves open (repeated in docs/results.md):
* Control rate 10 Hz: the sample time at which (2.20)-(2.21) is a lag of 0.82 s.
  Plant integration step 0.02 s.
* The dive: a depth target of 30 ft given at t = 10 s, followed through the
  guidance's rate/acceleration limits (0.25 ft/s, 0.005 ft/s^2): a smooth,
  feasible profile (Fig 5.1's exact shape is not given); it settles at ~193 s.
  Metrics are taken from ``SETTLE_S`` = 250 s on.
* Sea states at the top of their Table 2.2 band (Hs 0.1 m ... 6 m), head seas,
  U = 8.43 ft/s, 100 components, seeds 1-20 (``--quick``: seed 1, sea states 1, 6,
  over ``QUICK_DURATION_S``).
* High-frequency power ratio of the planes above 3x the peak encounter frequency
  of the sea state (capped below the Nyquist frequency).

The cases are the runs of campaigns/thesis_ch5.toml, flown on the campaign engine
(tools.campaign: a Dask LocalCluster, one worker per core; rows kept in an output
directory, so a run stopped half-way goes on from its rows). ``spec_for`` is the same
simulation as the campaign's run (tests/test_campaign_spec.py checks every metric).
"""

from __future__ import annotations

import contextlib
import dataclasses
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from autopilot import vehicle
from autopilot.core import AutopilotConfig
from autopilot.depth_control import CONTROLLER_KINDS, DepthControlConfig
from autopilot.estimator import EstimatorConfig
from autopilot.trim import TrimConfig, a_priori_tank
from hil.inprocess import DepthCommand, RunRecord, SimulationSpec, simulate
from plant_sim.plant import PlantConfig
from plant_sim.sensors import sensor_preset
from plant_sim.waves import SeaConfig, SeaEvent, SeaScheduleConfig
from tools.campaign.aggregate import STATISTICS
from tools.campaign.driver import Outcome, run_campaign
from tools.campaign.execution import dask_client
from tools.campaign.spec import RESERVED_COLUMNS, Campaign, expand, load_campaign
from tools.metrics import wave_band_cutoff_hz
from tools.reproduce.report import Row, mark_off_range, new_figure, save_figure
from vehicles import THESIS_SUBMARINE

Setting = Literal["thesis", "realistic"]
SETTINGS: tuple[Setting, ...] = ("thesis", "realistic")
RATE_HZ = 10.0
PLANT_DT_S = 0.02
DIVE_START_S = 10.0
TARGET_DEPTH_FT = 30.0
SETTLE_S = 250.0
DURATION_S = 600.0
QUICK_DURATION_S = 400.0
#: The seed of ``--quick``, of the suite's bounds and of the figures.
FIRST_SEED = 1
QUICK_SEA_STATES = (1, 6)
CAMPAIGN_FILE = Path(__file__).resolve().parents[2] / "campaigns" / "thesis_ch5.toml"

#: What the thesis reports (chapter 5, notes/reproduction.md).
THESIS_REPORTED: dict[tuple[str, int], str] = {
    ("standard_smc", 6): "cannot leave the surface (Fig 5.2)",
    ("self_tuning", 1): "satisfactory",
    ("self_tuning", 6): "fails",
    ("approach1", 1): "depth and pitch error < 0.6 ft; depth error drifts",
    ("approach1", 6): "max depth error 6.5 ft",
    ("approach2", 1): "depth and pitch error < 0.025 ft",
    ("approach2", 6): "depth error ~1 ft, pitch error ~0.2 deg",
}
#: Numbers of THESIS_REPORTED where there is one (same units as our columns).
THESIS_MAX_DEPTH_FT: dict[tuple[str, int], float] = {
    ("approach1", 1): 0.6,
    ("approach1", 6): 6.5,
    ("approach2", 1): 0.025,
    ("approach2", 6): 1.0,
}


@dataclass(frozen=True)
class Case:
    controller: str
    sea_state: int
    setting: Setting
    seed: int
    duration_s: float = DURATION_S


def spec_for(case: Case) -> SimulationSpec:
    """The in-process simulation of one case (see the module docstring)."""
    realistic = case.setting == "realistic"
    standard = case.controller == "standard_smc"
    trim_mode = "none" if standard else ("adaptive" if realistic else "a_priori")
    trim = TrimConfig(mode=trim_mode, sea_state=case.sea_state)
    sea = SeaConfig(
        sea_state=case.sea_state,
        seed=case.seed,
        load_model="full" if realistic else "affine",
        spectrum="printed",
    )
    plant = PlantConfig(
        dt_s=PLANT_DT_S,
        initial_depth_ft=0.0,
        initial_tank_slug=0.0 if standard else a_priori_tank(case.sea_state, THESIS_SUBMARINE),
        sensors=dataclasses.replace(
            sensor_preset("realistic" if realistic else "ideal"), seed=case.seed
        ),
        sea=SeaScheduleConfig(events=(SeaEvent(0.0, sea),)),
    )
    autopilot = AutopilotConfig(
        rate_hz=RATE_HZ,
        control=DepthControlConfig(kind=case.controller),  # type: ignore[arg-type]
        estimator=EstimatorConfig(kind="kalman" if realistic else "pass_through"),
        trim=trim,
    )
    return SimulationSpec(
        plant=plant,
        autopilot=autopilot,
        duration_s=case.duration_s,
        commands=(DepthCommand(DIVE_START_S, TARGET_DEPTH_FT),),
    )


def metrics_row(case: Case, rec: RunRecord) -> Row:
    m = rec.metrics(settle_s=SETTLE_S, hf_cutoff_hz=wave_band_cutoff_hz(case.sea_state, RATE_HZ))
    return case_row(case, m)


def case_row(case: Case, metrics: Mapping[str, Any]) -> Row:
    """A case's row: its labels, ``metrics``, and what the thesis reports of it."""
    realistic = case.setting == "realistic"
    row: Row = {
        "case": "submarine",
        "controller": case.controller,
        "sea_state": case.sea_state,
        "setting": case.setting,
        "sensors": "realistic" if realistic else "ideal",
        "wave_model": "full" if realistic else "affine",
        "spectrum": "printed",
        "seed": case.seed,
        "settle_s": SETTLE_S,
        **metrics,
    }
    key = (case.controller, case.sea_state)
    row["thesis_reported"] = THESIS_REPORTED.get(key, "")
    row["thesis_max_depth_error_ft"] = THESIS_MAX_DEPTH_FT.get(key, float("nan"))
    return row


def _traces(rec: RunRecord) -> dict[str, np.ndarray]:
    heave_load = rec.wave_load @ THESIS_SUBMARINE.R[vehicle.W]
    tank = vehicle.tank_gain(THESIS_SUBMARINE) * rec.actuators[:, 2]
    return {
        "t": rec.t,
        "depth": rec.state[:, vehicle.H],
        "ref": rec.depth_ref_ft,
        "pitch_deg": np.degrees(rec.state[:, vehicle.THETA]),
        "planes_deg": np.degrees(rec.actuators[:, :2]),
        "net_heave_load": heave_load + tank,
        "rf_0": rec.telemetry.get("rf_0", np.full(rec.t.size, np.nan)),
    }


def run_case(case: Case, keep_trace: bool = False) -> tuple[Row, dict[str, np.ndarray] | None]:
    """Simulate one case; its metrics row and, if asked, the traces for figures."""
    rec = simulate(spec_for(case))
    return metrics_row(case, rec), (_traces(rec) if keep_trace else None)


def campaign(quick: bool = False, seeds: int | None = None) -> Campaign:
    """campaigns/thesis_ch5.toml; ``quick``: its seed 1 at sea states 1 and 6, over
    ``QUICK_DURATION_S``; ``seeds``: seeds 1 to ``seeds`` only."""
    full = load_campaign(CAMPAIGN_FILE)
    narrowed: dict[str, dict[str, Any]] = {}
    if seeds is not None:
        narrowed["seed"] = {"range": (FIRST_SEED, FIRST_SEED + seeds - 1)}
    if quick:
        narrowed["seed"] = {"range": (FIRST_SEED, FIRST_SEED)}
        narrowed["sea_state"] = {"range": None, "values": QUICK_SEA_STATES}
    if not narrowed:
        return full
    axes = tuple(dataclasses.replace(a, **narrowed.get(a.name, {})) for a in full.axes)
    fixed = {**full.fixed, "run.duration_s": QUICK_DURATION_S} if quick else full.fixed
    name = f"{full.name}_quick" if quick else f"{full.name}_seeds{seeds}"
    return dataclasses.replace(full, name=name, axes=axes, fixed=fixed)


def _case(labels: Mapping[str, Any], duration_s: float) -> Case:
    return Case(
        labels["controller"],
        int(labels["sea_state"]),
        labels["setting"],
        int(labels["seed"]),
        float(duration_s),
    )


def cases(quick: bool, seeds: int | None = None) -> list[Case]:
    """The campaign's cases, in its run order."""
    chosen = campaign(quick, seeds)
    return [_case(r.labels, r.scenario.run.duration_s) for r in expand(chosen, "-")]


def _figure_case(case: Case) -> bool:
    return case.sea_state in (1, 6) and case.seed == FIRST_SEED


class FailedRunsError(RuntimeError):
    """Some of the chapter's runs raised: the table would be incomplete."""


def run(
    figures: Path | None = None,
    quick: bool = False,
    workers: int | None = None,
    out: Path | None = None,
    seeds: int | None = None,
) -> list[Row]:
    """Every case of ``campaign(quick, seeds)`` on the campaign engine, rows in the
    campaign's order; the figures' cases again with their traces if ``figures``.
    ``out``: the campaign's directory (rows kept there and reused; default a temporary
    one)."""
    chosen = campaign(quick, seeds)
    held = tempfile.TemporaryDirectory() if out is None else contextlib.nullcontext(str(out))
    if figures is None:
        with held as directory:
            outcome = run_campaign(chosen, Path(directory), workers=workers, resume=True)
        return _rows_of(chosen, outcome)
    # One cluster for the runs and the figures' traces: its workers' start (a process and
    # its nanny each, every module imported) is most of a short campaign's time.
    with dask_client(workers) as client:
        with held as directory:
            outcome = run_campaign(
                chosen, Path(directory), workers=workers, resume=True, client=client
            )
        rows = _rows_of(chosen, outcome)
        todo = [c for c in cases(quick, seeds) if _figure_case(c)]
        traced = client.gather(client.map(run_case, todo, keep_trace=True, pure=False))
    traces = {
        (c.setting, c.sea_state, c.controller): tr for c, (_, tr) in zip(todo, traced, strict=True)
    }
    for setting in SETTINGS:
        for ss in (1, 6):
            _figure(figures, setting, ss, traces)
    return rows


def _rows_of(chosen: Campaign, outcome: Outcome) -> list[Row]:
    """The campaign's rows as the chapter's rows, in the campaign's order; raises
    FailedRunsError if a run failed."""
    if outcome.failed:
        bad = outcome.rows[~outcome.rows["ok"].astype(bool)]
        raise FailedRunsError(f"{len(bad)} run(s) failed: " + "; ".join(bad["error"].astype(str)))
    by_key = {r.key: r for r in outcome.runs}
    skip = {a.name for a in chosen.axes} | set(RESERVED_COLUMNS)
    rows = []
    for record in outcome.rows.to_dict("records"):
        done = by_key[record["run_key"]]
        case = _case(done.labels, done.scenario.run.duration_s)
        rows.append(case_row(case, {k: v for k, v in record.items() if k not in skip}))
    return rows


def summary_rows(rows: list[Row]) -> list[Row]:
    """One row per (setting, sea state, controller): worst case over the seeds for the
    maxima, their 95th percentile beside (``p95_*``), the mean otherwise."""
    p95 = STATISTICS["p95"]
    groups: dict[tuple[str, int, str], list[Row]] = {}
    for r in rows:
        groups.setdefault((r["setting"], r["sea_state"], r["controller"]), []).append(r)
    out: list[Row] = []
    for (setting, ss, ctrl), rs in groups.items():
        out.append(
            {
                "case": f"submarine ({setting})",
                "controller": ctrl,
                "sea_state": ss,
                "seeds": len(rs),
                "max_depth_error_ft": max(r["max_depth_error_ft"] for r in rs),
                "p95_max_depth_error_ft": float(p95([r["max_depth_error_ft"] for r in rs])),
                "rms_depth_error_ft": float(np.mean([r["rms_depth_error_ft"] for r in rs])),
                "mean_depth_offset_ft": float(np.mean([r["mean_depth_offset_ft"] for r in rs])),
                "max_pitch_error_deg": max(r["max_pitch_error_deg"] for r in rs),
                "p95_max_pitch_error_deg": float(p95([r["max_pitch_error_deg"] for r in rs])),
                "submerged_after_settle": all(r["submerged_after_settle"] for r in rs),
                "plane_saturation_pct": float(np.mean([r["plane_saturation_pct"] for r in rs])),
                "plane_rate_rms_deg_s": float(np.mean([r["plane_rate_rms_deg_s"] for r in rs])),
                "plane_tv_deg_per_min": float(np.mean([r["plane_tv_deg_per_min"] for r in rs])),
                "hf_power_ratio": float(np.mean([r["hf_power_ratio"] for r in rs])),
                "thesis_reported": rs[0]["thesis_reported"],
            }
        )
    return out


def _figure(
    directory: Path, setting: str, sea_state: int, traces: dict[tuple[str, int, str], dict]
) -> None:
    runs = {
        c: traces[(setting, sea_state, c)]
        for c in CONTROLLER_KINDS
        if (setting, sea_state, c) in traces
    }
    if not runs:
        return
    fig, ax = new_figure(4, 1, figsize=(9, 12), sharex=True)
    first = next(iter(runs.values()))
    ax[0][0].plot(first["t"], first["ref"], "k--", lw=1, label="reference")
    ax[0][0].set_ylim(40, -2)
    ax[1][0].set_ylim(-3, 3)
    off_range: list[str] = []
    for name, tr in runs.items():
        (line,) = ax[0][0].plot(tr["t"], tr["depth"], lw=1, label=name)
        ax[1][0].plot(tr["t"], tr["pitch_deg"], lw=1, label=name, color=line.get_color())
        for axis, key, what in ((ax[0][0], "depth", "depth"), (ax[1][0], "pitch_deg", "pitch")):
            note = mark_off_range(axis, tr["t"], tr[key], f"{name} {what}", line.get_color())
            if note is not None:
                off_range.append(note)
    ax[0][0].set_ylabel("depth (ft)")
    ax[0][0].legend(fontsize=7, ncol=4, loc="lower left")
    ax[1][0].set_ylabel("pitch (deg)")
    if off_range:
        # Curves that leave the plotted range (a diamond on the edge where they leave it).
        notes = "\n".join(["off the plotted range (a diamond where it leaves):", *off_range])
        ax[1][0].set_title(notes, fontsize=7, loc="left")
    a2 = runs.get("approach2")
    if a2 is not None:
        ax[2][0].plot(a2["t"], a2["planes_deg"][:, 0], lw=0.8, label="bow (approach 2)")
        ax[2][0].plot(a2["t"], a2["planes_deg"][:, 1], lw=0.8, label="stern (approach 2)")
        ax[2][0].axhline(30, color="r", lw=0.5)
        ax[2][0].axhline(-30, color="r", lw=0.5)
        ax[3][0].plot(a2["t"], a2["net_heave_load"], lw=0.6, label="true net heave load R d + tank")
        ax[3][0].plot(a2["t"], a2["rf_0"], lw=1.2, label="extracted R_n d (5.4), approach 2")
    ax[2][0].set_ylabel("plane (deg)")
    ax[2][0].legend(fontsize=7)
    ax[3][0].set_ylabel("heave load (ft/s^2)")
    ax[3][0].set_xlabel("time (s)")
    ax[3][0].legend(fontsize=7)
    fig.suptitle(f"Chapter 5 dive, sea state {sea_state}, {setting} setting (seed {FIRST_SEED})")
    save_figure(fig, directory, f"fig5_dive_ss{sea_state}_{setting}")
