"""The campaign file and its expansion into runs.

A campaign is a base scenario (a shipped scenario TOML, hil.scenario) with fixed
overrides and axes, each override a scenario key in dotted form (``run.seed``,
``plant.sea.sea_state``, ``autopilot.core.control.kind``, ``plant.faults``, any key of
the scenario's ``[run]``, ``[plant]`` and ``[autopilot]`` tables)::

    [campaign]
    name = "smoke"
    base = "../scenarios/ss1_dive.toml"   # relative to this file
    sample = "grid"                       # every combination; "random": `runs` draws
    runs = 20                             # random only
    sample_seed = 1                       # random only: the draws are repeatable
    hil_sample = 2                        # this many runs also fly over the HIL processes

    [set]                                 # every run
    "run.duration_s" = 30.0

    [[axes]]                              # values of one key (or of several at once)
    name = "sea_state"
    keys = ["plant.sea.sea_state", "autopilot.core.trim.sea_state"]
    values = [1, 6]

    [[axes]]                              # named variants, each a table of overrides
    name = "setting"
    [axes.variants.thesis]
    "plant.sensors" = "ideal"

    [[axes]]                              # an inclusive integer range
    name = "seed"
    key = "run.seed"
    range = [1, 3]                        # the replicate axis (key run.seed: by default)

    [report]
    metrics = ["max_depth_error_ft"]      # the report's tables and figures (default: a few)

Overrides apply in order: ``[set]`` first, then the axes as listed (a later one wins on
the same key). An axis with ``uniform = [lo, hi]`` (random sampling only) draws a float.
The *cell* of a run is its labels on the axes that are not replicates.

``hil_sample = N`` picks N of the runs, evenly spaced through the run order (so the
first axis, the slowest, is met level by level), and flies each a second time over the
HIL processes in lockstep (hil.runner: the plant and autopilot processes, CAN and
MAVLink): a *twin* of the in-process run with the same scenario, its own key and
``engine = "hil"``. Twins are not samples of a cell; the report sets them beside their
in-process runs (tools.campaign.report).
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hil.config import ConfigError, from_mapping, load_toml
from hil.scenario import RunSettings, Scenario, load_scenario
from tools.campaign.identity import run_key

#: The scenario tables a dotted key may start with.
TABLES = ("run", "plant", "autopilot")
#: Row columns the campaign itself writes (an axis may not be named as one).
RESERVED_COLUMNS = (
    "index",
    "run_key",
    "code_version",
    "campaign",
    "engine",
    "scenario",
    "config",
    "ok",
    "error",
    "wall_s",
    "simulated_s",
    "log_dir",
    "verdict",
)
#: How a run is flown: in process, or over the HIL processes (a twin).
Engine = Literal["inprocess", "hil"]
#: The report's metrics when the campaign does not name them.
DEFAULT_REPORT_METRICS = (
    "max_depth_error_ft",
    "rms_depth_error_ft",
    "max_pitch_error_deg",
    "plane_saturation_pct",
    "hf_power_ratio",
    "fault_detection_delay_s",
    "fault_false_alarms",
)

Level = tuple[Any, dict[str, Any]]  # (label, overrides)


@dataclass(frozen=True)
class Axis:
    """One axis: the labels it takes and the overrides each label applies."""

    name: str
    key: str | None = None
    keys: tuple[str, ...] = ()
    values: tuple[Any, ...] = ()
    range: tuple[int, int] | None = None
    uniform: tuple[float, float] | None = None
    variants: Any = None
    replicate: bool | None = None

    def __post_init__(self) -> None:
        where = f"axes[{self.name}]"
        if not self.name:
            raise ConfigError("an axis needs a name")
        if self.name in RESERVED_COLUMNS:
            raise ConfigError(f"{where}: the name is a column of every row; pick another")
        kinds = [
            bool(self.values),
            self.range is not None,
            self.uniform is not None,
            self.variants is not None,
        ]
        if sum(kinds) != 1:
            raise ConfigError(f"{where}: give exactly one of values, range, uniform, variants")
        if self.variants is not None:
            if self.key or self.keys:
                raise ConfigError(f"{where}: variants carry their own keys (no key/keys)")
            if not isinstance(self.variants, Mapping) or not self.variants:
                raise ConfigError(f"{where}.variants: expected a table of named override tables")
            for label, table in self.variants.items():
                if not isinstance(table, Mapping):
                    raise ConfigError(f"{where}.variants.{label}: expected a table of overrides")
                for k in table:
                    check_key(k, f"{where}.variants.{label}")
        else:
            if bool(self.key) == bool(self.keys):
                raise ConfigError(f"{where}: give key or keys (one of them)")
            for k in self.targets:
                check_key(k, where)
        if any(not isinstance(v, str | int | float) for v in self.values):
            raise ConfigError(f"{where}.values: labels are numbers or strings (tables: variants)")
        if self.range is not None and self.range[0] > self.range[1]:
            raise ConfigError(f"{where}.range: {list(self.range)} is empty")
        if self.uniform is not None:
            lo, hi = self.uniform
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ConfigError(f"{where}.uniform: expected finite lo < hi")

    @property
    def targets(self) -> tuple[str, ...]:
        return (self.key,) if self.key else self.keys

    @property
    def is_replicate(self) -> bool:
        """Runs that differ only here are samples of one cell (the seed, by default)."""
        if self.replicate is not None:
            return self.replicate
        return self.targets == ("run.seed",)

    def levels(self) -> list[Level]:
        """Every (label, overrides) of a discrete axis, in order."""
        if self.variants is not None:
            return [(str(label), dict(table)) for label, table in self.variants.items()]
        if self.uniform is not None:
            raise ConfigError(f"axes[{self.name}]: uniform draws need sample = 'random'")
        labels = range(self.range[0], self.range[1] + 1) if self.range else self.values
        return [(v, dict.fromkeys(self.targets, v)) for v in labels]

    def draw(self, rng: np.random.Generator) -> Level:
        if self.uniform is not None:
            v = float(rng.uniform(*self.uniform))
            return v, dict.fromkeys(self.targets, v)
        levels = self.levels()
        return levels[int(rng.integers(len(levels)))]


@dataclass(frozen=True)
class ReportSettings:
    metrics: tuple[str, ...] = DEFAULT_REPORT_METRICS
    bootstrap_resamples: int = 2000
    bootstrap_seed: int = 0

    def __post_init__(self) -> None:
        if self.bootstrap_resamples < 100:
            raise ConfigError("report.bootstrap_resamples must be >= 100")


@dataclass(frozen=True)
class CampaignHeader:
    name: str
    base: str
    description: str = ""
    sample: Literal["grid", "random"] = "grid"
    runs: int | None = None
    sample_seed: int = 0
    hil_sample: int = 0


@dataclass(frozen=True)
class Campaign:
    name: str
    description: str
    base: Scenario
    fixed: Mapping[str, Any]
    axes: tuple[Axis, ...]
    sample: Literal["grid", "random"] = "grid"
    runs: int | None = None
    sample_seed: int = 0
    hil_sample: int = 0
    report: ReportSettings = field(default_factory=ReportSettings)
    source: Path | None = None

    @property
    def cell_axes(self) -> list[str]:
        return [a.name for a in self.axes if not a.is_replicate]


@dataclass(frozen=True)
class Run:
    """One run of a campaign: its place, its labels, the scenario it flies, its key, and
    how it is flown."""

    index: int
    labels: Mapping[str, Any]
    scenario: Scenario
    key: str
    engine: Engine = "inprocess"


def check_key(dotted: str, where: str) -> None:
    head, _, rest = dotted.partition(".")
    if head not in TABLES or not rest:
        raise ConfigError(
            f"{where}: {dotted!r} is not a scenario key (expected run.*, plant.* or autopilot.*)"
        )


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file (the base scenario too)."""
    p = Path(path)
    data = load_toml(p)
    unknown = sorted(set(data) - {"campaign", "set", "axes", "report"})
    if unknown:
        raise ConfigError(f"{p}: unknown key(s) {unknown}; expected campaign, set, axes, report")
    try:
        head = from_mapping(CampaignHeader, data.get("campaign"), "campaign")
        fixed = data.get("set", {})
        if not isinstance(fixed, Mapping):
            raise ConfigError("set: expected a table of overrides")
        for k in fixed:
            check_key(k, "set")
        axes = tuple(
            from_mapping(Axis, a, f"axes[{i}]") for i, a in enumerate(data.get("axes", []))
        )
        names = [a.name for a in axes]
        if len(set(names)) != len(names):
            raise ConfigError(f"axes: names repeat: {names}")
        if head.sample == "random" and (head.runs is None or head.runs < 1):
            raise ConfigError("campaign.runs: a random sample needs runs >= 1")
        if head.hil_sample < 0:
            raise ConfigError("campaign.hil_sample: expected a number of runs >= 0")
        report = from_mapping(ReportSettings, data.get("report"), "report")
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc
    base_path = Path(head.base)
    if not base_path.is_absolute():
        base_path = p.parent / base_path
    return Campaign(
        name=head.name,
        description=head.description,
        base=load_scenario(base_path),
        fixed=dict(fixed),
        axes=axes,
        sample=head.sample,
        runs=head.runs,
        sample_seed=head.sample_seed,
        hil_sample=head.hil_sample,
        report=report,
        source=p,
    )


