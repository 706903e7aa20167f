"""Chapter 4 case studies: the switched-gain SMC on the pneumatic servo (4.18)-(4.23),
Figs 4.5-4.8, and the standard SMC (4.32)-(4.33), approach 1 (4.37)-(4.38) and approach 2
(4.41)-(4.42) on the MIMO example (3.28) with the fault (3.29), Figs 4.9-4.15.

Plants, fault windows, noise, detectors and threshold calibration come from
:mod:`tools.reproduce.chapter3`. Choices the thesis leaves open (repeated in
docs/results.md next to the results):

* Servo surface s = x_tilde' + lambda x_tilde (4.7) with ``SERVO_LAMBDA`` = 10 1/s: five
  times the servo's natural frequency (2.08 rad/s) and 18 times below the third pole of
  (3.21) that (3.22) neglects (178 1/s). Sign switching (4.12). Gains k_nom = 6 and
  k_fault = 20 in (4.21)'s printed units, i.e. 6 x 4.33 and 20 x 4.33 on s' (smc module).
* Servo desired trajectory x_d = 0.5 (1 - cos(pi t)) V: 0 to 1 V and back every 2 s,
  starting at rest like the servo, so there is no reaching phase (Fig 4.6 gives no numbers).
* MIMO: x_d = [sin(pi t), cos(pi t)] (chapter3.mimo_reference); all three controllers share
  Lambda = 10 I, sat with Phi = 0.05 and k_nom = eta = 1 (chapter3.MIMO_SMC); approach 2
  uses R f only while a fault is flagged (``reconfigure = "on_detection"``, chapter 4's
  use); the (4.25) extraction's derivative filter is ``TAU_F`` = 5 ms, a tenth of the
  faulty plant's fastest time constant (1/19.65 s = 51 ms). No input limits: the thesis
  gives none (and says the standard SMC's inputs leave realistic values).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import numpy as np

from autopilot.controller import Array, Reference
from autopilot.observers import ResidualEvaluatorConfig
from autopilot.smc import (
    Approach1SMC,
    Approach2SMC,
    SlidingModeController,
    SMCConfig,
    StandardSMC,
    SwitchedGainSMC,
)
from tools.metrics import max_abs, rms
from tools.reproduce import chapter3 as ch3
from tools.reproduce.report import Row, check_row, new_figure, save_figure

SERVO_LAMBDA = 10.0  # 1/s
K_NOM_PRINTED = 6.0  # (4.22), printed units (V)
K_FAULT_PRINTED = 20.0  # (4.23)
SERVO_TRAJECTORY_V = 0.5  # half the 0-1 V stroke
SERVO_TRAJECTORY_RAD_S = np.pi
TAU_F = 5e-3  # s


def servo_config(k_nom_printed: float) -> SMCConfig:
    """The SISO surface (4.7) with sign switching (4.12): k_nom given in (4.21)'s printed
    units, k_fault = 20 (printed); both times 4.33 on s' (see autopilot.smc)."""
    return SMCConfig(
        surface=((SERVO_LAMBDA, 1.0),),
        lambda_diag=0.0,
        switching="sign",
        k_nom=ch3.SERVO_GAIN * k_nom_printed,
        k_fault=ch3.SERVO_GAIN * K_FAULT_PRINTED,
    )


def servo_reference(t: float) -> Reference:
    """x_d = a (1 - cos(w t)) with its derivatives: [position, velocity] in V, V/s."""
    a, w = SERVO_TRAJECTORY_V, SERVO_TRAJECTORY_RAD_S
    c, s = np.cos(w * t), np.sin(w * t)
    return Reference(
        x_d=np.array([a * (1.0 - c), a * w * s]),
        xdot_d=np.array([a * w * s, a * w * w * c]),
    )


def required_gain_printed() -> float:
    """Smallest k (printed units) meeting (4.14) under the 10 % fault on this trajectory.

    With b = 1.1 b_hat and f = 1.1 f_hat the first term of (4.14) vanishes and on the
    surface (x_tilde = 0) k >= |b_hat/b - 1| max|xdd_d| (on s', divided by 4.33 for the
    printed units), the margin eta left out.
    """
    xdd_max = SERVO_TRAJECTORY_V * SERVO_TRAJECTORY_RAD_S**2
    return abs(1.0 / ch3.SERVO_FAULT_SCALE - 1.0) * xdd_max / ch3.SERVO_GAIN


