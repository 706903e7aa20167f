"""Loss of effectiveness of the stern plane, detected from the heave/pitch residual.

The fault of (3.4)-(3.5) with Delta B = B (diag(1, k) - I): the stern delivers k times
the force and moment its column b_S of (2.4) says, 0 < k <= 1 (a damaged or fouled
plane; its servo still follows its commands, so the servo observer of
``autopilot.reconfiguration`` sees nothing). In the heave and pitch rows of (2.4),

    r = x_n' - A_n x - B_n u = (k - 1) b_S delta_S + R_n d                    (1)

on the estimate x_hat = [w, Q, theta] (x_n' by central differences, so r is one tick
late) and the measured plane angles u = [dB, dS, M_e]: the residual of a dedicated
observer in the sense of (3.11), the hull's own model driven by the stern's angle. The
stern's factor is estimated by least squares of r on phi = b_S delta_S with
exponential forgetting (memory ``memory_s``), both rows weighted by ``row_weights``
(the allocation's: 1 / authority of each channel):

    k_hat = 1 + S_pr / S_pp,  S_pr = sum lambda^j phi^T W^2 r,  S_pp = sum lambda^j |W phi|^2

(the scalar recursive least squares with forgetting; S_pp / (1 - lambda) is its
information).

The wave load R_n d is not known, and the closed loop moves the stern against it, so
k_hat is biased: +30 to +100 % with no fault in sea state 6 (docs/faults.md). The test
is therefore relative: k_hat against its own fault-free level k_ref, the mean of k_hat
over ``learn_s`` of excited ticks after ``settle_s``, and a fault is the ratio

    q = k_hat / k_ref

falling below ``ratio_threshold`` for ``on_s`` (the persistence of (3.19),
``observers.ResidualEvaluator`` on the drop 1 - q); it clears once q is back above
``release_ratio`` for ``off_s``. A tick is used (learnt, tested) only while the stern
works: its weighted mean square angle over the memory, as an rms angle
sqrt(S_pp) / |W b_S|, at least ``min_stern_rms_deg``. A quiet stern carries no
information on its effectiveness (and a loss costs little there): in the sea state 1-3
holds the stern swings by 0.6-2 deg rms and the test never runs.

The defaults are from seeds 1-10 of scenarios/ss6_stern_loe.toml and its fault-free
twin (docs/faults.md): with a 40 s memory, a 50 s level and a 0.7 threshold three of the
ten fault-free holds raised an alarm (their ratio fell to 0.53); with 80 s, 80 s and
0.6 none did (lowest ratio 0.72) and every fault was found, 23-56 s into it.

On detection the core announces it. With ``reconfigure`` it also hands the controller
q averaged over the persistence window, not below ``min_effectiveness``, as the stern's
factor (its column of the allocation scaled, ``SlidingModeController.set_effectiveness``):
q is biased low under the fault as k_hat is high without one (0.46-0.59 for a stern at 0.5
in sea state 6), and an allocation told of a weaker stern than there is over-drives it.
That is off by default because it was measured to give no clear gain (docs/faults.md,
seeds 1-10 of scenarios/ss6_stern_loe.toml): approach 2's extraction (5.4) already
cancels the missing force as a disturbance (the fault costs 1.03 x the fault-free
run's max depth error over the fault, median), and a change of the law's model 23-56 s
into the fault, when the relative test has seen it, is a transient the extraction must
unlearn (over the fault, 1.14 x median and 2.07 x on the worst seed with the
reconfiguration, against 1.03 x and 1.85 x; over the whole run better on the worst seed
and in saturation, worse in the median).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot import vehicle
from autopilot.observers import ResidualEvaluator, ResidualEvaluatorConfig
from vehicles import Vehicle


@dataclass(frozen=True)
class SternEffectivenessConfig:
    """The stern effectiveness monitor (module docstring); times in s.

    ``enabled``: watch at all; ``reconfigure``: hand the estimate to the controller on
    detection (False, the default: detect and announce only; module docstring).
    ``memory_s``: the forgetting's time constant, lambda = exp(-dt / memory_s) per tick.
    ``settle_s``: from the core's reset to the start of learning; ``learn_s``: excited
    time over which k_ref is learnt.
    ``ratio_threshold``, ``on_s``: q below it for that long is a fault;
    ``release_ratio``, ``off_s``: q above it for that long clears it.
    ``min_stern_rms_deg``: the stern's activity a tick needs to be used.
    ``min_effectiveness``: the smallest factor handed to the controller.
    ``row_weights``: the heave and pitch rows' weights, s^2/ft and s^2/rad.
    """

    enabled: bool = True
    reconfigure: bool = False
    memory_s: float = 80.0
    settle_s: float = 30.0
    learn_s: float = 80.0
    ratio_threshold: float = 0.6
    on_s: float = 3.0
    release_ratio: float = 0.85
    off_s: float = 10.0
    min_stern_rms_deg: float = 3.0
    min_effectiveness: float = 0.5
    row_weights: tuple[float, float] = (1.0 / 0.066, 3.0 / 1.1e-3)

    def __post_init__(self) -> None:
        for name in ("memory_s", "learn_s", "on_s", "off_s", "min_stern_rms_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"stern effectiveness {name} must be positive, got {value!r}")
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0.0):
            raise ValueError(f"stern effectiveness settle_s must be >= 0, got {self.settle_s!r}")
        if not 0.0 < self.ratio_threshold < self.release_ratio <= 1.0:
            raise ValueError(
                "stern effectiveness needs 0 < ratio_threshold < release_ratio <= 1, got "
                f"{self.ratio_threshold!r}, {self.release_ratio!r}"
            )
        if not 0.0 < self.min_effectiveness <= 1.0:
            raise ValueError(
                f"stern effectiveness min_effectiveness must be in (0, 1], "
                f"got {self.min_effectiveness!r}"
            )
        if len(self.row_weights) != 2 or not all(
            math.isfinite(w) and w > 0.0 for w in self.row_weights
        ):
            raise ValueError(f"row_weights must be two positive numbers, got {self.row_weights!r}")


class SternEffectivenessMonitor:
    """The stern's effectiveness factor from the residual (1) and its relative test.

    State: the last two estimates and the last inputs (the central difference), the
    forgetting sums S_pr and S_pp, the learnt level's sum and excited time, the
    evaluator's persistence (3.19). Per tick in plain floats.
    """

    def __init__(self, config: SternEffectivenessConfig, dt: float, design: Vehicle) -> None:
        """On the design vehicle ``design`` ((2.4)'s heave and pitch rows), at sample
        time ``dt`` (s)."""
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"sample time must be positive, got {dt!r}")
        self.config = config
        self.dt = dt
        W, Q, S = vehicle.W, vehicle.Q, vehicle.STERN
        self._rows = [[float(v) for v in design.A[i, :3]] for i in (W, Q)]
        self._b = [[float(v) for v in design.B[i, :3]] for i in (W, Q)]
        ww, wq = config.row_weights
        self._phi_per_rad = [ww * float(design.B[W, S]), wq * float(design.B[Q, S])]
        self._phi_norm = math.hypot(*self._phi_per_rad)  # |W b_S|, per rad
        self._weights = (ww, wq)
        self._lambda = math.exp(-dt / config.memory_s)
        self._min_spp = (math.radians(config.min_stern_rms_deg) * self._phi_norm) ** 2
        self._settle_ticks = round(config.settle_s / dt)
        self._learn_ticks = max(1, round(config.learn_s / dt))
        on = max(1, round(config.on_s / dt))
        self._evaluator = ResidualEvaluator(
            ResidualEvaluatorConfig(
                thresholds=1.0 - config.ratio_threshold,
                on_samples=on,
                off_samples=max(1, round(config.off_s / dt)),
                release_ratio=(1.0 - config.release_ratio) / (1.0 - config.ratio_threshold),
            ),
            1,
        )
        self.reset()

    def reset(self) -> None:
        """Forget everything (the core's reset: engaging, a new start)."""
        self._x: list[list[float]] = []  # the last two [w, Q] estimates
        self._mid: tuple[list[float], list[float]] | None = None  # x_hat, u one tick ago
        self._s_pr = 0.0
        self._s_pp = 0.0
        self._ticks = 0
        self._level_sum = 0.0
        self._level_ticks = 0
        self._q_sum = 0.0  # q over the current persistence run
        self._q_run = 0
        self._evaluator.reset()
        self.k_hat = 1.0
        self.k_ref: float | None = None
        self.ratio = 1.0
        self.detected = False
        self.estimate = 1.0

    def pause(self) -> None:
        """Skip this tick (a plane held): the next residual's central difference starts
        afresh; the sums, the level and the verdict are kept."""
        self._x = []
        self._mid = None

    @property
    def excited(self) -> bool:
        """The stern worked enough over the memory for k_hat to mean something."""
        return self._s_pp >= self._min_spp

    def update(self, x_hat: list[float], applied: list[float]) -> bool:
        """One tick: the estimate [w ft/s, Q rad/s, theta rad, ...] and the measured
        [dB rad, dS rad, M_e slug] of this tick; True while the loss is detected."""
        self._ticks += 1
        self._x.append([x_hat[vehicle.W], x_hat[vehicle.Q]])
        mid, self._mid = self._mid, (list(x_hat[:3]), list(applied[:3]))
        if len(self._x) < 3:
            return self.detected
        x_old = self._x.pop(0)
        x_new = self._x[1]
        assert mid is not None  # set with every estimate but the newest
        self._accumulate(x_old, mid, x_new)
        t = self._ticks * self.dt
        if self._ticks <= self._settle_ticks or not self.excited:
            return self.detected
        if self.k_ref is None:
            self._level_sum += self.k_hat
            self._level_ticks += 1
            if self._level_ticks >= self._learn_ticks:
                level = self._level_sum / self._level_ticks
                self.k_ref = level if level > 0.0 else None  # no level to compare with
                self._level_sum = self._level_ticks = 0
            return self.detected
        self.ratio = q = self.k_hat / self.k_ref
        drop = max(1.0 - q, 0.0)
        was = self.detected
        verdict = self._evaluator.evaluate_floats([drop], t)
        if not was:  # the mean of q over the exceedance that raises the fault
            over = drop >= 1.0 - self.config.ratio_threshold
            self._q_sum = self._q_sum + q if over else 0.0
            self._q_run = self._q_run + 1 if over else 0
        self.detected = verdict.fault
        if self.detected and not was:
            mean_q = self._q_sum / max(self._q_run, 1)
            self.estimate = min(max(mean_q, self.config.min_effectiveness), 1.0)
        elif was and not self.detected:
            self.estimate = 1.0
        return self.detected

    def _accumulate(
        self, x_old: list[float], mid: tuple[list[float], list[float]], x_new: list[float]
    ) -> None:
        """Residual (1) at the middle tick and the forgetting sums; k_hat."""
        x_mid, u_mid = mid
        lam = self._lambda
        s_pr = s_pp = 0.0
        delta_s = u_mid[vehicle.STERN]
        for i in range(2):
            a, b = self._rows[i], self._b[i]
            model = sum(ai * xi for ai, xi in zip(a, x_mid, strict=True)) + sum(
                bi * ui for bi, ui in zip(b, u_mid, strict=True)
            )
            r = self._weights[i] * ((x_new[i] - x_old[i]) / (2.0 * self.dt) - model)
            phi = self._phi_per_rad[i] * delta_s
            s_pr += phi * r
            s_pp += phi * phi
        self._s_pr = lam * self._s_pr + (1.0 - lam) * s_pr
        self._s_pp = lam * self._s_pp + (1.0 - lam) * s_pp
        if self._s_pp > 0.0:
            self.k_hat = 1.0 + self._s_pr / self._s_pp
