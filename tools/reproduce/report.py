"""Rows, tables, JSON and figures for the reproductions.

A *row* is a flat dict with at least ``case`` and ``controller`` (or ``check``
for a printed-versus-computed comparison) and metric fields named with their
units. Rows are what ``--json`` writes and what the tables print.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

Row = dict[str, Any]


def check_row(
    case: str, check: str, printed: Any, computed: Any, agrees: bool, note: str = ""
) -> Row:
    """A printed number of the thesis set beside what its own equations give."""
    return {
        "case": case,
        "controller": "-",
        "check": check,
        "printed": printed,
        "computed": computed,
        "agrees": bool(agrees),
        "note": note,
    }


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if v == 0.0:
            return "0"
        if abs(v) >= 1e4 or abs(v) < 1e-3:
            return f"{v:.3e}"
        return f"{v:.4g}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def format_table(rows: Sequence[Row], columns: Sequence[str]) -> str:
    """A plain-text (and markdown-compatible) table of ``columns`` over ``rows``."""
    cells = [[_fmt(r.get(c, "")) for c in columns] for r in rows]
    widths = [
        max(len(c), *(len(row[i]) for row in cells)) if cells else len(c)
        for i, c in enumerate(columns)
    ]

    def line(vals: Iterable[str]) -> str:
        return "| " + " | ".join(v.ljust(w) for v, w in zip(vals, widths, strict=True)) + " |"

    out = [line(columns), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out.extend(line(r) for r in cells)
    return "\n".join(out)


def print_case_tables(rows: Sequence[Row]) -> str:
    """Group rows by case; checks and controller results get their own tables."""
    text: list[str] = []
    cases: dict[str, list[Row]] = {}
    for r in rows:
        cases.setdefault(r["case"], []).append(r)
    for case, rs in cases.items():
        checks = [r for r in rs if "check" in r]
        results = [r for r in rs if "check" not in r]
        if checks:
            text.append(f"\n## {case}: printed numbers against the thesis's own equations\n")
            text.append(format_table(checks, ["check", "printed", "computed", "agrees", "note"]))
        if results:
            cols: list[str] = []
            for r in results:
                cols.extend(k for k in r if k not in cols and k not in ("case", "note"))
            text.append(f"\n## {case}\n")
            text.append(format_table(results, cols))
    return "\n".join(text)


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if hasattr(v, "tolist"):
        return _jsonable(v.tolist())
    return v


def write_json(rows: Sequence[Row], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    data = [{k: _jsonable(v) for k, v in r.items()} for r in rows]
    path.write_text(json.dumps(data, indent=2) + "\n")


def new_figure(nrows: int = 1, ncols: int = 1, **kw: Any) -> tuple[Any, Any]:
    """A matplotlib figure on the non-interactive backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(nrows, ncols, squeeze=False, constrained_layout=True, **kw)


def save_figure(fig: Any, directory: Path | None, name: str) -> Path | None:
    import matplotlib.pyplot as plt

    if directory is None:
        plt.close(fig)
        return None
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def mark_off_range(ax: Any, t: Any, y: Any, name: str, color: Any) -> str | None:
    """Say where the curve (``t``, ``y``) leaves the y range ``ax`` shows: a diamond on the
    edge at its first exit on each side, and the text returned, e.g. "approach1 depth
    > 40 from 12 s (to 61.2)"; None if it stays in."""
    import numpy as np

    lo, hi = sorted(ax.get_ylim())
    tt, yy = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    notes = []
    for sign, outside, edge in ((">", yy > hi, hi), ("<", yy < lo, lo)):
        if not np.any(outside):
            continue
        first = int(np.argmax(outside))
        extreme = float(np.nanmax(yy) if sign == ">" else np.nanmin(yy))
        ax.plot([tt[first]], [edge], marker="D", color=color, ms=6, clip_on=False, zorder=5)
        notes.append(f"{sign} {edge:g} from {tt[first]:.0f} s (to {extreme:.3g})")
    return f"{name} " + ", ".join(notes) if notes else None
