"""One run of a campaign, and the runs on a Dask cluster.

A run is in process (hil.scenario.inprocess_spec, hil.inprocess.simulate: the plant and
the autopilot's control core, no transports). Its row holds its labels, every metric
of the HIL summary's (tools.metrics.depth_run_metrics over the scenario's settled
window, as hil.runner.summarize computes them), the fault figures
``fault_detection_delay_s`` and ``fault_false_alarms`` (docs/metrics.md; the fault flag
of tools.faults) and the run's wall time; any exception is the row's ``error``, never
the campaign's end.

The cluster is a dask.distributed LocalCluster of worker processes (one thread each)
bound to 127.0.0.1, or an existing scheduler given by its address.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from distributed import Client, LocalCluster, as_completed
from tqdm import tqdm

from hil.inprocess import RunRecord, simulate
from hil.runner import sea_state_of
from hil.scenario import Scenario, inprocess_spec
from tools.campaign.identity import scenario_config
from tools.campaign.spec import Run
from tools.faults import fault_flag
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
    faults = scenario.plant.get("faults", [])
    windows = [
        (float(f["start_s"]), float(f.get("end_s", scenario.run.duration_s))) for f in faults
    ]
    flag = fault_flag(rec)
    start = min((w[0] for w in windows), default=math.nan)
    m["fault_detection_delay_s"] = detection_delay(rec.t, flag, start) if windows else math.nan
    m["fault_false_alarms"] = float(false_alarms(rec.t, flag, windows, FALSE_ALARM_GRACE_S))
    m["simulated_s"] = float(rec.t.size * rec.dt)
    return m


def run_one(run: Run, campaign: str, code_version: str) -> Row:
    """Fly ``run`` in process; its row (``ok`` False and ``error`` set if it raised)."""
    row = _row_head(run, campaign, code_version)
    start = time.perf_counter()
    try:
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
    done_before: int = 0,
    total: int | None = None,
) -> int:
    """Every run of ``runs`` on ``client``'s cluster, each row to ``on_row`` as it comes;
    a progress bar on a terminal. The number of failed runs."""
    futures = client.map(
        run_one, list(runs), campaign=campaign, code_version=code_version, pure=False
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
