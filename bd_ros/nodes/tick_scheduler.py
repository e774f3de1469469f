"""The dynamics node's tick thread: when to tick, when to step an owned clock, when to sleep.

Plain Python (threads and the steady clock, no rclpy), so the node hands it callables:

- :class:`TickScheduler` runs ``tick(now_ns)`` in its own thread whenever a tick is due on the
  node clock, sleeping on a :class:`Waker` in between. It does what a timer on the node clock
  would do, without the executor's per-wake-up cost, which at 1 kHz is larger than the tick
  itself.
- :class:`OwnedClock` is the simulated time a node defines with ``publish_clock``: stepped
  ``real_time_factor`` times the steady time elapsed, never further ahead of the state than
  the ticker allows.
- :class:`OutputSchedule` says which low-rate outputs (markers, path, diagnostics) are due
  after a tick; :func:`next_due` is the rule all of them share.
"""
from __future__ import annotations

import threading
import time
import traceback
from typing import Any, Callable, Mapping

__all__ = ['Waker', 'next_due', 'CATCH_UP_PERIODS', 'OwnedClock', 'OutputSchedule',
           'TickScheduler']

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

    Parameters
    ----------
    publish : callable(int)
        Called with the new simulated time (ns) at each step: the node sets its clock to it
        and publishes it on ``/clock``.
    """

    #: Longest steady-time gap (ns) one step turns into simulated time: a stalled process
    #: (suspended, overloaded) resumes without a huge jump of time.
    MAX_GAP_NS = _NS // 4

    def __init__(self, publish: Callable[[int], None]):
        self._publish = publish
        self.sim_ns = 0
        self._last_steady_ns: int | None = None
        self._next_step_ns: int | None = None      # steady time of the next step

    @staticmethod
    def step_rate_hz(update_rate_hz: float, real_time_factor: float) -> float:
        """Clock steps per steady second: what the ticks need, but at least 10 (other nodes
        see time move) and at most 200 unless the tick rate is higher (at real_time_factor
        100 a 50 Hz tick would need 5000 steps a second: ticks then integrate longer
        steps)."""
        rate = update_rate_hz * real_time_factor
        return min(max(rate, 10.0), max(200.0, update_rate_hz))

    def run_due(self, now_steady_ns: int, update_rate_hz: float, real_time_factor: float,
                limit_ns: int | None) -> float:
        """Step if a step is due at steady time ``now_steady_ns``; return the seconds until
        the next one. ``limit_ns``: the latest simulated time allowed (a model slower than
        ``real_time_factor`` slows time down rather than lagging behind it), or None."""
        period = int(_NS / self.step_rate_hz(update_rate_hz, real_time_factor))
        if self._next_step_ns is None or now_steady_ns >= self._next_step_ns:
            self._step(now_steady_ns, real_time_factor, limit_ns)
            self._next_step_ns = next_due(self._next_step_ns, now_steady_ns, period)
        return (self._next_step_ns - now_steady_ns) / _NS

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


class OutputSchedule:
    """Which of several outputs, each at its own rate on the node clock, are due.

    Parameters
    ----------
    rate_params : mapping
        Output name -> the parameter giving its rate (Hz; 0 disables it).

    :meth:`due` is called after every tick and answers in a comparison while no output can be
    due (the node-clock window ``[prev, next)`` in which none is).
    """

    def __init__(self, rate_params: Mapping[str, str]):
        self._rate_params = dict(rate_params)
        self._due_ns: dict[str, int | None] = {name: None for name in self._rate_params}
        self._prev_ns, self._next_ns = float('inf'), -float('inf')

    def due(self, now: int, values: Mapping[str, Any]) -> tuple[str, ...]:
        """The outputs due at node-clock time ``now`` (each at most once a call); a clock
        that went back makes them due again."""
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
            if due is None or now >= due or now < due - 2 * _NS / rate:
                out.append(name)
                self._due_ns[name] = due = next_due(due, now, int(_NS / rate))
            soonest = min(soonest, due)
        self._next_ns = soonest
        return tuple(out)

    def restart(self, name: str) -> None:
        """Make ``name`` due at the next call, then at its (new) rate."""
        self._due_ns[name] = None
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
        The current parameters (``update_rate_hz``, ``real_time_factor``).
    clock : OwnedClock, optional
        Simulated time this node owns; the thread steps it.
    limit_ns : callable() -> int or None
        With ``clock``: the latest simulated time a step may reach.
    clock_is_external : callable() -> bool
        True while the node clock follows ``/clock`` (``use_sim_time``): the thread then
        sleeps until :meth:`wake` (called on each clock jump) instead of until the next tick.
    on_failure : callable(str)
        Called with the traceback if ``tick`` raises; the thread then ends.
    """

    def __init__(self, tick: Callable[[int], None], now_ns: Callable[[], int],
                 settings: Callable[[], Mapping[str, Any]], *, clock: OwnedClock | None = None,
                 limit_ns: Callable[[], int | None] = lambda: None,
                 clock_is_external: Callable[[], bool] = lambda: False,
                 on_failure: Callable[[str], None] = lambda text: None,
                 name: str = 'tick'):
        self._tick, self._now_ns, self._settings = tick, now_ns, settings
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
        wait = _MAX_WAIT_S
        if self._clock is not None:
            wait = min(wait, self._clock.run_due(time.monotonic_ns(), v['update_rate_hz'],
                                                 v['real_time_factor'], self._limit_ns()))
        now = self._now_ns()
        if now <= 0:
            return wait             # no time yet (use_sim_time before the first /clock)
        due = self._due_ns
        period = int(_NS / v['update_rate_hz'])
        if due is not None and now < due - 2 * period:
            due = None              # the clock jumped back: start again from now
        if due is None or now >= due:
            self._tick(now)
            self._due_ns = due = next_due(due, now, period)
        # Under simulated time a clock step (owned) or the jump callback (external) wakes
        # the loop instead.
        if self._clock is None and not self._clock_is_external():
            wait = min(wait, (due - now) / _NS)
        return max(wait, 0.0)
