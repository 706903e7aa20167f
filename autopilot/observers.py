"""Observer-based fault detection and disturbance extraction (thesis chapter 3, (4.25), (5.4)).

Everything here is *designed in continuous time*, as the thesis does (observer
poles in the s-plane, a continuous gain ``L`` with eigenvalues of ``A - L C``),
and *runs in discrete time* at a fixed sample time ``dt`` (s).

Discrete-time convention (shared by every class here and by
:class:`autopilot.controller.DisturbanceObserver`): ``update(y, u_prev, w_prev)``
is called once per tick ``t_k = k dt`` with the measurement ``y_k`` taken now and
the input ``u_prev`` / known input ``w_prev`` that were *held* over the interval
``(t_(k-1), t_k]`` that just ended (a digital controller's zero-order hold). The
estimate is first propagated across that interval, then compared with ``y_k``:
the returned residual is ``r_k = y_k - C xhat_k`` *before* ``y_k`` corrects
anything (3.7); ``x_hat`` is the estimate of ``x(t_k)`` it was computed from. The
first update after ``reset()`` does not propagate: ``x0`` is the estimate at
that tick and ``u_prev`` is only shape-checked.

Why not the ZOH discretisation of the observer ODE (3.6) with ``y`` held over the
sample: holding ``y`` feeds ``L (C x(t) - y_k)`` into the estimate inside every
interval, so the error no longer obeys (3.9) - a matched model shows a residual
of order ``dt |x'|`` and, with large gains such as (4.39)'s ``L``, the (4.25)
extraction reads a spurious ``R f`` hundreds of times the signal. Instead the
observers are the exact discrete-time observers of the ZOH-sampled plant
``x_(k+1) = Ad x_k + Bd u_k + Fd w_k + Gd (R f)_k``; their error obeys
``e_(k+1) = Phi_e e_k + Gd (R f)_k`` exactly, with the eigenvalues of
``Phi_e`` at ``exp(lambda dt)`` for the continuous design's eigenvalues
``lambda`` (and ``Phi_e = expm((A - L C) dt)`` exactly when ``C`` is invertible),
so the sampled error decays exactly as the continuous design prescribes and the
unknown-input decoupling (3.14) holds to rounding for inputs held over a sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from operator import mul
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm, null_space, orth
from scipy.optimize import linear_sum_assignment

from autopilot.controller import DisturbanceEstimate, DisturbanceObserver
from autopilot.linear_model import (
    DiscreteModel,
    LinearModel,
    discretise,
    is_observable,
    observability_matrix,
)
from autopilot.small_linalg import floats, matvec, rows

Array = NDArray[np.float64]


class ObserverDesignError(ValueError):
    """An observer cannot be designed as asked (unobservable pair, bad poles, bad gain)."""


class UIODoesNotExist(ObserverDesignError):  # noqa: N818 (name from the design brief)
    """The unknown-input observer of (3.13)-(3.17) does not exist for this (A, C, E)."""


# --------------------------------------------------------------------------- pole placement


def _poles(poles: ArrayLike, n: int) -> NDArray[np.complex128]:
    p = np.asarray(poles, dtype=complex).ravel()
    if p.size != n:
        raise ObserverDesignError(f"need {n} observer poles, got {p.size}: {p}")
    if not np.all(np.isfinite(p)):
        raise ObserverDesignError(f"observer poles must be finite, got {p}")
    return p


def _unobservable_split(A: Array, C: Array) -> tuple[Array, Array]:
    """Orthonormal bases (Vo, Vu) of the observable and unobservable subspaces of (C, A)."""
    obs = observability_matrix(A, C)
    return orth(obs.T), null_space(obs)


def _same_spectrum(M: Array, poles: NDArray[np.complex128]) -> bool:
    """Eigenvalues of M equal the poles (optimal matching; tolerance allows for the
    sqrt(eps) splitting of repeated poles)."""
    eig = np.linalg.eigvals(M)
    dist = np.abs(eig[:, None] - poles[None, :])
    rows, cols = linear_sum_assignment(dist)
    scale = max(1.0, float(np.max(np.abs(poles))))
    return bool(np.all(dist[rows, cols] <= 1e-5 * scale))


def _place_dual(A: Array, C: Array, poles: NDArray[np.complex128]) -> Array:
    """Gain L with eig(A - L C) = poles, by pole placement on the dual (A^T, C^T).

    Linearly dependent outputs (redundant sensors) are first combined into an
    orthonormal basis Q of range(C), y_r = Q^T y, because place_poles needs a
    full-rank input matrix. With a single independent output the gain is unique and
    Ackermann's formula (python-control) is used: unlike place_poles it accepts
    repeated poles.
    """
    n = A.shape[0]
    if not is_observable(A, C):
        _, Vu = _unobservable_split(A, C)
        modes = np.linalg.eigvals(Vu.T @ A @ Vu)
        raise ObserverDesignError(
            f"(A, C) is not observable: {Vu.shape[1]} of {n} modes are invisible in y "
            f"(unobservable eigenvalues {np.round(modes, 6)}); no gain can place them"
        )
    Q = orth(C)
    Cr = Q.T @ C
    try:
        if Cr.shape[0] == 1:
            import control  # only here: python-control loads matplotlib, a large import

            Lr = np.asarray(control.acker(A.T, Cr.T, poles), dtype=float).reshape(n, 1)
        else:
            from scipy.signal import place_poles  # here: see linear_model.discretise

            Lr = place_poles(A.T, Cr.T, poles).gain_matrix.T
    except ValueError as exc:
        raise ObserverDesignError(f"pole placement failed for poles {poles}: {exc}") from exc
    L = Lr @ Q.T
    if not _same_spectrum(A - L @ C, poles):
        raise ObserverDesignError(
            f"pole placement did not reach {poles}: eig(A - L C) = {np.linalg.eigvals(A - L @ C)}"
        )
    return L


def place_observer_gain(A: ArrayLike, C: ArrayLike, poles: ArrayLike) -> Array:
    """Continuous observer gain L (n x m) with eig(A - L C) = poles, (3.6) and (3.26)-(3.27).

    ``poles`` are the desired eigenvalues of A - L C (1/s), all with negative real
    part (the thesis's "14 and 100" of (3.26) are -14 and -100); complex poles come
    in conjugate pairs. Raises ObserverDesignError if (A, C) is unobservable (3.25),
    if a pole is not stable or if the placement fails.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    C = np.atleast_2d(np.asarray(C, dtype=float))
    if A.shape[0] != A.shape[1] or C.shape[1] != A.shape[0]:
        raise ObserverDesignError(f"A must be n x n and C m x n, got {A.shape} and {C.shape}")
    p = _poles(poles, A.shape[0])
    if np.any(p.real >= 0):
        raise ObserverDesignError(
            f"observer poles must have negative real part, got {p} "
            "(eigenvalues of A - L C; the thesis's '14 and 100' mean -14 and -100)"
        )
    return _place_dual(A, C, p)


def discrete_observer_gain(model: LinearModel, L: ArrayLike, dt: float) -> Array:
    """Gain Ld of the sampled-data observer equivalent to the continuous gain L.

    The discrete error transition is Phi_e = Ad - Ld C. When C is square and
    invertible, Ld = (Ad - expm((A - L C) dt)) C^-1 makes Phi_e = expm((A - L C) dt)
    exactly: the sampled error of (3.9) without faults. Otherwise Ld places
    eig(Phi_e) at exp(eig(A - L C) dt).
    """
    A, C = model.A, model.C
    L = np.atleast_2d(np.asarray(L, dtype=float))
    if L.shape != (model.n_states, model.n_outputs):
        raise ObserverDesignError(
            f"observer gain must be {model.n_states} x {model.n_outputs}, got {L.shape}"
        )
    Ao = A - L @ C
    lam = np.linalg.eigvals(Ao)
    if np.any(lam.real >= 0):
        raise ObserverDesignError(
            f"A - L C has eigenvalues {np.round(lam, 4)} with non-negative real part: "
            "the observer error would not decay"
        )
    Ad = expm(A * dt)
    target = expm(Ao * dt)
    if C.shape[0] == C.shape[1] and np.linalg.cond(C) < 1e12:
        return np.linalg.solve(C.T, (Ad - target).T).T
    return _place_dual(Ad, C, np.exp(lam * dt))


# --------------------------------------------------------------------------- helpers


def _vector(v: ArrayLike | None, size: int, name: str) -> Array:
    return np.array(floats(v, size, name))


def _check_dt(dt: float) -> float:
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"sample time dt must be a positive number of seconds, got {dt}")
    return float(dt)


