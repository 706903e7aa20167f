"""Sliding-mode controllers of chapter 4 (and the control laws (5.5)-(5.14) of chapter 5).

One control law serves every approach. For the design model  x' = A x + B u + F w + R f
(3.2), (5.1), a general linear surface with integral action

    s = S x_tilde + Lambda sigma,  sigma' = S x_tilde,  x_tilde = x - x_d    (4.2), (4.26), (4.27)

gives  s' = S A x + S B u + S F w + S R f - S xdot_d + Lambda S x_tilde, and asking for
s' = -k .* switch(s) gives, with G = S B (square, invertible),

    u = G^-1 [ S xdot_d - S A x - S F w - S Rf_hat - Lambda S x_tilde - k .* switch(s) ].

* ``S = I``, diagonal ``Lambda``: the MIMO surface (4.26); the law is (4.32)-(4.33)
  (``Rf_hat = 0``), (4.41)-(4.42) / (5.14) (``Rf_hat`` from an observer) and (5.7)-(5.8).
* ``S = [lambda, 1]``, ``Lambda = 0``, ``x = [position, velocity]``: the SISO surface
  s = x_tilde' + lambda x_tilde of (4.7) for a second-order plant; the law is (4.20)-(4.21).
  Note that (4.21) prints ``- k sgn(s)`` *outside* the 1/4.33, unlike (4.11) and (4.33),
  which put the gain inside b^-1 / B^-1. Here ``k`` is always the gain on s' (inside
  G^-1), so the printed k of (4.21)-(4.23) equals this module's k divided by G = 4.33.

The four controllers differ only in which gain ``k`` and which estimate ``Rf_hat`` they feed
the law each tick:

=====================  =========================================  ======================
controller             k                                          Rf_hat in u_eq
=====================  =========================================  ======================
``StandardSMC``        k_nom                                      0
``SwitchedGainSMC``    k_nom, k_fault while a fault is flagged    0        (4.22)-(4.23)
``Approach1SMC``       eta, |S Rf_hat| + eta while flagged        0        (4.37)-(4.38), (5.8)
``Approach2SMC``       k_nom                                      Rf_hat   (4.41)-(4.42), (5.14)
=====================  =========================================  ======================

Discrete time: every controller runs at a fixed sample time ``dt``; the continuous law is
evaluated at each sample and held over the interval (zero-order hold), and sigma is
integrated with the trapezoidal rule over the interval that just ended.

Units are those of the design model (ft, slug, lbf, rad, s for the submarine): ``s`` and
``k`` are in the units of S x and S x' respectively, ``Rf_hat`` in state-derivative units.

The tick runs on plain floats (``autopilot.small_linalg``): the matrices are designed
with numpy once, and each class's array methods wrap its ``*_floats`` method.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import lsq_linear

from autopilot.controller import (
    Array,
    Controller,
    ControlOutput,
    DisturbanceEstimate,
    DisturbanceObserver,
    InputLimits,
    Reference,
)
from autopilot.linear_model import LinearModel
from autopilot.small_linalg import matvec, rows

SwitchingKind = Literal["sign", "sat", "tanh"]
Reconfigure = Literal["on_detection", "always"]
BoolArray = NDArray[np.bool_]


# --------------------------------------------------------------------------- switching


def sgn(s: Array) -> Array:
    """Signum (4.12): +1, 0 or -1 element-wise (sgn(0) = 0)."""
    return np.sign(s)


def sat(s: Array, phi: Array | float) -> Array:
    """Saturation sat(s/Phi) (4.17): s/Phi inside the boundary layer |s| <= Phi, else +-1.

    (4.17) prints the middle branch as ``s``; continuity at |s| = Phi needs s/Phi.
    """
    return np.minimum(np.maximum(np.asarray(s, dtype=float) / phi, -1.0), 1.0)


def tanh_sat(s: Array, phi: Array | float) -> Array:
    """Smooth boundary layer tanh(s/Phi): a soft alternative to (4.17)."""
    return np.tanh(np.asarray(s, dtype=float) / phi)


@dataclass(frozen=True)
class Switching:
    """The corrective term's switching function, callable on s.

    ``phi`` (units of s, scalar or one per surface) is the boundary-layer width of (4.17);
    it must be positive. ``kind = "sign"`` ignores it.
    """

    kind: SwitchingKind = "sat"
    phi: Array | float = 1.0
    _phis: tuple[float, ...] = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        if self.kind not in ("sign", "sat", "tanh"):
            raise ValueError(f"switching kind must be 'sign', 'sat' or 'tanh', got {self.kind!r}")
        phi = np.array(self.phi, dtype=float)
        if phi.ndim > 1 or phi.size == 0 or not np.all(np.isfinite(phi)) or np.any(phi <= 0):
            raise ValueError(f"boundary layer phi must be positive and finite, got {self.phi}")
        phi.setflags(write=False)
        object.__setattr__(self, "phi", phi)
        object.__setattr__(self, "_phis", tuple(phi.ravel().tolist()))

    def __call__(self, s: Array) -> Array:
        if self.kind == "sign":
            return sgn(s)
        return (sat if self.kind == "sat" else tanh_sat)(s, self.phi)

    def floats(self, s: Sequence[float]) -> list[float]:
        """The same on plain floats: sgn (4.12), sat(s/Phi) (4.17) or tanh(s/Phi) per s_i."""
        if self.kind == "sign":
            return [float((v > 0.0) - (v < 0.0)) for v in s]
        phis = self._phis
        if len(phis) != len(s):
            phis = phis * len(s)
        if self.kind == "sat":
            return [min(max(v / p, -1.0), 1.0) for v, p in zip(s, phis, strict=True)]
        return [math.tanh(v / p) for v, p in zip(s, phis, strict=True)]


# --------------------------------------------------------------------------- surface


class SlidingSurface:
    """s = S x_tilde + Lambda sigma with sigma' = S x_tilde (4.2), (4.26), (4.27).

    ``S`` is m x n (m surfaces, n states), ``Lambda`` a non-negative diagonal m x m matrix
    (given as its diagonal). ``dt`` (s) is the sample time sigma is integrated with.
    """

    def __init__(self, S: Array, lambda_diag: Array, dt: float) -> None:
        S = np.atleast_2d(np.asarray(S, dtype=float))
        if S.ndim != 2 or S.size == 0 or not np.all(np.isfinite(S)):
            raise ValueError(f"surface matrix S must be a finite non-empty matrix, got {S}")
        if not dt > 0:
            raise ValueError(f"sample time must be positive, got {dt}")
        self.S = S
        self.dt = float(dt)
        self._s_rows = rows(S)
        self.set_lambda(lambda_diag)
        self.reset()

    def set_lambda(self, lambda_diag: Array | Sequence[float]) -> None:
        """The slopes Lambda (its diagonal, 1/s) from the next sample; sigma is kept."""
        lam = np.asarray(lambda_diag, dtype=float)
        if lam.shape != (self.S.shape[0],):
            raise ValueError(
                f"Lambda diagonal must have one entry per surface ({self.S.shape[0]}), "
                f"got shape {lam.shape}"
            )
        if not np.all(np.isfinite(lam)) or np.any(lam < 0):
            raise ValueError(f"Lambda diagonal must be non-negative, got {lam}")
        self.Lambda = np.diag(lam)
        self.lambda_diag = lam
        self._lam = lam.tolist()

    @property
    def n_surfaces(self) -> int:
        return self.S.shape[0]

    @property
    def n_states(self) -> int:
        return self.S.shape[1]

    @property
    def sigma(self) -> Array:
        """Integral of S x_tilde (units of S x times s)."""
        return np.array(self._sigma)

    def project(self, v: Sequence[float]) -> list[float]:
        """S v in plain floats."""
        return matvec(self._s_rows, v)

    def reset(self) -> None:
        self._sigma = [0.0] * self.n_surfaces
        self._prev: list[float] | None = None

    def input_gain(self, B: Array) -> Array:
        """G = S B, checked square and invertible (the law divides by it)."""
        G = self.S @ np.asarray(B, dtype=float)
        if G.shape[0] != G.shape[1]:
            raise ValueError(
                f"S B must be square (one surface per input): S is {self.S.shape}, "
                f"B is {np.shape(B)}, S B is {G.shape}"
            )
        if np.linalg.matrix_rank(G) < G.shape[0]:
            raise ValueError(f"S B is singular, the law cannot be solved for u: S B = {G}")
        return G

    def advance(
        self,
        x_tilde: Array,
        block_up: BoolArray | None = None,
        block_down: BoolArray | None = None,
    ) -> Array:
        """Integrate sigma over the interval that just ended and return s at this sample.

        The first call after ``reset`` integrates nothing (no interval has elapsed).
        Increments of sigma_j > 0 are dropped where ``block_up[j]``, < 0 where
        ``block_down[j]`` (conditional-integration anti-windup, decided by the caller).
        """
        return np.array(
            self.advance_floats(
                np.asarray(x_tilde, dtype=float).ravel().tolist(),
                None if block_up is None else np.asarray(block_up).tolist(),
                None if block_down is None else np.asarray(block_down).tolist(),
            )
        )

    def advance_floats(
        self,
        x_tilde: Sequence[float],
        block_up: Sequence[bool] | None = None,
        block_down: Sequence[bool] | None = None,
    ) -> list[float]:
        """``advance`` on plain floats: sigma += dt/2 (e_prev + e), e = S x_tilde (the
        trapezoidal rule), then s = e + Lambda sigma (4.26)."""
        e = self.project(x_tilde)
        if self._prev is not None:
            half = 0.5 * self.dt
            step = [half * (p + ei) for p, ei in zip(self._prev, e, strict=True)]
            for j, inc in enumerate(step):
                if (block_up is not None and block_up[j] and inc > 0) or (
                    block_down is not None and block_down[j] and inc < 0
                ):
                    step[j] = 0.0
            self._sigma = [sg + inc for sg, inc in zip(self._sigma, step, strict=True)]
        self._prev = e
        return [ei + li * sg for ei, li, sg in zip(e, self._lam, self._sigma, strict=True)]

    def hold_measured(self, x_tilde: Array, sigma: Array) -> Array:
        """Take sigma from a measurement instead of integrating it; return s.

        For plants where the integral of S x_tilde is itself measured (the
        submarine's depth and pitch errors are the integrals of its depth-rate and
        pitch-rate errors, (5.9)): no integration drift, and no windup to guard.
        """
        return np.array(
            self.hold_floats(
                np.asarray(x_tilde, dtype=float).ravel().tolist(),
                np.asarray(sigma, dtype=float).ravel().tolist(),
            )
        )

    def hold_floats(self, x_tilde: Sequence[float], sigma: Sequence[float]) -> list[float]:
        """``hold_measured`` on plain floats: s = S x_tilde + Lambda sigma."""
        e = self.project(x_tilde)
        self._sigma = list(sigma)
        self._prev = e
        return [ei + li * sg for ei, li, sg in zip(e, self._lam, self._sigma, strict=True)]


# --------------------------------------------------------------------------- the law


class SlidingModeLaw:
    """u = G^-1 [S xdot_d - S A x - S F w - S Rf_hat - Lambda S x_tilde - k .* switch(s)].

    The one law behind (4.10)-(4.11), (4.20)-(4.23), (4.32)-(4.33), (4.38), (4.41)-(4.42),
    (5.7)-(5.8) and (5.14); see the module docstring. ``model`` is the design model.
    """

    def __init__(self, model: LinearModel, surface: SlidingSurface) -> None:
        if surface.n_states != model.n_states:
            raise ValueError(
                f"surface S has {surface.n_states} columns, the model has {model.n_states} states"
            )
        self.model = model
        self.surface = surface
        self.G = surface.input_gain(model.B)
        self.G_inv = np.linalg.inv(self.G)
        self._LS = surface.Lambda @ surface.S
        S, m = surface.S, surface.n_surfaces
        # The law as one product: u = G^-1 [S, -S A, -S, -I, -I, -S F] applied to
        # [xdot_d, x, Rf_hat, integral term, k .* switch(s), w] (one call, not a dozen).
        self._stacked = rows(
            self.G_inv @ np.hstack([S, -S @ model.A, -S, -np.eye(m), -np.eye(m), -S @ model.F])
        )
        self._ls_rows = rows(self._LS)
        self._lam = surface.lambda_diag.tolist()
        self._has_known = model.n_known > 0
        # du/dsigma_j ~ -G^-1 Lambda e_j (windup_directions).
        self._windup = rows(-self.G_inv @ surface.Lambda)

    def command(
        self,
        x: Array,
        ref: Reference,
        known: Array | None,
        rf: Array,
        k: Array,
        switched: Array,
        sigma_rate: Array | None = None,
    ) -> Array:
        """The unclipped command for state ``x``, known input ``known`` (w), estimate ``rf``
        (Rf_hat, state-derivative units), gain ``k`` and switching value ``switched``.
        ``sigma_rate``: sigma' when sigma is measured (default S x_tilde, its definition)."""

        def flat(v: Array) -> list[float]:
            return np.asarray(v, dtype=float).ravel().tolist()

        return np.array(
            self.command_floats(
                flat(x),
                flat(ref.x_d),
                flat(ref.xdot_d),
                None if known is None else flat(known),
                flat(rf),
                flat(k),
                flat(switched),
                None if sigma_rate is None else flat(sigma_rate),
            )
        )

    def command_floats(
        self,
        x: list[float],
        x_d: list[float],
        xdot_d: list[float],
        known: list[float] | None,
        rf: list[float],
        k: list[float],
        switched: list[float],
        sigma_rate: list[float] | None = None,
    ) -> list[float]:
        """``command`` on plain float lists: u = G^-1 [S, -S A, -S, -I, -I, -S F] applied to
        [xdot_d, x, Rf_hat, Lambda S x_tilde (or Lambda sigma'), k .* switch(s), w]."""
        if sigma_rate is None:
            integral = matvec(self._ls_rows, [a - b for a, b in zip(x, x_d, strict=True)])
        else:
            integral = [lam * r for lam, r in zip(self._lam, sigma_rate, strict=True)]
        corrective = [ki * si for ki, si in zip(k, switched, strict=True)]
        w = known if known is not None and self._has_known else []
        return matvec(self._stacked, xdot_d + x + rf + integral + corrective + w)

    def windup_directions(self, saturation: Array) -> tuple[BoolArray, BoolArray]:
        """Which sigma increments would deepen the current saturation (anti-windup rule).

        ``saturation`` is +1 / -1 / 0 per input (above its upper limit / below its lower
        limit / inside). sigma_j enters u only through the corrective term, with direction
        du/dsigma_j ~ -G^-1 Lambda e_j (k >= 0 and every switching function is
        non-decreasing). An increase of sigma_j is blocked if it moves any saturated input
        further out of its range, a decrease likewise.
        """
        up, down = self.windup_floats(np.asarray(saturation, dtype=float).tolist())
        return np.array(up), np.array(down)

    def windup_floats(self, saturation: Sequence[float]) -> tuple[list[bool], list[bool]]:
        """``windup_directions`` on plain floats."""
        m = len(self._lam)
        up, down = [False] * m, [False] * m
        for sat_i, row in zip(saturation, self._windup, strict=True):
            if sat_i:
                for j, d in enumerate(row):
                    push = sat_i * d  # > 0: increasing sigma_j deepens input i
                    up[j] = up[j] or push > 0
                    down[j] = down[j] or push < 0
        return up, down


