"""python -m tools.campaign CAMPAIGN.toml --out DIR [--workers N | --scheduler ADDR] [--resume]

Runs every run of the campaign (tools.campaign.spec) in process on dask.distributed,
writes the rows to DIR/rows/*.parquet as they come, then the per-cell statistics
(DIR/aggregates.csv) and the report (DIR/report.md, DIR/figures/). Exit code 0 when
every run of the campaign succeeded, 1 when some failed (their rows say why), 2 for a
bad campaign file or output directory, 128 + the signal when stopped (the rows so far
are kept: --resume goes on from them).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hil.config import ConfigError
from hil.lifecycle import DirLock, Interrupted, LockError, StopSignals, prepare_out_dir
from tools.campaign.aggregate import cell_stats
from tools.campaign.execution import ClusterError, dask_client, execute
from tools.campaign.identity import code_version
from tools.campaign.report import write_report
from tools.campaign.spec import Campaign, Run, expand, load_campaign
from tools.campaign.store import RowStore


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tools.campaign", description=__doc__)
    p.add_argument("campaign", type=Path, help="campaign TOML (campaigns/*.toml)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="LocalCluster processes (default: cores)")
    where.add_argument("--scheduler", help="an existing Dask scheduler, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--resume", action="store_true", help="skip the runs already in DIR")
    p.add_argument("--batch-rows", type=int, default=16, help="rows per Parquet part (max)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.workers is not None and args.workers < 1:
        print("--workers must be >= 1", file=sys.stderr)
        return 2
    try:
        campaign = load_campaign(args.campaign)
        version = code_version()
        runs = expand(campaign, version)
        prepare_out_dir(args.out)
        with DirLock(args.out), StopSignals():
            return _run(args, campaign, runs, version)
    except (ConfigError, LockError, ClusterError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Interrupted as stop:
        print(f"stopped by {stop}: the rows so far are in {args.out}", file=sys.stderr)
        return 128 + stop.signum


def _run(args: argparse.Namespace, campaign: Campaign, runs: list[Run], version: str) -> int:
    store = RowStore(args.out, batch_rows=args.batch_rows)
    present = store.keys()
    if present and not args.resume:
        raise ConfigError(f"{args.out} holds rows already: --resume to go on, or another --out")
    todo = [r for r in runs if r.key not in present]
    print(
        f"campaign {campaign.name}: {len(runs)} runs, {len(runs) - len(todo)} already done, "
        f"{len(todo)} to run (code {version})"
    )
    start = time.monotonic()
    if todo:
        with dask_client(args.workers, args.scheduler) as client:
            try:
                execute(
                    client,
                    todo,
                    campaign.name,
                    version,
                    store.add,
                    done_before=len(runs) - len(todo),
                    total=len(runs),
                )
            finally:
                store.flush()
    wall = time.monotonic() - start
    keys = {r.key for r in runs}
    rows = store.read()
    rows = rows[rows["run_key"].isin(keys)].reset_index(drop=True) if not rows.empty else rows
    stats = cell_stats(
        rows,
        campaign.cell_axes,
        [a.name for a in campaign.axes],
        resamples=campaign.report.bootstrap_resamples,
        seed=campaign.report.bootstrap_seed,
    )
    report = write_report(campaign, rows, stats, args.out, version)
    failed = int((~rows["ok"].astype(bool)).sum()) if not rows.empty else 0
    print(
        f"{len(todo)} run(s) in {wall:.1f} s; campaign: {len(rows)} rows, {failed} failed; "
        f"report {report}"
    )
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
