"""Clocks of the HIL runtime (hil.clock): tick schedule, real-time scheduler, lockstep clock."""

from __future__ import annotations

import math
import statistics
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.clock import (
    Clock,
    ClockError,
    LockstepClock,
    RealTimeScheduler,
    TickSchedule,
)


class FakeTime:
    """A monotonic clock whose every reading costs 1 us, and a sleep that advances it."""

    def __init__(self, start: float = 1000.0) -> None:
        self.now = start

    def clock(self) -> float:
        self.now += 1e-6
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0.0
        self.now += seconds


# -- TickSchedule ---------------------------------------------------------------


def test_tick_schedule_takes_each_boundary_once_and_skips_missed_ones() -> None:
    ticks = TickSchedule(0.01, start_s=2.0)
    assert ticks.take(1.999) is None  # before the start
    assert ticks.take(2.0) == 0
    assert ticks.take(2.005) is None
    assert ticks.take(2.01) == 1
    assert ticks.take(2.055) == 5  # 2, 3 and 4 skipped: one tick, not a burst
    assert ticks.skipped == 3
    assert ticks.take(2.059) is None
    assert ticks.take(2.06) == 6  # still on the k * period grid after the gap
    assert ticks.due(6) == 2.0 + 6 * 0.01


def test_tick_schedule_rejects_bad_periods() -> None:
    for period in (0.0, -0.01, math.nan, math.inf):
        with pytest.raises(ClockError, match="period_s"):
            TickSchedule(period)
    with pytest.raises(ClockError, match="finite"):
        TickSchedule(0.01).take(math.nan)


@settings(max_examples=200, deadline=None)
@given(
    period=st.floats(1e-3, 2.0),
    gaps=st.lists(st.floats(0.0, 5.0), min_size=1, max_size=60),
)
def test_tick_schedule_property(period: float, gaps: list[float]) -> None:
    ticks = TickSchedule(period)
    t, taken = 0.0, []
    for gap in gaps:
        t += gap
        k = ticks.take(t)
        if k is not None:
            # The latest boundary at or before t, not an older one.
            assert ticks.due(k) <= t + 1e-9 < ticks.due(k + 1)
            taken.append(k)
    assert taken == sorted(set(taken))
    assert len(taken) + ticks.skipped == ticks.next_index


# -- RealTimeScheduler ----------------------------------------------------------


def test_real_time_ticks_do_not_drift() -> None:
    rate = 100.0
    sched = RealTimeScheduler(rate)
    ticks = [sched.wait_next() for _ in range(200)]
    ks = [tick.k for tick in ticks]
    assert ks == sorted(set(ks)) and ks[0] == 0
    for tick in ticks:
        # Due times come from k, not from a running sum.
        assert tick.due == sched.t0 + tick.k * sched.period_s
        assert tick.due == pytest.approx(sched.t0 + tick.k / rate, abs=1e-12)
        assert tick.started >= tick.due
        assert tick.late_by == pytest.approx(tick.started - tick.due, abs=1e-12)
    # Structure, not speed: on average the ticks start well within their period.
    assert statistics.fmean(t.late_by for t in ticks) < 0.5 / rate
    # 200 ticks end about 199 periods after t0, whatever the overruns on a slow machine.
    assert ticks[-1].k == 199 + sched.stats().skipped
    stats = sched.stats()
    assert stats.ticks == 200
    assert 0.0 <= stats.late_p50_ms <= stats.late_p99_ms <= stats.late_max_ms


def test_real_time_overrun_is_counted_and_skipped_without_burst() -> None:
    rate = 100.0
    sched = RealTimeScheduler(rate)
    for _ in range(3):
        sched.wait_next()
    time.sleep(3.5 / rate)  # the loop body takes 3.5 periods
    late = sched.wait_next()
    following = sched.wait_next()
    stats = sched.stats()
    assert stats.overruns >= 1
    assert late.k >= 5  # ticks 3 and 4 (at least) were skipped
    assert stats.skipped >= 2
    assert late.late_by < 1.0 / rate  # it runs the latest due tick, not an old one
    assert following.k > late.k
    assert following.due == sched.due(following.k)


def test_overrun_counting_on_a_fake_clock() -> None:
    fake = FakeTime()
    sched = RealTimeScheduler(100.0, spin_s=0.0, clock=fake.clock, sleep=fake.sleep)
    ks = []
    for i in range(10):
        tick = sched.wait_next()
        ks.append(tick.k)
        fake.now += 0.035 if i == 3 else 0.002  # tick 3's body overruns by 2.5 periods
    assert ks == [0, 1, 2, 3, 6, 7, 8, 9, 10, 11]
    stats = sched.stats()
    assert (stats.ticks, stats.overruns, stats.skipped) == (10, 1, 2)
    # Each reading costs 1 us, so ticks start microseconds late, the overrun 5 ms late.
    assert stats.late_max_ms == pytest.approx(5.0, abs=0.01)
    assert stats.late_p50_ms < 0.01


def test_scheduler_stats_before_any_tick_and_bad_arguments() -> None:
    stats = RealTimeScheduler(50.0).stats()
    assert stats.ticks == 0 and math.isnan(stats.late_p50_ms)
    for rate in (0.0, -5.0, math.nan, math.inf):
        with pytest.raises(ClockError, match="rate_hz"):
            RealTimeScheduler(rate)
    with pytest.raises(ClockError, match="spin_s"):
        RealTimeScheduler(50.0, spin_s=-1e-3)


# -- LockstepClock and the Clock protocol -----------------------------------------


def test_lockstep_time_is_exact_after_many_steps() -> None:
    clock = LockstepClock(0.1)
    clock.advance(3)
    assert clock.now_s == 0.3  # 3 * 0.1 in floats is 0.30000000000000004
    assert clock.now_usec == 300_000
    step = LockstepClock(0.02)
    for _ in range(100_000):
        step.advance()
    assert step.steps == 100_000
    assert step.now_usec == 2_000_000_000
    assert step.now_s == 2000.0
    assert LockstepClock(0.02).advance(10**9) == 2e7


def test_lockstep_clock_rejects_bad_steps() -> None:
    for dt in (0.0, -0.02, math.nan, 5e-7, 1.0 / 3.0):
        with pytest.raises(ClockError, match="dt_s"):
            LockstepClock(dt)
    with pytest.raises(ClockError, match="negative"):
        LockstepClock(0.02).advance(-1)


def test_both_clocks_satisfy_the_protocol() -> None:
    def elapsed_ms(clock: Clock) -> float:
        return clock.now_s * 1e3

    lockstep = LockstepClock(0.05)
    lockstep.advance(2)
    assert isinstance(lockstep, Clock)
    assert elapsed_ms(lockstep) == pytest.approx(100.0, abs=1e-12)
    fake = FakeTime()
    real = RealTimeScheduler(10.0, clock=fake.clock, sleep=fake.sleep)
    fake.now += 1.5
    assert isinstance(real, Clock)
    assert real.now_s == pytest.approx(1.5, abs=1e-5)
    assert real.now_usec == pytest.approx(1_500_000, abs=10)
