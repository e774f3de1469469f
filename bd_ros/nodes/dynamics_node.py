"""The dynamics node: forcing commands in, pose, twist and odometry out (issue 3).

One robot of the core (:class:`~bd_ros.core.simulator.Simulator`) integrated on the node clock.
All topic names are relative, so ``--ros-args -r __ns:=/robot2`` runs a second robot beside the
first:

========================  ==============================================  ====================
``forcing``               ``std_msgs/Float64MultiArray`` ``[a, b, third]``  in (m/s^2, m/s^2,
                                                                            N/m or m)
``initialpose``           ``geometry_msgs/PoseWithCovarianceStamped``     in
``~/reset``               ``std_srvs/Trigger``                            service
``pose``                  ``geometry_msgs/PoseStamped`` (odom)            out, every tick
``twist``                 ``geometry_msgs/TwistStamped`` (base_link)      out, every tick
``odom``                  ``nav_msgs/Odometry`` (odom -> base_link)       out, every tick
``markers``               ``visualization_msgs/MarkerArray``              out, marker_rate_hz
``path``                  ``nav_msgs/Path`` (bounded)                     out, path_rate_hz
``/diagnostics``          ``diagnostic_msgs/DiagnosticArray``             out, diagnostics_rate_hz
``/clock``                ``rosgraph_msgs/Clock`` (with publish_clock)    out
========================  ==============================================  ====================

Markers, path and diagnostics show the state, which changes only at ticks: each is published
after the first tick at which it is due (at most once a tick). All rates are per second of the
node clock (simulated seconds under ``use_sim_time`` or ``publish_clock``).

The work is split in two: :class:`DynamicsTicker` is plain Python (no rclpy): the robot, the
commands waiting for the next tick, the watchdog and the rejected count, advanced by
:meth:`DynamicsTicker.tick` to a node-clock time. :class:`DynamicsNode` only converts messages
(:mod:`bd_ros.conversions`), stores the latest input and calls the ticker at each tick, paced
by the node clock. The ticker is what ``tests/test_dynamics_node.py`` checks for long-run
accuracy.
"""
from __future__ import annotations

import collections
import math
import re
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Mapping

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time_source import TimeSource
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray
from diagnostic_msgs.msg import DiagnosticArray

from bd_ros import conversions as conv
from bd_ros.config import DYNAMICS_PARAMS, robot_from_values
from bd_ros.core.simulator import Simulator
from bd_ros.nodes.common import SchemaParameters, ThrottledWarnings, run_node

__all__ = ['DynamicsTicker', 'DynamicsNode', 'main', 'ROBOT_FIELDS']

#: Parameters that describe the physical robot or the model: changing one rebuilds the
#: simulator (keeping the pose and the forcing command).
ROBOT_FIELDS = frozenset({'radius1_m', 'radius2_m', 'rest_length_m', 'viscosity_pa_s',
                          'omega_rad_s', 'excess_mass_kg', 'model'})
_NS = 1_000_000_000


def _third_param(values: Mapping[str, Any]) -> str:
    return 'rod_amplitude_m' if values['robot_type'] == 'rod' else 'stiffness_n_m'


def initial_forcing(values: Mapping[str, Any]) -> tuple[float, float, float]:
    """The forcing ``(a, b, third)`` the parameters start (and reset) with."""
    return (values['forcing_a_m_s2'], values['forcing_b_m_s2'], values[_third_param(values)])


def initial_pose(values: Mapping[str, Any]) -> tuple[float, float, float]:
    return values['initial_x_m'], values['initial_y_m'], values['initial_heading_rad']


def make_simulator(values: Mapping[str, Any], forcing=None, pose=None) -> Simulator:
    """The core's simulator for a parameter set (``ValueError`` naming a broken rule)."""
    return Simulator(robot_from_values(values), values['model'],
                     forcing=initial_forcing(values) if forcing is None else forcing,
                     pose=initial_pose(values) if pose is None else pose)


@dataclass
class _Event:
    """A command waiting for the next tick, applied at the node-clock time it arrived."""

    t_ns: int
    kind: str           # 'forcing', 'pose', 'reset'
    payload: Any = None


