"""Chapter 3 case studies: observer-based fault detection on the pneumatic servo (3.20)-(3.27),
Fig 3.6, and fault detection and isolation on the MIMO example (3.28)-(3.32), Fig 3.7.

Also the shared machinery of the chapter 3 and 4 reproductions (chapter 4 builds on this
module as the thesis's chapter 4 builds on chapter 3): the plants, the fault windows, an
exact sampled-data simulation with the fault switching the plant matrices, seeded sensor
noise, the residual replay and the threshold calibration.

Choices the thesis leaves open (each is repeated in docs/results.md next to its result):

* Sample time ``DT = 1 ms`` for plant, observers and controllers; the plant runs its exact
  ZOH discretisation (autopilot.linear_model.discretise), the nominal or the faulty one.
* Sensor noise: every measured state carries white Gaussian noise of ``NOISE_STD = 1e-5``
  (units of the state), about the quantisation noise of a 16-bit converter over +-1
  (LSB/sqrt(12) = 8.8e-6), drawn from numpy Generators with fixed seeds.
* Thresholds (3.19): ``MARGIN`` = 2 times the largest (low-passed, see the evaluator
  configs) residual of a fault-free calibration run that uses another noise seed.
* Servo: x = [position, velocity] in the companion form of (4.18)/(3.23), A = [[0, 1],
  [-4.33, -3.13]], B = [0, 4.33]. The unity-gain loop (3.23) makes the position
  commensurable with its input, the inner-loop voltage W of Fig 3.5, so position is in V
  (potentiometer volts) and velocity in V/s. The observer measures y = position (x1): the
  servo's feedback potentiometer (Fig 3.4) measures position and (3.23)'s output is position;
  (3.24)'s y = x2 does not realise (3.23) (see the check rows). Input u = 1 V sine at 1 Hz.
  Fault: all three coefficients 4.33, 3.13, 4.33 scaled by 1.1 from 2 s to 4 s.
* MIMO: the closed loop is chapter 4's standard SMC (4.32)-(4.33) with the settings of
  ``MIMO_SMC`` tracking x_d = [sin(pi t), cos(pi t)] from x(0) = x_d(0). Observer poles:
  A - L = -20.5 I (``MIMO_POLES``): the decay rate of the stable A - L of (4.39) (real part
  -20.5) without its 174 rad/s oscillation, as fast as the faulty plant's unstable mode
  (19.65 1/s); with C = I it decouples the residual components, so component i sees only
  row i of the fault, which is what isolation asks for.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal import ss2tf

from autopilot.controller import (
    Array,
    Controller,
    ControlOutput,
    DisturbanceEstimate,
    DisturbanceObserver,
    Reference,
)
from autopilot.linear_model import LinearModel, discretise, is_observable
from autopilot.observers import (
    LuenbergerObserver,
    ObserverDisturbanceEstimator,
    ResidualEvaluator,
    ResidualEvaluatorConfig,
    place_observer_gain,
)
from autopilot.smc import SMCConfig, StandardSMC
from tools.metrics import detection_delay, false_alarms, max_abs
from tools.reproduce.report import Row, check_row, new_figure, save_figure

DT = 1e-3  # s
NOISE_STD = 1e-5  # units of the measured state
MARGIN = 2.0  # threshold over the largest fault-free residual level
CALIBRATION_SEED = 11  # noise of the fault-free run the thresholds come from
RUN_SEED = 3  # noise of the reported runs

# --------------------------------------------------------------------------- servo data

SERVO_GAIN = 4.33  # 1/s^2, (3.23), (4.18)
SERVO_DAMPING = 3.13  # 1/s
SERVO_FAULT_SCALE = 1.1  # "system parameters changed to 10 per cent greater values"
SERVO_WINDOW = (2.0, 4.0)  # s
SERVO_T_END = 6.0  # s
SERVO_POLES = (-14.0, -100.0)  # 1/s, (3.26) read as stable poles
KE_PRINTED = (17.13, 50.7131)  # (3.27)
POSITION = ((1.0, 0.0),)  # y = x1, the output the observer measures here
VELOCITY = ((0.0, 1.0),)  # y = x2 of (3.24)
SERVO_INPUT_V = 1.0  # amplitude of the chapter 3 input sine (V)
SERVO_INPUT_HZ = 1.0
SERVO_EVALUATOR = ResidualEvaluatorConfig(
    thresholds=1.0,  # placeholder: replaced by the calibrated threshold
    on_samples=5,
    off_samples=50,
    # |r| of a sinusoidal fault residual drops to zero twice per input period: 0.2 s holds
    # the level over those zeros (its ripple at 2 x 1 Hz is attenuated ~2.7 times).
    tau_lp=0.2,
)

# --------------------------------------------------------------------------- MIMO data

MIMO_A = ((-2.0, 0.1), (2.0, 3.0))  # (3.28)
MIMO_A_FAULT = ((6.0, 10.0), (20.0, 5.0))  # (3.29)
MIMO_B = ((5.0, 0.0), (0.0, 1.0))
MIMO_EIG_PRINTED = (-2.0397, 3.0397)  # (3.30)
MIMO_EIG_FAULT_PRINTED = (19.6510, -8.6510)  # (3.31)
L_PRINTED_332 = ((21.0, 32.1), (1692.0, 21.0))  # (3.32)
L_PRINTED_439 = ((21.0, -17.9), (1692.0, 21.0))  # the L inside (4.39)
MIMO_WINDOW = (1.25, 1.75)  # s
MIMO_T_END = 3.0  # s
MIMO_POLES = (-20.5, -20.5)  # 1/s, eigenvalues of A - L
MIMO_TRAJECTORY_HZ = 0.5
#: Shared by the three chapter 4 controllers: Lambda = 10 I (1/s), sat with Phi = 0.05,
#: k_nom = eta = 1 (so all three act identically on the nominal plant).
MIMO_SMC = SMCConfig(lambda_diag=10.0, switching="sat", phi=0.05, k_nom=1.0, eta=1.0)
MIMO_EVALUATOR = ResidualEvaluatorConfig(
    thresholds=(1.0, 1.0),  # placeholder: replaced by the calibrated thresholds
    on_samples=5,
    off_samples=50,
)


def servo_model(
    scale: float = 1.0, output: tuple[tuple[float, ...], ...] = POSITION
) -> LinearModel:
    """The servo (4.18) in companion form, x = [position (V), velocity (V/s)], u in V.

    ``scale`` multiplies all three coefficients 4.33, 3.13, 4.33 (the 10 % fault: 1.1).
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"coefficient scale must be a positive number, got {scale}")
    return LinearModel(
        A=[[0.0, 1.0], [-SERVO_GAIN * scale, -SERVO_DAMPING * scale]],
        B=[[0.0], [SERVO_GAIN * scale]],
        C=output,
    )