def _window_errors(e: Array, mask: Array, label: str, unit: str) -> dict[str, float]:
    suffix = f"_{unit}" if unit else ""
    return {
        f"max_tracking_error_{label}{suffix}": max_abs(e[mask]),
        f"rms_tracking_error_{label}{suffix}": rms(e[mask]),
    }


def _tv_per_s(u: Array, mask: Array) -> float:
    """Total variation of u per second over the sample steps with both ends in ``mask``
    (a chattering measure; ``mask`` may hold several stretches)."""
    both = mask[:-1] & mask[1:]
    return float(np.sum(np.abs(np.diff(u, axis=0))[both]) / (np.count_nonzero(both) * ch3.DT))


# --------------------------------------------------------------------------- servo


def run_servo(figures: Path | None) -> list[Row]:
    """Standard SMC with k_nom, with k_fault, and the switched-gain SMC under the 10 % fault."""
    scenario = ch3.servo_scenario()
    model = ch3.servo_model()
    nominal_step = ch3.tracking(
        StandardSMC(model, ch3.DT, servo_config(K_NOM_PRINTED)), servo_reference
    )
    config = ch3.calibrate_detector(scenario, nominal_step, ch3.servo_detector, ch3.SERVO_EVALUATOR)
    controllers: dict[str, SlidingModeController] = {
        "standard, k = 6": StandardSMC(model, ch3.DT, servo_config(K_NOM_PRINTED)),
        "standard, k = 20": StandardSMC(model, ch3.DT, servo_config(K_FAULT_PRINTED)),
        "switched gain, k = 6 / 20": SwitchedGainSMC(
            model, ch3.DT, ch3.servo_detector(config), servo_config(K_NOM_PRINTED)
        ),
    }
    need = required_gain_printed()
    rows: list[Row] = [
        check_row(
            "pneumatic_servo",
            "(4.14): k needed under the 10 % fault (printed units)",
            f"> {K_NOM_PRINTED:g} (k_fault = {K_FAULT_PRINTED:g} switched in)",
            need,
            need > K_NOM_PRINTED,
            f"k_nom = {K_NOM_PRINTED:g} {'does not meet' if need > K_NOM_PRINTED else 'meets'} "
            "it on this trajectory",
        )
    ]
    runs = {}
    for name, ctrl in controllers.items():
        trace = ch3.simulate(scenario, ch3.tracking(ctrl, servo_reference))
        mon = ch3.replay(ch3.servo_detector(config), trace)
        e = trace.x[:, 0] - np.array([servo_reference(t).x_d[0] for t in trace.t])
        nominal = ~trace.fault
        row: Row = {"case": "pneumatic_servo", "controller": name}
        row.update(_window_errors(e, trace.fault, "fault", "V"))
        row.update(_window_errors(e, nominal, "nominal", "V"))
        row["control_rms_V"] = rms(trace.u)
        row["tv_u_fault_V_per_s"] = _tv_per_s(trace.u, trace.fault)
        row["tv_u_nominal_V_per_s"] = _tv_per_s(trace.u, nominal)
        det = ch3.detection_metrics(trace.t, mon.detected, ch3.SERVO_WINDOW)
        row["threshold_V"] = config.thresholds
        row["detection_delay_s"] = det["detection_delay_s"]
        row["clear_delay_s"] = det["clear_delay_s"]
        row["false_alarms"] = det["false_alarms"]
        rows.append(row)
        runs[name] = (trace, mon, e)
    if figures is not None:
        _servo_figure(runs, config.thresholds, figures)  # type: ignore[arg-type]
    return rows