class Allocator:
    """Control allocation under saturation: u in the limits minimising |W G (u - u_wanted)|.

    G u is what the inputs do to s' (G = S B); when the law's u_wanted cannot be
    delivered, this keeps as much of the wanted s' as the actuators allow, in the
    proportions the weights W (one per surface) set, instead of clipping each
    input on its own (which, with a coupled G, trades one surface's control for
    another's). A bounded linear least-squares problem: solved exactly in closed
    form for two inputs (the submarine's planes, on the control loop's hot path),
    by scipy.optimize.lsq_linear otherwise. G, the limits and W are fixed, so the
    problem's matrices are formed once.
    """

    def __init__(self, G: Array, limits: InputLimits, weights: Array) -> None:
        self.limits = limits
        self._M = np.diag(weights) @ G
        Q = self._M.T @ self._M
        self._two = (
            (
                float(Q[0, 0]),
                float(Q[0, 1]),
                float(Q[1, 1]),
                limits.lower.tolist(),
                limits.upper.tolist(),
            )
            if G.shape == (2, 2)
            else None
        )

    def __call__(self, u_wanted: Array, held: Mapping[int, float] | None = None) -> Array:
        """The allocated inputs; ``held`` pins inputs at given values (a box of width 0):
        the others then minimise |W (G_free u_free - (G u_wanted - G_held u_held))|, the
        least-squares equivalent control on the free columns of G."""
        return np.array(self.allocate(np.asarray(u_wanted, dtype=float).tolist(), held))

    def allocate(
        self,
        u_wanted: list[float],
        held: Mapping[int, float] | None = None,
        box: tuple[list[float], list[float]] | None = None,
    ) -> list[float]:
        """``__call__`` on a list of floats (two inputs: all in floats); ``box``: the
        (lower, upper) limits in place of the configured ones (inputs of reduced
        effectiveness, ``SlidingModeController.set_effectiveness``)."""
        if self._two is not None:
            q00, q01, q11, lower, upper = self._two
            if box is not None:
                lower, upper = box
            lo, hi = lower, upper
            if held:
                lo, hi = list(lower), list(upper)
                for i, value in held.items():
                    lo[i] = hi[i] = min(max(value, lower[i]), upper[i])
            return _box_least_squares_2(q00, q01, q11, lo, hi, u_wanted)
        limits = self.limits if box is None else InputLimits(np.array(box[0]), np.array(box[1]))
        return self._allocate_lsq(np.array(u_wanted), held, limits).tolist()

    def _allocate_lsq(
        self, u_wanted: Array, held: Mapping[int, float] | None, limits: InputLimits
    ) -> Array:
        """The allocation by scipy.optimize.lsq_linear (more than two inputs)."""
        lo, hi = limits.lower, limits.upper
        if held:
            lo, hi = lo.copy(), hi.copy()
            for i, value in held.items():
                lo[i] = hi[i] = min(max(value, limits.lower[i]), limits.upper[i])
        M = self._M
        if held:  # lsq_linear wants lo < hi: solve on the free columns
            free = [i for i in range(M.shape[1]) if i not in held]
            u = np.array(lo)
            if free:
                rhs = M @ u_wanted - M[:, list(held)] @ u[list(held)]
                u[free] = lsq_linear(M[:, free], rhs, bounds=(lo[free], hi[free])).x
            return np.minimum(np.maximum(u, lo), hi)
        return limits.clip(lsq_linear(M, M @ u_wanted, bounds=(lo, hi)).x)


