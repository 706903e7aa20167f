"""Campaigns on Dask, end to end (python -m tools.campaign's main): the smoke campaign
gives the same rows on a LocalCluster of one worker process, of two, and on a
``dask scheduler`` with two ``dask worker`` processes started as separate commands
(the one-worker and external runs without its two HIL twins, whose lockstep processes
take most of a run's time); the twins agree with their in-process runs, and the ones
a stopped campaign's --resume flies on an in-process cluster give the rows the
two-worker cluster gave (lockstep repeats on any worker); a stopped campaign keeps its
rows and --resume runs only what is missing; a failed run is a row."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from distributed import Client, LocalCluster

from tests.processes import alive, kill_all, wait_for
from tests.sockets import process_sockets
from tools.campaign.__main__ import main
from tools.campaign.store import RowStore

ROOT = Path(__file__).resolve().parents[1]
SMOKE = str(ROOT / "campaigns" / "smoke.toml")
#: Row columns that differ from run to run of the same campaign.
NONDETERMINISTIC = ["wall_s"]


def _rows(out: Path, engine: str | None = None) -> pd.DataFrame:
    """The rows in ``out``; with ``engine`` ("inprocess", "hil") those it flew, without
    the columns they leave empty (a campaign without twins has no HIL columns at all)."""
    rows = RowStore(out).read().drop(columns=NONDETERMINISTIC)
    if engine is None:
        return rows
    return rows[rows["engine"] == engine].dropna(axis=1, how="all").reset_index(drop=True)


@pytest.fixture(scope="module")
def smoke_in_process(tmp_path_factory: pytest.TempPathFactory) -> str:
    """The smoke campaign without its HIL twins, for the tests of how its runs spread
    over workers."""
    text = Path(SMOKE).read_text()
    changed = text.replace("hil_sample = 2", "hil_sample = 0").replace(
        'base = "../scenarios/', f'base = "{ROOT}/scenarios/'
    )
    assert changed.count("hil_sample = 0") == 1 and changed.count(str(ROOT)) == 1
    path = tmp_path_factory.mktemp("campaign") / "smoke_in_process.toml"
    path.write_text(changed)
    return str(path)


def _scheduler_address(file: Path) -> str | None:
    """The address in a ``--scheduler-file`` once it is there in full."""
    try:
        return json.loads(file.read_text())["address"]
    except (OSError, ValueError, KeyError):
        return None


def _assert_listens_on_loopback_only(pids: list[int]) -> None:
    """The processes listen (the scheduler, the workers), on 127.0.0.1 only."""
    listening = [s for pid in pids for s in process_sockets(pid) if s.remote_port == 0]
    assert listening and all(s.local_host == "127.0.0.1" for s in listening), listening


def _in_process_cluster() -> LocalCluster:
    """A scheduler and one worker thread in this process (no processes to start)."""
    return LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0"
    )


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("smoke_2_workers")
    assert main([SMOKE, "--out", str(out), "--workers", "2"]) == 0
    return out


@pytest.mark.untraced
def test_smoke_rows_equal_on_one_and_two_workers(
    two_workers: Path,
    smoke_in_process: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert len(_rows(two_workers)) == 10  # 8 runs and 2 twins
    capsys.readouterr()
    assert main([smoke_in_process, "--out", str(tmp_path), "--workers", "1"]) == 0
    printed = capsys.readouterr().out
    assert "LocalCluster tcp://127.0.0.1:" in printed and "1 worker(s)" in printed
    rows = _rows(tmp_path)
    assert len(rows) == 8 and rows["ok"].all() and rows["error"].isna().all()
    assert set(rows["engine"]) == {"inprocess"} and not (tmp_path / "twins.csv").exists()
    pd.testing.assert_frame_equal(
        _rows(tmp_path, "inprocess"), _rows(two_workers, "inprocess"), check_like=True
    )
    assert list(rows["index"]) == list(range(8))
    # Each row is the run its labels name, and the seed reaches the sea.
    for _, r in rows.iterrows():
        config = json.loads(r["config"])
        assert config["autopilot"]["core"]["control"]["kind"] == r["controller"]
        assert config["plant"]["sea"]["sea_state"] == r["sea_state"]
        assert config["run"]["seed"] == r["seed"] and config["run"]["duration_s"] == 20.0
        assert r["simulated_s"] == pytest.approx(20.0)
    rough = rows[(rows["sea_state"] == 6) & (rows["controller"] == "approach2")]
    assert rough["max_depth_error_ft"].nunique() == 2
    # The aggregates: one row per cell and metric, the median the seeds' median.
    stats = pd.read_csv(tmp_path / "aggregates.csv")
    cell = stats[
        (stats["controller"] == "pid")
        & (stats["sea_state"] == 6)
        & (stats["metric"] == "rms_depth_error_ft")
    ]
    seeds = rows[(rows["controller"] == "pid") & (rows["sea_state"] == 6)]
    assert cell["median"].item() == pytest.approx(seeds["rms_depth_error_ft"].median())
    assert (cell["n"].item(), cell["runs"].item(), cell["failed"].item()) == (2, 2, 0)
    assert len(stats) == 4 * stats["metric"].nunique()
    report = (tmp_path / "report.md").read_text()
    assert "## max_depth_error_ft" in report and "8 ok, 0 failed" in report
    assert "![max_depth_error_ft](figures/max_depth_error_ft.png)" in report
    assert (tmp_path / "figures" / "max_depth_error_ft.png").stat().st_size > 1000


def test_the_hil_twins_agree_with_their_in_process_runs(two_workers: Path) -> None:
    """The first and the last run flown again over the HIL processes: the same scenario,
    its logs kept, and the depth and pitch metrics within what the HIL path's
    quantisation (0.01 deg planes, float32 sensors) and start may move them by: 0.02 ft
    and 0.05 deg, as test_hil_e2e states it."""
    rows = _rows(two_workers)
    twins = rows[rows["engine"] == "hil"].set_index("config")
    runs = rows[rows["engine"] == "inprocess"].set_index("config")
    assert list(twins["index"]) == [8, 9] and twins["ok"].all()
    for config, twin in twins.iterrows():
        run = runs.loc[config]  # the twin flies its run's scenario
        assert run["index"] in (0, 7)
        assert (twin["controller"], twin["sea_state"], twin["seed"]) == (
            run["controller"],
            run["sea_state"],
            run["seed"],
        )
        assert twin["run_key"] != run["run_key"]
        logs = two_workers / twin["log_dir"]
        assert (logs / "truth.tlog").stat().st_size > 0 and (logs / "summary.json").exists()
        assert twin["ticks"] == 200 and twin["failsafes"] == 0
        for metric in ("max_depth_error_ft", "rms_depth_error_ft", "mean_depth_offset_ft"):
            assert twin[metric] == pytest.approx(run[metric], abs=0.02), metric
        assert twin["max_pitch_error_deg"] == pytest.approx(run["max_pitch_error_deg"], abs=0.05)
    # At sea state 6 the depth error is ft, not the calm's hundredths: the comparison
    # means something there; and the base scenario's [expect], set for the calm, says so
    # in the twin's verdict, which is not its ok.
    rough = twins[twins["sea_state"] == 6].iloc[0]
    assert rough["max_depth_error_ft"] > 1.0
    assert "max_depth_error_ft = " in rough["verdict"] and rough["ok"]
    report = (two_workers / "report.md").read_text()
    assert "## In process against HIL" in report
    assert "10 of 10 toleranced comparisons agree" in report
    table = pd.read_csv(two_workers / "twins.csv")
    assert set(table["metric"]) >= {"max_depth_error_ft", "plane_saturation_pct"}


def _child_pids(pid: int) -> list[int]:
    return [
        int(c) for task in Path(f"/proc/{pid}/task").glob("*") for c in _read(task / "children")
    ]


def _read(path: Path) -> list[str]:
    try:
        return path.read_text().split()
    except OSError:
        return []


def test_a_stopped_campaign_keeps_its_rows_and_resume_runs_the_rest(
    two_workers: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """SIGTERM mid-campaign: exit 143, the rows so far on disk, the workers gone; without
    --resume the directory is refused; --resume runs only the missing runs."""
    parts = tmp_path / "rows"
    log = (tmp_path / "campaign.log").open("wb")
    cmd = [sys.executable, "-m", "tools.campaign", SMOKE, "--out", str(tmp_path)]
    proc = subprocess.Popen(
        [*cmd, "--workers", "1", "--batch-rows", "1"], cwd=ROOT, stdout=log, stderr=log
    )
    try:
        wait_for(lambda: len(list(parts.glob("part-*.parquet"))) >= 2, 120, "two rows")
        workers = _child_pids(proc.pid)
        assert workers  # the LocalCluster's worker process
        _assert_listens_on_loopback_only([proc.pid, *workers])  # the scheduler is in proc
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 128 + signal.SIGTERM
    finally:
        kill_all([proc.pid])
        log.close()
    wait_for(lambda: not any(alive(p) for p in workers), 20, "the workers' end")
    kept = RowStore(tmp_path).read()
    assert 2 <= len(kept) < 10 and kept["ok"].all()
    assert main([SMOKE, "--out", str(tmp_path)]) == 2  # rows there and no --resume
    capsys.readouterr()
    with _in_process_cluster() as cluster:
        args = [SMOKE, "--out", str(tmp_path), "--resume", "--scheduler", cluster.scheduler_address]
        assert main(args) == 0
    done = len(kept)
    assert f"10 runs, {done} already done, {10 - done} to run" in capsys.readouterr().out
    pd.testing.assert_frame_equal(_rows(tmp_path), _rows(two_workers), check_like=True)
    # Everything there: nothing to run, no cluster needed.
    assert main([SMOKE, "--out", str(tmp_path), "--resume"]) == 0
    printed = capsys.readouterr().out
    assert "0 to run" in printed and "LocalCluster" not in printed


def test_a_failed_run_is_a_row(tmp_path: Path) -> None:
    """A run that raises, and the HIL twin of one that the processes refuse."""
    campaign = tmp_path / "fail.toml"
    campaign.write_text(
        f'[campaign]\nname = "fail"\nbase = "{ROOT / "scenarios" / "ss1_dive.toml"}"\n'
        "hil_sample = 2\n"
        '[set]\n"run.duration_s" = 10.0\n"run.settle_s" = 2.0\n"run.rate_hz" = 10.0\n'
        '[[axes]]\nname = "controller"\nkey = "autopilot.core.control.kind"\n'
        'values = ["approach2", "no_such_controller"]\n'
    )
    out = tmp_path / "out"
    with _in_process_cluster() as cluster:
        assert (
            main([str(campaign), "--out", str(out), "--scheduler", cluster.scheduler_address]) == 1
        )
    rows = RowStore(out).read()
    good, bad, good_twin, bad_twin = (rows.iloc[i] for i in range(4))
    assert good["ok"] and good["max_depth_error_ft"] > 0
    assert not bad["ok"] and "no_such_controller" in bad["error"]
    assert math.isnan(bad["max_depth_error_ft"]) and bad["wall_s"] >= 0
    assert good_twin["engine"] == bad_twin["engine"] == "hil"
    assert good_twin["ok"] and good_twin["max_depth_error_ft"] > 0
    assert not bad_twin["ok"] and "no_such_controller" in bad_twin["error"]
    report = (out / "report.md").read_text()
    assert "1 ok, 1 failed" in report and "## Failed runs" in report
    assert "no_such_controller" in report
    assert "2 run(s) flown again over the HIL processes in lockstep (1 ok" in report
    assert "- twin controller=no_such_controller failed: " in report


def test_external_scheduler_and_two_workers_give_the_local_rows(
    two_workers: Path, smoke_in_process: str, tmp_path: Path
) -> None:
    """``dask scheduler`` and two ``dask worker`` commands on 127.0.0.1 (free ports, the
    scheduler's written to its --scheduler-file), stopped at the end."""
    dask = [sys.executable, "-m", "dask"]
    file = tmp_path / "scheduler.json"
    log = (tmp_path / "dask.log").open("wb")
    common = {"cwd": ROOT, "stdin": subprocess.DEVNULL, "stdout": log, "stderr": log}
    procs = [
        subprocess.Popen(
            [
                *dask,
                "scheduler",
                *("--host", "127.0.0.1", "--port", "0"),
                *("--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(file)),
            ],
            **common,
        )
    ]
    try:
        wait_for(lambda: _scheduler_address(file) is not None, 60, "the scheduler file")
        address = _scheduler_address(file)
        assert address is not None and address.startswith("tcp://127.0.0.1:")
        procs += [
            subprocess.Popen(
                [
                    *dask,
                    "worker",
                    address,
                    *("--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--no-dashboard"),
                    *("--death-timeout", "60"),
                    # Its HTTP server (health, metrics) binds every interface unless told.
                    *("--dashboard-address", "127.0.0.1:0"),
                ],
                **common,
            )
            for _ in range(2)
        ]
        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=90)
        _assert_listens_on_loopback_only([p.pid for p in procs])
        out = tmp_path / "out"
        assert main([smoke_in_process, "--out", str(out), "--scheduler", address]) == 0
    finally:
        # The workers, then the scheduler: a worker told to stop once its scheduler has
        # gone retries the connection until its --death-timeout before it exits.
        for group in (procs[1:], procs[:1]):
            for p in group:
                p.terminate()
            for p in group:
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    kill_all([p.pid])
                    p.wait()
        log.close()
    assert len(_rows(out)) == 8
    pd.testing.assert_frame_equal(
        _rows(out, "inprocess"), _rows(two_workers, "inprocess"), check_like=True
    )