def mimo_model(faulty: bool = False) -> LinearModel:
    """(3.28), or (3.29) with ``faulty``; C = I (dimensionless example)."""
    return LinearModel(A=MIMO_A_FAULT if faulty else MIMO_A, B=MIMO_B)


def mimo_reference(t: float) -> Reference:
    """x_d = [sin(w t), cos(w t)], w = 2 pi 0.5 rad/s (Fig 4.9 gives no numbers)."""
    w = 2.0 * np.pi * MIMO_TRAJECTORY_HZ
    return Reference(
        x_d=np.array([np.sin(w * t), np.cos(w * t)]),
        xdot_d=np.array([w * np.cos(w * t), -w * np.sin(w * t)]),
    )


# --------------------------------------------------------------------------- simulation


@dataclass(frozen=True)
class Scenario:
    """A plant that runs ``faulty`` inside ``window`` (s, [start, end)) and ``nominal`` outside.

    Times t_k = k dt; the interval [t_k, t_k+1) uses the faulty matrices when t_k is inside
    the window. Every measured state carries N(0, noise_std^2) noise from ``seed``.
    """

    nominal: LinearModel
    faulty: LinearModel
    window: tuple[float, float] | None
    t_end: float
    x0: tuple[float, ...]
    dt: float = DT
    noise_std: float = NOISE_STD
    seed: int = RUN_SEED

    def __post_init__(self) -> None:
        if self.nominal.A.shape != self.faulty.A.shape or (
            self.nominal.B.shape != self.faulty.B.shape
        ):
            raise ValueError("nominal and faulty plants must have the same dimensions")
        if not (self.dt > 0 and self.t_end > self.dt):
            raise ValueError(f"need t_end > dt > 0, got t_end={self.t_end}, dt={self.dt}")
        if self.window is not None and not 0.0 <= self.window[0] < self.window[1]:
            raise ValueError(f"fault window must be 0 <= start < end, got {self.window}")
        if len(self.x0) != self.nominal.n_states:
            raise ValueError(f"x0 must have {self.nominal.n_states} entries, got {self.x0}")
        if not self.noise_std >= 0:
            raise ValueError(f"noise_std must be >= 0, got {self.noise_std}")

    @property
    def steps(self) -> int:
        return round(self.t_end / self.dt)

    def fault_free(self, seed: int = CALIBRATION_SEED) -> Scenario:
        """The same plant with no fault and another noise seed (threshold calibration)."""
        return dataclasses.replace(self, window=None, seed=seed)