def _box_least_squares_2(
    q00: float, q01: float, q11: float, lo: list[float], hi: list[float], c: list[float]
) -> list[float]:
    """argmin (u - c)^T Q (u - c) over the box [lo, hi] in two dimensions (Q > 0, given by
    its entries; plain floats: this runs every saturated tick).

    Convex: the minimum is c itself when c is in the box, else on an edge; on the edge
    u_i = b the best u_j is c_j - Q_ij (b - c_i) / Q_jj, clipped to its range.
    """
    if lo[0] <= c[0] <= hi[0] and lo[1] <= c[1] <= hi[1]:
        return list(c)
    qjj = (q11, q00)
    best, best_cost = c, math.inf
    for i, j in ((0, 1), (1, 0)):
        for b in (lo[i], hi[i]):
            u = [0.0, 0.0]
            u[i] = b
            u[j] = min(max(c[j] - q01 * (b - c[i]) / qjj[i], lo[j]), hi[j])
            d0, d1 = u[0] - c[0], u[1] - c[1]
            cost = q00 * d0 * d0 + 2.0 * q01 * d0 * d1 + q11 * d1 * d1
            if cost < best_cost:
                best, best_cost = u, cost
    return best


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class SMCConfig:
    """Tunables of the sliding-mode controllers (loadable with hil.config.from_mapping).

    Vectors may be given as one number for every surface. The thesis prints no tuning for
    the MIMO example (3.28); the defaults are the project's (k = 1, sat, Phi = 0.05,
    Lambda = diag(10, 10)). The servo gains of section 4.2.1.2 (k_nom = 6, k_fault = 20)
    are in (4.21)'s printed units: here they are 6 x 4.33 and 20 x 4.33.

    lambda_diag  diagonal of Lambda (1/s), >= 0 (4.26)
    surface      rows of S; None for S = I (4.26); [[lambda, 1]] with lambda_diag = 0 for
                 the SISO surface (4.7)
    switching    "sign" (4.12), "sat" (4.17) or "tanh"
    phi          boundary-layer width (units of s), > 0
    k_nom        corrective gain (units of s'), >= 0: standard SMC, switched-gain nominal
                 (4.22), approach 2 (4.42)
    k_fault      switched-gain gain while a fault is flagged (4.23), >= 0
    eta          approach 1's nominal gain and margin (4.38), (5.8), > 0
    anti_windup  conditional integration of sigma while an input saturates
    reconfigure  approach 2: use Rf_hat only while a fault is flagged ("on_detection",
                 chapter 4) or every tick ("always", chapter 5's continuous use)
    allocation_weights  None: clip each input to its limits (the thesis); a weight per
                 surface: when the command leaves the limits, allocate the inputs by
                 weighted bounded least squares on s' (see ``allocate``)
    """

    lambda_diag: float | tuple[float, ...] = 10.0
    surface: tuple[tuple[float, ...], ...] | None = None
    switching: SwitchingKind = "sat"
    phi: float | tuple[float, ...] = 0.05
    k_nom: float | tuple[float, ...] = 1.0
    k_fault: float | tuple[float, ...] = 20.0
    eta: float | tuple[float, ...] = 0.1
    anti_windup: bool = True
    reconfigure: Reconfigure = "on_detection"
    allocation_weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name, strict in (
            ("lambda_diag", False),
            ("k_nom", False),
            ("k_fault", False),
            ("eta", True),
        ):
            v = np.asarray(getattr(self, name), dtype=float)
            bad = v <= 0 if strict else v < 0
            if v.ndim > 1 or v.size == 0 or not np.all(np.isfinite(v)) or np.any(bad):
                rule = "positive" if strict else "non-negative"
                raise ValueError(f"{name} must be {rule} and finite, got {getattr(self, name)}")
        if self.surface is not None and len({len(row) for row in self.surface}) != 1:
            raise ValueError(f"surface rows must all have the same length, got {self.surface}")
        if self.reconfigure not in ("on_detection", "always"):
            raise ValueError(
                f"reconfigure must be 'on_detection' or 'always', got {self.reconfigure!r}"
            )
        Switching(self.switching, self.phi)  # checks the kind and phi > 0