# --------------------------------------------------------------------------- Luenberger


class LuenbergerObserver:
    """Full-order Luenberger observer (3.6)-(3.10) in sampled-data form.

    Continuous design: gain ``L`` (n x m) with A - L C stable. Discrete law at the
    sample time ``dt`` (s), see the module docstring for the timing:

        xhat_k = Ad xhat_(k-1) + Bd u_(k-1) + Fd w_(k-1) + Ld r_(k-1),
        r_k    = y_k - C xhat_k                                       (3.7)

    with Ld from :func:`discrete_observer_gain`. On a matched model the error
    e = x - xhat obeys e_k = Phi_e e_(k-1) exactly, whatever the inputs.
    Units are the model's (ft, rad, s, ...). The tick runs on plain floats
    (``autopilot.small_linalg``): the estimate and the residual are lists.
    """

    def __init__(
        self, model: LinearModel, L: ArrayLike, dt: float, x0: ArrayLike | None = None
    ) -> None:
        self.model = model
        self.dt = _check_dt(dt)
        self.L = np.atleast_2d(np.asarray(L, dtype=float))
        self.Ld = discrete_observer_gain(model, self.L, self.dt)
        self._d: DiscreteModel = discretise(model, self.dt)
        #: Phi_e = Ad - Ld C, the one-sample error transition.
        self.error_transition: Array = self._d.Ad - self.Ld @ model.C
        # [Ad Bd Fd Ld]: the propagation as one product with [xhat, u, w, r].
        self._propagator = rows(np.hstack([self._d.Ad, self._d.Bd, self._d.Fd, self.Ld]))
        self._c = rows(model.C)
        self._x0 = [0.0] * model.n_states
        self.reset(x0)

    def reset(self, x0: ArrayLike | None = None) -> None:
        """Restart from ``x0`` (default: the last x0 given, initially zero)."""
        if x0 is not None:
            self._x0 = floats(x0, self.model.n_states, "x0")
        self._x = list(self._x0)
        self._r: list[float] | None = None

    def update(self, y: ArrayLike, u_prev: ArrayLike, w_prev: ArrayLike | None = None) -> Array:
        """Propagate over the interval that just ended, return r_k = y_k - C xhat_k (3.7)."""
        m = self.model
        y = floats(y, m.n_outputs, "y")
        u = floats(u_prev, m.n_inputs, "u_prev")
        w = floats(w_prev, m.n_known, "w_prev")
        return np.array(self.step_floats(y, u, w))

    def step_floats(self, y: list[float], u: list[float], w: list[float]) -> list[float]:
        """``update`` on checked float lists (3.6)-(3.7); returns the residual r_k itself
        (not to be modified)."""
        if self._r is not None:
            self._x = matvec(self._propagator, self._x + u + w + self._r)
        self._r = [yi - ci for yi, ci in zip(y, matvec(self._c, self._x), strict=True)]
        return self._r

    @property
    def x_hat(self) -> Array:
        """Estimate of x at the last update's tick (before that tick's correction)."""
        return np.array(self._x)

    @property
    def residual(self) -> Array:
        """The last residual r_k (zeros before the first update)."""
        return np.zeros(self.model.n_outputs) if self._r is None else np.array(self._r)

    def error(self, x: ArrayLike) -> Array:
        """Estimation error e = x - xhat (3.8) for the true state x at the same tick."""
        return _vector(x, self.model.n_states, "x") - np.array(self._x)