class DynamicsTicker:
    """The node's tick loop without ROS: state, pending commands, watchdog, rejected count.

    Parameters
    ----------
    values : mapping
        A complete, validated parameter set (``DYNAMICS_PARAMS``).

    Commands (:meth:`command_forcing`, :meth:`command_pose`, :meth:`request_reset`) are checked
    at once (a bad one raises :class:`~bd_ros.conversions.InputError` and changes nothing) and
    take effect inside the next :meth:`tick`, at the time they arrived: the state is advanced
    to that time with the old command and from it with the new one, so the published motion
    does not depend on how the command fell between ticks.
    """

    def __init__(self, values: Mapping[str, Any]):
        self._set_values(values)
        self.sim = make_simulator(self.values)
        self.limits.check(*initial_forcing(self.values))
        self.rejected_commands = 0
        self.last_rejection = ''
        self.state_ns: int | None = None        # node-clock time of the state
        self.last_tick_ns: int | None = None    # node-clock time of the last tick
        self.sim_time_s = 0.0           # simulated seconds integrated so far
        self.timed_out = False          # the watchdog zeroed the forcing
        self._events: list[_Event] = []
        self._last_command_ns: int | None = None   # watchdog reference (None: node start)
        self._prediction = None

    # ------------------------------------------------------------------ commands
    def check_forcing(self, a: float, b: float, third: float, values=None) -> None:
        """Raise :class:`~bd_ros.conversions.InputError` unless the command is acceptable."""
        limits = self.limits if values is None else conv.ForcingLimits.from_values(values)
        limits.check(a, b, third)
        sim = self.sim if values is None else make_simulator(values, (a, b, third),
                                                              self.sim.pose)
        try:
            sim.check_forcing(a, b, third)
        except ValueError as exc:
            raise conv.InputError(str(exc)) from None

    def command_forcing(self, forcing: tuple[float, float, float], t_ns: int,
                        values: Mapping[str, Any] | None = None) -> None:
        """Queue a forcing command that arrived at ``t_ns``; check it first against ``values``
        (parameters accepted but not yet applied) or the current ones."""
        self.check_forcing(*forcing, values=values)
        self._events.append(_Event(t_ns, 'forcing', tuple(forcing)))

    def command_pose(self, pose: tuple[float, float, float], t_ns: int) -> None:
        if not all(math.isfinite(v) for v in pose):
            raise conv.InputError(f'pose must be finite, got {tuple(pose)}')
        self._events.append(_Event(t_ns, 'pose', tuple(pose)))

    def request_reset(self, t_ns: int) -> None:
        self._events.append(_Event(t_ns, 'reset'))

    def reject(self, reason: str) -> None:
        self.rejected_commands += 1
        self.last_rejection = reason

    def commands_in_force(self) -> list[tuple[float, float, float]]:
        """The current forcing and every pending one (a parameter change must keep them
        valid)."""
        return [self.sim.forcing_command] + [e.payload for e in self._events
                                             if e.kind == 'forcing']

    # ------------------------------------------------------------------ parameters
    def apply_values(self, values: Mapping[str, Any], changed: set[str]) -> None:
        """Make a validated parameter set current (at a tick boundary)."""
        self._set_values(values)
        if changed & ROBOT_FIELDS:
            self.sim = make_simulator(self.values, self.sim.forcing_command, self.sim.pose)
            self._prediction = None

    def _set_values(self, values: Mapping[str, Any]) -> None:
        """The parameter set and what the tick derives from it."""
        self.values = dict(values)
        self.limits = conv.ForcingLimits.from_values(self.values)
        self._timeout_ns = int(round(self.values['forcing_timeout_s'] * _NS))

    # ------------------------------------------------------------------ stepping
    @property
    def max_step_ns(self) -> int | None:
        """Most simulated time one tick integrates: unlimited for the averaged models (their
        steps are cheap and exact however long); four tick periods for the full model, so a
        model slower than the clock makes the state lag (and says so) instead of making every
        tick longer than the last."""
        if self.sim.model != 'full':
            return None
        return int(4 * _NS / self.values['update_rate_hz'])

    @property
    def lead_ns(self) -> int:
        """How far an owned clock (``publish_clock``) may run ahead of the state: four tick
        periods. A model that cannot integrate ``real_time_factor`` simulated seconds per
        second then slows simulated time down instead of falling ever further behind it."""
        return int(4 * _NS / self.values['update_rate_hz'])

    @property
    def lag_s(self) -> float:
        """How far the state is behind the last tick's clock time (0 unless the full model
        cannot keep up)."""
        if self.state_ns is None or self.last_tick_ns is None:
            return 0.0
        return (self.last_tick_ns - self.state_ns) / _NS

    def _advance_to(self, t_ns: int) -> None:
        dt_ns = t_ns - self.state_ns
        if dt_ns > 0:
            self.sim.advance(dt_ns / _NS)
            self.sim_time_s += dt_ns / _NS
            self.state_ns = t_ns

    def _set_forcing(self, forcing) -> None:
        if tuple(forcing) != self.sim.forcing_command:
            self.sim.set_forcing(*forcing)
            self._prediction = None

    def _apply(self, ev: _Event) -> None:
        if ev.kind == 'forcing':
            self._set_forcing(ev.payload)
        elif ev.kind == 'pose':
            self.sim.set_pose(*ev.payload)
        elif ev.kind == 'reset':
            self._set_forcing(initial_forcing(self.values))
            self.sim.set_pose(*initial_pose(self.values))
        if ev.kind in ('forcing', 'reset'):
            self._last_command_ns = ev.t_ns
            self.timed_out = False

    def tick(self, now_ns: int) -> bool:
        """Advance the state to node-clock time ``now_ns``, applying what arrived meanwhile.

        Each command takes effect at the time it arrived (clamped to the interval being
        integrated). The first tick only sets the time origin; a clock that jumps back (a
        replayed or restarted ``/clock``) restarts it without integrating. Returns False
        before the clock has started (``now_ns == 0``, e.g. no ``/clock`` received yet).
        """
        if now_ns <= 0:
            return False
        if self.state_ns is None or now_ns < self.state_ns:
            self.state_ns = now_ns
            for ev in self._events:
                ev.t_ns = min(ev.t_ns, now_ns)
            if self._last_command_ns is None or self._last_command_ns > now_ns:
                self._last_command_ns = now_ns
        self.last_tick_ns = now_ns
        target = now_ns
        if self.max_step_ns is not None:
            target = min(target, self.state_ns + self.max_step_ns)
        timeout_ns = self._timeout_ns
        if len(self._events) > 1:
            self._events.sort(key=lambda e: e.t_ns)
        while self._events and self._events[0].t_ns <= target:
            ev = self._events.pop(0)
            ev.t_ns = max(ev.t_ns, self.state_ns)
            self._watchdog(timeout_ns, ev.t_ns)
            self._advance_to(ev.t_ns)
            self._apply(ev)
        self._watchdog(timeout_ns, target)
        self._advance_to(target)
        return True

    def _watchdog(self, timeout_ns: int, until_ns: int) -> None:
        """Zero the forcing at ``last command + timeout`` if that falls before ``until_ns``."""
        if timeout_ns <= 0 or self.timed_out or self._last_command_ns is None:
            return
        expiry = self._last_command_ns + timeout_ns
        if expiry <= until_ns:
            self._advance_to(max(expiry, self.state_ns))
            a, b, third = self.sim.forcing_command
            self._set_forcing((0.0, 0.0, third))
            self.timed_out = True

    # ------------------------------------------------------------------ outputs
    def prediction(self):
        """The core's prediction for the current forcing (cached until the forcing changes)."""
        if self._prediction is None:
            self._prediction = self.sim.prediction()
        return self._prediction

    def diagnostic_values(self) -> dict[str, Any]:
        out = conv.dynamics_diagnostic_values(
            self.prediction(), self.sim.forcing_command, self.sim.model, self.sim_time_s,
            self.rejected_commands, self.last_rejection)
        out['forcing_third_is'] = _third_param(self.values)
        out['forcing_timed_out'] = self.timed_out
        return out