def per_surface(value: float | tuple[float, ...] | Array, m: int, name: str) -> Array:
    """``value`` as an m-vector: a scalar is repeated, a vector must have length m."""
    v = np.asarray(value, dtype=float)
    if v.ndim == 0:
        return np.full(m, float(v))
    if v.shape != (m,):
        raise ValueError(f"{name} must be a number or {m} numbers (one per surface), got {value}")
    return v


# --------------------------------------------------------------------------- controllers


@dataclass(frozen=True)
class GainSchedule:
    """What a controller uses this tick: gain k (m), estimate Rf_hat (n), fault flag.

    ``rf_in_ueq``: Rf_hat enters the equivalent control (approach 2); approach 1 uses it
    only in its gain.
    """

    k: list[float]
    rf: list[float]
    fault: bool
    rf_in_ueq: bool = True


class SlidingModeController(Controller):
    """Base of the sliding-mode controllers: surface, law, limits, anti-windup, telemetry.

    Subclasses only choose the gain and the disturbance estimate per tick (``_schedule``).
    ``model`` is the design model, ``dt`` the sample time (s), ``limits`` optional box
    limits on u; the returned command is clipped to them.

    Anti-windup (``config.anti_windup``): if the command of the interval that just ended
    was clipped, the sigma increments that would push a clipped input further out of its
    range are dropped (conditional integration, see ``SlidingModeLaw.windup_directions``).

    Telemetry per tick: ``s_i`` (sliding variables), ``k_i`` (gain in use), ``rf_i``
    (Rf_hat in use in the law or its gain, zero when none), ``fault`` (0/1), ``sat_i`` (1 if
    input i's unclipped command was outside its limits).
    """

    def __init__(
        self,
        model: LinearModel,
        dt: float,
        config: SMCConfig | None = None,
        limits: InputLimits | None = None,
    ) -> None:
        self.config = config or SMCConfig()
        self.model = model
        m = model.n_inputs
        S = np.eye(model.n_states) if self.config.surface is None else self.config.surface
        lam = per_surface(self.config.lambda_diag, np.atleast_2d(S).shape[0], "lambda_diag")
        self.surface = SlidingSurface(S, lam, dt)
        self.law = SlidingModeLaw(model, self.surface)
        self.dt = self.surface.dt
        self.switching = Switching(self.config.switching, per_surface(self.config.phi, m, "phi"))
        self.k_nom = per_surface(self.config.k_nom, m, "k_nom").tolist()
        self.k_fault = per_surface(self.config.k_fault, m, "k_fault").tolist()
        self.eta = per_surface(self.config.eta, m, "eta").tolist()
        if limits is not None and limits.lower.shape != (m,):
            raise ValueError(f"input limits must have {m} entries, got {limits.lower.shape}")
        self.limits = limits
        self._box = None if limits is None else (limits.lower.tolist(), limits.upper.tolist())
        w = self.config.allocation_weights
        self._allocator: Allocator | None = None
        if w is not None:
            weights = per_surface(w, m, "allocation_weights")
            if np.any(weights <= 0):
                raise ValueError(f"allocation_weights must be positive, got {w}")
            if limits is not None:
                self._allocator = Allocator(self.law.G, limits, weights)
        self._held_allocator = self._allocator
        if self._held_allocator is None and limits is not None:
            self._held_allocator = Allocator(self.law.G, limits, np.ones(m))
        self._telemetry_keys = tuple(
            f"{prefix}_{i}"
            for prefix, size in (("s", m), ("k", m), ("rf", model.n_states), ("sat", m))
            for i in range(size)
        )
        self.reset()

    @property
    def sigma(self) -> Array:
        """The surface integral sigma (see SlidingSurface)."""
        return self.surface.sigma

    @property
    def held_inputs(self) -> Mapping[int, float]:
        """The inputs held this tick (``hold_inputs``)."""
        return self._held

    def set_surface_lambda(self, lambda_diag: Sequence[float] | None) -> None:
        """The surface slopes Lambda of (4.26), (5.5) (diagonal, 1/s) from the next tick;
        None: the configured ones. The law (4.41), (5.14) is rebuilt on them (its
        Lambda S x_tilde term); sigma and the observer go on."""
        lam = self.config.lambda_diag if lambda_diag is None else tuple(lambda_diag)
        self.surface.set_lambda(per_surface(lam, self.surface.n_surfaces, "lambda_diag"))
        self.law = SlidingModeLaw(self.model, self.surface)

    def hold_inputs(self, held: Mapping[int, float]) -> None:
        """Inputs that are not commanded from the next tick on, at the value each holds
        (input index -> value, input units; empty: every input commanded).

        A jammed actuator's measured value, or the value one assumes of an actuator that
        stopped reporting. Its column of B then acts as a known input, B_j u_j, and the
        law is solved on the remaining columns: the equivalent control (4.41), (5.14) in
        the least-squares sense, with the allocation weights (unit weights when none are
        configured); the inputs in B_fault = B + Delta B (3.4) that have failed are no
        longer unknowns of the law but part of its known terms. The commanded value of a
        held input is the held value. Needs input limits.
        """
        if held and self._held_allocator is None:
            raise ValueError("holding inputs needs input limits (the allocation's box)")
        for i in held:
            if not 0 <= i < self.model.n_inputs:
                raise ValueError(f"no input {i}: the model has {self.model.n_inputs}")
        self._held = {int(i): float(v) for i, v in held.items()}

    def reset(self) -> None:
        self.surface.reset()
        self._residual_level: float | None = None
        self._u_prev = [0.0] * self.model.n_inputs
        self._known_prev: list[float] | None = None
        self._saturation = [0.0] * self.model.n_inputs
        self._started = False
        self._held: dict[int, float] = {}
        self._effectiveness: list[float] | None = None
        self._effective_box = self._box

    def previous_inputs(self, known: list[float] | None) -> tuple[list[float], list[float] | None]:
        """The command and known input applied over the interval that just ended (floats).

        Before the first command nothing was applied (u = 0); the known input (measured,
        exogenous) is taken as constant over that interval.
        """
        return self._u_prev, (self._known_prev if self._started else known)

    @abstractmethod
    def _schedule(self, x: list[float], known: list[float] | None) -> GainSchedule:
        """Gain, estimate and fault flag for this tick (x, known as float lists)."""

    def step(
        self,
        x: Array,
        ref: Reference,
        known: Array | None = None,
        *,
        measured_integral: tuple[Array, Array] | None = None,
    ) -> ControlOutput:
        """One tick. ``measured_integral`` = (sigma, sigma'): use a measured integral
        of S x_tilde instead of integrating it (see SlidingSurface.hold_measured)."""
        x, ref, known = self._checked(x, ref, known)
        integral = None
        if measured_integral is not None:
            sigma, sigma_rate = (np.asarray(v, dtype=float).ravel() for v in measured_integral)
            integral = (sigma.tolist(), sigma_rate.tolist())
        return self.step_floats(
            x.tolist(),
            ref.x_d.tolist(),
            ref.xdot_d.tolist(),
            None if known is None else known.tolist(),
            measured_integral=integral,
        )

    def step_floats(
        self,
        x: list[float],
        x_d: list[float],
        xdot_d: list[float],
        known: list[float] | None = None,
        *,
        measured_integral: tuple[list[float], list[float]] | None = None,
    ) -> ControlOutput:
        """``step`` on checked float lists (x, x_d, xdot_d: n states; known: the model's
        known inputs or None), the law (5.14) and its allocation in plain floats."""
        plan = self._schedule(x, known)
        x_tilde = [a - b for a, b in zip(x, x_d, strict=True)]
        if measured_integral is None:
            block_up, block_down = (
                self.law.windup_floats(self._saturation)
                if self.config.anti_windup
                else (None, None)
            )
            s = self.surface.advance_floats(x_tilde, block_up, block_down)
            sigma_rate = None
        else:
            s = self.surface.hold_floats(x_tilde, measured_integral[0])
            sigma_rate = measured_integral[1]
        rf = plan.rf if plan.rf_in_ueq else self._no_rf()
        u = self.law.command_floats(
            x, x_d, xdot_d, known, rf, plan.k, self.switching.floats(s), sigma_rate
        )
        effect = self._effectiveness
        if self._box is not None:
            box = self._box if effect is None else self._effective_box
            lower, upper = box
            clipped = [min(max(v, lo), hi) for v, lo, hi in zip(u, lower, upper, strict=True)]
            # +1 above, -1 below its range
            self._saturation = [float((v > c) - (v < c)) for v, c in zip(u, clipped, strict=True)]
            allocation_box = None if effect is None else box
            if self._held and self._held_allocator is not None:  # set whenever held
                held = self._held
                if effect is not None:  # the held angles as effective inputs
                    held = {i: effect[i] * v for i, v in held.items()}
                for i in held:
                    self._saturation[i] = 0.0  # pinned, not saturated
                clipped = self._held_allocator.allocate(u, held, allocation_box)
            elif self._allocator is not None and any(self._saturation):
                clipped = self._allocator.allocate(u, box=allocation_box)
            u = clipped
        self._u_prev, self._known_prev, self._started = u, known, True
        if effect is not None:  # effective inputs -> the actuators' commands
            u = [v / e for v, e in zip(u, effect, strict=True)]
        return ControlOutput(u=np.array(u), telemetry=self._telemetry(s, plan))

    def set_effectiveness(self, factors: Sequence[float] | None) -> None:
        """Each input's known effectiveness in (0, 1] from the next tick (None: all 1).

        The loss of effectiveness of (3.4)-(3.5) made known: B_fault = B diag(factors),
        Delta B = B (diag(factors) - I). The law (5.14) and its allocation work on the
        effective inputs v = factors .* u, what the design model's columns of B
        deliver, within the limits scaled by the factors (an input at half its
        effectiveness delivers half its range); the command is v / factors. The
        observer's previous input (5.2)-(5.4) is v, so a loss it is told of is no longer
        extracted as a disturbance Rf."""
        if factors is None:
            self._effectiveness = None
            return
        effect = [float(f) for f in factors]
        if len(effect) != self.model.n_inputs or not all(0.0 < f <= 1.0 for f in effect):
            raise ValueError(
                f"effectiveness must be {self.model.n_inputs} factors in (0, 1], got {factors!r}"
            )
        self._effectiveness = effect
        if self._box is not None:
            lower, upper = self._box
            self._effective_box = (
                [lo * f for lo, f in zip(lower, effect, strict=True)],
                [hi * f for hi, f in zip(upper, effect, strict=True)],
            )

    def _checked(
        self, x: Array, ref: Reference, known: Array | None
    ) -> tuple[Array, Reference, Array | None]:
        n, p = self.model.n_states, self.model.n_known
        x = np.asarray(x, dtype=float)
        ref = Reference(np.asarray(ref.x_d, dtype=float), np.asarray(ref.xdot_d, dtype=float))
        for name, v in (("state x", x), ("reference x_d", ref.x_d), ("xdot_d", ref.xdot_d)):
            if v.shape != (n,):
                raise ValueError(f"{name} must have shape ({n},), got {v.shape}")
        if p == 0:
            if known is not None and np.size(known) != 0:
                raise ValueError(f"the design model has no known inputs, got known = {known}")
            return x, ref, None
        if known is None or np.shape(known) != (p,):
            raise ValueError(f"known input must have shape ({p},), got {known}")
        return x, ref, np.asarray(known, dtype=float)

    def _telemetry(self, s: list[float], plan: GainSchedule) -> dict[str, float]:
        values = s + plan.k + plan.rf + [abs(v) for v in self._saturation]
        out = dict(zip(self._telemetry_keys, values, strict=True))
        out["fault"] = float(plan.fault)
        if self._residual_level is not None:  # fed by an observer: residual / threshold
            out["residual"] = self._residual_level
        return out

    def _no_rf(self) -> list[float]:
        return [0.0] * self.model.n_states

    def _estimate(
        self, observer: DisturbanceObserver, x: list[float], known: list[float] | None
    ) -> tuple[DisturbanceEstimate, list[float]]:
        """observer.update with the previous interval's inputs; Rf checked to be an n-vector."""
        est = observer.update(x, *self.previous_inputs(known))
        self._residual_level = float(est.level)
        n, rf = self.model.n_states, est.Rf
        shape = (len(rf),) if type(rf) is list else np.shape(rf)
        if shape != (n,):
            raise ValueError(f"observer returned Rf of shape {shape}, expected ({n},)")
        return est, rf if type(rf) is list else np.asarray(rf, dtype=float).tolist()


