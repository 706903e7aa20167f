"""The campaign file, its expansion into runs, the run keys and the per-cell statistics
(no cluster: tests/test_campaign.py runs campaigns on Dask)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hil.config import ConfigError
from hil.inprocess import simulate
from hil.scenario import inprocess_spec
from tools.campaign import identity
from tools.campaign.aggregate import cell_stats
from tools.campaign.execution import run_one
from tools.campaign.identity import code_version, run_key
from tools.campaign.spec import configure, expand, hil_sample, load_campaign, points
from tools.campaign.twins import compare
from tools.metrics import wave_band_cutoff_hz
from tools.reproduce import chapter5, robustness

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "scenarios" / "ss1_dive.toml"


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "c.toml"
    path.write_text(f'[campaign]\nname = "t"\nbase = "{BASE}"\n' + text)
    return path


def test_grid_order_labels_and_overrides(tmp_path: Path) -> None:
    c = load_campaign(
        _write(
            tmp_path,
            '[set]\n"run.duration_s" = 30.0\n"run.settle_s" = 10.0\n'
            '[[axes]]\nname = "controller"\nkey = "autopilot.core.control.kind"\n'
            'values = ["pid", "lqi"]\n'
            '[[axes]]\nname = "seed"\nkey = "run.seed"\nrange = [3, 5]\n',
        )
    )
    runs = expand(c, "v1")
    assert [(r.labels["controller"], r.labels["seed"]) for r in runs] == [
        (k, s) for k in ("pid", "lqi") for s in (3, 4, 5)
    ]
    assert runs[4].scenario.autopilot["core"]["control"]["kind"] == "lqi"
    assert runs[4].scenario.run.seed == 4
    assert runs[4].scenario.run.duration_s == 30.0
    # The base's other keys stay (its trim, its mission).
    assert runs[4].scenario.autopilot["core"]["trim"]["sea_state"] == 1
    assert c.cell_axes == ["controller"]
    assert len({r.key for r in runs}) == 6
    # The key follows the configuration and the code version, nothing else.
    assert expand(c, "v1")[4].key == runs[4].key
    assert expand(c, "v2")[4].key != runs[4].key


def test_hil_twins_are_evenly_spaced_copies_with_their_own_keys(tmp_path: Path) -> None:
    assert hil_sample(8, 2) == [0, 7]
    assert hil_sample(9, 3) == [0, 4, 8]
    assert hil_sample(8, 1) == [0] and hil_sample(8, 0) == []
    assert hil_sample(4, 4) == [0, 1, 2, 3]
    c = load_campaign(
        _write(
            tmp_path, 'hil_sample = 2\n[[axes]]\nname = "seed"\nkey = "run.seed"\nrange = [1, 5]\n'
        )
    )
    runs = expand(c, "v1")
    assert [(r.index, r.engine, r.labels["seed"]) for r in runs] == [
        *((i, "inprocess", i + 1) for i in range(5)),
        (5, "hil", 1),
        (6, "hil", 5),
    ]
    assert runs[5].scenario == runs[0].scenario and runs[6].scenario == runs[4].scenario
    assert len({r.key for r in runs}) == 7  # the engine is in the key


def test_twins_are_compared_metric_by_metric_against_the_tolerance() -> None:
    rows = pd.DataFrame(
        [
            {
                "config": "a",
                "ok": True,
                "seed": 1,
                "max_depth_error_ft": 1.00,
                "hf_power_ratio": 0.1,
            },
            {
                "config": "b",
                "ok": True,
                "seed": 2,
                "max_depth_error_ft": 2.00,
                "hf_power_ratio": 0.2,
            },
        ]
    )
    twins = pd.DataFrame(
        [
            {
                "config": "a",
                "ok": True,
                "seed": 1,
                "max_depth_error_ft": 1.01,
                "hf_power_ratio": 0.3,
            },
            {
                "config": "b",
                "ok": True,
                "seed": 2,
                "max_depth_error_ft": 1.97,
                "hf_power_ratio": 0.2,
            },
        ]
    )
    table = compare(rows, twins, ["seed"], ["hf_power_ratio"])
    depth = table[table["metric"] == "max_depth_error_ft"].set_index("seed")
    assert depth.loc[1, "difference"] == pytest.approx(0.01) and depth.loc[1, "agree"]
    assert depth.loc[2, "difference"] == pytest.approx(-0.03) and not depth.loc[2, "agree"]
    hf = table[table["metric"] == "hf_power_ratio"]
    assert hf["agree"].isna().all() and hf["tolerance"].isna().all()  # shown, not judged
    # A failed twin, or one whose run is missing, is not compared.
    twins.loc[0, "ok"] = False
    assert set(compare(rows, twins, ["seed"], [])["seed"]) == {2}


def test_variants_apply_in_axis_order(tmp_path: Path) -> None:
    c = load_campaign(
        _write(
            tmp_path,
            '[[axes]]\nname = "setting"\n[axes.variants.a]\n'
            '"autopilot.core.trim.mode" = "adaptive"\n'
            '"plant.sensors" = "realistic"\n'
            '[[axes]]\nname = "controller"\n[axes.variants.standard_smc]\n'
            '"autopilot.core.control.kind" = "standard_smc"\n"autopilot.core.trim.mode" = "none"\n'
            '[axes.variants.pid]\n"autopilot.core.control.kind" = "pid"\n',
        )
    )
    runs = expand(c, "v")
    assert [r.scenario.autopilot["core"]["trim"]["mode"] for r in runs] == ["none", "adaptive"]
    assert all(r.scenario.plant["sensors"] == "realistic" for r in runs)


def test_random_sample_is_seeded_and_without_repetition(tmp_path: Path) -> None:
    text = (
        'sample = "random"\nruns = 5\nsample_seed = 7\n'
        '[[axes]]\nname = "sea_state"\nkey = "plant.sea.sea_state"\nrange = [1, 6]\n'
        '[[axes]]\nname = "seed"\nkey = "run.seed"\nrange = [1, 10]\n'
    )
    c = load_campaign(_write(tmp_path, text))
    a, b = points(c), points(c)
    assert a == b and len(a) == 5
    assert len({tuple(p[0].values()) for p in a}) == 5
    other = dataclasses.replace(c, sample_seed=8)
    assert points(other) != a
    # Continuous draws (a model error, say) are seeded too.
    c2 = load_campaign(
        _write(
            tmp_path,
            'sample = "random"\nruns = 4\n[[axes]]\nname = "depth0"\n'
            'key = "plant.initial_depth_ft"\nuniform = [0.0, 5.0]\n',
        )
    )
    draws = [p[0]["depth0"] for p in points(c2)]
    assert draws == [p[0]["depth0"] for p in points(c2)]
    assert all(0.0 <= d <= 5.0 for d in draws) and len(set(draws)) == 4


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[[axes]]\nname = "x"\nkey = "sea.sea_state"\nvalues = [1]\n', "not a scenario key"),
        ('[[axes]]\nname = "x"\nkey = "run.seed"\nvalues = [1]\nrange = [1, 2]\n', "exactly one"),
        ('[[axes]]\nname = "ok"\nkey = "run.seed"\nvalues = [1]\n', "column of every row"),
        ('[[axes]]\nname = "x"\nkey = "run.sed"\nvalues = [1]\n', "sed"),
        ('[[axes]]\nname = "x"\nkey = "plant.sensors.preset"\nvalues = ["ideal"]\n', "not a table"),
        ('[[axes]]\nname = "x"\nkey = "run.seed"\nuniform = [0.0, 1.0]\n', "random"),
        ('[[axes]]\nname = "x"\nkey = "run.seed"\nvalues = [1]\nstep = 2\n', "step"),
        ('[[axes]]\nname = "x"\nkey = "plant.faults"\nvalues = [[]]\n', "variants"),
        ('hil_sample = -1\n[[axes]]\nname = "x"\nkey = "run.seed"\nrange = [1, 2]\n', ">= 0"),
        ('hil_sample = 3\n[[axes]]\nname = "x"\nkey = "run.seed"\nrange = [1, 2]\n', "2 runs"),
    ],
)
def test_bad_campaign_is_a_clear_error(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        expand(load_campaign(_write(tmp_path, text)), "v")


def test_code_version_names_package_and_sources() -> None:
    version = code_version()
    assert version.startswith("0.1.0+") and len(version.split("+")[1]) == 12
    scenario = load_campaign(ROOT / "campaigns" / "smoke.toml").base
    assert run_key(scenario, version) != run_key(configure(scenario, {"run.seed": 9}), version)


def test_the_code_version_covers_every_package_a_run_imports() -> None:
    # A package missing from the hash would let --resume keep rows of other code.
    import sys

    import tools.campaign.execution  # noqa: F401  (what a worker imports to fly a run)

    packages = {
        Path(m.__file__).resolve().relative_to(ROOT).parts[0]
        for m in list(sys.modules.values())
        if getattr(m, "__file__", None) and Path(m.__file__).resolve().is_relative_to(ROOT)
    }
    assert "vehicles" in packages
    assert packages - {"tests", ".venv"} <= set(identity.SOURCE_PACKAGES)


@pytest.mark.parametrize("path", sorted((ROOT / "campaigns").glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_campaign_expands_into_distinct_runs_the_plant_accepts(path: Path) -> None:
    runs = expand(load_campaign(path), "v")
    assert runs and len({r.key for r in runs}) == len(runs)
    for run in runs[:: max(1, len(runs) // 12)]:  # the plant's and autopilot's loaders
        inprocess_spec(run.scenario)


def test_thesis_ch5_campaign_is_the_chapter5_table() -> None:
    """1440 distinct runs, and each flies what tools.reproduce.chapter5 flies (checked on
    shortened runs of two cases: every metric equal)."""
    c = load_campaign(ROOT / "campaigns" / "thesis_ch5.toml")
    runs = expand(c, "v")
    assert len(runs) == 6 * 6 * 2 * 20 == len({r.key for r in runs})
    assert c.cell_axes == ["setting", "sea_state", "controller"]
    for setting, controller in (("realistic", "approach2"), ("thesis", "standard_smc")):
        run = next(
            r
            for r in runs
            if r.labels == {"setting": setting, "sea_state": 6, "controller": controller, "seed": 2}
        )
        short = configure(run.scenario, {"run.duration_s": 20.0, "run.settle_s": 10.0})
        row = run_one(dataclasses.replace(run, scenario=short), "t", "v")
        assert row["ok"], row["error"]
        case = chapter5.Case(controller, 6, setting, 2, duration_s=20.0)
        rec = simulate(chapter5.spec_for(case))
        ref = rec.metrics(settle_s=10.0, hf_cutoff_hz=wave_band_cutoff_hz(6, chapter5.RATE_HZ))
        assert {k: row[k] for k in ref} == ref


@pytest.mark.untraced
def test_model_error_campaign_is_the_robustness_table_over_seeds() -> None:
    """The truths docs/results.md's robustness table documents, which
    tools.reproduce.robustness reads from this campaign's axis, and its runs fly what the
    table flies (a shortened run of one perturbed case: every metric of the table equal)."""
    c = load_campaign(ROOT / "campaigns" / "model_error.toml")
    runs = expand(c, "v")
    assert len(runs) == 3 * 7 * 6 * 5 == len({r.key for r in runs})
    assert c.cell_axes == ["sea_state", "model_error", "controller"]
    errors = {r.labels["model_error"]: r.scenario.model_error().as_table() for r in runs}
    documented = {  # docs/results.md, "what the truth differs in"
        "nominal": {},
        "heave mass +20 %": {"heave_mass": {"scale": 1.2, "offset": 0.0}},
        "pitch restoring -30 %": {"pitch_restoring": {"scale": 0.7, "offset": 0.0}},
        "plane effectiveness -25 %": {"plane_effectiveness": {"scale": 0.75, "offset": 0.0}},
        "U +2 kn": {"U_kn": {"scale": 1.0, "offset": 2.0}},
        "U -2 kn": {"U_kn": {"scale": 1.0, "offset": -2.0}},
        "servo lag x2": {"servo_lag": {"scale": 2.0, "offset": 0.0}},
    }
    assert errors == documented
    assert list(robustness.ERRORS) == list(documented)
    assert {k: e.as_table() for k, e in robustness.ERRORS.items()} == documented
    label = "plane effectiveness -25 %"
    run = next(
        r
        for r in runs
        if r.labels == {"sea_state": 4, "model_error": label, "controller": "approach2", "seed": 1}
    )
    short_s = chapter5.SETTLE_S + 10.0
    row = run_one(
        dataclasses.replace(run, scenario=configure(run.scenario, {"run.duration_s": short_s})),
        "t",
        "v",
    )
    assert row["ok"], row["error"]
    ref = robustness.run_case(robustness.Case("approach2", 4, label, short_s))
    assert {m: row[m] for m in robustness.METRICS} == {m: ref[m] for m in robustness.METRICS}


def test_cell_stats_median_p95_max_with_seeded_intervals() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=40)
    rows = pd.DataFrame(
        {
            "index": range(42),
            "ok": [True] * 40 + [False] * 2,
            "controller": ["a"] * 20 + ["b"] * 20 + ["a", "b"],
            "seed": list(range(20)) * 2 + [0, 0],
            "m": np.r_[x, np.nan, np.nan],
            "flag": [True] * 25 + [False] * 15 + [True, True],
        }
    )
    stats = cell_stats(rows, ["controller"], ["controller", "seed"], resamples=500, seed=3)
    a = stats[(stats["controller"] == "a") & (stats["metric"] == "m")].iloc[0]
    xa = x[:20]
    assert (a["runs"], a["failed"], a["n"]) == (21, 1, 20)
    assert a["median"] == pytest.approx(np.median(xa))
    assert a["p95"] == pytest.approx(np.percentile(xa, 95))
    assert a["max"] == pytest.approx(xa.max())
    for s in ("median", "p95", "max"):
        assert a[f"{s}_lo"] <= a[s] <= a[f"{s}_hi"]
    assert a["max_hi"] == pytest.approx(xa.max())  # no resample exceeds the sample's max
    assert a["median_lo"] < a["median_hi"]
    again = cell_stats(rows, ["controller"], ["controller", "seed"], resamples=500, seed=3)
    pd.testing.assert_frame_equal(stats, again)
    b_flag = stats[(stats["controller"] == "b") & (stats["metric"] == "flag")].iloc[0]
    assert b_flag["median"] == 0.0 and b_flag["max"] == 1.0  # 5 of 20 true
    assert set(stats["metric"]) == {"m", "flag"}
    one = cell_stats(rows.iloc[:1], ["controller"], ["controller", "seed"])
    assert math.isnan(one.loc[one["metric"] == "m", "median_lo"].iloc[0])


def test_a_fault_axis_gives_the_detection_delay(tmp_path: Path) -> None:
    """A fault as an axis value (``plant.faults``): the row has its detection delay."""
    c = load_campaign(
        _write(
            tmp_path,
            '[set]\n"run.duration_s" = 30.0\n"run.settle_s" = 5.0\n"run.rate_hz" = 10.0\n'
            '"plant.initial_depth_ft" = 30.0\n"autopilot.initial_mode" = 2\n'
            '"autopilot.mission" = []\n'
            '[[axes]]\nname = "fault"\n[axes.variants.bow_jam]\n"plant.faults" = '
            '[{ start_s = 10.0, end_s = 25.0, target = "bow", kind = "jam", value = 10.0 }]\n',
        )
    )
    (run,) = expand(c, "v")
    row = run_one(run, "t", "v")
    assert row["ok"], row["error"]
    assert 0.0 < row["fault_detection_delay_s"] < 5.0
    assert row["fault_false_alarms"] == 0.0
