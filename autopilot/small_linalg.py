"""Small vectors and matrices in plain Python floats: the control tick's arithmetic.

The per-tick paths (observers (3.6)-(3.10), the extraction (4.25), the evaluation
(3.19), the sliding-mode law (5.14)) work on 2- to 7-element vectors, where one numpy
call costs more than the arithmetic it does (0.3-1.7 us each on the benchmark host,
docs/performance.md). So their states are lists of floats and their matrices, designed
with numpy and scipy, tuples of row tuples. A product sums each row left to right, so
its result does not depend on the BLAS build.

That holds up to ``FLOAT_ENTRIES`` entries, which every per-tick matrix of the
project's vehicles and controllers is within (the largest has 22). A bigger model's
matrix stays a numpy array, whose product costs about 2 us at any size here where the
floats' grows with every entry (16 x 49: 15 us against 2.3; docs/performance.md,
round 9), and sums in BLAS's order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from operator import mul

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Matrices with at most this many entries are multiplied in plain floats.
FLOAT_ENTRIES = 64

#: A matrix as its rows: row tuples of floats, or a 2-D array above FLOAT_ENTRIES.
Rows = tuple[tuple[float, ...], ...] | NDArray[np.float64]


def rows(matrix: ArrayLike) -> Rows:
    """A 2-D matrix (numpy or nested sequences) as a tuple of row tuples of floats; one
    with more than FLOAT_ENTRIES entries as a (copied) 2-D float array."""
    m = np.atleast_2d(np.array(matrix, dtype=float))
    if m.size > FLOAT_ENTRIES:
        return m
    return tuple(tuple(row) for row in m.tolist())


def matvec(matrix: Rows, v: Sequence[float]) -> list[float]:
    """The product M v as a list of floats; for row tuples, each entry the left-to-right
    sum of its row's products."""
    if type(matrix) is not tuple:
        return (matrix @ np.asarray(v, dtype=float)).tolist()
    return [sum(map(mul, row, v)) for row in matrix]


def floats(v: ArrayLike | None, size: int, name: str) -> list[float]:
    """``v`` as ``size`` finite floats (a new list; None for size 0); ValueError otherwise."""
    if v is None:
        if size:
            raise ValueError(f"{name} is required: the model has {size} such input(s)")
        return []
    out = list(v) if type(v) is list else np.asarray(v, dtype=float).ravel().tolist()
    if len(out) != size:
        raise ValueError(f"{name} must have {size} element(s), got {len(out)}")
    if not all(map(math.isfinite, out)):
        raise ValueError(f"{name} must be finite, got {out}")
    return out