class StandardSMC(SlidingModeController):
    """Standard SMC (4.10)-(4.11), MIMO (4.32)-(4.33): fixed gain k_nom, no estimate."""

    def _schedule(self, x: list[float], known: list[float] | None) -> GainSchedule:
        return GainSchedule(self.k_nom, self._no_rf(), False)


#: A fault detector: a DisturbanceObserver (its ``detected`` is used) or a callable with the
#: same arguments as DisturbanceObserver.update returning the verdict.
FaultDetector = DisturbanceObserver | Callable[[Array, Array, Array | None], bool]


class SwitchedGainSMC(SlidingModeController):
    """Switched-gain SMC (4.22)-(4.23): k_nom, or k_fault while the detector flags a fault.

    ``detector`` is any object with the DisturbanceObserver interface (updated first every
    tick; its ``detected`` is the verdict) or a plain callable taking the same arguments.
    """

    def __init__(
        self,
        model: LinearModel,
        dt: float,
        detector: FaultDetector,
        config: SMCConfig | None = None,
        limits: InputLimits | None = None,
    ) -> None:
        if not (hasattr(detector, "update") or callable(detector)):
            raise ValueError(
                f"detector must be a DisturbanceObserver or a callable, got {detector!r}"
            )
        self.detector = detector
        super().__init__(model, dt, config, limits)

    def reset(self) -> None:
        super().reset()
        if hasattr(self.detector, "update"):
            self.detector.reset()

    def _schedule(self, x: list[float], known: list[float] | None) -> GainSchedule:
        inputs = self.previous_inputs(known)
        if hasattr(self.detector, "update"):
            fault = bool(self.detector.update(x, *inputs).detected)
        else:
            fault = bool(self.detector(x, *inputs))
        return GainSchedule(self.k_fault if fault else self.k_nom, self._no_rf(), fault)


