"""Clocks of the HIL runtime: a fixed-rate real-time loop and a lockstep simulation clock.

The plant-simulator process owns simulation time. In real time it follows the
wall clock through ``RealTimeScheduler``; in lockstep it advances a
``LockstepClock`` one step at a time, only after the autopilot's command for
that step has arrived. Code that only needs the time takes a ``Clock``.

Both build on ``TickSchedule``: tick k is due at start + k * period (computed
from k, never accumulated, so nothing drifts), and a caller that falls behind
takes only the latest due tick and skips the missed ones instead of bursting.

Accuracy of ``RealTimeScheduler``: ``time.sleep`` on Linux (clock_nanosleep)
wakes 50-100 us late with the default timer slack, more under load; the
scheduler sleeps until ``spin_s`` before the deadline and busy-waits the rest,
which brings the typical lateness down to a few us at the cost of ``spin_s``
of CPU per tick. The operating system can still preempt the process at any
time: ``stats()`` reports the lateness actually achieved.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final, Protocol, runtime_checkable

import numpy as np

#: Slack when comparing a time with a tick boundary, s: a time computed as
#: n * dt lands on the boundary k * period up to rounding.
TICK_EPS_S: Final = 1e-9
US_PER_S: Final = 1_000_000
#: Default busy-wait before each real-time deadline, s.
DEFAULT_SPIN_S: Final = 5e-4
#: Number of recent ticks the lateness percentiles are computed over.
DEFAULT_HISTORY: Final = 10_000


class ClockError(ValueError):
    """A rate, period or time step that a clock cannot use."""


def _positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0.0):
        raise ClockError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


@runtime_checkable
class Clock(Protocol):
    """Time since the clock started, for code that only reads it."""

    @property
    def now_s(self) -> float:
        """Seconds since start."""
        ...

    @property
    def now_usec(self) -> int:
        """Whole microseconds since start."""
        ...


class TickSchedule:
    """Ticks due at ``start_s + k * period_s`` (s, any time base), taken at most one per call."""

    def __init__(self, period_s: float, start_s: float = 0.0) -> None:
        self.period_s = _positive("period_s", period_s)
        if not math.isfinite(start_s):
            raise ClockError(f"start_s must be finite, got {start_s!r}")
        self.start_s = float(start_s)
        self._next = 0
        self.skipped = 0

    @property
    def next_index(self) -> int:
        """Index of the next tick not taken yet."""
        return self._next

    def due(self, k: int) -> float:
        """Time tick ``k`` is due, s."""
        return self.start_s + k * self.period_s

    def take(self, t: float) -> int | None:
        """Index of the latest tick due at or before ``t`` if not taken yet, else None.

        The ticks between the last one taken and that one are skipped (counted
        in ``skipped``), so a late caller gets one tick, not a burst.
        """
        if not math.isfinite(t):
            raise ClockError(f"time must be finite, got {t!r}")
        latest = math.floor((t - self.start_s + TICK_EPS_S) / self.period_s)
        if latest < self._next:
            return None
        self.skipped += latest - self._next
        self._next = latest + 1
        return latest


@dataclass(frozen=True)
class TickInfo:
    """One real-time tick: its index, when it was due and when it started (s, monotonic)."""

    k: int
    due: float
    started: float
    #: started - due, s (>= 0).
    late_by: float


@dataclass(frozen=True)
class SchedulerStats:
    """Lateness of the recent ticks (ms; NaN before the first tick) and overrun counts."""

    ticks: int
    #: Ticks that started after the following tick was already due.
    overruns: int
    #: Tick indices skipped to catch up after overruns.
    skipped: int
    late_p50_ms: float
    late_p99_ms: float
    late_max_ms: float


class RealTimeScheduler:
    """Fixed-rate loop timing with deadline scheduling on a monotonic clock.

    Tick k is due at t0 + k / rate_hz, t0 being the construction time; tick 0
    is due at once. ``wait_next()`` sleeps until the next tick is due and
    returns it. When the loop body overran (the next tick was already due
    before it could start), the overrun is counted and the latest due tick is
    returned at once, the missed ones skipped. ``clock`` and ``sleep`` default
    to ``time.monotonic`` and ``time.sleep`` (s); tests may substitute them.
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        spin_s: float = DEFAULT_SPIN_S,
        history: int = DEFAULT_HISTORY,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.rate_hz = _positive("rate_hz", rate_hz)
        if not (math.isfinite(spin_s) and spin_s >= 0.0):
            raise ClockError(f"spin_s must be a finite number >= 0 s, got {spin_s!r}")
        if history < 1:
            raise ClockError(f"history must be at least 1 tick, got {history!r}")
        self.spin_s = float(spin_s)
        self._clock = clock
        self._sleep = sleep
        self.t0 = clock()
        self._schedule = TickSchedule(1.0 / self.rate_hz, self.t0)
        self._late: deque[float] = deque(maxlen=history)
        self._ticks = 0
        self._overruns = 0

    @property
    def period_s(self) -> float:
        return self._schedule.period_s

    @property
    def now_s(self) -> float:
        return self._clock() - self.t0

    @property
    def now_usec(self) -> int:
        return math.floor(self.now_s * US_PER_S)

    def due(self, k: int) -> float:
        """Monotonic time tick ``k`` is due, s."""
        return self._schedule.due(k)

    def _wait_until(self, deadline: float) -> None:
        remaining = deadline - self._clock()
        if remaining > self.spin_s:
            self._sleep(remaining - self.spin_s)
        while self._clock() < deadline:
            pass  # the final spin: sleep would overshoot by the timer slack

    def wait_next(self) -> TickInfo:
        """Wait for the next tick and return it."""
        wanted = self._schedule.next_index
        self._wait_until(self._schedule.due(wanted))
        started = self._clock()
        k = self._schedule.take(started)
        if k is None:  # a clock that disagrees with its own deadline by more than TICK_EPS_S
            raise ClockError(f"tick {wanted} not due at {started} s after waiting for it")
        if k > wanted:
            self._overruns += 1
        due = self._schedule.due(k)
        late_by = max(0.0, started - due)
        self._ticks += 1
        self._late.append(late_by)
        return TickInfo(k=k, due=due, started=started, late_by=late_by)

    def stats(self) -> SchedulerStats:
        if self._late:
            late_ms = np.asarray(self._late) * 1e3
            p50, p99 = (float(v) for v in np.percentile(late_ms, [50.0, 99.0]))
            late_max = float(late_ms.max())
        else:
            p50 = p99 = late_max = math.nan
        return SchedulerStats(
            ticks=self._ticks,
            overruns=self._overruns,
            skipped=self._schedule.skipped,
            late_p50_ms=p50,
            late_p99_ms=p99,
            late_max_ms=late_max,
        )


class LockstepClock:
    """Simulation time advanced explicitly by whole steps of ``dt_s``; never sleeps.

    ``dt_s`` must be a whole number of microseconds, so that ``now_usec`` =
    steps * dt_us is exact and ``now_s`` is derived from it: no float drift.
    """

    def __init__(self, dt_s: float) -> None:
        _positive("dt_s", dt_s)
        dt_us = round(dt_s * US_PER_S)
        if dt_us < 1 or abs(dt_us - dt_s * US_PER_S) > 1e-6 * max(1.0, dt_us):
            raise ClockError(f"dt_s must be a whole number of microseconds, got {dt_s!r} s")
        self.dt_us = dt_us
        self.dt_s = dt_us / US_PER_S
        self.steps = 0

    def advance(self, n: int = 1) -> float:
        """Advance by ``n`` steps; return the new time, s."""
        if n < 0:
            raise ClockError(f"cannot advance by a negative number of steps ({n})")
        self.steps += n
        return self.now_s

    @property
    def now_usec(self) -> int:
        return self.steps * self.dt_us

    @property
    def now_s(self) -> float:
        return self.now_usec / US_PER_S