def _rejection_key(topic: str, reason: str) -> str:
    """One throttle bucket per kind of problem: the reason without its numbers."""
    return topic + ':' + re.sub(r'[-+]?[0-9][0-9.eE+-]*', '#', reason)


#: The outputs published "when due" after a tick, with the parameter giving their rate.
_OUTPUT_RATES = {'markers': 'marker_rate_hz', 'path': 'path_rate_hz',
                 'diagnostics': 'diagnostics_rate_hz'}


class _Waker:
    """``threading.Event`` for one waiting thread, as two C calls on a lock.

    ``wait(timeout)`` returns at the first ``set()`` since the last wait ended, or at the
    timeout; a ``set()`` while nobody waits makes the next wait return at once. (An Event runs
    some fifteen lines of Python per wait; at 1 kHz the tick loop's wake-up is a real share of
    its CPU.)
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


class DynamicsNode(Node):
    """The ROS side of :class:`DynamicsTicker`: parameters, topics, service and the tick.

    The tick runs in its own thread, paced by the node clock (system time, ``/clock`` under
    ``use_sim_time``, or the node's own simulated time with ``publish_clock``): it sleeps until
    the next tick is due on that clock, ticks, then publishes whichever of markers, path and
    diagnostics is due. It does what a timer on the node clock would do, without the
    executor's per-wake-up cost (at 1 kHz rclpy's executor spends more CPU deciding what to
    run than the tick takes: 60% of a core against 27%, measured). The executor (the main
    thread) serves subscriptions, services and parameters; both sides meet under one lock.
    """

    def __init__(self, node_name: str = 'dynamics_node', **kwargs):
        super().__init__(node_name, **kwargs)
        self._lock = threading.Lock()
        self._wake = _Waker()
        self.exit_status = 0            # set to 1 if the tick loop fails (run_node returns it)
        self._warnings = ThrottledWarnings(self.get_logger(), period_s=1.0)
        self.params = SchemaParameters(self, DYNAMICS_PARAMS, extra_check=self._check_values)
        self.ticker = DynamicsTicker(self.params.values)
        v = self.params.values

        self._publish_clock = v['publish_clock']
        self._clock_pub = None
        if self._publish_clock:
            self._own_time()
        else:
            # Wake the tick loop whenever the node clock jumps (each /clock message under
            # use_sim_time), so a tick due in simulated time runs as soon as it is.
            self._jump_handle = self.get_clock().create_jump_callback(
                JumpThreshold(min_forward=Duration(nanoseconds=1),
                              min_backward=Duration(nanoseconds=-1), on_clock_change=True),
                post_callback=self._on_clock_jump)
        self._ros_time_active = self.get_clock().ros_time_is_active

        # No QoS-event handlers on the outputs (one waitable less each for the executor); an
        # incompatible reader is told on its own side.
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        self._pose_pub = self.create_publisher(PoseStamped, 'pose', 10, event_callbacks=quiet)
        self._twist_pub = self.create_publisher(TwistStamped, 'twist', 10,
                                                event_callbacks=quiet)
        self._odom_pub = self.create_publisher(Odometry, 'odom', 10, event_callbacks=quiet)
        self._output_pubs = {
            'markers': self.create_publisher(MarkerArray, 'markers', 1, event_callbacks=quiet),
            'path': self.create_publisher(Path, 'path', 1, event_callbacks=quiet),
            'diagnostics': self.create_publisher(DiagnosticArray, '/diagnostics', 10,
                                                 event_callbacks=quiet)}
        self.create_subscription(Float64MultiArray, 'forcing', self._on_forcing, 10)
        self.create_subscription(PoseWithCovarianceStamped, 'initialpose', self._on_initialpose,
                                 10)
        self.create_service(Trigger, '~/reset', self._on_reset)

        self._path = collections.deque(maxlen=v['path_max_length'])
        self._state_msgs = conv.StateMessages(v['odom_frame_id'], v['base_frame_id'])
        self._published_ticks = 0       # pose/twist/odom triples published (for loss checks)
        self._due_ns: dict[str, int | None] = {'tick': None, **{k: None for k in _OUTPUT_RATES}}
        # Node-clock window [prev, next) in which no low-rate output can be due (see _tick).
        self._outputs_prev_ns, self._outputs_next_ns = math.inf, -math.inf
        self._next_step_ns: int | None = None       # steady time of the next /clock step
        x, y, h = self.ticker.sim.pose
        self.get_logger().info(
            f'{v["robot_type"]} robot, {v["model"]} model, {v["update_rate_hz"]:g} Hz, '
            f'pose ({x:g} m, {y:g} m, {h:g} rad), forcing {self.ticker.sim.forcing_command}'
            + (f', owning /clock at {v["real_time_factor"]:g}x real time'
               if self._publish_clock else ''))
        self._running = True
        self.context.on_shutdown(self._stop_loop)
        self._thread = threading.Thread(target=self._loop, name='dynamics_tick', daemon=True)
        self._thread.start()

    def _stop_loop(self) -> None:
        self._running = False
        self._wake.set()

    def destroy_node(self) -> None:
        self._stop_loop()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(2.0)
        super().destroy_node()

    # ------------------------------------------------------------------ time
    def _own_time(self) -> None:
        """With ``publish_clock``: this node defines time. Its own clock is switched to the
        simulated time it publishes on ``/clock`` (set directly, not via the topic, so the
        clock never lags its own publications), starting at zero."""
        if self.get_parameter('use_sim_time').value:
            # A launch file's global use_sim_time would make the clock follow our own /clock
            # messages a little late, i.e. jump backwards; this node sets it directly instead.
            self.set_parameters([Parameter('use_sim_time', value=False)])
            self.get_logger().info('publish_clock: this node runs on the simulated time it '
                                   'publishes itself; use_sim_time is not needed')
        self._sim_time = TimeSource()
        self._sim_time.attach_clock(self.get_clock())
        self._sim_time.ros_time_is_active = True
        self._sim_ns = 0
        self._last_steady_ns: int | None = None
        # Reliable, depth 1: matches rclpy's best-effort TimeSource and reliable readers alike.
        self._clock_pub = self.create_publisher(
            ClockMsg, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        self.add_on_set_parameters_callback(self._refuse_use_sim_time)

    def _refuse_use_sim_time(self, params) -> SetParametersResult:
        if any(p.name == 'use_sim_time' for p in params):
            return SetParametersResult(
                successful=False, reason='use_sim_time: this node owns /clock (publish_clock) '
                                         'and always runs on the simulated time it publishes')
        return SetParametersResult(successful=True)

    def _step_clock(self, now_steady_ns: int) -> None:
        """Advance simulated time by real_time_factor times the steady time elapsed."""
        if self._last_steady_ns is None:
            self._last_steady_ns = now_steady_ns
        # A stalled process (suspended, overloaded) resumes without a huge jump of time.
        wall_ns = min(now_steady_ns - self._last_steady_ns, _NS // 4)
        self._last_steady_ns = now_steady_ns
        rtf = self.params.values['real_time_factor']
        target = self._sim_ns + max(1, int(round(wall_ns * rtf)))
        # A model slower than real_time_factor slows time down rather than lagging behind it.
        if self.ticker.state_ns is not None:
            target = min(target, self.ticker.state_ns + self.ticker.lead_ns)
        if target <= self._sim_ns:
            return
        self._sim_ns = target
        msg = ClockMsg(clock=conv.ns_to_stamp(self._sim_ns))
        self._sim_time.clock_callback(msg)
        self._clock_pub.publish(msg)

    def _clock_step_hz(self) -> float:
        v = self.params.values
        rate = v['update_rate_hz'] * v['real_time_factor']
        # /clock steps: what the ticks need, but at least 10 Hz of wall time (other nodes see
        # time move) and at most 200 Hz unless the tick rate is higher (at real_time_factor
        # 100 a 50 Hz tick would need 5000 steps a second: ticks then integrate longer steps).
        return min(max(rate, 10.0), max(200.0, v['update_rate_hz']))

    # ------------------------------------------------------------------ the tick loop
    def _loop(self) -> None:
        try:
            while self._running:            # cleared on shutdown (_stop_loop)
                timeout = self._run_due()
                if timeout > 0.0:
                    self._wake.wait(timeout)
        except Exception:  # noqa: BLE001 - the process must not live on without its tick
            if self._running and self.context.ok():
                self.get_logger().fatal('tick loop failed:\n' + traceback.format_exc())
                self.exit_status = 1
                self.context.try_shutdown()

    def _run_due(self) -> float:
        """Step the owned clock and run the tick and outputs that are due; return how long (s,
        wall) to sleep before the next is due, at most 0.1 s."""
        wait = 0.1
        if self._publish_clock:
            now = time.monotonic_ns()       # rcl's steady clock (CLOCK_MONOTONIC)
            period = int(_NS / self._clock_step_hz())
            if self._next_step_ns is None or now >= self._next_step_ns:
                self._step_clock(now)
                self._next_step_ns = _next_due(self._next_step_ns, now, period)
            wait = min(wait, (self._next_step_ns - now) / _NS)
        now = self._now_ns()
        if now <= 0:
            return wait             # no time yet (use_sim_time before the first /clock)
        due = self._due_ns['tick']
        period = int(_NS / self.params.values['update_rate_hz'])
        if due is not None and now < due - 2 * period:
            due = None              # the clock jumped back: start again from now
        if due is None or now >= due:
            self._tick(now)
            self._due_ns['tick'] = due = _next_due(due, now, period)
        if not self._publish_clock and not self._ros_time_active:
            wait = min(wait, (due - now) / _NS)
        # (Under simulated time the jump callback or the clock step wakes the loop.)
        return max(wait, 0.0)

    def _tick(self, now: int) -> None:
        changed = self.params.take_update()
        with self._lock:
            if changed:
                self._apply(changed)
            was_timed_out = self.ticker.timed_out
            if not self.ticker.tick(now):
                return
            v = self.params.values
            sim = self.ticker.sim
            # Serialized once by the node: a fifth of the cost of publishing message objects.
            pose_msg, twist_msg, odom_msg = self._state_msgs.serialized(
                sim.pose, sim.body_twist, self.ticker.state_ns)
            self._pose_pub.publish(pose_msg)
            self._twist_pub.publish(twist_msg)
            self._odom_pub.publish(odom_msg)
            self._published_ticks += 1
            # The low-rate outputs: looked at only when one may be due (or time went back).
            if not self._outputs_prev_ns <= now < self._outputs_next_ns:
                soonest = math.inf
                for name, param in _OUTPUT_RATES.items():
                    rate = v[param]
                    due = self._due_ns[name]
                    if rate > 0 and (due is None or now >= due or now < due - 2 * _NS / rate):
                        getattr(self, f'_publish_{name}')()
                        self._due_ns[name] = due = _next_due(due, now, int(_NS / rate))
                    if rate > 0:
                        soonest = min(soonest, due)
                self._outputs_next_ns = soonest
            self._outputs_prev_ns = now
        if self.ticker.timed_out and not was_timed_out:
            self.get_logger().warning(
                f'no forcing command for {self.params.values["forcing_timeout_s"]:g} s: '
                f'forcing set to zero')
        lag = self.ticker.lag_s
        if lag > 0.0:
            self._warnings.warn('lag', f'the {self.ticker.sim.model} model is slower than the '
                                       f'clock: the state lags it by {lag:.3g} s (stamps show '
                                       f'the state\'s time)')

    def _apply(self, changed: set[str]) -> None:
        """Make accepted parameter changes current (at a tick, under the lock)."""
        v = self.params.values
        self.ticker.apply_values(v, changed)
        if 'path_max_length' in changed:
            self._path = collections.deque(self._path, maxlen=v['path_max_length'])
        if changed & {'odom_frame_id', 'base_frame_id'}:
            self._state_msgs.set_frames(v['odom_frame_id'], v['base_frame_id'])
        for name, param in _OUTPUT_RATES.items():
            if param in changed:
                self._due_ns[name] = None       # due now, then at the new rate
                self._outputs_next_ns = -math.inf
        self.get_logger().info(f'parameters applied: {", ".join(sorted(changed))}')

    # ------------------------------------------------------------------ parameters
    def _check_values(self, values: Mapping[str, Any]) -> str | None:
        """Node rules on a whole parameter set: the initial forcing and every command in force
        must satisfy the (new) limits and the core's rules for the (new) robot."""
        limits = conv.ForcingLimits.from_values(values)
        try:
            limits.check(*initial_forcing(values))
            make_simulator(values)
        except ValueError as exc:
            return f'initial forcing or pose: {exc}'
        ticker = getattr(self, 'ticker', None)
        if ticker is not None:
            for cmd in ticker.commands_in_force():
                try:
                    ticker.check_forcing(*cmd, values=values)
                except ValueError as exc:
                    return (f'the forcing in force {cmd} would break a rule: {exc}; command '
                            f'another forcing first')
        return None

    # ------------------------------------------------------------------ inputs
    def _now_ns(self) -> int:
        """The node clock's time, without building a Time object where it can be helped (a
        sixth of a 1 kHz tick): the simulated time this node owns, or the system time the
        ROS clock reads while ROS time is inactive (both CLOCK_REALTIME)."""
        if self._publish_clock:
            return self._sim_ns
        if self._ros_time_active:
            return self.get_clock().now().nanoseconds
        return time.time_ns()

    def _on_clock_jump(self, _jump) -> None:
        # Each /clock message under use_sim_time, and use_sim_time switched on or off.
        self._ros_time_active = self.get_clock().ros_time_is_active
        self._wake.set()

    def _reject(self, topic: str, reason: str) -> None:
        self.ticker.reject(f'{topic}: {reason}')
        self._warnings.warn(_rejection_key(topic, reason),
                            f'rejected {topic} command: {reason}; nothing changed '
                            f'({self.ticker.rejected_commands} rejected so far)')

    def _on_forcing(self, msg: Float64MultiArray) -> None:
        with self._lock:
            try:
                limits = conv.ForcingLimits.from_values(self.params.latest)
                forcing = conv.forcing_from_msg(msg, limits)
                self.ticker.command_forcing(
                    forcing, self._now_ns(),
                    values=self.params.latest if self.params.pending else None)
            except conv.InputError as exc:
                self._reject('forcing', str(exc))

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        with self._lock:
            try:
                pose = conv.pose_from_initialpose(msg, self.params.latest['odom_frame_id'])
                self.ticker.command_pose(pose, self._now_ns())
            except conv.InputError as exc:
                self._reject('initialpose', str(exc))

    def _on_reset(self, request, response):
        with self._lock:
            self.ticker.request_reset(self._now_ns())
            self._path.clear()
        v = self.params.latest
        response.success = True
        response.message = (f'reset to pose {initial_pose(v)} and forcing {initial_forcing(v)} '
                            f'at the next tick')
        return response

    # ------------------------------------------------------------------ low-rate outputs
    def _state_stamp(self):
        return conv.ns_to_stamp(self.ticker.state_ns)

    def _publish_markers(self) -> None:
        sim, v = self.ticker.sim, self.params.values
        self._output_pubs['markers'].publish(conv.dumbbell_markers(
            sim.sphere_centres(), (v['radius1_m'], v['radius2_m']), self._state_stamp(),
            v['odom_frame_id'], ns=self.get_name()))

    def _publish_path(self) -> None:
        frame = self.params.values['odom_frame_id']
        if not self._path or conv.stamp_to_ns(self._path[-1].header.stamp) != \
                self.ticker.state_ns:
            self._path.append(conv.pose_stamped(self.ticker.sim.pose, self.ticker.state_ns,
                                                frame))
        self._output_pubs['path'].publish(conv.path_msg(self._path, self._state_stamp(), frame))

    def _publish_diagnostics(self) -> None:
        values = self.ticker.diagnostic_values()
        values['published_ticks'] = self._published_ticks
        pred = self.ticker.prediction()
        if pred.validity_problems:
            level, message = 'warn', 'outside the model\'s validity: ' + '; '.join(
                pred.validity_problems)
        elif values['regime'] == 'straight':
            level, message = 'ok', (f'straight: stable heading '
                                    f'{values["stable_heading_rad"]:.4g} rad, speed '
                                    f'{values["predicted_speed_m_s"]:.4g} m/s')
        elif values['regime'] == 'rotating':
            level, message = 'ok', 'rotating: no stable straight motion for this forcing'
        else:
            level, message = 'ok', 'still: zero forcing'
        if self.ticker.timed_out:
            message += ' (forcing timed out)'
        status = conv.diagnostic_status(f'{self.get_fully_qualified_name()}: dynamics', level,
                                        message, values, hardware_id='bd_ros simulator')
        self._output_pubs['diagnostics'].publish(
            conv.diagnostic_array([status], self.ticker.state_ns))


#: Ticks late by up to this many periods are caught up (run back to back), so that a loaded
#: machine still publishes the nominal rate on average; beyond it the schedule restarts.
_CATCH_UP_PERIODS = 5


def _next_due(due: int | None, now: int, period: int) -> int:
    """When to run next after running at ``now`` something that was due at ``due``.

    ``due + period``, so that short delays are caught up; if that is more than
    :data:`_CATCH_UP_PERIODS` behind ``now`` (a stall, a clock jump), the missed ones are
    skipped as rcl timers do. ``now + period`` for the first.
    """
    if due is None:
        return now + period
    if now < due:
        return due
    nxt = due + period
    if nxt <= now - _CATCH_UP_PERIODS * period:
        nxt = due + ((now - due) // period + 1) * period
    return nxt


def main(args=None) -> int:
    return run_node(DynamicsNode, 'dynamics_node',
                    'Simulate one BD micro-robot: forcing commands in, pose, twist and odometry '
                    'out (topics relative to the node namespace).',
                    schema=DYNAMICS_PARAMS, args=args)


if __name__ == '__main__':
    raise SystemExit(main())
