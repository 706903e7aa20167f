"""Clocks of the HIL runtime (hil.clock): tick schedule, real-time and triggered schedulers,
lockstep clock."""

from __future__ import annotations

import itertools
import math
import random
import statistics
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.clock import (
    OWN_OVERRUNS_KEPT,
    Clock,
    ClockError,
    LockstepClock,
    RealTimeScheduler,
    ThreadSchedStat,
    TickInfo,
    TickSchedule,
    TriggeredScheduler,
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


def test_an_overrun_is_the_loops_own_only_when_it_ran_and_did_not_wait() -> None:
    """At 100 Hz (half a period: 5 ms) an overrun is the host's when the loop's thread
    waited for a CPU 5 ms or more since the tick before, or ran less than 5 ms (kept off
    a CPU otherwise: a lock, a page, the disk); the loop's own when it ran 5 ms or more
    and waited less. The own ones are kept with what the thread did."""
    fake = FakeTime()
    ran, waited = [0.0], [0.0]
    sched = RealTimeScheduler(
        100.0,
        spin_s=0.0,
        clock=fake.clock,
        sleep=fake.sleep,
        sched_stat=lambda: (ran[0], waited[0]),
    )
    # tick: (wall time of its body, time on a CPU, time waiting for one), s
    bodies = {
        2: (0.035, 0.030, 0.0049),  # own: ran 30 ms, waited just under 5 ms
        5: (0.035, 0.030, 0.0051),  # host: waited just over
        8: (0.035, 0.0049, 0.0),  # host: hardly ran (blocked, not runnable)
        11: (0.035, 0.0051, 0.0),  # own: ran just over
        14: (0.002, 0.002, 0.030),  # waited 30 ms but did not overrun: not counted
    }
    for i in range(17):
        sched.wait_next()
        body, on_cpu, wait = bodies.get(i, (0.002, 0.002, 0.0))
        fake.now += body
        ran[0] += on_cpu
        waited[0] += wait
    stats = sched.stats()
    assert (stats.overruns, stats.overruns_host) == (4, 2)
    first, second = stats.own_overruns
    assert first.ran_ms == pytest.approx(30.0) and first.waited_ms == pytest.approx(4.9)
    assert first.interval_ms == pytest.approx(35.0, abs=0.01)  # tick 2 to the next (1 us a read)
    assert second.ran_ms == pytest.approx(5.1) and second.waited_ms == 0.0
    assert second.at_s > first.at_s > 0.0


def test_only_the_latest_own_overruns_are_kept() -> None:
    fake = FakeTime()
    ran = [0.0]
    sched = RealTimeScheduler(
        100.0, spin_s=0.0, clock=fake.clock, sleep=fake.sleep, sched_stat=lambda: (ran[0], 0.0)
    )
    for _ in range(2 * OWN_OVERRUNS_KEPT):
        sched.wait_next()
        fake.now += 0.025
        ran[0] += 0.025
    stats = sched.stats()
    assert stats.overruns == 2 * OWN_OVERRUNS_KEPT - 1 and stats.overruns_host == 0
    kept = [o.at_s for o in stats.own_overruns]
    assert len(kept) == OWN_OVERRUNS_KEPT and kept == sorted(kept)
    assert kept[-1] == pytest.approx(fake.now - 0.025 - sched.t0)


def test_without_a_scheduler_reading_no_overrun_is_the_hosts() -> None:
    fake = FakeTime()
    sched = RealTimeScheduler(
        100.0, spin_s=0.0, clock=fake.clock, sleep=fake.sleep, sched_stat=lambda: None
    )
    for i in range(5):
        sched.wait_next()
        fake.now += 0.035 if i == 2 else 0.002
    stats = sched.stats()
    assert (stats.overruns, stats.overruns_host, stats.own_overruns) == (1, 0, ())


def test_folded_triggers_are_the_loops_own_only_when_it_was_busy() -> None:
    """Two samples read together after 45 ms at 50 Hz (half a period: 10 ms): the host's
    when the loop waited for a CPU, or when it hardly ran (the sender bunched them); the
    loop's own when it ran and did not wait."""
    clock = ManualTime()
    ran, waited = [0.0], [0.0]
    sched = TriggeredScheduler(50.0, clock=clock, sched_stat=lambda: (ran[0], waited[0]))
    sched.trigger()
    assert sched.take() is not None
    for on_cpu, wait in ((0.030, 0.011), (0.002, 0.0), (0.030, 0.009)):
        clock.now += 0.045
        ran[0] += on_cpu
        waited[0] += wait
        sched.trigger(2)
        assert sched.take() is not None
    stats = sched.stats()
    assert (stats.overruns, stats.overruns_host) == (3, 2)
    (own,) = stats.own_overruns
    assert (own.ran_ms, own.waited_ms) == (pytest.approx(30.0), pytest.approx(9.0))


def test_thread_sched_stat_reads_the_kernels_first_two_fields(tmp_path: Path) -> None:
    stat = tmp_path / "schedstat"
    stat.write_text("5000000 3400000000 17\n")
    reading = ThreadSchedStat(str(stat))
    assert reading.read() == pytest.approx((0.005, 3.4))
    for bad in ("garbage\n", "5000000\n", "5000000 x 17\n"):
        stat.write_text(bad)
        assert reading.read() is None, bad
    reading.close()
    assert reading.read() is None
    assert ThreadSchedStat(str(tmp_path / "absent")).read() is None
    here = ThreadSchedStat()  # this thread's, where the kernel keeps it
    first = here.read()
    if first is not None:
        sum(range(200_000))  # a few ms on a CPU
        second = here.read()
        assert second is not None
        assert 0.0 < first[0] < second[0] and 0.0 <= first[1] <= second[1]
    here.close()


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


# -- TriggeredScheduler ------------------------------------------------------------


class ManualTime:
    """A monotonic clock that moves only when the test moves it."""

    def __init__(self, start: float = 500.0) -> None:
        self.now = start

    def __call__(self) -> float:
        return self.now


def drive(
    rate: float, triggers: list[float], span_s: float, **kwargs: float
) -> tuple[TriggeredScheduler, list[TickInfo], float]:
    """A loop on a TriggeredScheduler, as the real-time autopilot runs it: take the tick
    due, else wait until the next trigger or the scheduler's wake-up time and report the
    triggers seen. ``triggers``: times after the start, s. Returns the ticks and the start."""
    clock = ManualTime()
    sched = TriggeredScheduler(rate, clock=clock, **kwargs)
    start = clock.now
    pending = sorted(start + t for t in triggers)
    ticks: list[TickInfo] = []
    i = 0
    while clock.now < start + span_s:
        tick = sched.take()
        if tick is not None:
            ticks.append(tick)
            continue
        wake = sched.next_due() if i == len(pending) else min(pending[i], sched.next_due())
        clock.now = max(clock.now, wake)
        seen = i
        while i < len(pending) and pending[i] <= clock.now:
            i += 1
        sched.trigger(i - seen)
    return sched, ticks, start


def test_triggers_at_the_rate_each_tick_at_once() -> None:
    rate, period = 50.0, 0.02
    rng = random.Random(4)
    # A sensor at the tick rate whose samples come up to 4 ms late (its loop's jitter).
    triggers = [k * period + rng.uniform(0.0, 0.004) for k in range(100)]
    sched, ticks, start = drive(rate, triggers, 100 * period + 0.02)
    assert len(ticks) == 100 + 1  # the last: 1.5 periods after the last trigger
    for trigger, tick in zip(triggers, ticks, strict=False):
        assert tick.started == pytest.approx(start + trigger, abs=1e-12)
        assert not tick.timed_out and tick.late_by == pytest.approx(0.0, abs=1e-12)
    assert ticks[-1].timed_out
    assert ticks[-1].due == pytest.approx(ticks[-2].started + 1.5 * period, abs=1e-12)
    stats = sched.stats()
    assert (stats.ticks, stats.overruns, stats.skipped) == (101, 0, 0)


def test_without_triggers_ticks_keep_the_rate_on_their_grid() -> None:
    period = 0.01
    _, ticks, start = drive(100.0, [0.0], 1.0)
    assert not ticks[0].timed_out and all(t.timed_out for t in ticks[1:])
    # 1.5 periods after the last triggered tick, then every period.
    dues = [t.due - start for t in ticks[1:]]
    assert dues[0] == pytest.approx(1.5 * period, abs=1e-9)
    assert dues == pytest.approx([(1.5 + k) * period for k in range(len(dues))], abs=1e-9)
    assert len(ticks) == 1 + math.floor((1.0 - 1.5 * period) / period) + 1


def test_a_late_loop_skips_missed_deadlines_and_counts_an_overrun() -> None:
    clock = ManualTime()
    sched = TriggeredScheduler(100.0, clock=clock)
    clock.now += 0.015
    first = sched.take()  # at its deadline: no trigger came
    assert first is not None and first.timed_out and first.late_by == 0.0
    clock.now += 0.0351  # the body ran 3.5 periods: deadlines at +10, +20, +30 ms passed
    late = sched.take()
    assert late is not None and late.due == pytest.approx(first.due + 0.01, abs=1e-12)
    assert late.late_by == pytest.approx(0.0251, abs=1e-9)
    stats = sched.stats()
    assert (stats.overruns, stats.skipped) == (1, 2)  # one tick for three deadlines
    # Back on the grid (+40 ms, +50 ms...) but never closer than the spacing to a tick.
    spaced = late.started + sched.min_spacing_s
    assert sched.next_due() == pytest.approx(max(first.due + 0.04, spaced), abs=1e-12)
    for _ in range(3):
        clock.now = sched.next_due()
        assert sched.take() is not None
    assert sched.next_due() == pytest.approx(first.due + 0.07, abs=1e-12)


def test_triggers_folded_while_the_loop_was_busy_are_an_overrun() -> None:
    clock = ManualTime()
    sched = TriggeredScheduler(50.0, clock=clock)
    sched.trigger()
    assert sched.take() is not None
    clock.now += 0.045  # busy: the next two samples came meanwhile and are read together
    sched.trigger(2)
    tick = sched.take()
    assert tick is not None and not tick.timed_out
    stats = sched.stats()
    assert (stats.ticks, stats.overruns, stats.skipped) == (2, 1, 1)


@pytest.mark.parametrize("ratio", [1.1, 1.5, 2.0, 4.0, 8.0])
def test_faster_triggers_do_not_raise_the_tick_rate(ratio: float) -> None:
    rate, span = 50.0, 2.0
    triggers = [k / (rate * ratio) for k in range(math.ceil(span * rate * ratio))]
    sched, ticks, _ = drive(rate, triggers, span)
    assert span * rate - 1 <= len(ticks) <= span * rate + 2
    gaps = [b.started - a.started for a, b in itertools.pairwise(ticks)]
    assert min(gaps) >= sched.min_spacing_s - 1e-12
    assert not any(t.timed_out for t in ticks)
    assert sched.stats().overruns == 0  # folding a faster sensor is not a missed deadline


@settings(max_examples=150, deadline=None)
@given(
    gaps=st.lists(st.floats(0.0, 0.08), min_size=1, max_size=80),
    spacing=st.sampled_from([None, 0.0, 0.01, 0.02]),
)
def test_triggered_scheduler_property(gaps: list[float], spacing: float | None) -> None:
    rate, period = 50.0, 0.02
    triggers = list(itertools.accumulate(gaps))
    span = triggers[-1] + 0.1
    sched, ticks, start = drive(rate, triggers, span, min_spacing_s=spacing)
    starts = [t.started for t in ticks]
    gaps_between = [b - a for a, b in itertools.pairwise(starts)]
    # Spaced, never silent longer than the timeout, never more than T / P + 2 in any span.
    assert all(g >= sched.min_spacing_s - 1e-9 for g in gaps_between)
    assert starts[0] - start <= sched.timeout_s + 1e-9
    assert all(g <= sched.timeout_s + 1e-9 for g in gaps_between)
    for i, j in itertools.combinations(range(len(starts)), 2):
        assert j - i + 1 <= (starts[j] - starts[i]) / period + 2 + 1e-9
    # Every trigger is served by a tick within the timeout.
    for t in triggers:
        served = [s for s in starts if s >= start + t - 1e-12]
        assert served and served[0] - (start + t) <= sched.timeout_s + 1e-9
    assert all(t.late_by == pytest.approx(0.0, abs=1e-9) for t in ticks)


def test_triggered_scheduler_rejects_bad_arguments() -> None:
    for rate in (0.0, -1.0, math.nan):
        with pytest.raises(ClockError, match="rate_hz"):
            TriggeredScheduler(rate)
    with pytest.raises(ClockError, match="min_spacing_s"):
        TriggeredScheduler(50.0, min_spacing_s=0.03)
    with pytest.raises(ClockError, match="timeout_s"):
        TriggeredScheduler(50.0, timeout_s=0.01)
    with pytest.raises(ClockError, match="negative"):
        TriggeredScheduler(50.0).trigger(-1)
    stats = TriggeredScheduler(50.0).stats()
    assert stats.ticks == 0 and math.isnan(stats.late_p99_ms)


def test_last_tick_time_is_when_the_last_tick_started() -> None:
    clock = ManualTime()
    sched = TriggeredScheduler(50.0, clock=clock)
    assert sched.last_tick_s == sched.t0  # no tick yet
    clock.now += 0.003
    sched.trigger()
    tick = sched.take()
    assert tick is not None and sched.last_tick_s == tick.started == clock.now
    clock.now += 0.001
    assert sched.take() is None and sched.last_tick_s == tick.started


def test_raise_priority_never_lowers_it_and_says_why_it_cannot() -> None:
    import os
    import subprocess
    import sys

    from hil.clock import raise_priority

    with pytest.raises(ValueError, match=r"nice must be in -20\.\.19"):
        raise_priority(-21)
    # In a child, so this process keeps its priority: a nicer request changes nothing,
    # and going below 0 as a user without CAP_SYS_NICE is refused with the reason. The
    # child's niceness is taken relative to the one it inherits (the suite may run under
    # `nice`).
    code = (
        "import os; from hil.clock import niceness, raise_priority\n"
        "mine = os.nice(5)\n"
        "assert raise_priority(min(mine + 5, 19)) is None\n"
        "assert os.getpriority(os.PRIO_PROCESS, 0) == mine == niceness()\n"
        "why = raise_priority(-10)\n"
        "now = os.getpriority(os.PRIO_PROCESS, 0)\n"
        "assert niceness() == now\n"
        "refused = why is not None and why.startswith('cannot set nice -10')\n"
        "assert (why is None and now == -10) or (refused and now == mine)\n"
        "print(why is None)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(os.geteuid() == 0)
