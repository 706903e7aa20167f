"""In process against HIL: each HIL twin (tools.campaign.spec ``hil_sample``) beside the
in-process run of the same scenario, metric by metric, with the tolerance they must agree
to.

The two fly the same plant and the same control core; what differs is the path between
them. The HIL path quantises the plane commands and statuses to the DBC's 0.01 deg (CAN),
carries the sensors as float32 (MAVLink HIL_SENSOR), and starts the way the processes do
(planes neutral until the auto-arm, the core reset at the first measured depth).
AGREEMENT bounds what that may move a run's depth and pitch metrics by (absolute, in the
metric's unit): the smoke campaign's twins (approach 2 at sea state 1, PID at sea state
6, 20 s at 10 Hz) differ by under 3e-4 ft and 1e-4 deg. A controller that is chaotic in
the rounding (self-tuning and LQI at sea states 3-6, docs/results.md) can exceed them
without anything being wrong in either path, and so can a long run whose start matters
(the trim tank remembers it for minutes): the report shows the numbers and says which
pairs are outside, and docs/campaigns.md what the shipped campaigns' twins show.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import pandas as pd

#: |HIL - in process| a twin may differ by, per metric (ft, deg).
AGREEMENT: dict[str, float] = {
    "max_depth_error_ft": 0.02,
    "rms_depth_error_ft": 0.02,
    "mean_depth_offset_ft": 0.02,
    "max_pitch_error_deg": 0.05,
    "rms_pitch_error_deg": 0.05,
}


def compare(
    rows: pd.DataFrame, twins: pd.DataFrame, axes: Sequence[str], metrics: Sequence[str]
) -> pd.DataFrame:
    """One row per (successful twin, metric in both): the twin's labels on ``axes``,
    ``metric``, ``inprocess``, ``hil``, ``difference`` (HIL minus in process),
    ``tolerance`` (AGREEMENT's, nan where it has none) and ``agree`` (None without a
    tolerance). Twin and run are paired by their configuration (the same scenario)."""
    if twins.empty or rows.empty:
        return pd.DataFrame()
    by_config = {r["config"]: r for r in rows.to_dict("records") if r["ok"]}
    names = [*AGREEMENT, *(m for m in metrics if m not in AGREEMENT)]
    out = []
    for twin in twins.to_dict("records"):
        run = by_config.get(twin["config"])
        if run is None or not twin["ok"]:
            continue
        for metric in names:
            if metric not in twin or metric not in run:
                continue
            a, b = float(run[metric]), float(twin[metric])
            if math.isnan(a) and math.isnan(b):
                continue
            tol = AGREEMENT.get(metric, math.nan)
            d = b - a
            out.append(
                {
                    **{x: twin[x] for x in axes},
                    "metric": metric,
                    "inprocess": a,
                    "hil": b,
                    "difference": d,
                    "tolerance": tol,
                    "agree": None if math.isnan(tol) else bool(abs(d) <= tol),
                }
            )
    return pd.DataFrame(out)
