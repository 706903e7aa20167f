"""Linear time-invariant models and their discretisation.

The thesis writes every plant as  x' = A x + B u + F w + R d,  y = C x
(3.2), (3.12), (5.1): ``u`` is the control input, ``w`` a *known* exogenous input
(pitch angle in the reduced submarine model (5.1)), ``d`` an unknown
disturbance or fault with distribution matrix ``R`` (``E`` in (3.12)).

Controllers and observers run at a fixed sample time; they use the exact
zero-order-hold discretisation computed here (scipy), so their behaviour does
not depend on a hand-written integration rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def all_finite(values: Array) -> bool:
    """Every element finite. For the per-tick checks of short vectors: math.isfinite over
    the values costs a fraction of numpy's isfinite-and-reduce at this size."""
    return all(map(math.isfinite, values.ravel().tolist()))


def _as_matrix(m: object, rows: int | None = None) -> Array:
    a = np.atleast_2d(np.asarray(m, dtype=float))
    if rows is not None and a.size == 0:
        return np.zeros((rows, 0))
    return a


@dataclass(frozen=True)
class LinearModel:
    """Continuous-time LTI model  x' = A x + B u + F w + R d,  y = C x.

    ``F`` (known inputs) and ``R`` (unknown inputs) may have zero columns.
    ``C`` defaults to the identity (full state measured, as the thesis assumes
    for chapters 4 and 5).
    """

    A: Array
    B: Array
    C: Array = field(default=None)  # type: ignore[assignment]
    F: Array = field(default=None)  # type: ignore[assignment]
    R: Array = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        A = _as_matrix(self.A)
        n = A.shape[0]
        if A.shape != (n, n):
            raise ValueError(f"A must be square, got {A.shape}")
        B = _as_matrix(self.B)
        if B.shape[0] != n:
            raise ValueError(f"B must have {n} rows, got {B.shape}")
        C = np.eye(n) if self.C is None else _as_matrix(self.C)
        if C.shape[1] != n:
            raise ValueError(f"C must have {n} columns, got {C.shape}")
        F = np.zeros((n, 0)) if self.F is None else _as_matrix(self.F, n)
        R = np.zeros((n, 0)) if self.R is None else _as_matrix(self.R, n)
        for name, m in (("F", F), ("R", R)):
            if m.shape[0] != n:
                raise ValueError(f"{name} must have {n} rows, got {m.shape}")
        for name, m in (("A", A), ("B", B), ("C", C), ("F", F), ("R", R)):
            m = np.array(m, dtype=float)
            m.setflags(write=False)
            object.__setattr__(self, name, m)

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.C.shape[0]

    @property
    def n_known(self) -> int:
        return self.F.shape[1]

    @property
    def n_unknown(self) -> int:
        return self.R.shape[1]

    def derivative(
        self,
        x: Array,
        u: Array,
        w: Array | None = None,
        d: Array | None = None,
    ) -> Array:
        """x' from (5.1) for the given inputs (``w``, ``d`` default to zero)."""
        dx = self.A @ x + self.B @ u
        if w is not None and self.n_known:
            dx = dx + self.F @ w
        if d is not None and self.n_unknown:
            dx = dx + self.R @ d
        return dx

    def with_A(self, A: Array) -> LinearModel:
        """The same model with another system matrix (a system fault (3.3))."""
        return LinearModel(A=A, B=self.B, C=self.C, F=self.F, R=self.R)

    def with_B(self, B: Array) -> LinearModel:
        """The same model with another input matrix (an actuator fault (3.4))."""
        return LinearModel(A=self.A, B=B, C=self.C, F=self.F, R=self.R)


@dataclass(frozen=True)
class DiscreteModel:
    """Zero-order-hold discretisation  x[k+1] = Ad x[k] + Bd u[k] + Fd w[k] + Rd d[k].

    ``Gd`` maps a constant continuous-time additive term (``R d`` already
    multiplied out, an n-vector) held over one sample into the state:
    ``Gd = integral_0^dt expm(A s) ds``.
    """

    Ad: Array
    Bd: Array
    Fd: Array
    Rd: Array
    Gd: Array
    dt: float


def discretise(model: LinearModel, dt: float) -> DiscreteModel:
    """Exact ZOH discretisation of ``model`` at sample time ``dt`` (s)."""
    if not dt > 0:
        raise ValueError(f"sample time must be positive, got {dt}")
    # Imported here: scipy.signal is about 0.8 s of imports, which only a process that
    # designs a controller needs (not the runner's checks, the plant, the tools).
    from scipy.signal import cont2discrete

    n = model.n_states
    # One call with every input column stacked: [B | F | R | I].
    stacked = np.hstack([model.B, model.F, model.R, np.eye(n)])
    Ad, Bs, *_ = cont2discrete((model.A, stacked, np.eye(n), np.zeros((n, stacked.shape[1]))), dt)
    i0, i1, i2 = (
        model.n_inputs,
        model.n_inputs + model.n_known,
        model.n_inputs + model.n_known + model.n_unknown,
    )
    return DiscreteModel(
        Ad=np.asarray(Ad),
        Bd=Bs[:, :i0],
        Fd=Bs[:, i0:i1],
        Rd=Bs[:, i1:i2],
        Gd=Bs[:, i2:],
        dt=dt,
    )


def observability_matrix(A: Array, C: Array) -> Array:
    """[C; CA; ...; CA^(n-1)] (3.25)."""
    A = _as_matrix(A)
    blocks = [_as_matrix(C)]
    for _ in range(A.shape[0] - 1):
        blocks.append(blocks[-1] @ A)
    return np.vstack(blocks)


def is_observable(A: Array, C: Array, tol: float | None = None) -> bool:
    """Rank test of the observability matrix (3.25)."""
    n = _as_matrix(A).shape[0]
    return int(np.linalg.matrix_rank(observability_matrix(A, C), tol=tol)) == n