def _servo_figure(
    runs: dict[str, tuple[ch3.Trace, ch3.Monitoring, Array]], threshold: float, figures: Path
) -> None:
    """Residual (Fig 4.5), desired and actual positions (4.6), control (4.7), error (4.8)."""
    fig, ax = new_figure(4, 1, figsize=(7.5, 9), sharex=True)
    trace, mon, _ = runs["switched gain, k = 6 / 20"]
    ax[0, 0].plot(trace.t, mon.residual[:, 0] * 1e3, lw=0.8, label="residual (switched gain)")
    ax[0, 0].axhline(
        threshold * 1e3, color="k", ls="--", lw=0.8, label="threshold (low-passed |r|)"
    )
    ax[0, 0].set(ylabel="residual (mV)", title="Figs 4.5-4.8: servo under the 10 % fault")
    xd = np.array([servo_reference(t).x_d[0] for t in trace.t])
    ax[1, 0].plot(trace.t, xd, "k--", lw=1.2, label="desired")
    for name, (tr, _, e) in runs.items():
        ax[1, 0].plot(tr.t, tr.x[:, 0], lw=0.8, label=name)
        ax[3, 0].plot(tr.t, e * 1e3, lw=0.6, label=name)
    ax[2, 0].plot(trace.t, trace.u[:, 0], lw=0.3, label="switched gain")
    ax[1, 0].set(ylabel="position (V)")
    ax[2, 0].set(ylabel="control u (V)")
    ax[3, 0].set(ylabel="tracking error (mV)", xlabel="time (s)")
    for a in ax[:, 0]:
        a.axvspan(*ch3.SERVO_WINDOW, color="tab:red", alpha=0.08)
        a.legend(fontsize=7, loc="upper right")
    save_figure(fig, figures, "fig4_5-8_servo")


# --------------------------------------------------------------------------- MIMO


def mimo_checks() -> list[Row]:
    """(4.39) against (3.32) and against its own last line."""
    A = np.array(ch3.MIMO_A)
    A_L = A - np.array(ch3.L_PRINTED_439)
    # Rf = r' - M e with the last line [r1' + 23 e1 - 0.1 e2, r2' + 2 e1 + 18 e2].
    M_last_line = np.array([[-23.0, 0.1], [-2.0, -18.0]])

    def as_list(M: Array) -> list[list[float]]:
        return [[round(float(v), 4) for v in row] for row in M]

    return [
        check_row(
            "mimo",
            "L of (4.39) equals L of (3.32)",
            as_list(np.array(ch3.L_PRINTED_332)),
            as_list(np.array(ch3.L_PRINTED_439)),
            np.allclose(ch3.L_PRINTED_332, ch3.L_PRINTED_439),
            "L12: 32.1 in (3.32), -17.9 in (4.39)",
        ),
        check_row(
            "mimo",
            "(4.39) last line: A - L",
            as_list(M_last_line),
            as_list(A_L),
            bool(np.allclose(M_last_line, A_L)),
            "(3.32)'s L gives " + str(as_list(A - np.array(ch3.L_PRINTED_332))),
        ),
    ]


Kind = Literal["standard", "approach 1", "approach 2"]
NAMES = {
    "standard": "standard (4.32)-(4.33)",
    "approach 1": "approach 1 (4.37)-(4.38)",
    "approach 2": "approach 2 (4.41)-(4.42)",
}
#: (tau_f in s, persistence in samples) of the extraction-lag study; the last is the main one.
LAG_SETTINGS = ((0.0, 1), (0.0, 5), (TAU_F, 1), (TAU_F, ch3.MIMO_EVALUATOR.on_samples))
ONSET_S = 0.05  # the first 50 ms of the fault window, where the detection and filter lag act


def mimo_controller(
    kind: Kind, evaluator: ResidualEvaluatorConfig, tau_f: float = TAU_F
) -> SlidingModeController:
    """One of the three MIMO controllers; the approaches get their own estimator."""
    model = ch3.mimo_model()
    if kind == "standard":
        return StandardSMC(model, ch3.DT, ch3.MIMO_SMC)
    cls = {"approach 1": Approach1SMC, "approach 2": Approach2SMC}[kind]
    return cls(model, ch3.DT, ch3.mimo_estimator(evaluator, tau_f), ch3.MIMO_SMC)


def _mimo_run(
    kind: Kind, evaluator: ResidualEvaluatorConfig, tau_f: float = TAU_F
) -> tuple[ch3.Trace, Array]:
    """Trace and desired states of one MIMO run."""
    ctrl = mimo_controller(kind, evaluator, tau_f)
    trace = ch3.simulate(ch3.mimo_scenario(), ch3.tracking(ctrl, ch3.mimo_reference))
    return trace, np.array([ch3.mimo_reference(t).x_d for t in trace.t])