class _ObserverSMC(SlidingModeController):
    """A sliding-mode controller fed by a DisturbanceObserver (updated first every tick)."""

    def __init__(
        self,
        model: LinearModel,
        dt: float,
        observer: DisturbanceObserver,
        config: SMCConfig | None = None,
        limits: InputLimits | None = None,
    ) -> None:
        self.observer = observer
        super().__init__(model, dt, config, limits)

    def reset(self) -> None:
        super().reset()
        self.observer.reset()


class Approach1SMC(_ObserverSMC):
    """Approach 1 (4.37)-(4.38), (5.8): k = eta, or |S Rf_hat| + eta (element-wise) while a
    fault/disturbance is flagged; Rf_hat stays out of the equivalent control.

    (4.38) prints k_fault = Rf + eta; a gain must be non-negative and (4.35)-(4.36) bound it
    by the size of the uncertainty, hence the absolute value, taken of S Rf_hat (its effect
    on s'; S = I in the thesis).
    """

    def _schedule(self, x: list[float], known: list[float] | None) -> GainSchedule:
        est, rf = self._estimate(self.observer, x, known)
        if not est.detected:
            return GainSchedule(self.eta, self._no_rf(), False)
        k = [abs(v) + e for v, e in zip(self.surface.project(rf), self.eta, strict=True)]
        return GainSchedule(k, rf, True, rf_in_ueq=False)


class Approach2SMC(_ObserverSMC):
    """Approach 2 (4.41)-(4.42), (5.14): Rf_hat in the equivalent control, small gain k_nom.

    ``config.reconfigure = "on_detection"`` uses Rf_hat only while the observer flags a
    fault (chapter 4); ``"always"`` every tick (chapter 5 uses the estimate continuously).
    """

    def _schedule(self, x: list[float], known: list[float] | None) -> GainSchedule:
        est, rf = self._estimate(self.observer, x, known)
        use = bool(est.detected) or self.config.reconfigure == "always"
        return GainSchedule(self.k_nom, rf if use else self._no_rf(), bool(est.detected))
