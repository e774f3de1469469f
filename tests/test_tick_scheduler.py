"""bd_ros.nodes.tick_scheduler: when the tick thread ticks, steps an owned clock and sleeps.

Plain Python driven with made-up clock readings, so nothing here depends on the machine's
timing except the Waker's own (its timeouts are checked from below only).
"""
from __future__ import annotations

import math
import threading
import time

import pytest

from bd_ros.nodes.tick_scheduler import (CATCH_UP_PERIODS, OutputSchedule, OwnedClock,
                                         RateMeter, TickScheduler, Waker, next_due)

MS = 1_000_000


def test_next_due_catches_up_short_delays_and_skips_long_ones():
    assert next_due(None, 1000, 100) == 1100                 # the first: a period from now
    assert next_due(1000, 900, 100) == 1000                  # not due yet: unchanged
    assert next_due(1000, 1030, 100) == 1100                 # late: the next on the grid
    # Up to CATCH_UP_PERIODS behind: the missed ones run back to back ...
    assert next_due(1000, 1000 + CATCH_UP_PERIODS * 100 + 50, 100) == 1100
    # ... further behind: skipped, the next on the grid after now.
    late = 1000 + (CATCH_UP_PERIODS + 1) * 100 + 50
    assert next_due(1000, late, 100) == 1000 + (CATCH_UP_PERIODS + 2) * 100


def test_the_scheduler_ticks_when_due_on_the_node_clock():
    now = [0]
    ticks = []
    s = TickScheduler(ticks.append, lambda: now[0], lambda: {'update_rate_hz': 10.0})
    assert s.run_due() == 0.1 and ticks == []                 # no time yet: nothing
    now[0] = 10**9
    s.run_due()
    now[0] += 50 * MS
    assert abs(s.run_due() - 0.05) < 1e-9                     # sleeps until the next tick
    now[0] += 50 * MS
    s.run_due()
    now[0] -= 10**9                                           # the clock jumps back
    s.run_due()
    assert ticks == [10**9, 10**9 + 100 * MS, 100 * MS]


def test_an_owned_clock_runs_real_time_factor_times_the_steady_clock_up_to_its_limit():
    published = []
    c = OwnedClock(published.append)
    c.run_due(0, 50.0, 2.0, 500.0, None)                     # the first step: 1 ns
    c.run_due(10 * MS, 50.0, 2.0, 500.0, None)               # 10 ms of steady time
    assert published == [1, 1 + 20 * MS]
    c.run_due(20 * MS, 50.0, 2.0, 500.0, limit_ns=25 * MS)   # no further than the limit
    assert c.sim_ns == 25 * MS
    c.run_due(20 * MS + 10**10, 50.0, 2.0, 500.0, None)      # a 10 s stall: a quarter second
    assert c.sim_ns == 25 * MS + 2 * OwnedClock.MAX_GAP_NS


def test_an_owned_clock_steps_at_most_max_tick_rate_times_a_second_at_any_factor():
    """At 50 Hz and 10000x a step per tick period would be 500000 a second: the clock steps
    max_tick_rate_hz times instead, each step covering factor / max_tick_rate_hz simulated
    seconds, and the factor holds over the run (no lead limit: the averaged models)."""
    published = []
    c = OwnedClock(published.append)
    steady, waits = 0, []
    while steady < 2 * 10**9:                               # two steady seconds
        wait = c.run_due(steady, 50.0, 10000.0, 400.0, None)
        waits.append(wait)
        steady += int(wait * 10**9) if wait > 0 else 1
    assert 790 <= len(published) <= 810                     # 400 a second
    steps = [b - a for a, b in zip(published, published[1:])]
    assert all(abs(d - 25 * 10**9) < 10**6 for d in steps)  # 10000 / 400 = 25 s each
    assert c.sim_ns == pytest.approx(10000 * 2 * 10**9, rel=0.01)
    # A late step covers the time elapsed and is not caught up by steps back to back.
    late = OwnedClock(published.append)
    late.run_due(0, 50.0, 10000.0, 400.0, None)
    assert late.run_due(30 * MS, 50.0, 10000.0, 400.0, None) == pytest.approx(2.5e-3)
    assert late.sim_ns == pytest.approx(10000 * 30 * MS, rel=1e-6)
    # Slow factors: one step a tick period, but at least MIN_STEP_RATE_HZ.
    assert OwnedClock.step_rate_hz(50.0, 2.0, 400.0) == 100.0
    assert OwnedClock.step_rate_hz(50.0, 0.01, 400.0) == OwnedClock.MIN_STEP_RATE_HZ