# --------------------------------------------------------------------------- unknown input


@dataclass(frozen=True)
class UIODesign:
    """Matrices of the unknown-input observer (3.13)-(3.14), algorithm after (3.17)."""

    H: Array
    T: Array
    A1: Array
    K1: Array
    F: Array
    K: Array


def design_uio(
    A: ArrayLike, C: ArrayLike, E: ArrayLike, poles: ArrayLike, *, discrete: bool = False
) -> UIODesign:
    """Design the UIO by the thesis's algorithm (i)-(iv) after (3.17).

    (i) rank(CE) must equal rank(E), else UIODoesNotExist;
    (ii) H = E [(CE)^T CE]^-1 (CE)^T (the pseudo-inverse, which equals it when CE
    has full column rank), T = I - HC, A1 = T A; (HC - I) E = 0 is verified;
    (iii) if (C, A1) is not observable its unobservable modes must be stable
    (detectability), else UIODoesNotExist; ``poles`` then places only the observable
    modes: give as many poles as (C, A1) has observable modes, or n poles (the whole
    spectrum wanted for F), of which those nearest the unobservable modes are dropped;
    (iv) F = A1 - K1 C, K = K1 + F H.

    ``discrete=True`` designs the discrete-time UIO of x_(k+1) = A x_k + ... + E d_k
    (A = Ad, E = Gd E, poles in the z-plane, stable meaning |z| < 1).
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    C = np.atleast_2d(np.asarray(C, dtype=float))
    E = np.atleast_2d(np.asarray(E, dtype=float))
    n = A.shape[0]
    if E.shape[0] != n or E.shape[1] == 0:
        raise ObserverDesignError(f"E must be {n} x q with q >= 1, got {E.shape}")

    def stable(z: NDArray[np.complex128]) -> NDArray[np.bool_]:
        return np.abs(z) < 1.0 if discrete else z.real < 0.0

    CE = C @ E
    rank_E, rank_CE = np.linalg.matrix_rank(E), np.linalg.matrix_rank(CE)
    if rank_CE != rank_E:
        raise UIODoesNotExist(
            f"rank(CE) = {rank_CE} != rank(E) = {rank_E}: part of the unknown input "
            "acts on states the outputs cannot separate from it (condition (i) after (3.17))"
        )
    H = E @ np.linalg.pinv(CE)
    T = np.eye(n) - H @ C
    A1 = T @ A
    if np.linalg.norm((H @ C - np.eye(n)) @ E) > 1e-9 * max(1.0, np.linalg.norm(E)):
        raise UIODoesNotExist("(HC - I) E = 0 of (3.14) does not hold numerically")
    Vo, Vu = _unobservable_split(A1, C)
    if Vu.shape[1]:
        modes = np.linalg.eigvals(Vu.T @ A1 @ Vu)
        if not np.all(stable(modes)):
            raise UIODoesNotExist(
                f"(C, A1) is not detectable: unobservable modes {np.round(modes, 6)} "
                "are not stable (step (iii) after (3.17))"
            )
    p = np.asarray(poles, dtype=complex).ravel()
    if p.size == n and Vu.shape[1]:
        # A full spectrum was asked for: the poles nearest the fixed modes are those modes.
        taken, _ = linear_sum_assignment(np.abs(p[:, None] - modes[None, :]))
        p = np.delete(p, taken)
    if p.size != Vo.shape[1]:
        raise ObserverDesignError(
            f"(C, A1) has {Vo.shape[1]} observable mode(s) (of {n}); give that many poles "
            f"(or {n}, the whole spectrum of F), got {p.size}"
        )
    if not np.all(stable(p)):
        raise ObserverDesignError(f"UIO poles must be stable, got {p}")
    K1 = Vo @ _place_dual(Vo.T @ A1 @ Vo, C @ Vo, p)
    F = A1 - K1 @ C
    return UIODesign(H=H, T=T, A1=A1, K1=K1, F=F, K=K1 + F @ H)


class UnknownInputObserver:
    """Full-order unknown-input observer (3.13)-(3.18) for x' = A x + B u + F w + E d.

    ``E`` is ``model.R`` (the unknown-input distribution of (3.12)). ``poles``
    (continuous, 1/s) are the eigenvalues of the error matrix F of (3.17) for the
    observable modes of (C, A1) (see :func:`design_uio`). ``design`` holds the
    continuous matrices of the thesis's algorithm; the observer runs the same
    algorithm applied to the sampled plant (Ad, Gd E, poles exp(p dt)),
    ``discrete_design``:

        z_k = F_d z_(k-1) + T_d (Bd u_(k-1) + Fd w_(k-1)) + K_d y_(k-1),
        xhat_k = z_k + H_d y_k,   r_k = y_k - C xhat_k,

    so that for any unknown input held over each sample the error obeys
    e_k = F_d e_(k-1) exactly and the residual is blind to E d, while a fault f
    outside E's span enters as T_d Gd R_f f (3.18).
    """

    def __init__(
        self, model: LinearModel, poles: ArrayLike, dt: float, x0: ArrayLike | None = None
    ) -> None:
        if model.n_unknown == 0:
            raise ObserverDesignError(
                "model.R (E of (3.12)) has no columns: nothing to decouple, use LuenbergerObserver"
            )
        self.model = model
        self.dt = _check_dt(dt)
        p = np.asarray(poles, dtype=complex).ravel()
        self.design = design_uio(model.A, model.C, model.R, p)
        self._d = discretise(model, self.dt)
        # Sampling can make weakly observable what was unobservable in continuous time, so
        # the discrete design is asked for the whole mapped spectrum of the continuous F.
        self.discrete_design = design_uio(
            self._d.Ad,
            model.C,
            self._d.Rd,
            np.exp(np.linalg.eigvals(self.design.F) * self.dt),
            discrete=True,
        )
        self._x0 = np.zeros(model.n_states)
        self.reset(x0)

    def reset(self, x0: ArrayLike | None = None) -> None:
        """Restart from ``x0`` as the estimate at the next tick (default: last x0, initially 0)."""
        if x0 is not None:
            self._x0 = _vector(x0, self.model.n_states, "x0")
        self._z: Array | None = None
        self._y_prev = np.zeros(self.model.n_outputs)
        self._x = self._x0.copy()

    def update(self, y: ArrayLike, u_prev: ArrayLike, w_prev: ArrayLike | None = None) -> Array:
        """Propagate z over the interval that just ended; return r_k = y_k - C xhat_k."""
        m, dd = self.model, self.discrete_design
        y = _vector(y, m.n_outputs, "y")
        u = _vector(u_prev, m.n_inputs, "u_prev")
        w = _vector(w_prev, m.n_known, "w_prev")
        if self._z is None:
            self._z = self._x0 - dd.H @ y  # so that xhat_0 = x0
        else:
            self._z = (
                dd.F @ self._z + dd.T @ (self._d.Bd @ u + self._d.Fd @ w) + dd.K @ self._y_prev
            )
        self._y_prev = y
        self._x = self._z + dd.H @ y
        return y - m.C @ self._x

    @property
    def x_hat(self) -> Array:
        """State estimate at the last update's tick."""
        return self._x.copy()


