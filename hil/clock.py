"""Clocks of the HIL runtime: real-time loops (fixed-rate or triggered) and a lockstep clock.

The plant-simulator process owns simulation time. In real time it follows the
wall clock through ``RealTimeScheduler``; in lockstep it advances a
``LockstepClock`` one step at a time, only after the autopilot's command for
that step has arrived. Code that only needs the time takes a ``Clock``.

``RealTimeScheduler`` builds on ``TickSchedule``: tick k is due at start + k *
period (computed from k, never accumulated, so nothing drifts), and a caller
that falls behind takes only the latest due tick and skips the missed ones
instead of bursting. ``TriggeredScheduler`` paces a loop by an outside event
instead (the real-time autopilot: the arrival of a sensor sample), rate-limited
to its rate and with a deadline when the event stays away.

Accuracy of ``RealTimeScheduler``: ``time.sleep`` on Linux (clock_nanosleep)
wakes 50-100 us late with the default timer slack, more under load; the
scheduler sleeps until ``spin_s`` before the deadline and busy-waits the rest,
which brings the typical lateness down to a few us at the cost of ``spin_s``
of CPU per tick. The operating system can still preempt the process at any
time: ``stats()`` reports the lateness actually achieved.
"""

from __future__ import annotations

import math
import os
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
#: An overrun is the loop's own (not in ``SchedulerStats.overruns_host``) when, since the
#: tick before, its thread ran on a CPU at least OWN_RUN_PERIODS periods and waited for
#: one less than HOST_WAIT_PERIODS periods. Both half a period: a loop that overran on
#: its own work ran for most of the period it lost.
HOST_WAIT_PERIODS: Final = 0.5
OWN_RUN_PERIODS: Final = 0.5
#: The loop's own overruns kept in ``SchedulerStats.own_overruns``, the latest.
OWN_OVERRUNS_KEPT: Final = 8
#: The kernel's per-thread scheduler statistics: time on a CPU, time runnable but
#: waiting on a run queue (ns), time slices.
SCHEDSTAT_PATH: Final = "/proc/thread-self/schedstat"


#: A thread's cumulative (time on a CPU, time waiting for one), s (``ThreadSchedStat.read``).
SchedStatReading = Callable[[], tuple[float, float] | None]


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


class ThreadSchedStat:
    """The kernel's scheduler statistics of the thread that made it (``SCHEDSTAT_PATH``),
    cumulative, s: ``read()`` gives (time on a CPU, time runnable but waiting for one), or
    None where the kernel keeps no such statistics (not Linux, no CONFIG_SCHED_INFO).
    They tell a loop that overran on its own work from one that overran because it was
    kept from running. The file stays open (one pread a tick, ~4 us) until ``close()``.
    """

    def __init__(self, path: str = SCHEDSTAT_PATH) -> None:
        try:
            self._fd: int | None = os.open(path, os.O_RDONLY)
        except OSError:
            self._fd = None

    def read(self) -> tuple[float, float] | None:
        if self._fd is None:
            return None
        try:
            ran, waited = os.pread(self._fd, 128, 0).split()[:2]
            return int(ran) / 1e9, int(waited) / 1e9
        except (OSError, ValueError):  # a short line unpacks into a ValueError too
            return None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


@dataclass(frozen=True)
class TickInfo:
    """One real-time tick: its index, when it was due and when it started (s, monotonic)."""

    k: int
    due: float
    started: float
    #: started - due, s (>= 0).
    late_by: float
    #: TriggeredScheduler: no trigger came by the deadline (always False for RealTimeScheduler).
    timed_out: bool = False


@dataclass(frozen=True)
class OwnOverrun:
    """An overrun of the loop's own: the interval since the tick before, what the loop's
    thread did in it (ms), and when the tick started (s since the scheduler's start)."""

    at_s: float
    interval_ms: float
    ran_ms: float
    waited_ms: float


