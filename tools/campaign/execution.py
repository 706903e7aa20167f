"""One run of a campaign, and the runs on a Dask cluster.

A run is in process (hil.scenario.inprocess_spec, hil.inprocess.simulate: the plant and
the autopilot's control core, no transports). Its row holds its labels, every metric
of the HIL summary's (tools.metrics.depth_run_metrics over the scenario's settled
window, as hil.runner.summarize computes them), the fault figures
``fault_detection_delay_s`` and ``fault_false_alarms`` (docs/metrics.md; the fault flag
of tools.faults) and the run's wall time; any exception is the row's ``error``, never
the campaign's end.

A HIL twin (``engine = "hil"``) is the same scenario in lockstep over the HIL processes
(hil.runner.run_scenario, the logs in the row's ``log_dir`` under the campaign's output
directory, their start stamp fixed so
that the twin repeats byte for byte): its row holds every number of the run's
summary.json (the same metrics from the truth log, and the HIL's own: ticks, failsafes,
unscripted changes, CRITICAL texts) and the fault figures from the vehicle's
STATUSTEXTs (tools.faults.hil_fault_flag), and ``verdict``: what ``hil run`` would say of
the scenario (hil.verdict under its own ``[expect]``, which a campaign that moves the
scenario may well fail: informative, not the row's ``ok``). A twin is ok, as an
in-process run is, when it ran: both processes exited with 0 and the truth log is whole.

The cluster is a dask.distributed LocalCluster of worker processes (one thread each)
bound to 127.0.0.1, or an existing scheduler given by its address.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import math
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from distributed import Client, LocalCluster, as_completed
from tqdm import tqdm

from hil.inprocess import RunRecord, simulate
from hil.runner import run_scenario, sea_state_of
from hil.scenario import Scenario, inprocess_spec
from tools.campaign.identity import scenario_config
from tools.campaign.spec import RESERVED_COLUMNS, Run
from tools.faults import HIL_LOG_START_USEC, fault_flag, hil_fault_flag
from tools.metrics import detection_delay, false_alarms, wave_band_cutoff_hz

Row = dict[str, Any]


class ClusterError(RuntimeError):
    """The Dask scheduler the campaign was given cannot be reached."""


#: After a fault's end, s, in which a raise is not a false alarm (tools.analyze's default).
FALSE_ALARM_GRACE_S = 5.0


def run_metrics(scenario: Scenario, rec: RunRecord, speed_ft_s: float) -> dict[str, float | bool]:
    """The summary metrics of a run of the truth at ``speed_ft_s`` (the band cutoff's
    encounter frequency, as hil.runner.summarize), plus the fault figures (nan without
    faults)."""
    cutoff = wave_band_cutoff_hz(sea_state_of(scenario), scenario.run.rate_hz, speed_ft_s)
    m: dict[str, float | bool] = dict(
        rec.metrics(settle_s=scenario.run.settle_s, hf_cutoff_hz=cutoff)
    )
    m.update(fault_figures(scenario, rec.t, fault_flag(rec)))
    m["simulated_s"] = float(rec.t.size * rec.dt)
    return m


def fault_figures(scenario: Scenario, t_flag: Any, flag: Any) -> dict[str, float]:
    """``fault_detection_delay_s`` (from the first fault's start; nan without faults) and
    ``fault_false_alarms`` of the fault flag ``flag`` at times ``t_flag`` s."""
    faults = scenario.plant.get("faults", [])
    windows = [
        (float(f["start_s"]), float(f.get("end_s", scenario.run.duration_s))) for f in faults
    ]
    start = min((w[0] for w in windows), default=math.nan)
    return {
        "fault_detection_delay_s": detection_delay(t_flag, flag, start) if windows else math.nan,
        "fault_false_alarms": float(false_alarms(t_flag, flag, windows, FALSE_ALARM_GRACE_S)),
    }


def hil_metrics(scenario: Scenario, out_dir: Path) -> tuple[dict[str, Any], list[str]]:
    """Fly ``scenario`` in lockstep over the HIL processes, logs to ``out_dir``: every
    number of its summary, the fault figures and its ``verdict`` (hil.verdict's failures
    under the scenario's own ``[expect]``, joined; None when it passed); and why the run
    itself failed (a process's exit code, a truncated truth log; none: it ran)."""
    summary = run_scenario(scenario, out_dir, log_start_usec=HIL_LOG_START_USEC).summary
    m: dict[str, Any] = {
        k: v
        for k, v in summary.items()
        if isinstance(v, bool | int | float) and k not in RESERVED_COLUMNS
    }
    m.update(fault_figures(scenario, *hil_fault_flag(out_dir)))
    # The truth log's ticks, as the in-process row counts them (not its first-to-last span).
    m["simulated_s"] = float(summary.get("ticks", 0)) / scenario.run.rate_hz
    m["verdict"] = "; ".join(summary.get("verdict", [])) or None
    failed = [f"{n} exited with code {c}" for n, c in summary["exit_codes"].items() if c != 0]
    if summary.get("truth_log_truncated", True):
        failed.append("the truth log is missing or truncated")
    return m, failed


def run_one(run: Run, campaign: str, code_version: str, hil_dir: str | None = None) -> Row:
    """Fly ``run`` in process, or over the HIL processes with its logs in ``hil_dir``/
    ``run-NNNNN`` (a twin); its row (``ok`` False and ``error`` set if it raised or, for
    a twin, if a process failed)."""
    row = _row_head(run, campaign, code_version)
    start = time.perf_counter()
    try:
        if run.engine == "hil":
            if hil_dir is None:
                raise ValueError("a HIL twin needs a directory for its logs")
            name = f"run-{run.index:05d}"
            out = Path(hil_dir) / name
            shutil.rmtree(out, ignore_errors=True)  # a resumed twin's earlier, partial logs
            out.mkdir(parents=True)
            metrics, failures = hil_metrics(run.scenario, out)
            row.update(metrics)
            row["log_dir"] = f"{Path(hil_dir).name}/{name}"  # in the campaign's directory
            row["ok"], row["error"] = not failures, "; ".join(failures) or None
        else:
            spec = inprocess_spec(run.scenario)
            rec = simulate(spec)
            row.update(run_metrics(run.scenario, rec, spec.plant.truth_vehicle().speed_ft_s))
            row["ok"], row["error"] = True, None
    except Exception as exc:  # a failed run is a row
        row["ok"], row["error"] = False, f"{type(exc).__name__}: {exc}"
    row["wall_s"] = time.perf_counter() - start
    row["config"] = scenario_config(run.scenario)
    return row


def failed_row(run: Run, campaign: str, code_version: str, error: str) -> Row:
    """The row of a run whose task never returned (its worker died, say)."""
    row = _row_head(run, campaign, code_version)
    row.update(ok=False, error=error, wall_s=math.nan, config=scenario_config(run.scenario))
    return row


def _row_head(run: Run, campaign: str, code_version: str) -> Row:
    return {
        "index": run.index,
        "run_key": run.key,
        "code_version": code_version,
        "campaign": campaign,
        "engine": run.engine,
        "scenario": run.scenario.name,
        **run.labels,
    }


@contextlib.contextmanager
def dask_client(
    workers: int | None = None, scheduler: str | None = None, say: Callable[[str], None] = print
) -> Iterator[Client]:
    """A client of the scheduler at ``scheduler``, or of a LocalCluster of ``workers``
    processes (default: one per core) on 127.0.0.1; says where it is."""
    if scheduler is not None:
        try:
            connected = Client(scheduler, timeout="10s")
        except OSError as exc:  # refused, unreachable, timed out
            raise ClusterError(f"cannot reach the scheduler {scheduler}: {exc}") from None
        with connected as client:
            n = len(client.scheduler_info(n_workers=-1).get("workers", {}))
            say(f"scheduler {scheduler}: {n} worker(s)")
            yield client
        return
    n = workers or os.cpu_count() or 1
    # The scheduler's HTTP server (health, metrics; the dashboard if bokeh is installed)
    # on a free loopback port.
    dashboard = importlib.util.find_spec("bokeh") is not None
    with (
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as client,
    ):
        where = f"LocalCluster {cluster.scheduler_address}, {n} worker(s)"
        say(where + (f", dashboard {client.dashboard_link}" if dashboard else ", no dashboard"))
        yield client


def execute(
    client: Client,
    runs: Sequence[Run],
    campaign: str,
    code_version: str,
    on_row: Callable[[Row], None],
    *,
    hil_dir: Path | None = None,
    done_before: int = 0,
    total: int | None = None,
) -> int:
    """Every run of ``runs`` on ``client``'s cluster (the HIL twins' logs under
    ``hil_dir``), each row to ``on_row`` as it comes; a progress bar on a terminal. The
    number of failed runs."""
    futures = client.map(
        run_one,
        list(runs),
        campaign=campaign,
        code_version=code_version,
        hil_dir=None if hil_dir is None else str(hil_dir.resolve()),
        pure=False,
    )
    by_key = {f.key: r for f, r in zip(futures, runs, strict=True)}
    failed = 0
    with tqdm(
        total=total if total is not None else len(runs),
        initial=done_before,
        unit="run",
        disable=not sys.stderr.isatty(),
        dynamic_ncols=True,
    ) as bar:
        for future in as_completed(futures):
            if future.status == "finished":
                row = future.result()
            else:
                exc = future.exception()
                row = failed_row(
                    by_key[future.key], campaign, code_version, f"{type(exc).__name__}: {exc}"
                )
            future.release()
            failed += not row["ok"]
            on_row(row)
            bar.update(1)
            bar.set_postfix(failed=failed, refresh=False)
    return failed
