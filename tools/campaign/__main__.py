"""python -m tools.campaign CAMPAIGN.toml --out DIR [--workers N | --scheduler ADDR] [--resume]

Runs every run of the campaign (tools.campaign.spec) in process on dask.distributed,
writes the rows to DIR/rows/*.parquet as they come, then the per-cell statistics
(DIR/aggregates.csv) and the report (DIR/report.md, DIR/figures/). The campaign's
``hil_sample`` runs fly a second time over the HIL processes (logs in DIR/hil/), and the
report sets them beside their in-process runs (DIR/twins.csv). Exit code 0 when
every run of the campaign succeeded, 1 when some failed (their rows say why), 2 for a
bad campaign file or output directory, 128 + the signal when stopped (the rows so far
are kept: --resume goes on from them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.config import ConfigError
from hil.lifecycle import Interrupted, LockError, StopSignals
from tools.campaign.aggregate import cell_stats
from tools.campaign.driver import run_campaign
from tools.campaign.execution import ClusterError
from tools.campaign.report import write_report
from tools.campaign.spec import load_campaign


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
        with StopSignals():
            outcome = run_campaign(
                campaign,
                args.out,
                workers=args.workers,
                scheduler=args.scheduler,
                resume=args.resume,
                batch_rows=args.batch_rows,
            )
    except (ConfigError, LockError, ClusterError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Interrupted as stop:
        print(f"stopped by {stop}: the rows so far are in {args.out}", file=sys.stderr)
        return 128 + stop.signum
    stats = cell_stats(
        outcome.rows,
        campaign.cell_axes,
        [a.name for a in campaign.axes],
        resamples=campaign.report.bootstrap_resamples,
        seed=campaign.report.bootstrap_seed,
    )
    report = write_report(
        campaign, outcome.rows, stats, args.out, outcome.code_version, outcome.twins
    )
    twins = f" and {len(outcome.twins)} HIL twin(s)" if not outcome.twins.empty else ""
    print(
        f"{outcome.ran} run(s) in {outcome.wall_s:.1f} s; campaign: {len(outcome.rows)} rows"
        f"{twins}, {outcome.failed} failed; report {report}"
    )
    return 1 if outcome.failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