# --------------------------------------------------------------------------- residual evaluation


@dataclass(frozen=True)
class ResidualEvaluatorConfig:
    """Threshold logic (3.19) with persistence and hysteresis.

    ``thresholds``: one number = threshold phi on the norm ||r|| ("l2", the
    Euclidean norm the thesis uses (Appendix B), or "inf"); a tuple = one threshold
    per residual component, and the fault statistic is max_i |r_i| / phi_i (the
    component-wise comparison of section 4.4.1). Units: those of the residual.
    The thesis finds thresholds by trial and error, so there is no default.

    A fault is declared once the statistic is >= threshold on ``on_samples``
    consecutive samples and cleared once it is < ``release_ratio`` x threshold on
    ``off_samples`` consecutive samples. ``tau_lp`` (s) > 0 low-passes |r_i|
    (first order, exact for the elapsed time between updates) before all of this.
    """

    thresholds: float | tuple[float, ...]
    norm: Literal["l2", "inf"] = "l2"
    on_samples: int = 1
    off_samples: int = 1
    release_ratio: float = 0.8
    tau_lp: float = 0.0

    def __post_init__(self) -> None:
        phi = np.asarray(self.thresholds, dtype=float)
        if phi.ndim > 1 or phi.size == 0 or not np.all(np.isfinite(phi)) or np.any(phi <= 0):
            raise ValueError(f"thresholds must be positive numbers, got {self.thresholds}")
        object.__setattr__(
            self, "thresholds", float(phi) if phi.ndim == 0 else tuple(float(v) for v in phi)
        )
        if self.norm not in ("l2", "inf"):
            raise ValueError(f"norm must be 'l2' or 'inf', got {self.norm!r}")
        if self.on_samples < 1 or self.off_samples < 1:
            raise ValueError(
                f"on_samples and off_samples must be >= 1, got {self.on_samples}, "
                f"{self.off_samples}"
            )
        if not 0.0 < self.release_ratio <= 1.0:
            raise ValueError(f"release_ratio must be in (0, 1], got {self.release_ratio}")
        if not self.tau_lp >= 0.0:
            raise ValueError(f"tau_lp must be >= 0 s, got {self.tau_lp}")


