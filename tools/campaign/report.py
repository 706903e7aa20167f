"""The campaign's report: the per-cell tables (aggregate.cell_stats), a box plot per
metric, the HIL twins beside their in-process runs (twins.compare), and the markdown
that shows them (``DIR/report.md``, ``DIR/figures/*.png``, ``DIR/aggregates.csv``,
``DIR/twins.csv``)."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import pandas as pd

from tools.campaign.aggregate import CONFIDENCE, STATISTICS
from tools.campaign.spec import Campaign
from tools.campaign.twins import compare
from tools.reproduce.report import format_table, new_figure, save_figure

#: Distinct failure messages the report lists at most.
LISTED_ERRORS = 10


def cell_label(values: pd.Series, axes: list[str]) -> str:
    return ", ".join(f"{a}={values[a]}" for a in axes) if axes else "all"


def _num(v: float) -> str:
    if math.isnan(v):
        return "nan"
    return f"{v:.3e}" if v != 0 and (abs(v) >= 1e4 or abs(v) < 1e-3) else f"{v:.4g}"


def box_plot(rows: pd.DataFrame, axes: list[str], metric: str, directory: Path) -> Path | None:
    """One box per cell of the successful runs' ``metric``."""
    ok = rows[rows["ok"].astype(bool)]
    groups = ok.groupby(axes, sort=False, dropna=False) if axes else [((), ok)]
    labels, data = [], []
    for _, cell in groups:
        values = cell[metric].astype(float).dropna().to_numpy()
        if values.size:
            labels.append(cell_label(cell.iloc[0], axes))
            data.append(values)
    if not data:
        return None
    fig, ax = new_figure(figsize=(max(6.0, 0.4 * len(data) + 2.0), 5.0))
    ax[0][0].boxplot(data)
    ax[0][0].set_xticks(range(1, len(labels) + 1), labels, rotation=60, ha="right", fontsize=7)
    ax[0][0].set_ylabel(metric)
    ax[0][0].set_title(f"{metric}: one box per cell ({sum(map(len, data))} runs)", fontsize=9)
    return save_figure(fig, directory, metric)


def twins_section(
    campaign: Campaign, rows: pd.DataFrame, twins: pd.DataFrame, out: Path
) -> list[str]:
    """The markdown of the HIL twins against their in-process runs (``out/twins.csv``)."""
    if twins.empty:
        return []
    labels = [a.name for a in campaign.axes]
    table = compare(rows, twins, labels, campaign.report.metrics)
    table.to_csv(out / "twins.csv", index=False)
    ok = int(twins["ok"].astype(bool).sum())
    lines = [
        "## In process against HIL",
        "",
        f"{len(twins)} run(s) flown again over the HIL processes in lockstep ({ok} ok; "
        "logs in `hil/`), each beside the in-process run of the same scenario. "
        "Tolerances (tools.campaign.twins.AGREEMENT) bound what the HIL path's "
        "quantisation and start may move a metric by.",
        "",
    ]
    for twin in twins.to_dict("records"):
        name = cell_label(pd.Series(twin), labels)
        if not twin["ok"]:
            lines.append(f"- twin {name} failed: {twin['error']}")
        elif twin.get("verdict"):
            lines.append(f"- twin {name}: the scenario's verdict: {twin['verdict']}")
    if not table.empty:
        judged = table[table["agree"].notna()]
        outside = judged[~judged["agree"].astype(bool)]
        lines += [
            f"- {len(judged) - len(outside)} of {len(judged)} toleranced comparisons agree"
            + (
                ": outside, "
                + ", ".join(f"{cell_label(r, labels)} {r['metric']}" for _, r in outside.iterrows())
                if len(outside)
                else ""
            ),
            "",
        ]
        cells = [
            {
                "run": cell_label(r, labels),
                "metric": r["metric"],
                "in process": _num(r["inprocess"]),
                "HIL": _num(r["hil"]),
                "HIL - in process": _num(r["difference"]),
                "tolerance": "" if math.isnan(r["tolerance"]) else _num(r["tolerance"]),
                "agree": {True: "yes", False: "**no**"}.get(r["agree"], ""),
            }
            for _, r in table.iterrows()
        ]
        cols = ["run", "metric", "in process", "HIL", "HIL - in process", "tolerance", "agree"]
        lines += [format_table(cells, cols), ""]
    return lines


def write_report(
    campaign: Campaign,
    rows: pd.DataFrame,
    stats: pd.DataFrame,
    out: Path,
    code_version: str,
    twins: pd.DataFrame | None = None,
) -> Path:
    """``out/report.md`` (and its figures, ``out/aggregates.csv``, ``out/twins.csv``);
    its path. ``rows``: the in-process runs; ``twins``: their HIL twins."""
    axes = campaign.cell_axes
    stats.to_csv(out / "aggregates.csv", index=False)
    ok = int(rows["ok"].astype(bool).sum()) if not rows.empty else 0
    lines = [
        f"# Campaign {campaign.name}",
        "",
        campaign.description,
        "",
        f"- campaign file: `{campaign.source}`; base scenario: `{campaign.base.source}`",
        f"- runs: {len(rows)} ({ok} ok, {len(rows) - ok} failed); code version {code_version}",
        f"- cells: {' x '.join(axes) or 'one'}; replicates: "
        + (", ".join(a.name for a in campaign.axes if a.is_replicate) or "none"),
        f"- statistics over each cell's successful runs, with bootstrap {100 * CONFIDENCE:g} % "
        f"intervals [lo, hi] ({campaign.report.bootstrap_resamples} resamples, "
        f"seed {campaign.report.bootstrap_seed})",
        "",
    ]
    if len(rows) > ok:
        errors = Counter(rows.loc[~rows["ok"].astype(bool), "error"])
        lines += ["## Failed runs", "", "| runs | error |", "|---|---|"]
        lines += [f"| {n} | {e} |" for e, n in errors.most_common(LISTED_ERRORS)]
        lines.append("")
    shown = [m for m in campaign.report.metrics if not stats.empty and m in set(stats["metric"])]
    for metric in shown:
        table = stats[stats["metric"] == metric]
        if not (table["n"] > 0).any():
            continue
        cols = [*axes, "n", *STATISTICS]
        cells = [
            {
                **{a: str(r[a]) for a in axes},
                "n": str(r["n"]),
                **{
                    s: f"{_num(r[s])} [{_num(r[s + '_lo'])}, {_num(r[s + '_hi'])}]"
                    for s in STATISTICS
                },
            }
            for _, r in table.iterrows()
        ]
        lines += [f"## {metric}", "", format_table(cells, cols), ""]
        figure = box_plot(rows, axes, metric, out / "figures")
        if figure is not None:
            lines += [f"![{metric}](figures/{figure.name})", ""]
    lines += twins_section(campaign, rows, pd.DataFrame() if twins is None else twins, out)
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
