"""The dynamics node's tick thread: when to tick, when to step an owned clock, when to sleep.

Plain Python (threads and the steady clock, no rclpy), so the node hands it callables:

- :class:`TickScheduler` runs ``tick(now_ns)`` in its own thread whenever a tick is due on the
  node clock, sleeping on a :class:`Waker` in between. It does what a timer on the node clock
  would do, without the executor's per-wake-up cost, which at 1 kHz is larger than the tick
  itself.
- :class:`OwnedClock` is the simulated time a node defines with ``publish_clock``: stepped
  ``real_time_factor`` times the steady time elapsed, at most ``max_tick_rate_hz`` steps a
  steady second (beyond that each tick integrates a longer step), never further ahead of the
  state than the model's step cap allows.
- :class:`RateMeter` measures what a loop on a node clock achieves (events per steady second,
  node-clock seconds per steady second), for the diagnostics.
- :class:`OutputSchedule` says which low-rate outputs (markers, path, diagnostics) are due
  after a tick; :func:`next_due` is the rule all of them share.
"""
from __future__ import annotations

import collections
import math
import threading
import time
import traceback
from typing import Any, Callable, Mapping

__all__ = ['Waker', 'next_due', 'CATCH_UP_PERIODS', 'OwnedClock', 'RateMeter',
           'LockstepWait', 'OutputSchedule', 'TickScheduler']

_NS = 1_000_000_000
#: Ticks late by up to this many periods are caught up (run back to back), so that a loaded
#: machine still publishes the nominal rate on average; beyond it the schedule restarts.
CATCH_UP_PERIODS = 5
#: Longest sleep of the tick thread (s): it looks at the clock at least this often.
_MAX_WAIT_S = 0.1