@dataclass(frozen=True)
class FaultEvent:
    """A transition of the fault flag (component None) or of one component's flag."""

    t: float
    kind: Literal["detected", "isolated", "cleared"]
    component: int | None = None

    def __str__(self) -> str:
        return self.kind if self.component is None else f"{self.kind} {self.component}"


class Detection(NamedTuple):
    """Verdict of one residual evaluation (a named tuple: one is made every tick).

    ``level`` is the fault statistic over its threshold (>= 1 means over it);
    ``since`` the time (s) of the first sample of the exceedance that raised the
    current fault, None when there is none; ``events`` the transitions at this update.
    """

    fault: bool
    isolated: tuple[bool, ...]
    since: float | None
    level: float
    events: tuple[FaultEvent, ...]


class _Latch:
    """Persistence and hysteresis on a level normalised by its threshold."""

    def __init__(self, on: int, off: int, release: float) -> None:
        self._on, self._off, self._release = on, off, release
        self.active = False
        self.onset: float | None = None
        self._count = 0

    def update(self, level: float, t: float) -> bool:
        """Feed one sample; True if the state changed."""
        if not self.active:
            if level >= 1.0:
                if self._count == 0:
                    self.onset = t
                self._count += 1
            else:
                self._count = 0
            if self._count >= self._on:
                self.active, self._count = True, 0
                return True
        else:
            self._count = self._count + 1 if level < self._release else 0
            if self._count >= self._off:
                self.active, self._count, self.onset = False, 0, None
                return True
        return False