@dataclass(frozen=True)
class SchedulerStats:
    """Lateness of the recent ticks (ms; NaN before the first tick) and overrun counts."""

    ticks: int
    #: Ticks that started after the following tick was already due.
    overruns: int
    #: Tick indices skipped to catch up after overruns.
    skipped: int
    #: Overruns that the loop's own work does not explain: during their interval (since
    #: the tick before) the loop's thread waited for a CPU at least ``HOST_WAIT_PERIODS``
    #: periods (the host's other load took its core), or ran less than
    #: ``OWN_RUN_PERIODS`` periods (it was kept off a CPU otherwise: waiting for the
    #: GIL a preempted thread of its process held, for a page or the disk, or for a
    #: trigger whose sender the host held back). 0 without a scheduler reading.
    overruns_host: int
    late_p50_ms: float
    late_p99_ms: float
    late_max_ms: float
    #: The latest of the other overruns, the loop's own (``OWN_OVERRUNS_KEPT`` at most).
    own_overruns: tuple[OwnOverrun, ...] = ()


class _TickLog:
    """Tick counts and the lateness of the recent ticks, as ``SchedulerStats`` reports them.

    ``sched_stat``: the loop thread's cumulative time on a CPU and on a run queue, s
    (``ThreadSchedStat.read``), read at each tick to tell the host's overruns from the
    loop's; None: not told."""

    def __init__(
        self,
        history: int,
        period_s: float,
        t0: float,
        sched_stat: SchedStatReading | None = None,
    ) -> None:
        if history < 1:
            raise ClockError(f"history must be at least 1 tick, got {history!r}")
        self._late: deque[float] = deque(maxlen=history)
        self._ticks = 0
        self._overruns = 0
        self._overruns_host = 0
        self._skipped = 0
        self._host_wait_s = HOST_WAIT_PERIODS * period_s
        self._own_run_s = OWN_RUN_PERIODS * period_s
        self._own: deque[OwnOverrun] = deque(maxlen=OWN_OVERRUNS_KEPT)
        self._t0 = self._last = t0
        self._sched_stat = sched_stat
        self._reading = sched_stat() if sched_stat is not None else None

    def record(self, started: float, late_by: float, skipped: int) -> None:
        """A tick that started at ``started`` (the scheduler's clock, s), ``late_by`` s
        late; ``skipped`` ticks were lost before it."""
        self._ticks += 1
        self._late.append(late_by)
        before, self._reading = (
            self._reading,
            self._sched_stat() if self._sched_stat is not None else None,
        )
        interval, self._last = started - self._last, started
        if skipped <= 0:
            return
        self._overruns += 1
        self._skipped += skipped
        if before is None or self._reading is None:
            return
        ran, waited = (now - then for now, then in zip(self._reading, before, strict=True))
        if waited >= self._host_wait_s or ran < self._own_run_s:
            self._overruns_host += 1
        else:
            self._own.append(
                OwnOverrun(started - self._t0, interval * 1e3, ran * 1e3, waited * 1e3)
            )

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
            skipped=self._skipped,
            overruns_host=self._overruns_host,
            late_p50_ms=p50,
            late_p99_ms=p99,
            late_max_ms=late_max,
            own_overruns=tuple(self._own),
        )