def next_due(due: int | None, now: int, period: int) -> int:
    """When to run next after running at ``now`` something that was due at ``due``.

    ``due + period``, so that short delays are caught up; if that is more than
    :data:`CATCH_UP_PERIODS` behind ``now`` (a stall, a clock jump), the missed ones are
    skipped as rcl timers do. ``now + period`` for the first.
    """
    if due is None:
        return now + period
    if now < due:
        return due
    nxt = due + period
    if nxt <= now - CATCH_UP_PERIODS * period:
        nxt = due + ((now - due) // period + 1) * period
    return nxt


class Waker:
    """``threading.Event`` for one waiting thread, as two C calls on a lock.

    ``wait(timeout)`` returns at the first ``set()`` since the last wait ended, or at the
    timeout; a ``set()`` while nobody waits makes the next wait return at once. (An Event runs
    some fifteen lines of Python per wait; at 1 kHz that is a real share of the tick thread's
    CPU.)
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._lock.acquire()                # held = not set

    def set(self) -> None:
        try:
            self._lock.release()
        except RuntimeError:                # already set
            pass

    def wait(self, timeout: float) -> None:
        self._lock.acquire(timeout=timeout)  # a set() consumed, or the timeout (still held)


class OwnedClock:
    """Simulated time owned by the node (``publish_clock``), starting at zero.

    Each step advances it by ``real_time_factor`` times the steady time elapsed since the last
    step, so the factor holds on average whatever the steps' timing. Steps come
    :meth:`step_rate_hz` times a steady second: one per tick period of simulated time while
    that is at most ``max_tick_rate_hz``; above it, each step (and the tick at it) covers
    ``real_time_factor / max_tick_rate_hz`` simulated seconds.

    Parameters
    ----------
    publish : callable(int)
        Called with the new simulated time (ns) at each step: the node sets its clock to it
        and publishes it on ``/clock``.
    """

    #: Longest steady-time gap (ns) one step turns into simulated time: a stalled process
    #: (suspended, overloaded) resumes without a huge jump of time.
    MAX_GAP_NS = _NS // 4
    #: Fewest steps per steady second: at a low factor other nodes still see time move
    #: between ticks.
    MIN_STEP_RATE_HZ = 10.0

    def __init__(self, publish: Callable[[int], None]):
        self._publish = publish
        self.sim_ns = 0
        self._last_steady_ns: int | None = None
        self._next_step_ns: int | None = None      # steady time of the next step

    @classmethod
    def step_rate_hz(cls, update_rate_hz: float, real_time_factor: float,
                     max_tick_rate_hz: float) -> float:
        """Clock steps per steady second: ``update_rate_hz * real_time_factor`` (one per
        tick period), at least :data:`MIN_STEP_RATE_HZ` and at most ``max_tick_rate_hz``."""
        return min(max(update_rate_hz * real_time_factor, cls.MIN_STEP_RATE_HZ),
                   max_tick_rate_hz)

    def run_due(self, now_steady_ns: int, update_rate_hz: float, real_time_factor: float,
                max_tick_rate_hz: float, limit_ns: int | None) -> float:
        """Step if a step is due at steady time ``now_steady_ns``; return the seconds until
        the next one. ``limit_ns``: the latest simulated time allowed (a model slower than
        ``real_time_factor`` slows time down rather than lagging behind it), or None."""
        rate = self.step_rate_hz(update_rate_hz, real_time_factor, max_tick_rate_hz)
        period = int(_NS / rate)
        if self._next_step_ns is None or now_steady_ns >= self._next_step_ns:
            self._step(now_steady_ns, real_time_factor, limit_ns)
            nxt = now_steady_ns if self._next_step_ns is None else self._next_step_ns
            nxt += period
            # Late steps are not caught up: each step covers the time elapsed since the last,
            # so steps run back to back would only add ticks of almost no simulated time.
            self._next_step_ns = nxt if nxt > now_steady_ns else now_steady_ns + period
        return (self._next_step_ns - now_steady_ns) / _NS

    def seconds_to_next_step(self, now_steady_ns: int) -> float:
        """Steady seconds from ``now_steady_ns`` to the next step (0: due now)."""
        if self._next_step_ns is None:
            return 0.0
        return max(0.0, (self._next_step_ns - now_steady_ns) / _NS)

    def _step(self, now_steady_ns: int, real_time_factor: float, limit_ns: int | None) -> None:
        """Advance simulated time by real_time_factor times the steady time elapsed."""
        if self._last_steady_ns is None:
            self._last_steady_ns = now_steady_ns
        wall_ns = min(now_steady_ns - self._last_steady_ns, self.MAX_GAP_NS)
        self._last_steady_ns = now_steady_ns
        target = self.sim_ns + max(1, int(round(wall_ns * real_time_factor)))
        if limit_ns is not None:
            target = min(target, limit_ns)
        if target <= self.sim_ns:
            return
        self.sim_ns = target
        self._publish(target)


class RateMeter:
    """How fast a loop on a node clock runs: its events per steady second and node-clock
    seconds per steady second, over the last ``window_s`` steady seconds.

    :meth:`record` is called at each event (a tick, a control update) with the steady time
    and the node-clock time it was at. A node clock that goes back restarts the measurement.
    """

    def __init__(self, window_s: float = 2.0):
        if not window_s > 0:
            raise ValueError(f'window_s must be positive, got {window_s!r}')
        self._window_ns = int(window_s * _NS)
        self._samples: collections.deque[tuple[int, int]] = collections.deque()
        self.count = 0          # events recorded in all

    def record(self, steady_ns: int, node_ns: int) -> None:
        s = self._samples
        if s and node_ns < s[-1][1]:
            s.clear()
        s.append((steady_ns, node_ns))
        self.count += 1
        while len(s) > 2 and s[1][0] <= steady_ns - self._window_ns:
            s.popleft()

    def span_s(self) -> float:
        """Steady seconds the current measurement covers (at most about ``window_s``)."""
        s = self._samples
        return (s[-1][0] - s[0][0]) / _NS if len(s) >= 2 else 0.0

    @property
    def full(self) -> bool:
        """True once the measurement covers the whole window (a rate worth acting on)."""
        return self.span_s() >= 0.95 * self._window_ns / _NS

    def event_rate_hz(self) -> float:
        """Events per steady second (NaN before two events)."""
        span = self.span_s()
        return (len(self._samples) - 1) / span if span > 0 else math.nan

    def node_rate(self) -> float:
        """Node-clock seconds per steady second: the real-time factor achieved (NaN before
        two events)."""
        s, span = self._samples, self.span_s()
        return (s[-1][1] - s[0][1]) / _NS / span if span > 0 else math.nan

    def events_per_node_second(self) -> float:
        """Events per node-clock second (NaN until the node clock has moved)."""
        s = self._samples
        node_s = (s[-1][1] - s[0][1]) / _NS if len(s) >= 2 else 0.0
        return (len(s) - 1) / node_s if node_s > 0 else math.nan


class LockstepWait:
    """How much steady (wall) time a lockstep node has spent waiting for schedules.

    :meth:`account` is called often (before each clock step) with whether the node is
    waiting now; the totals count from the first call.
    """

    def __init__(self):
        self._first_ns: int | None = None
        self._since_ns: int | None = None     # steady time the current wait began
        self._total_ns = 0

    def account(self, waiting: bool, steady_ns: int) -> None:
        if self._first_ns is None:
            self._first_ns = steady_ns
        if waiting and self._since_ns is None:
            self._since_ns = steady_ns
        elif not waiting and self._since_ns is not None:
            self._total_ns += steady_ns - self._since_ns
            self._since_ns = None

    def waited_s(self, steady_ns: int) -> float:
        """Steady seconds of the current wait (0: not waiting)."""
        return 0.0 if self._since_ns is None else (steady_ns - self._since_ns) / _NS

    def total_s(self, steady_ns: int) -> float:
        """Steady seconds spent waiting in all, the current wait included."""
        return self._total_ns / _NS + self.waited_s(steady_ns)

    def share(self, steady_ns: int) -> float:
        """Fraction of the steady time since the first call spent waiting (NaN before)."""
        if self._first_ns is None or steady_ns <= self._first_ns:
            return math.nan
        return self.total_s(steady_ns) / ((steady_ns - self._first_ns) / _NS)


class OutputSchedule:
    """Which of several outputs, each at its own rate, are due.

    Parameters
    ----------
    rate_params : mapping
        Output name -> the parameter giving its rate (Hz; 0 disables it).

    An output is due at ``rate`` per second of the node clock, and at most ``rate`` per steady
    second: in simulated time faster than the wall clock it would otherwise be due at every
    tick. :meth:`due` is called after every tick and answers in a comparison while no output
    can be due (the node-clock window ``[prev, next)`` in which none is).
    """

    def __init__(self, rate_params: Mapping[str, str]):
        self._rate_params = dict(rate_params)
        self._due_ns: dict[str, int | None] = {name: None for name in self._rate_params}
        self._steady_due_ns: dict[str, int] = {name: 0 for name in self._rate_params}
        self._prev_ns, self._next_ns = float('inf'), -float('inf')

    def due(self, now: int, values: Mapping[str, Any], steady_ns: int) -> tuple[str, ...]:
        """The outputs due at node-clock time ``now`` and steady time ``steady_ns`` (each at
        most once a call); a node clock that went back makes them due again."""
        prev, self._prev_ns = self._prev_ns, now
        if prev <= now < self._next_ns:
            return ()
        out = []
        soonest = float('inf')
        for name, param in self._rate_params.items():
            rate = values[param]
            if rate <= 0:
                continue
            due = self._due_ns[name]
            period = int(_NS / rate)
            went_back = due is not None and now < due - 2 * period
            if due is None or went_back or (now >= due
                                            and steady_ns >= self._steady_due_ns[name]):
                out.append(name)
                self._due_ns[name] = due = next_due(None if went_back else due, now, period)
                self._steady_due_ns[name] = steady_ns + period
            soonest = min(soonest, due)
        self._next_ns = soonest
        return tuple(out)

    def restart(self, name: str) -> None:
        """Make ``name`` due at the next call, then at its (new) rate."""
        self._due_ns[name] = None
        self._steady_due_ns[name] = 0
        self._next_ns = -float('inf')


class TickScheduler:
    """Runs ``tick(now_ns)`` in a thread whenever a tick is due on the node clock.

    Parameters
    ----------
    tick : callable(int)
        The work, given the node-clock time (ns).
    now_ns : callable() -> int
        The node clock (0 or less: no time yet, e.g. no ``/clock`` received).
    settings : callable() -> mapping
        The current parameters (``update_rate_hz``, ``real_time_factor``,
        ``max_tick_rate_hz``).
    clock : OwnedClock, optional
        Simulated time this node owns; the thread steps it.
    limit_ns : callable() -> int or None
        With ``clock``: the latest simulated time a step may reach.
    clock_is_external : callable() -> bool
        True while the node clock follows ``/clock`` (``use_sim_time``): the thread then
        sleeps until :meth:`wake` (called on each clock jump) instead of until the next tick.
    on_failure : callable(str)
        Called with the traceback if ``tick`` raises; the thread then ends.
    must_tick : callable(int) -> bool
        With ``clock``: True when a tick must run at the current time although none is due
        on the tick grid (the clock stopped at ``limit_ns``, where lockstep publishes the
        state before it waits). Such a tick keeps the grid.
    """

    def __init__(self, tick: Callable[[int], None], now_ns: Callable[[], int],
                 settings: Callable[[], Mapping[str, Any]], *, clock: OwnedClock | None = None,
                 limit_ns: Callable[[], int | None] = lambda: None,
                 clock_is_external: Callable[[], bool] = lambda: False,
                 on_failure: Callable[[str], None] = lambda text: None,
                 must_tick: Callable[[int], bool] = lambda now: False,
                 name: str = 'tick'):
        self._tick, self._now_ns, self._settings = tick, now_ns, settings
        self._must_tick = must_tick
        self._clock, self._limit_ns = clock, limit_ns
        self._clock_is_external, self._on_failure = clock_is_external, on_failure
        self._waker = Waker()
        self._due_ns: int | None = None
        self._running = False
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> None:
        self._running = True
        self._thread.start()

    def stop(self) -> None:
        """Ask the thread to end (it finishes the tick it is in)."""
        self._running = False
        self._waker.set()

    def join(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for the thread to end (not from the thread itself)."""
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def wake(self) -> None:
        """Look at the clock now (it jumped, or time started)."""
        self._waker.set()

    def _loop(self) -> None:
        try:
            while self._running:
                timeout = self.run_due()
                if timeout > 0.0:
                    self._waker.wait(timeout)
        except Exception:  # noqa: BLE001 - the process must not live on without its tick
            if self._running:
                self._on_failure(traceback.format_exc())

    def run_due(self) -> float:
        """Step the owned clock and run the tick if due; return how long (s, steady) to sleep
        before the next is due, at most 0.1 s."""
        v = self._settings()
        clock = self._clock
        limit = None
        if clock is not None:
            limit = self._limit_ns()
            clock.run_due(time.monotonic_ns(), v['update_rate_hz'], v['real_time_factor'],
                          v['max_tick_rate_hz'], limit)
        now = self._now_ns()
        if now > 0:                 # else no time yet (use_sim_time before the first /clock)
            due = self._due_ns
            period = int(_NS / v['update_rate_hz'])
            if due is not None and now < due - 2 * period:
                due = None          # the clock jumped back: start again from now
            if due is None or now >= due:
                self._tick(now)
                self._due_ns = next_due(due, now, period)
            elif clock is not None and self._must_tick(now):
                self._tick(now)
        # The wait counts from now, after the tick. Under an external clock its jump callback
        # wakes the loop; a clock stopped at its limit is woken by what lifts it.
        if clock is not None and limit is not None and clock.sim_ns >= limit:
            wait = _MAX_WAIT_S
        elif clock is not None:
            wait = clock.seconds_to_next_step(time.monotonic_ns())
        elif now > 0 and not self._clock_is_external():
            wait = (self._due_ns - self._now_ns()) / _NS
        else:
            wait = _MAX_WAIT_S
        return min(max(wait, 0.0), _MAX_WAIT_S)
