"""Per-cell statistics of a campaign's rows: median, p95 and max of each metric, each with
a bootstrap 95 % interval.

A *cell* is a combination of the non-replicate axes' labels (controller x sea state x
fault x model error ...); its samples are the successful runs in it (the seeds). The
intervals are scipy.stats.bootstrap's percentile intervals, seeded (the same rows give
the same table); a cell with fewer than two samples of a metric has none (nan). A
true/false metric counts as 1/0 (its median is the majority, its max "any").
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd
from scipy.stats import bootstrap

from tools.campaign.spec import RESERVED_COLUMNS

STATISTICS: dict[str, Callable[..., np.ndarray]] = {
    "median": lambda x, axis=-1: np.median(x, axis=axis),
    "p95": lambda x, axis=-1: np.percentile(x, 95, axis=axis),
    "max": lambda x, axis=-1: np.max(x, axis=axis),
}
CONFIDENCE = 0.95


def metric_columns(rows: pd.DataFrame, axes: Sequence[str]) -> list[str]:
    """The rows' metrics: every numeric or true/false column that is not a label or the
    campaign's own."""
    skip = set(RESERVED_COLUMNS) | set(axes)
    return [
        c
        for c in rows.columns
        if c not in skip
        and (pd.api.types.is_numeric_dtype(rows[c]) or pd.api.types.is_bool_dtype(rows[c]))
    ]


def _intervals(
    x: np.ndarray, rng: np.random.Generator, resamples: int
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each statistic of the columns of ``x`` (samples x metrics, all finite), its interval."""
    out = {}
    for name, stat in STATISTICS.items():
        value = stat(x, axis=0)
        if x.shape[0] < 2:
            nan = np.full(x.shape[1], np.nan)
            out[name] = (value, nan, nan.copy())
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a constant metric: a zero-width interval
            res = bootstrap(
                (x.T,),
                stat,
                n_resamples=resamples,
                confidence_level=CONFIDENCE,
                method="percentile",
                vectorized=True,
                axis=-1,
                random_state=rng,  # (rng= from scipy 1.15 on)
            )
        out[name] = (value, res.confidence_interval.low, res.confidence_interval.high)
    return out


def cell_stats(
    rows: pd.DataFrame,
    cell_axes: Sequence[str],
    all_axes: Sequence[str],
    *,
    resamples: int = 2000,
    seed: int = 0,
) -> pd.DataFrame:
    """One row per (cell, metric): the cell's labels, ``metric``, ``runs``, ``failed``,
    ``n`` (finite samples), then ``median``, ``median_lo``, ``median_hi``, and so on for
    ``p95`` and ``max``."""
    if rows.empty:
        return pd.DataFrame()
    metrics = metric_columns(rows, all_axes)
    groups = rows.groupby(list(cell_axes), sort=False, dropna=False) if cell_axes else [((), rows)]
    out = []
    for i, (labels, cell) in enumerate(groups):
        labels = labels if isinstance(labels, tuple) else (labels,)
        ok = cell[cell["ok"].astype(bool)]
        x = ok[metrics].astype(float).to_numpy()
        rng = np.random.default_rng([seed, i])
        finite = np.all(np.isfinite(x), axis=0) & (x.shape[0] > 0)  # no ok run: no stats
        stats: dict[int, dict[str, tuple[float, float, float]]] = {}
        if finite.any():
            batch = _intervals(x[:, finite], rng, resamples)
            for j, col in enumerate(np.flatnonzero(finite)):
                stats[col] = {k: (v[0][j], v[1][j], v[2][j]) for k, v in batch.items()}
        for col in np.flatnonzero(~finite):
            xc = x[np.isfinite(x[:, col]), col][:, None]
            if xc.size:
                one = _intervals(xc, rng, resamples)
                stats[col] = {k: (v[0][0], v[1][0], v[2][0]) for k, v in one.items()}
        for j, metric in enumerate(metrics):
            rec = dict(zip(cell_axes, labels, strict=True))
            rec.update(metric=metric, runs=len(cell), failed=len(cell) - len(ok))
            rec["n"] = int(np.isfinite(x[:, j]).sum()) if x.size else 0
            for name in STATISTICS:
                value, lo, hi = stats.get(j, {}).get(name, (np.nan, np.nan, np.nan))
                rec.update({name: float(value), f"{name}_lo": float(lo), f"{name}_hi": float(hi)})
            out.append(rec)
    return pd.DataFrame(out)