class RealTimeScheduler:
    """Fixed-rate loop timing with deadline scheduling on a monotonic clock.

    Tick k is due at t0 + k / rate_hz, t0 being the construction time; tick 0
    is due at once. ``wait_next()`` sleeps until the next tick is due and
    returns it. When the loop body overran (the next tick was already due
    before it could start), the overrun is counted and the latest due tick is
    returned at once, the missed ones skipped. ``clock`` and ``sleep`` default
    to ``time.monotonic`` and ``time.sleep`` (s); tests may substitute them.
    ``sched_stat`` (``ThreadSchedStat.read`` of the loop's thread) tells the host's
    overruns from the loop's own (``SchedulerStats.overruns_host``).
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        spin_s: float = DEFAULT_SPIN_S,
        history: int = DEFAULT_HISTORY,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        sched_stat: SchedStatReading | None = None,
    ) -> None:
        self.rate_hz = _positive("rate_hz", rate_hz)
        if not (math.isfinite(spin_s) and spin_s >= 0.0):
            raise ClockError(f"spin_s must be a finite number >= 0 s, got {spin_s!r}")
        self.spin_s = float(spin_s)
        self._clock = clock
        self._sleep = sleep
        self.t0 = clock()
        self._log = _TickLog(history, 1.0 / self.rate_hz, self.t0, sched_stat)
        self._schedule = TickSchedule(1.0 / self.rate_hz, self.t0)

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
        due = self._schedule.due(k)
        late_by = max(0.0, started - due)
        self._log.record(started, late_by, k - wanted)
        return TickInfo(k=k, due=due, started=started, late_by=late_by)

    def stats(self) -> SchedulerStats:
        return self._log.stats()


#: TriggeredScheduler defaults, in periods: the shortest interval between two ticks (it
#: leaves a trigger at the tick rate a quarter period of jitter) and the wait for a
#: trigger after a triggered tick before ticking without one.
MIN_SPACING_PERIODS: Final = 0.75
TIMEOUT_PERIODS: Final = 1.5


class TriggeredScheduler:
    """Ticks paced by an outside trigger (the real-time autopilot: the arrival of a sensor
    sample), never faster than ``rate_hz``, and on a deadline when the trigger stays away.

    Times are s on a monotonic clock; P = 1 / rate_hz. The caller reports the triggers as
    it sees them (``trigger()``), takes the tick due now (``take()``: a ``TickInfo`` or
    None) and in between blocks, on whatever delivers the triggers, for at most
    ``wait_s()``. Triggers seen between two ticks are folded into the second: one tick.

    - Spacing: no tick starts sooner than ``min_spacing_s`` (default 0.75 P) after the
      previous one. A trigger that comes sooner waits for it: a trigger at the tick rate
      has a quarter period of jitter before it is delayed.
    - Rate: each tick takes the next slot of a grid of period P and may start at most one
      period before its slot; a tick later than its slot restarts the grid one period
      after itself, so lateness and silence save no credit. Over any span T there are at
      most T / P + 2 ticks, whatever the triggers do (a faster sensor). A trigger that
      comes too early for the grid is folded into the tick of the next trigger (or the
      deadline's): one sample waits, instead of every following one being held back.
    - Deadline: without a trigger a tick is due ``timeout_s`` (default 1.5 P) after the
      last triggered tick, then every P on that grid (slots missed by a late loop are
      skipped): the loop keeps its rate when the trigger dies. Such a tick has
      ``timed_out`` set.

    Statistics (``stats()``, the fields of ``SchedulerStats``): ``late_by`` is the start
    of a tick against the time it was due: for a triggered tick, when the trigger was
    reported or when the rules above released it, whichever is later; for a timed-out
    tick, its deadline (the first one it missed, when the loop was late). It is the
    loop's own reaction time (the trigger's jitter is its sender's). A tick is an
    overrun when it started a whole period or more after it was due, or when it folded
    several triggers that no rule held back (they came while the loop was busy, and
    each should have had its own tick); ``skipped`` counts the periods or the triggers
    so lost. With ``sched_stat`` (``ThreadSchedStat.read`` of the loop's thread), an
    overrun that the loop's own work does not explain is also counted in
    ``overruns_host`` (``SchedulerStats`` says when): the host's, not the loop's.
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        min_spacing_s: float | None = None,
        timeout_s: float | None = None,
        history: int = DEFAULT_HISTORY,
        clock: Callable[[], float] = time.monotonic,
        sched_stat: SchedStatReading | None = None,
    ) -> None:
        self.rate_hz = _positive("rate_hz", rate_hz)
        period = self.period_s
        spacing = period * MIN_SPACING_PERIODS if min_spacing_s is None else min_spacing_s
        if not (math.isfinite(spacing) and 0.0 <= spacing <= period):
            raise ClockError(f"min_spacing_s must be within 0..{period} s, got {spacing!r}")
        timeout = period * TIMEOUT_PERIODS if timeout_s is None else timeout_s
        if not (math.isfinite(timeout) and timeout >= period):
            raise ClockError(f"timeout_s must be at least one period, {period} s, got {timeout!r}")
        self.min_spacing_s = float(spacing)
        self.timeout_s = float(timeout)
        self._clock = clock
        self.t0 = clock()
        self._log = _TickLog(history, period, self.t0, sched_stat)
        self._k = 0
        #: Start of the last tick (None before the first).
        self._last: float | None = None
        #: The rate grid's next slot; the next tick may start one period before it.
        self._slot = self.t0
        #: When a tick is due without a trigger.
        self._deadline = self.t0 + self.timeout_s
        #: The first trigger since the last tick and how many came; the first that the
        #: rate grid let through (None: none yet).
        self._first: float | None = None
        self._triggers = 0
        self._eligible: float | None = None

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def trigger(self, count: int = 1) -> None:
        """Report ``count`` triggers seen now (0: none, for callers that count as they read)."""
        if count < 0:
            raise ClockError(f"a trigger count cannot be negative, got {count}")
        if not count:
            return
        now = self._clock()
        if self._first is None:
            self._first = now
        if self._eligible is None and now >= self._slot - self.period_s:
            self._eligible = now
        self._triggers += count

    def _earliest(self) -> float:
        """The earliest start of the next tick: spaced from the last, and no more than one
        period before its slot."""
        earliest = self._slot - self.period_s
        if self._last is not None:
            earliest = max(earliest, self._last + self.min_spacing_s)
        return earliest

    def next_due(self) -> float:
        """When the next tick is due (monotonic s), unless a trigger comes before."""
        earliest = self._earliest()
        deadline = max(self._deadline, earliest)
        return deadline if self._eligible is None else min(deadline, max(self._eligible, earliest))

    @property
    def last_tick_s(self) -> float:
        """When the last tick started (the clock's time; t0 before the first)."""
        return self.t0 if self._last is None else self._last

    def wait_s(self) -> float:
        """How long the caller may block waiting for triggers before the next ``take()``, s."""
        return max(0.0, self.next_due() - self._clock())

    def take(self) -> TickInfo | None:
        """The tick due now, if there is one (it starts now)."""
        now = self._clock()
        due = self.next_due()
        if now < due:
            return None
        period = self.period_s
        late_by = now - due
        lost = math.floor(late_by / period)
        triggered = self._first is not None
        if triggered:
            held = self._eligible != self._first or self._earliest() > self._first
            if not held:  # several triggers that no rule held back: the loop was busy
                lost = max(lost, self._triggers - 1)
            self._deadline = now + self.timeout_s
        else:  # the next deadline on the grid, those the loop was too late for skipped
            self._deadline += (math.floor((now - self._deadline) / period) + 1) * period
        self._slot = max(self._slot + period, now + period)
        self._last = now
        self._first = self._eligible = None
        self._triggers = 0
        self._log.record(now, late_by, lost)
        tick = TickInfo(k=self._k, due=due, started=now, late_by=late_by, timed_out=not triggered)
        self._k += 1
        return tick

    def stats(self) -> SchedulerStats:
        return self._log.stats()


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


#: Niceness the real-time loops ask for by default: a loop of a HIL run outranks a
#: compile job or a browser on a busy laptop without starving it (CFS gives nice -10
#: about 10 times the share of a nice-0 process; a real-time policy such as ArduPilot's
#: Linux HAL uses would let a runaway loop take the core).
REALTIME_NICE: Final = -10


def niceness() -> int:
    """This thread's niceness now (what ``raise_priority`` set, or the lower it kept)."""
    return os.getpriority(os.PRIO_PROCESS, 0)


def raise_priority(nice: int) -> str | None:
    """Set this process's niceness to ``nice`` (-20..19) unless it is already there or
    below (the priority is never lowered); None when done, else why not (a user without
    CAP_SYS_NICE may not go below 0: the loop then runs at its usual priority)."""
    if not -20 <= nice <= 19:
        raise ValueError(f"nice must be in -20..19, got {nice}")
    current = os.getpriority(os.PRIO_PROCESS, 0)
    if current <= nice:
        return None
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as exc:
        return f"cannot set nice {nice} ({exc.strerror}); running at nice {current}"
    return None