@dataclass(frozen=True)
class Trace:
    """One run: at each tick t_k the true state ``x``, the measurement ``y`` (x + noise), the
    command ``u`` held over [t_k, t_k+1) and the controller's telemetry."""

    t: Array
    x: Array
    y: Array
    u: Array
    fault: Array
    telemetry: dict[str, Array]


Step = Callable[[float, Array], ControlOutput]


def simulate(scenario: Scenario, step: Step) -> Trace:
    """Run ``step(t, y) -> ControlOutput`` against the exact ZOH plant of ``scenario``."""
    sc = scenario
    plants = (discretise(sc.nominal, sc.dt), discretise(sc.faulty, sc.dt))
    n, m, N = sc.nominal.n_states, sc.nominal.n_inputs, sc.steps
    t = np.arange(N) * sc.dt
    fault = np.zeros(N, dtype=bool)
    if sc.window is not None:
        fault[round(sc.window[0] / sc.dt) : round(sc.window[1] / sc.dt)] = True
    noise = np.random.default_rng(sc.seed).normal(0.0, sc.noise_std, (N, n))
    xs, us = np.empty((N, n)), np.empty((N, m))
    telemetry: dict[str, list[float]] = {}
    x = np.asarray(sc.x0, dtype=float)
    for k in range(N):
        out = step(float(t[k]), x + noise[k])
        xs[k], us[k] = x, out.u
        for key, v in out.telemetry.items():
            telemetry.setdefault(key, []).append(v)
        p = plants[int(fault[k])]
        x = p.Ad @ x + p.Bd @ out.u
    return Trace(
        t=t,
        x=xs,
        y=xs + noise,
        u=us,
        fault=fault,
        telemetry={k: np.asarray(v) for k, v in telemetry.items()},
    )


def open_loop(signal: Callable[[float], float]) -> Step:
    """A step function applying the scalar input ``signal(t)`` whatever is measured."""
    return lambda t, _y: ControlOutput(u=np.array([signal(t)]))


def tracking(controller: Controller, reference: Callable[[float], Reference]) -> Step:
    """A step function running ``controller`` on the measured state against ``reference``."""
    return lambda t, y: controller.step(y, reference(t))


# --------------------------------------------------------------------------- detection


class ResidualDetector(DisturbanceObserver):
    """Luenberger observer (3.6)-(3.7) on y = C x and threshold logic (3.19): a fault detector.

    ``update(x, u_prev)`` takes the measured state vector (what a controller is given) and
    monitors only the output y = C x of ``model``; it returns the residual r = y - C xhat
    (units of y), the verdict, and Rf = 0 (this detector extracts nothing). The observer
    starts at x = 0 (the servo starts at rest); ticks are t_k = k dt from reset.
    """

    def __init__(
        self, model: LinearModel, L: ArrayLike, dt: float, evaluator: ResidualEvaluatorConfig
    ) -> None:
        self.model = model
        self.observer = LuenbergerObserver(model, L, dt)
        self.evaluator = ResidualEvaluator(evaluator, model.n_outputs)
        self.dt = self.observer.dt
        self.reset()

    def reset(self) -> None:
        self.observer.reset()
        self.evaluator.reset()
        self._k = 0

    def update(
        self, y: Array, u_prev: Array, known_prev: Array | None = None
    ) -> DisturbanceEstimate:
        r = self.observer.update(self.model.C @ np.asarray(y, dtype=float), u_prev, known_prev)
        detection = self.evaluator.update(r, self._k * self.dt)
        self._k += 1
        return DisturbanceEstimate(
            Rf=np.zeros(self.model.n_states),
            residual=r,
            detected=detection.fault,
            isolated=detection.isolated,
        )


@dataclass(frozen=True)
class Monitoring:
    """A detector replayed over a trace: residual (N x p), fault flag (N) and isolation
    flags (N x p) at every tick."""

    residual: Array
    detected: Array
    isolated: Array