class ResidualEvaluator:
    """Fault detection and isolation by thresholds (3.19) on a residual of ``size`` components.

    Isolation: component i is flagged when |r_i| (low-passed if configured) is over
    its threshold (the scalar threshold for every component when one is given),
    with the same persistence and hysteresis as the fault flag.
    """

    def __init__(self, config: ResidualEvaluatorConfig, size: int) -> None:
        phi = np.asarray(config.thresholds, dtype=float)
        if phi.ndim == 1 and phi.size != size:
            raise ValueError(
                f"{phi.size} per-component thresholds for a residual of {size} components"
            )
        self.config = config
        self.size = size
        self._phi = np.broadcast_to(phi, (size,)).tolist()
        # What the tick asks of the configuration, looked up once.
        self._per_component = isinstance(config.thresholds, tuple)
        self._inf_norm = config.norm == "inf"
        self._threshold = float(np.max(phi))  # the scalar one when not per component
        self.reset()

    def reset(self) -> None:
        c = self.config
        self._fault = _Latch(c.on_samples, c.off_samples, c.release_ratio)
        self._comp = [_Latch(c.on_samples, c.off_samples, c.release_ratio) for _ in self._phi]
        self._level = [0.0] * self.size
        self._t: float | None = None

    def _filtered(self, r: list[float], t: float) -> list[float]:
        last = self._t
        if last is not None and not t > last:
            raise ValueError(f"time must increase between updates: {t} after {last}")
        tau = self.config.tau_lp
        if tau == 0:
            self._level = r
        elif last is not None:  # |r| held over the elapsed interval; the filter starts at rest
            alpha = math.exp(-(t - last) / tau)
            self._level = [
                alpha * a + (1 - alpha) * ri for a, ri in zip(self._level, r, strict=True)
            ]
        self._t = t
        return self._level

    def update(self, r: ArrayLike, t: float) -> Detection:
        """Evaluate the residual r at time t (s)."""
        return self.evaluate_floats([abs(v) for v in floats(r, self.size, "residual")], float(t))

    def evaluate_floats(self, r_abs: list[float], t: float) -> Detection:
        """``update`` on |r| as a checked list of floats (kept: not to be modified after)."""
        a = self._filtered(r_abs, t)
        ratios = [ai / phi for ai, phi in zip(a, self._phi, strict=True)]
        if self._per_component:
            level = max(ratios)
        else:
            norm = max(a) if self._inf_norm else math.sqrt(sum(map(mul, a, a)))
            level = norm / self._threshold
        events: tuple[FaultEvent, ...] = ()
        latch = self._fault
        if latch.update(level, t):
            events = (FaultEvent(t, "detected" if latch.active else "cleared"),)
        for i, (comp, ratio) in enumerate(zip(self._comp, ratios, strict=True)):
            if comp.update(ratio, t):
                events += (FaultEvent(t, "isolated" if comp.active else "cleared", i),)
        fault = latch.active
        return Detection(
            fault,
            tuple([comp.active for comp in self._comp]),
            latch.onset if fault else None,
            level,
            events,
        )


# --------------------------------------------------------------------------- dedicated observers


def isolate_sensor_faults(flags: ArrayLike) -> tuple[int, ...]:
    """Sensors j whose fault explains the dedicated-observer flags (3.11).

    ``flags[i, j]``: observer i (driven by output i only) flags output j. A fault on
    sensor j corrupts observer j's estimate but no other observer's, so every
    observer i != j flags output j and nothing else. With two sensors the two
    single-fault patterns coincide in steady state, so both may be returned.
    """
    f = np.asarray(flags, dtype=bool)
    m = f.shape[0]
    if f.shape != (m, m) or m < 2:
        raise ValueError(f"flags must be m x m with m >= 2, got {f.shape}")
    suspects = []
    for j in range(m):
        only_j = np.zeros(m, dtype=bool)
        only_j[j] = True
        if all(np.array_equal(f[i], only_j) for i in range(m) if i != j):
            suspects.append(j)
    return tuple(suspects)


@dataclass(frozen=True)
class DosResult:
    """One tick of the dedicated observer scheme.

    ``residuals[i]`` = y - C xhat_i of observer i; ``faulty_sensors`` from
    :func:`isolate_sensor_faults`; ``system_fault`` when a fault is detected that no
    single sensor explains (a system or actuator fault, (3.3)-(3.5)).
    """

    residuals: Array
    detections: tuple[Detection, ...]
    faulty_sensors: tuple[int, ...]
    system_fault: bool


