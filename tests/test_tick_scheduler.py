"""bd_ros.nodes.tick_scheduler: when the tick thread ticks, steps an owned clock and sleeps.

Plain Python driven with made-up clock readings, so nothing here depends on the machine's
timing except the Waker's own (its timeouts are checked from below only).
"""
from __future__ import annotations

import threading
import time

from bd_ros.nodes.tick_scheduler import (CATCH_UP_PERIODS, OutputSchedule, OwnedClock,
                                         TickScheduler, Waker, next_due)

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
    c.run_due(0, 50.0, 2.0, None)                            # the first step: 1 ns
    c.run_due(10 * MS, 50.0, 2.0, None)                      # 10 ms of steady time
    assert published == [1, 1 + 20 * MS]
    c.run_due(20 * MS, 50.0, 2.0, limit_ns=25 * MS)          # no further than the limit
    assert c.sim_ns == 25 * MS
    c.run_due(20 * MS + 10**10, 50.0, 2.0, None)             # a 10 s stall: a quarter second
    assert c.sim_ns == 25 * MS + 2 * OwnedClock.MAX_GAP_NS


def test_outputs_are_due_at_their_rates_and_again_after_the_clock_goes_back():
    s = OutputSchedule({'markers': 'marker_rate_hz', 'path': 'path_rate_hz'})
    rates = {'marker_rate_hz': 10.0, 'path_rate_hz': 0.0}     # path disabled
    due = [(t, s.due(t * MS, rates)) for t in range(0, 301, 50)]
    assert [t for t, names in due if names] == [0, 100, 200, 300]
    assert all(names in ((), ('markers',)) for _, names in due)
    assert s.due(50 * MS, rates) == ('markers',)              # time went back
    s.restart('markers')
    assert s.due(60 * MS, rates) == ('markers',)              # due at once after a restart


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
