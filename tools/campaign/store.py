"""The campaign's rows, one Parquet part file per batch, so a killed campaign keeps them.

``DIR/rows/part-NNNNN.parquet``: each part is written to a temporary name and renamed
into place (a kill mid-write leaves no half part); a batch is written when it holds
``batch_rows`` rows or ``batch_s`` seconds have passed since the last one, and at the
end (a stop signal included). Reading concatenates every part; where a run's key
appears more than once the last row written counts.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path
from typing import Any

import pandas as pd

PART = re.compile(r"part-(\d{5,})\.parquet")


class RowStore:
    def __init__(self, directory: Path, batch_rows: int = 16, batch_s: float = 10.0) -> None:
        self.parts = directory / "rows"
        self.parts.mkdir(parents=True, exist_ok=True)
        self.batch_rows = batch_rows
        self.batch_s = batch_s
        self._buffer: list[dict[str, Any]] = []
        self._last_flush = time.monotonic()
        numbers = [int(m.group(1)) for p in self._part_files() if (m := PART.fullmatch(p.name))]
        self._next = max(numbers, default=-1) + 1

    def _part_files(self) -> list[Path]:
        return sorted(p for p in self.parts.iterdir() if PART.fullmatch(p.name))

    def read(self) -> pd.DataFrame:
        """Every row written so far, the last per run key, in run order."""
        frames = [pd.read_parquet(p) for p in self._part_files()]
        frames = [f for f in frames if not f.empty]
        if not frames:
            return pd.DataFrame()
        rows = pd.concat(frames, ignore_index=True)
        # A column some parts lack (a HIL twin's own, say) is NaN where they lack it and
        # None where a part has it unset: one missing value, whatever the batching.
        # (Text columns are object in pandas 2 and StringDtype in pandas 3.)
        for c in rows.columns:
            if rows[c].dtype == object or isinstance(rows[c].dtype, pd.StringDtype):
                rows[c] = rows[c].where(rows[c].notna(), None)
        rows = rows.drop_duplicates("run_key", keep="last")
        return rows.sort_values("index", kind="stable").reset_index(drop=True)

    def keys(self) -> set[str]:
        """The keys of the runs already in the store."""
        keys: set[str] = set()
        for p in self._part_files():
            keys.update(pd.read_parquet(p, columns=["run_key"])["run_key"])
        return keys

    def add(self, row: dict[str, Any]) -> None:
        self._buffer.append(row)
        full = len(self._buffer) >= self.batch_rows
        if full or time.monotonic() - self._last_flush >= self.batch_s:
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows as the next part."""
        self._last_flush = time.monotonic()
        if not self._buffer:
            return
        path = self.parts / f"part-{self._next:05d}.parquet"
        tmp = path.with_suffix(".parquet.tmp")
        pd.DataFrame(self._buffer).to_parquet(tmp, index=False)
        os.replace(tmp, path)
        self._next += 1
        self._buffer.clear()