class DedicatedObserverScheme:
    """Dedicated observer scheme (3.11): one Luenberger observer per output.

    Observer i sees only output i (each (A, c_i) must be observable) and predicts
    every output; its residual vector y - C xhat_i is evaluated by its own
    ResidualEvaluator (``evaluator`` config, thresholds in output units). ``poles``
    (1/s) are used for every observer. Updates follow the module's timing, at
    t_k = k dt from reset.

    Isolation assumes a single fault. A sensor fault is isolated exactly (the other
    observers' residuals are zero except on that output); a system or actuator
    fault is told apart once its transient has passed - during the transient, or
    for a fault acting on one state only, it can look like that state's sensor.
    """

    def __init__(
        self,
        model: LinearModel,
        poles: ArrayLike,
        dt: float,
        evaluator: ResidualEvaluatorConfig,
    ) -> None:
        m = model.n_outputs
        if m < 2:
            raise ValueError("a dedicated observer scheme needs at least two outputs")
        self.model = model
        self.dt = _check_dt(dt)
        self.observers: list[LuenbergerObserver] = []
        for i in range(m):
            sub = LinearModel(A=model.A, B=model.B, C=model.C[i : i + 1], F=model.F)
            try:
                L = place_observer_gain(sub.A, sub.C, poles)
            except ObserverDesignError as exc:
                raise ObserverDesignError(f"observer dedicated to output {i}: {exc}") from exc
            self.observers.append(LuenbergerObserver(sub, L, self.dt))
        self.evaluators = [ResidualEvaluator(evaluator, m) for _ in range(m)]
        self.reset()

    def reset(self) -> None:
        for obs, ev in zip(self.observers, self.evaluators, strict=True):
            obs.reset()
            ev.reset()
        self._k = 0

    def update(self, y: ArrayLike, u_prev: ArrayLike, w_prev: ArrayLike | None = None) -> DosResult:
        y = _vector(y, self.model.n_outputs, "y")
        t = self._k * self.dt
        self._k += 1
        res, dets = [], []
        for i, (obs, ev) in enumerate(zip(self.observers, self.evaluators, strict=True)):
            obs.update(y[i : i + 1], u_prev, w_prev)
            r = y - self.model.C @ obs.x_hat
            res.append(r)
            dets.append(ev.update(r, t))
        suspects = isolate_sensor_faults([d.isolated for d in dets])
        return DosResult(
            residuals=np.array(res),
            detections=tuple(dets),
            faulty_sensors=suspects,
            system_fault=any(d.fault for d in dets) and not suspects,
        )


# --------------------------------------------------------------------------- extraction (4.25)


class DisturbanceExtractor:
    """Fault / disturbance extraction  R f = e' - (A - L) e  (4.25), (5.4), with C = I.

    Discrete form for the sampled-data observer (module docstring): its error obeys
    e_k = Phi_e e_(k-1) + Gd (R f) for R f held over the interval, so

        rho_k = (Gd/dt)^-1 [ (e_k - e_(k-1))/dt - M e_(k-1) ],   M = (Phi_e - I)/dt,

    the backward difference of e minus M e, where M -> A - L as dt -> 0; rho_k is
    exact for R f constant over the interval (tau_f = 0, the raw extraction). The
    backward difference amplifies sensor noise ~sqrt(2)/dt, so with tau_f > 0 (s)
    the derivative is the filtered ("dirty") derivative s/(tau_f s + 1) and the
    M e term goes through the same low-pass 1/(tau_f s + 1); by linearity that is
    the low-pass of rho, implemented that way (exact discretisation for rho held
    over the sample, state starting at zero). Output: R f, n-vector in
    state-derivative units (ft/s^2, rad/s^2 for the submarine).

    Note: with C = I, e' - (A - L) e = x' - A x - B u - F w: the extraction is a
    model inversion. Here too rho_k = Gd^-1 (y_k - Ad y_(k-1)) - B u - F w
    whatever L is; the observer gain shapes only the residual used for detection.
    """

    def __init__(self, observer: LuenbergerObserver, tau_f: float = 0.0) -> None:
        model = observer.model
        n = model.n_states
        if model.C.shape != (n, n) or not np.allclose(model.C, np.eye(n)):
            raise ValueError("the extraction (4.25) assumes C = I (full state measured)")
        if not tau_f >= 0.0:
            raise ValueError(f"tau_f must be >= 0 s, got {tau_f}")
        Gd = discretise(model, observer.dt).Gd
        if np.linalg.cond(Gd) > 1e12:
            raise ValueError("integral_0^dt expm(A s) ds is singular at this dt; change dt")
        self._Gd_inv = rows(np.linalg.inv(Gd))
        self._Phi_e = rows(observer.error_transition)
        self._n = n
        self._alpha = float(np.exp(-observer.dt / tau_f)) if tau_f > 0 else 0.0
        self.tau_f = float(tau_f)
        self.reset()

    def reset(self) -> None:
        self._e_prev: list[float] | None = None
        self._Rf = [0.0] * self._n

    def update(self, e: ArrayLike) -> Array:
        """Feed the error e_k = y_k - xhat_k; returns the estimate of R f (zeros at first)."""
        return np.array(self.step_floats(floats(e, self._n, "e")))

    def step_floats(self, e: list[float]) -> list[float]:
        """``update`` on a checked error (kept: not to be modified after); returns the
        estimate rho_k = (Gd/dt)^-1 [...] of (4.25) itself (not to be modified)."""
        if self._e_prev is not None:
            d = [ei - pi for ei, pi in zip(e, matvec(self._Phi_e, self._e_prev), strict=True)]
            a, b = self._alpha, 1.0 - self._alpha
            self._Rf = [
                a * rf + b * rho for rf, rho in zip(self._Rf, matvec(self._Gd_inv, d), strict=True)
            ]
        self._e_prev = e
        return self._Rf