def configure(base: Scenario, overrides: Mapping[str, Any]) -> Scenario:
    """``base`` with each dotted key of ``overrides`` set (tables made as needed); the run
    settings are checked here, the plant's and the autopilot's by their loaders at the run."""
    tables: dict[str, dict[str, Any]] = {
        "run": dataclasses.asdict(base.run),
        "plant": copy.deepcopy(dict(base.plant)),
        "autopilot": copy.deepcopy(dict(base.autopilot)),
    }
    for dotted, value in overrides.items():
        check_key(dotted, "override")
        head, *path = dotted.split(".")
        table = tables[head]
        for i, part in enumerate(path[:-1]):
            nxt = table.setdefault(part, {})
            if not isinstance(nxt, dict):
                where = ".".join([head, *path[: i + 1]])
                raise ConfigError(f"{dotted}: {where} is {nxt!r}, not a table")
            table = nxt
        table[path[-1]] = copy.deepcopy(value)
    run = from_mapping(RunSettings, tables["run"], "run")
    return dataclasses.replace(base, run=run, plant=tables["plant"], autopilot=tables["autopilot"])


def points(campaign: Campaign) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """Every run's (labels, overrides), in a fixed order: the grid with the first axis
    slowest, or the seeded random sample (grid points without repetition when every axis
    is discrete, independent draws per axis otherwise)."""
    axes = campaign.axes

    def point(levels: Sequence[Level]) -> tuple[dict[str, Any], dict[str, Any]]:
        overrides = dict(campaign.fixed)
        for _, o in levels:
            overrides.update(o)
        return {a.name: label for a, (label, _) in zip(axes, levels, strict=True)}, overrides

    if campaign.sample == "grid":
        return [point(p) for p in itertools.product(*(a.levels() for a in axes))]
    rng = np.random.default_rng(campaign.sample_seed)
    n = int(campaign.runs or 0)
    if any(a.uniform is not None for a in axes):
        return [point([a.draw(rng) for a in axes]) for _ in range(n)]
    grid = list(itertools.product(*(a.levels() for a in axes)))
    if n > len(grid):
        raise ConfigError(f"campaign.runs = {n} is more than the grid's {len(grid)} points")
    return [point(grid[i]) for i in sorted(rng.choice(len(grid), n, replace=False))]


def hil_sample(n_runs: int, k: int) -> list[int]:
    """The indices of ``k`` of ``n_runs`` runs, evenly spaced from the first to the last."""
    if k > n_runs:
        raise ConfigError(f"campaign.hil_sample = {k} is more than the campaign's {n_runs} runs")
    if k == 0:
        return []
    return sorted({round(i * (n_runs - 1) / max(k - 1, 1)) for i in range(k)})


def expand(campaign: Campaign, code_version: str) -> list[Run]:
    """The campaign's runs, each with its scenario and key: the in-process runs in order,
    then the HIL twins of ``hil_sample`` of them."""
    runs = []
    for i, (labels, overrides) in enumerate(points(campaign)):
        try:
            scenario = configure(campaign.base, overrides)
        except ConfigError as exc:
            raise ConfigError(f"{campaign.source}: run {i} {labels}: {exc}") from exc
        runs.append(Run(i, labels, scenario, run_key(scenario, code_version)))
    twins = [
        Run(len(runs) + j, r.labels, r.scenario, run_key(r.scenario, code_version, "hil"), "hil")
        for j, r in enumerate(runs[i] for i in hil_sample(len(runs), campaign.hil_sample))
    ]
    return runs + twins
