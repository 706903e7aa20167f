"""autopilot.small_linalg: plain-float products for small matrices, numpy's for large ones."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.linear_model import LinearModel, discretise
from autopilot.observers import LuenbergerObserver, discrete_observer_gain
from autopilot.small_linalg import FLOAT_ENTRIES, matvec, rows


def test_a_small_matrix_is_row_tuples_summed_left_to_right() -> None:
    m = [[0.1, 0.2, 0.3], [1e16, 1.0, -1e16]]
    r = rows(m)
    assert r == ((0.1, 0.2, 0.3), (1e16, 1.0, -1e16))
    v = [1.0, 1.0, 1.0]
    # Left to right: (1e16 + 1) - 1e16 = 0 in floats; a pairwise or reordered sum gives 1.
    assert matvec(r, v) == [(0.1 + 0.2) + 0.3, 0.0]
    assert all(type(x) is float for x in matvec(r, v))


def test_the_float_limit_is_on_the_entries() -> None:
    at_limit = np.ones((8, FLOAT_ENTRIES // 8))
    assert type(rows(at_limit)) is tuple
    assert type(rows(np.ones((1, FLOAT_ENTRIES + 1)))) is np.ndarray


def test_a_large_matrix_stays_an_array_and_multiplies_as_numpy() -> None:
    rng = np.random.default_rng(3)
    m = rng.standard_normal((12, 37))
    r = rows(m)
    assert isinstance(r, np.ndarray) and r.shape == (12, 37)
    v = rng.standard_normal(37).tolist()
    out = matvec(r, v)
    assert isinstance(out, list) and all(type(x) is float for x in out)
    np.testing.assert_allclose(out, m @ np.array(v), rtol=1e-13, atol=1e-13)
    m[0, 0] += 1.0  # rows() copied it: the designed matrix does not move with its source
    assert matvec(r, v) == out


@pytest.mark.parametrize("n", [3, 12])
def test_the_observer_is_its_recurrence_at_either_size(n: int) -> None:
    """(3.6)-(3.7) by numpy on its own, against the observer: 3 states run on row tuples,
    12 on an array (its propagator has 12 x 37 entries)."""
    rng = np.random.default_rng(n)
    A = rng.standard_normal((n, n)) - 2.0 * np.eye(n)
    model = LinearModel(A=A, B=rng.standard_normal((n, 1)))
    L = A + np.diag(np.arange(1.0, n + 1.0))
    dt = 0.02
    obs = LuenbergerObserver(model, L, dt, x0=np.zeros(n))
    d, Ld = discretise(model, dt), discrete_observer_gain(model, L, dt)
    x_hat, r_prev = np.zeros(n), None
    for _ in range(50):
        y, u_prev = rng.standard_normal(n), rng.standard_normal(1)  # u over the last interval
        if r_prev is not None:
            x_hat = d.Ad @ x_hat + d.Bd @ u_prev + Ld @ r_prev
        r_prev = y - model.C @ x_hat
        np.testing.assert_allclose(obs.update(y, u_prev), r_prev, rtol=1e-12, atol=1e-12)