def test_a_rate_meter_measures_events_and_node_time_per_steady_second_over_its_window():
    m = RateMeter(window_s=1.0)
    assert math.isnan(m.event_rate_hz()) and not m.full
    for k in range(301):                                   # 3 s of 100 events a second,
        m.record(k * 10 * MS, k * 10 * MS * 250)           # node time 250x the steady time
    assert m.full and m.count == 301
    assert m.event_rate_hz() == pytest.approx(100.0)
    assert m.node_rate() == pytest.approx(250.0)
    assert m.events_per_node_second() == pytest.approx(100.0 / 250.0)
    for k in range(301, 311):                              # then half a second at 20 a second
        m.record(3 * 10**9 + (k - 300) * 50 * MS, 0)       # ... on a clock that went back
    assert not m.full                                      # restarted, not mixed with before
    assert m.event_rate_hz() == pytest.approx(20.0)


def test_outputs_are_due_at_their_rates_and_again_after_the_clock_goes_back():
    s = OutputSchedule({'markers': 'marker_rate_hz', 'path': 'path_rate_hz'})
    rates = {'marker_rate_hz': 10.0, 'path_rate_hz': 0.0}     # path disabled
    due = [(t, s.due(t * MS, rates, t * MS)) for t in range(0, 301, 50)]
    assert [t for t, names in due if names] == [0, 100, 200, 300]
    assert all(names in ((), ('markers',)) for _, names in due)
    assert s.due(50 * MS, rates, 350 * MS) == ('markers',)    # node time went back
    assert s.due(150 * MS, rates, 450 * MS) == ('markers',)   # ... and goes on from there
    s.restart('markers')
    assert s.due(160 * MS, rates, 460 * MS) == ('markers',)   # due at once after a restart


def test_outputs_come_at_most_at_their_rate_per_steady_second_in_fast_simulated_time():
    """Node time 1000x the steady clock: at 10 Hz an output would be due at every tick; it
    comes 10 times a steady second (and no more often than 10 per node-clock second when
    the node clock is the slower)."""
    s = OutputSchedule({'diagnostics': 'diagnostics_rate_hz'})
    rates = {'diagnostics_rate_hz': 10.0}
    ticks = [(k * 2 * MS, k * 2 * 10**9) for k in range(500)]   # 500 ticks in 1 steady s
    assert sum(bool(s.due(node, rates, steady)) for steady, node in ticks) == 10
    slow = OutputSchedule({'diagnostics': 'diagnostics_rate_hz'})
    ticks = [(k * 20 * MS, k * 2 * MS) for k in range(500)]     # node time 0.1x: 1 node s
    assert sum(bool(slow.due(node, rates, steady)) for steady, node in ticks) == 10


def test_the_waker_behaves_like_an_event():
    """The tick loop sleeps on Waker (threading.Event's contract for one waiter): a set()
    wakes a wait at once, one made while nobody waits is kept for the next wait, several
    count as one, and a wait without one lasts its timeout."""
    w = Waker()
    t = time.monotonic()
    w.wait(0.05)
    assert time.monotonic() - t >= 0.045                 # nothing set: the timeout
    w.set()
    w.set()                                              # twice: still one wake-up
    t = time.monotonic()
    w.wait(5.0)
    assert time.monotonic() - t < 1.0                    # kept from before the wait
    t = time.monotonic()
    w.wait(0.05)
    assert time.monotonic() - t >= 0.045                 # ... and consumed by it
    threading.Timer(0.1, w.set).start()
    t = time.monotonic()
    w.wait(5.0)
    assert 0.05 < time.monotonic() - t < 2.0             # woken from another thread
