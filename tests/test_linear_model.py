"""LTI model container and its exact discretisation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from autopilot.linear_model import LinearModel, discretise, is_observable
from autopilot.vehicle import reduced_model
from vehicles import THESIS_SUBMARINE


def test_shapes_are_checked() -> None:
    with pytest.raises(ValueError, match="square"):
        LinearModel(A=np.ones((2, 3)), B=np.ones((2, 1)))
    with pytest.raises(ValueError, match="B must have 2 rows"):
        LinearModel(A=np.eye(2), B=np.ones((3, 1)))
    with pytest.raises(ValueError, match="R must have 2 rows"):
        LinearModel(A=np.eye(2), B=np.ones((2, 1)), R=np.ones((3, 1)))


def test_matrices_are_read_only() -> None:
    m = LinearModel(A=np.eye(2), B=np.ones((2, 1)))
    with pytest.raises(ValueError):
        m.A[0, 0] = 5.0


def test_zoh_discretisation_matches_expm() -> None:
    m = reduced_model(THESIS_SUBMARINE)
    dt = 0.1
    d = discretise(m, dt)
    np.testing.assert_allclose(d.Ad, expm(m.A * dt), rtol=1e-12)
    # Gd = int_0^dt expm(A s) ds, checked by the augmented exponential.
    n = m.n_states
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = m.A
    M[:n, n:] = np.eye(n)
    E = expm(M * dt)
    np.testing.assert_allclose(d.Gd, E[:n, n:], rtol=1e-10)
    np.testing.assert_allclose(d.Bd, d.Gd @ m.B, rtol=1e-10)
    np.testing.assert_allclose(d.Fd, d.Gd @ m.F, rtol=1e-10)
    np.testing.assert_allclose(d.Rd, d.Gd @ m.R, rtol=1e-10)


def test_bad_sample_time() -> None:
    with pytest.raises(ValueError, match="positive"):
        discretise(reduced_model(THESIS_SUBMARINE), 0.0)


def test_observability_rank() -> None:
    A = np.array([[0.0, 1.0], [-4.33, -3.13]])
    assert is_observable(A, np.array([[0.0, 1.0]]))
    assert is_observable(A, np.array([[1.0, 0.0]]))
    assert not is_observable(np.diag([1.0, 2.0]), np.array([[1.0, 0.0]]))
