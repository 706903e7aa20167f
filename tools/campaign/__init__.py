"""Campaigns: a base scenario swept over axes, run in process on dask.distributed.

    python -m tools.campaign campaigns/smoke.toml --out out/smoke [--workers N |
        --scheduler tcp://127.0.0.1:8786] [--resume]

One concept per module: ``spec`` (the campaign file and its expansion into runs),
``identity`` (a run's key: its configuration and the code version), ``execution``
(one run, and the runs on a Dask cluster), ``store`` (the rows, as Parquet parts),
``aggregate`` (per-cell statistics with bootstrap intervals), ``report`` (figures and
the markdown report). docs/campaigns.md has the file format and the row schema.
"""