def replay(detector: DisturbanceObserver, trace: Trace) -> Monitoring:
    """Feed ``detector`` the trace's measurements and the inputs held before each tick, exactly
    as a controller does (zero input before the first command)."""
    detector.reset()
    res, det, iso = [], [], []
    u_prev = np.zeros(trace.u.shape[1])
    for y, u in zip(trace.y, trace.u, strict=True):
        est = detector.update(y, u_prev)
        res.append(est.residual)
        det.append(est.detected)
        iso.append(est.isolated)
        u_prev = u
    return Monitoring(
        residual=np.asarray(res),
        detected=np.asarray(det, dtype=bool),
        isolated=np.asarray(iso, dtype=bool),
    )


def residual_levels(residual: Array, t: Array, config: ResidualEvaluatorConfig) -> Array:
    """The evaluator's statistic |r_i| (low-passed as ``config`` says) per component, N x p."""
    unit = dataclasses.replace(config, thresholds=1.0)
    levels = np.empty_like(residual)
    for i in range(residual.shape[1]):
        ev = ResidualEvaluator(unit, 1)
        levels[:, i] = [
            ev.update(r[i : i + 1], tk).level for r, tk in zip(residual, t, strict=True)
        ]
    return levels


def calibrated(
    config: ResidualEvaluatorConfig, fault_free_residual: Array, t: Array
) -> ResidualEvaluatorConfig:
    """``config`` with thresholds MARGIN x the largest fault-free level: one per component
    when ``config`` has a tuple of thresholds, else one for the (single-output) residual."""
    peaks = MARGIN * np.max(residual_levels(fault_free_residual, t, config), axis=0)
    if isinstance(config.thresholds, tuple):
        return dataclasses.replace(config, thresholds=tuple(float(p) for p in peaks))
    if peaks.size != 1:
        raise ValueError("a scalar threshold is calibrated on a single-output residual only")
    return dataclasses.replace(config, thresholds=float(peaks[0]))


def detection_metrics(t: Array, flag: Array, window: tuple[float, float]) -> dict[str, float]:
    """Delay to detection after the fault starts, to clearing after it ends (s), share of the
    fault window flagged (%), and rising edges outside the window."""
    t0, t1 = window
    inside = (t >= t0) & (t < t1)
    return {
        "detection_delay_s": detection_delay(t, flag, t0),
        "clear_delay_s": detection_delay(t, ~flag, t1),
        "flagged_in_fault_pct": float(100.0 * np.mean(flag[inside])),
        "false_alarms": false_alarms(t, flag, [window]),
    }


# --------------------------------------------------------------------------- check rows


def _sorted_eig(M: ArrayLike) -> Array:
    return np.sort_complex(np.linalg.eigvals(np.asarray(M, dtype=float)))


def eig_text(values: ArrayLike) -> str:
    """Eigenvalues as text, a conjugate pair as 're +- im i' (4 significant digits)."""
    v = np.sort_complex(np.asarray(values, dtype=complex))
    if np.all(np.abs(v.imag) < 1e-12):
        return ", ".join(f"{x.real:.6g}" for x in v)
    pair = v[v.imag > 0]
    return ", ".join(f"{z.real:.4g} +- {z.imag:.4g}i" for z in pair)


def eig_check(
    case: str, check: str, printed: str, M: ArrayLike, agrees: bool, note: str = ""
) -> Row:
    """A check row on the eigenvalues of M, with ``computed_re``/``computed_im`` lists."""
    lam = _sorted_eig(M)
    row = check_row(case, check, printed, eig_text(lam), agrees, note)
    row["computed_re"] = [float(z.real) for z in lam]
    row["computed_im"] = [float(z.imag) for z in lam]
    return row


def stability(M: ArrayLike) -> str:
    """'stable' if every eigenvalue of M has negative real part, else 'unstable'."""
    return "stable" if np.all(_sorted_eig(M).real < 0) else "unstable"


def _matches(values: ArrayLike, printed: ArrayLike, tol: float) -> bool:
    """Same multiset of numbers (sorted) to within ``tol``."""
    a = np.sort_complex(np.asarray(values, dtype=complex))
    b = np.sort_complex(np.asarray(printed, dtype=complex))
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= tol))