def run_mimo(figures: Path | None, lag_study: bool = True) -> list[Row]:
    """The three controllers on (3.28) with the fault (3.29) from 1.25 s to 1.75 s, and (with
    ``lag_study``) the approaches again for other extraction filters and persistences."""
    evaluator = ch3.mimo_evaluator()
    rows = mimo_checks()
    runs = {}
    for kind, name in NAMES.items():
        trace, xd = _mimo_run(kind, evaluator)
        e = trace.x - xd
        if kind == "standard":  # the estimator only watches: replay it for its verdict
            flag = ch3.replay(ch3.mimo_estimator(evaluator, TAU_F), trace).detected
        else:
            flag = trace.telemetry["fault"] > 0.5
        row: Row = {"case": "mimo", "controller": name}
        row.update(_window_errors(e, trace.fault, "fault", ""))
        for i in range(2):
            row.update(_window_errors(e[:, i], trace.fault, f"fault_x{i + 1}", ""))
        row.update(_window_errors(e, trace.t < ch3.MIMO_WINDOW[0], "before_fault", ""))
        row["control_effort_rms"] = rms(trace.u)
        row["max_abs_u"] = max_abs(trace.u)
        det = ch3.detection_metrics(trace.t, flag, ch3.MIMO_WINDOW)
        row["detection_delay_s"] = det["detection_delay_s"]
        row["false_alarms"] = det["false_alarms"]
        rows.append(row)
        runs[kind] = (trace, xd)
    if figures is not None:
        _mimo_figures(runs, figures)
    if lag_study:
        rows.extend(_lag_rows(evaluator, runs))
    return rows


def _lag_rows(
    evaluator: ResidualEvaluatorConfig, main_runs: dict[Kind, tuple[ch3.Trace, Array]]
) -> list[Row]:
    """Fault-window errors of the approaches against the lag of their estimate (the main
    setting's runs are reused)."""
    rows = []
    for tau_f, on_samples in LAG_SETTINGS:
        main = (tau_f, on_samples) == (TAU_F, evaluator.on_samples)
        ev = dataclasses.replace(evaluator, on_samples=on_samples)
        for kind in ("approach 1", "approach 2"):
            trace, xd = main_runs[kind] if main else _mimo_run(kind, ev, tau_f)
            e = trace.x - xd
            settled = trace.fault & (trace.t >= ch3.MIMO_WINDOW[0] + ONSET_S)
            row: Row = {
                "case": "mimo_estimate_lag",
                "controller": NAMES[kind],
                "tau_f_ms": tau_f * 1e3,
                "persistence_samples": on_samples,
            }
            row.update(_window_errors(e, trace.fault, "fault", ""))
            row.update(_window_errors(e, settled, "fault_after_50ms", ""))
            rows.append(row)
    return rows


def _mimo_figures(runs: dict[Kind, tuple[ch3.Trace, Array]], figures: Path) -> None:
    """Trajectories (with Fig 4.9's desired ones), tracking errors and controls per controller."""
    numbers = ("4_10-11", "4_12-13", "4_14-15")
    for (kind, (trace, xd)), number in zip(runs.items(), numbers, strict=True):
        fig, ax = new_figure(3, 1, figsize=(7, 7), sharex=True)
        for i in range(2):
            c = f"C{i}"
            ax[0, 0].plot(trace.t, xd[:, i], "--", color=c, lw=1.0, label=f"x{i + 1}_d (Fig 4.9)")
            ax[0, 0].plot(trace.t, trace.x[:, i], color=c, lw=1.4, alpha=0.7, label=f"x{i + 1}")
            ax[1, 0].plot(
                trace.t, trace.x[:, i] - xd[:, i], color=c, lw=0.9, label=f"x{i + 1} error"
            )
            ax[2, 0].plot(trace.t, trace.u[:, i], color=c, lw=0.8, label=f"u{i + 1}")
        ax[0, 0].set(ylabel="state (-)", title=f"Figs {number.replace('_', '.')}: {NAMES[kind]}")
        ax[1, 0].set(ylabel="tracking error (-)")
        ax[2, 0].set(ylabel="control (-)", xlabel="time (s)")
        for a in ax[:, 0]:
            a.axvspan(*ch3.MIMO_WINDOW, color="tab:red", alpha=0.08, label="fault (3.29)")
            a.legend(fontsize=7, loc="upper right", ncol=2)
        save_figure(fig, figures, f"fig{number}_mimo_{kind.replace(' ', '')}")


def run(figures: Path | None = None, quick: bool = False) -> list[Row]:
    """Rows of both chapter 4 case studies; ``quick`` leaves out the extraction-lag study."""
    return [*run_servo(figures), *run_mimo(figures, lag_study=not quick)]
