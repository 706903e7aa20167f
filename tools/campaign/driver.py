"""A campaign into its output directory: the runs not yet there, on a Dask cluster, and the
campaign's rows. What ``python -m tools.campaign`` and ``tools.reproduce chapter5`` both do.

The directory is locked for the campaign (hil.lifecycle.DirLock); rows already in it are
kept, and with ``resume`` the runs whose key is among them are skipped (the key hashes
the run's configuration and the code version, tools.campaign.identity, so a kept row is
what the run would give again). The rows are written as they come (tools.campaign.store),
also when the campaign is stopped. The HIL twins' logs go to ``DIR/hil/run-NNNNN``.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from distributed import Client

from hil.config import ConfigError
from hil.lifecycle import DirLock, prepare_out_dir
from tools.campaign.execution import dask_client, execute
from tools.campaign.identity import code_version
from tools.campaign.spec import Campaign, Run, expand
from tools.campaign.store import RowStore


@dataclass(frozen=True)
class Outcome:
    """A campaign's rows (its runs only, in run order): the in-process runs' and their HIL
    twins' apart; and what this call ran."""

    rows: pd.DataFrame
    twins: pd.DataFrame
    runs: list[Run]
    ran: int
    wall_s: float
    code_version: str

    @property
    def failed(self) -> int:
        return sum(
            int((~r["ok"].astype(bool)).sum()) for r in (self.rows, self.twins) if not r.empty
        )


def run_campaign(
    campaign: Campaign,
    out: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    batch_rows: int = 16,
    say: Callable[[str], None] = print,
    client: Client | None = None,
) -> Outcome:
    """Run what of ``campaign`` is not in ``out`` yet (all of it unless ``resume``: a
    directory that holds rows is refused without it) on a LocalCluster of ``workers``
    or the scheduler at ``scheduler``, or on ``client``'s cluster when given (the
    caller's, for more work after). Raises ConfigError, LockError, ClusterError."""
    version = code_version()
    runs = expand(campaign, version)
    prepare_out_dir(out)
    with DirLock(out):
        store = RowStore(out, batch_rows=batch_rows)
        present = store.keys()
        if present and not resume:
            raise ConfigError(f"{out} holds rows already: --resume to go on, or another --out")
        todo = [r for r in runs if r.key not in present]
        say(
            f"campaign {campaign.name}: {len(runs)} runs, {len(runs) - len(todo)} already "
            f"done, {len(todo)} to run (code {version})"
        )
        start = time.monotonic()
        if todo:
            cluster = (
                contextlib.nullcontext(client)
                if client is not None
                else dask_client(workers, scheduler, say)
            )
            with cluster as running:
                try:
                    execute(
                        running,
                        todo,
                        campaign.name,
                        version,
                        store.add,
                        hil_dir=out / "hil",
                        done_before=len(runs) - len(todo),
                        total=len(runs),
                    )
                finally:
                    store.flush()
        wall = time.monotonic() - start
        rows = store.read()
    return Outcome(
        _of(rows, runs, "inprocess"), _of(rows, runs, "hil"), runs, len(todo), wall, version
    )


def _of(rows: pd.DataFrame, runs: list[Run], engine: str) -> pd.DataFrame:
    """The rows of ``runs`` flown by ``engine``, in run order."""
    keys = {r.key for r in runs if r.engine == engine}
    if rows.empty:
        return rows
    return rows[rows["run_key"].isin(keys)].reset_index(drop=True)