def _tf_text(num: Array, den: Array) -> str:
    def poly(c: Array) -> str:
        c = np.trim_zeros(np.where(np.abs(c) < 1e-9, 0.0, c), "f")
        d = len(c) - 1
        power = {0: "", 1: " s"}
        terms = [
            (("" if v == 1 and d - i else f"{v:.4g}") + power.get(d - i, f" s^{d - i}")).strip()
            for i, v in enumerate(c)
            if v
        ]
        return " + ".join(terms).replace("+ -", "- ")

    return f"({poly(num)}) / ({poly(den)})"


def servo_checks() -> list[Row]:
    """Printed numbers of (3.21)-(3.27) against what their own equations give."""
    case = "pneumatic_servo"
    cubic = np.roots([1.0, 181.0, 561.0, 770.0])
    fast = cubic[np.argmax(np.abs(cubic))]
    pair = np.real(np.poly(cubic[np.abs(cubic) < np.abs(fast)]))
    A = servo_model().A
    C_x1, C_x2 = np.array(POSITION), np.array(VELOCITY)
    num, den = ss2tf(A, np.array([[0.0], [-SERVO_GAIN]]), C_x2, np.zeros((1, 1)))
    printed_num = np.array([0.0, 0.0, SERVO_GAIN])
    Ke = np.array(KE_PRINTED).reshape(2, 1)
    L_x2 = place_observer_gain(A, C_x2, SERVO_POLES)

    def rank(C: Array) -> int:
        return int(np.linalg.matrix_rank(np.vstack([C, C @ A])))

    def places_poles(M: Array) -> bool:
        return _matches(_sorted_eig(M), SERVO_POLES, 1e-3)

    return [
        check_row(
            case,
            "(3.22): dominant poles of (3.21)",
            "s^2 + 3.13 s + 4.33",
            f"s^2 + {pair[1]:.4f} s + {pair[2]:.4f}",
            _matches(pair[1:], (SERVO_DAMPING, SERVO_GAIN), 5e-3),
            f"third pole at {fast.real:.2f} 1/s neglected",
        ),
        check_row(
            case,
            "(3.22): numerator",
            770.0,
            float(770.0 / abs(fast)),
            bool(np.isclose(770.0 / abs(fast), 770.0)),
            f"770 / {abs(fast):.2f} = {770.0 / abs(fast):.3g}: (3.21) reduces to (3.23) "
            "with no attenuation",
        ),
        check_row(
            case,
            "(3.24) realises (3.23)",
            "(4.33) / (s^2 + 3.13 s + 4.33)",
            _tf_text(num[0], den),
            bool(np.allclose(num[0], printed_num, atol=1e-9)),
            "B = [0, -4.33], y = x2 gives -s x (3.23); B = [0, 4.33], y = x1 realises it",
        ),
        check_row(
            case,
            "(3.25): rank [C; CA], y = x2",
            2,
            rank(C_x2),
            rank(C_x2) == 2,
            f"{rank(C_x1)} for y = x1 (used here)",
        ),
        check_row(
            case,
            "(3.27): Ke for poles -14, -100, y = x2",
            list(KE_PRINTED),
            [float(v) for v in L_x2.ravel()],
            bool(np.allclose(L_x2.ravel(), KE_PRINTED, atol=1e-3)),
            "pole placement on (3.24)",
        ),
        eig_check(
            case,
            "eig(A - Ke C), printed Ke, y = x2",
            "-14, -100",
            A - Ke @ C_x2,
            places_poles(A - Ke @ C_x2),
            stability(A - Ke @ C_x2),
        ),
        eig_check(
            case,
            "eig(A - Ke C), printed Ke, y = x1",
            "-14, -100",
            A - Ke @ C_x1,
            places_poles(A - Ke @ C_x1),
            stability(A - Ke @ C_x1),
        ),
        eig_check(
            case,
            "eig(A - L C), placed L, y = x2",
            "-14, -100",
            A - L_x2 @ C_x2,
            places_poles(A - L_x2 @ C_x2),
        ),
    ]