@dataclass(frozen=True)
class DisturbanceEstimatorConfig:
    """TOML-loadable settings of :class:`ObserverDisturbanceEstimator`.

    ``poles``: real observer poles (1/s) for A - L; ``tau_f``: extraction filter (s).
    """

    poles: tuple[float, ...]
    evaluator: ResidualEvaluatorConfig
    tau_f: float = 0.0


class ObserverDisturbanceEstimator(DisturbanceObserver):
    """Luenberger observer + (4.25) extraction + (3.19) evaluation, for the reconfiguring SMCs.

    Give either the continuous gain ``L`` or the ``poles`` of A - L (C = I). Each
    ``update(y, u_prev, known_prev)`` returns DisturbanceEstimate(Rf, residual,
    detected, isolated); the full Detection (with events for STATUSTEXT) is in
    ``detection``. Ticks are timed t_k = k dt from reset. The first update after
    reset starts the observer at the measured state (C = I), so the estimator does
    not raise a start-up alarm from an arbitrary initial estimate.
    """

    def __init__(
        self,
        model: LinearModel,
        dt: float,
        evaluator: ResidualEvaluatorConfig,
        *,
        L: ArrayLike | None = None,
        poles: ArrayLike | None = None,
        tau_f: float = 0.0,
    ) -> None:
        if (L is None) == (poles is None):
            raise ValueError("give exactly one of L (observer gain) or poles")
        gain = place_observer_gain(model.A, model.C, poles) if L is None else L
        self.observer = LuenbergerObserver(model, gain, dt)
        self.extractor = DisturbanceExtractor(self.observer, tau_f)
        self.evaluator = ResidualEvaluator(evaluator, model.n_outputs)
        self.dt = self.observer.dt
        self.reset()

    @classmethod
    def from_config(
        cls, model: LinearModel, dt: float, config: DisturbanceEstimatorConfig
    ) -> ObserverDisturbanceEstimator:
        return cls(model, dt, config.evaluator, poles=config.poles, tau_f=config.tau_f)

    def reset(self) -> None:
        self.observer.reset()
        self.extractor.reset()
        self.evaluator.reset()
        self._k = 0
        self.detection: Detection | None = None

    def update(
        self, y: ArrayLike, u_prev: ArrayLike, known_prev: ArrayLike | None = None
    ) -> DisturbanceEstimate:
        m = self.observer.model
        y = floats(y, m.n_outputs, "y")
        u = floats(u_prev, m.n_inputs, "u_prev")
        w = floats(known_prev, m.n_known, "known_prev")
        if self._k == 0:  # C = I: start from the measured state, not a false alarm
            self.observer.reset(y)
        r = list(self.observer.step_floats(y, u, w))
        rf = list(self.extractor.step_floats(r))  # C = I: e = r
        detection = self.evaluator.evaluate_floats([abs(v) for v in r], self._k * self.dt)
        self.detection = detection
        self._k += 1
        return DisturbanceEstimate(rf, r, detection.fault, detection.isolated, detection.level)