def mimo_checks() -> list[Row]:
    """(3.30), (3.31), observability from each output, and A - L for (3.32)'s and (4.39)'s L."""
    case = "mimo"
    A, Af = np.array(MIMO_A), np.array(MIMO_A_FAULT)
    rows = [
        eig_check(
            case,
            "(3.30): eig A (3.28)",
            eig_text(MIMO_EIG_PRINTED),
            A,
            _matches(_sorted_eig(A), MIMO_EIG_PRINTED, 1e-4),
        ),
        eig_check(
            case,
            "(3.31): eig A_fault (3.29)",
            eig_text(MIMO_EIG_FAULT_PRINTED),
            Af,
            _matches(_sorted_eig(Af), MIMO_EIG_FAULT_PRINTED, 1e-4),
        ),
    ]
    both = all(is_observable(A, np.eye(2)[i : i + 1]) for i in range(2))
    rows.append(check_row(case, "observable from each output alone", True, both, both))
    for name, L in (("(3.32)", L_PRINTED_332), ("(4.39)", L_PRINTED_439)):
        M = A - np.array(L)
        rows.append(
            eig_check(
                case,
                f"eig(A - L), L of {name}",
                "stable (a faster observer)",
                M,
                stability(M) == "stable",
                stability(M),
            )
        )
    return rows


# --------------------------------------------------------------------------- the cases


def servo_scenario(seed: int = RUN_SEED) -> Scenario:
    """The servo at rest at t = 0 with the 10 % fault from 2 s to 4 s."""
    return Scenario(
        nominal=servo_model(),
        faulty=servo_model(SERVO_FAULT_SCALE),
        window=SERVO_WINDOW,
        t_end=SERVO_T_END,
        x0=(0.0, 0.0),
        seed=seed,
    )


def servo_detector(evaluator: ResidualEvaluatorConfig) -> ResidualDetector:
    """The chapter 3 servo detector: y = position, A - L C at (3.26)'s -14 and -100."""
    model = servo_model()
    L = place_observer_gain(model.A, model.C, SERVO_POLES)
    return ResidualDetector(model, L, DT, evaluator)


def servo_input(t: float) -> float:
    """The chapter 3 servo input (V): a 1 V sine at 1 Hz keeps the servo accelerating, which
    is what the fault changes (a steady state hides it: the DC gain is 1 before and after)."""
    return SERVO_INPUT_V * float(np.sin(2.0 * np.pi * SERVO_INPUT_HZ * t))


def calibrate_detector(
    scenario: Scenario,
    step: Step,
    detector: Callable[[ResidualEvaluatorConfig], DisturbanceObserver],
    config: ResidualEvaluatorConfig,
) -> ResidualEvaluatorConfig:
    """Thresholds from the fault-free run of ``scenario`` under ``step`` (calibration seed).

    The residual does not depend on the thresholds, so the detector is replayed with the
    placeholder ones of ``config``.
    """
    cal = simulate(scenario.fault_free(), step)
    return calibrated(config, replay(detector(config), cal).residual, cal.t)


def run_servo(figures: Path | None) -> list[Row]:
    """Fig 3.6: residual of the position observer, open-loop sine input, 10 % fault."""
    scenario = servo_scenario()
    step = open_loop(servo_input)
    config = calibrate_detector(scenario, step, servo_detector, SERVO_EVALUATOR)
    trace = simulate(scenario, step)
    mon = replay(servo_detector(config), trace)
    r = mon.residual[:, 0]
    level = residual_levels(mon.residual, trace.t, config)[:, 0]
    t0, _ = SERVO_WINDOW
    model = servo_model()
    L = place_observer_gain(model.A, model.C, SERVO_POLES)
    row: Row = {
        "case": "pneumatic_servo",
        "controller": "-",
        "observer": "y = x1, L = " + ", ".join(f"{v:.4g}" for v in L.ravel()),
        "threshold_V": float(config.thresholds),  # type: ignore[arg-type]
        "max_residual_nominal_V": max_abs(r[trace.t < t0]),
        "max_level_nominal_V": max_abs(level[trace.t < t0]),
        "max_residual_fault_V": max_abs(r[trace.fault]),
        **detection_metrics(trace.t, mon.detected, SERVO_WINDOW),
    }
    if figures is not None:
        fig, ax = new_figure(figsize=(7, 3.2))
        a = ax[0, 0]
        a.plot(trace.t, r * 1e3, lw=0.8, label="residual r = y - C xhat (3.10)")
        a.plot(trace.t, level * 1e3, lw=1.2, label=f"|r| low-passed ({config.tau_lp} s)")
        a.axhline(row["threshold_V"] * 1e3, color="k", ls="--", lw=0.8, label="threshold")
        a.axvspan(*SERVO_WINDOW, color="tab:red", alpha=0.1, label="fault (+10 %)")
        a.set(xlabel="time (s)", ylabel="residual (mV)", title="Fig 3.6: servo residual")
        a.legend(fontsize=7, loc="upper left")
        save_figure(fig, figures, "fig3_6_servo_residual")
    return [row]


def mimo_scenario(seed: int = RUN_SEED) -> Scenario:
    """(3.28) starting on the trajectory, with (3.29) from 1.25 s to 1.75 s."""
    return Scenario(
        nominal=mimo_model(),
        faulty=mimo_model(faulty=True),
        window=MIMO_WINDOW,
        t_end=MIMO_T_END,
        x0=tuple(float(v) for v in mimo_reference(0.0).x_d),
        seed=seed,
    )


def mimo_gain() -> Array:
    """L with eig(A - L) = MIMO_POLES for C = I (pole placement)."""
    model = mimo_model()
    return place_observer_gain(model.A, model.C, MIMO_POLES)


def mimo_estimator(
    evaluator: ResidualEvaluatorConfig, tau_f: float = 0.0
) -> ObserverDisturbanceEstimator:
    """Observer with MIMO_POLES, (4.25) extraction filtered by tau_f (s), and the evaluator."""
    return ObserverDisturbanceEstimator(mimo_model(), DT, evaluator, L=mimo_gain(), tau_f=tau_f)


def _mimo_closed_loop() -> Step:
    return tracking(StandardSMC(mimo_model(), DT, MIMO_SMC), mimo_reference)


@functools.cache
def mimo_evaluator() -> ResidualEvaluatorConfig:
    """MIMO_EVALUATOR with thresholds from the fault-free run under the standard SMC (the
    chapter 4 controllers all act like it on the nominal plant). Cached: both chapters use it."""
    return calibrate_detector(mimo_scenario(), _mimo_closed_loop(), mimo_estimator, MIMO_EVALUATOR)


def run_mimo(figures: Path | None) -> list[Row]:
    """Fig 3.7: residual components under the standard SMC of chapter 4, fault (3.29)."""
    config = mimo_evaluator()
    trace = simulate(mimo_scenario(), _mimo_closed_loop())
    mon = replay(mimo_estimator(config), trace)
    t0, _ = MIMO_WINDOW
    before = trace.t < t0
    L = [[round(v, 4) for v in r] for r in mimo_gain().tolist()]
    row: Row = {
        "case": "mimo",
        "controller": "-",
        "observer": f"A - L = {MIMO_POLES[0]:g} I, L = {L}",
    }
    for i in range(2):
        row[f"threshold_{i + 1}"] = config.thresholds[i]  # type: ignore[index]
        row[f"max_residual_nominal_{i + 1}"] = max_abs(mon.residual[before, i])
        row[f"max_residual_fault_{i + 1}"] = max_abs(mon.residual[trace.fault, i])
    row.update(detection_metrics(trace.t, mon.detected, MIMO_WINDOW))
    for i in range(2):
        row[f"isolation_delay_{i + 1}_s"] = detection_delay(trace.t, mon.isolated[:, i], t0)
    row["isolated"] = (
        ", ".join(f"x{i + 1}" for i in range(2) if np.any(mon.isolated[trace.fault, i])) or "none"
    )
    if figures is not None:
        fig, ax = new_figure(2, 1, figsize=(7, 4.6), sharex=True)
        for i in range(2):
            a = ax[i, 0]
            a.plot(trace.t, mon.residual[:, i], lw=0.9, label=f"r{i + 1}")
            a.axhline(row[f"threshold_{i + 1}"], color="k", ls="--", lw=0.8, label="+- threshold")
            a.axhline(-row[f"threshold_{i + 1}"], color="k", ls="--", lw=0.8)
            a.axvspan(*MIMO_WINDOW, color="tab:red", alpha=0.1, label="fault (3.29)")
            a.set(ylabel=f"r{i + 1} (-)")
            a.legend(fontsize=7, loc="upper left")
        ax[0, 0].set_title("Fig 3.7: residual components (closed loop: standard SMC)")
        ax[1, 0].set_xlabel("time (s)")
        save_figure(fig, figures, "fig3_7_mimo_residuals")
    return [row]


def run(figures: Path | None = None, quick: bool = False) -> list[Row]:
    """Check rows and simulation rows of both chapter 3 case studies.

    ``quick`` changes nothing: both cases take a few seconds.
    """
    del quick
    return [*servo_checks(), *run_servo(figures), *mimo_checks(), *run_mimo(figures)]
