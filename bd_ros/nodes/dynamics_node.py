"""The dynamics node: forcing commands in, pose, twist and odometry out.

One robot of the core (:class:`~bd_ros.core.world.simulator.Simulator`) integrated on the node clock.
All topic names are relative, so ``--ros-args -r __ns:=/robot2`` runs a second robot beside the
first:

=====================  ================================================  =====================
``forcing``            ``std_msgs/Float64MultiArray`` ``[a, b, third]``    in (m/s^2, m/s^2,
                                                                         N/m or m)
``forcing_schedule``   ``trajectory_msgs/JointTrajectory``               in, joints ``a``,
                       (piecewise constant, see below)                   ``b``, ``stiffness``
                                                                         (rod: ``rod_amplitude``)
``initialpose``        ``geometry_msgs/PoseWithCovarianceStamped``       in
``~/reset``            ``std_srvs/Trigger``                              service
``pose``               ``geometry_msgs/PoseStamped`` (odom)              out, every tick
``twist``              ``geometry_msgs/TwistStamped`` (base_link)        out, every tick
``odom``               ``nav_msgs/Odometry`` (odom -> base_link)         out, every tick
``forcing_applied``    ``geometry_msgs/Vector3Stamped`` (a, b, third)    out, each forcing
                                                                         taking effect
``tracked_pose``       ``geometry_msgs/PoseWithCovarianceStamped``       out, tracking_rate_hz
                                                                         (stamp: capture)
``markers``            ``visualization_msgs/MarkerArray``                out, marker_rate_hz
``path``               ``nav_msgs/Path`` (bounded)                       out, path_rate_hz
``/diagnostics``       ``diagnostic_msgs/DiagnosticArray``               out,
                                                                         diagnostics_rate_hz
``/clock``             ``rosgraph_msgs/Clock`` (with publish_clock)      out
=====================  ================================================  =====================

``forcing_applied`` says which forcing is in force from when: the one in force at the first
tick, each accepted command, a reset and the watchdog's zeroing, stamped with the node-clock
time each took effect (reliable, transient local: a late subscriber gets the latest ones, the
last being the one in force). A log of it and of ``pose`` is what ``bd-sim --forcing-from``
re-simulates exactly.

Markers, path and diagnostics show the state, which changes only at ticks: each is published
after the first tick at which it is due (at most once a tick). All rates are per second of the
node clock (simulated seconds under ``use_sim_time`` or ``publish_clock``); the low-rate ones
also at most as many per wall-clock second, so that fast simulated time does not publish them
at every tick. With ``publish_clock`` at most ``max_tick_rate_hz`` ticks run per wall-clock
second, each integrating as much simulated time as the factor asks; ``/diagnostics`` reports
the achieved ``achieved_real_time_factor``, ``achieved_tick_rate_hz`` and ``stamp_interval_s``
(and ``published_ticks``, the count of pose/twist/odom triples sent).

``forcing_schedule`` carries forcings planned ahead (:mod:`bd_ros.core.world.schedule`): each point's
``positions`` hold from its ``time_from_start`` until the next point's (piecewise constant, not
interpolated), ``header.stamp`` is the start on the node clock (zero: on arrival), and the last
point is the end, where the forcing goes to zero (``schedule_end: hold`` keeps the last). Every
switch is made at its time, inside whatever tick it falls in. A new schedule replaces what is
left of the old one from its start (a start already passed: from now, with a warning); a single
``forcing`` command or a reset ends it. With ``publish_clock`` and ``lockstep``, simulated time
stops at the end of the latest schedule, after publishing the state there, until the next one
comes (or ``lockstep_timeout_s`` of wall time passes); before the first it stays at the start,
where the state is published again once a wall second for nodes that start later, so that a
run does not depend on how long its controller took to start. ``/diagnostics`` says how much
of the wall time was spent waiting.

The tick's rules (command timing, schedules, watchdog, clock jumps, step cap) are the core's
:class:`~bd_ros.core.world.ticker.DynamicsTicker`; the tick thread's pacing is
:mod:`bd_ros.nodes.tick_scheduler`; this node converts messages (:mod:`bd_ros.conversions`),
stores the latest input and publishes what each tick gives.

With a non-empty ``robots`` parameter the node simulates a fluid cell: several robots, each
built by its nested parameters (``NAME.radius1_m``, ...), under the one ``forcing``
``[a, b, stiffness]``; ``pose``, ``twist``, ``odom`` and ``path`` give way to the cell's topics
(:mod:`bd_ros.nodes.cell_topics`).
"""
from __future__ import annotations

import collections
import math
import re
import threading
from time import monotonic_ns, time_ns

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import (PoseStamped, PoseWithCovarianceStamped, TwistStamped,
                               Vector3Stamped)
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time_source import TimeSource
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from bd_ros import conversions as conv
from bd_ros.config import DYNAMICS_PARAMS, cell_params, check_nested_names
from bd_ros.core.world.build import initial_forcing, initial_pose, make_simulator
from bd_ros.core.world.limits import ForcingLimits, InputError
from bd_ros.core.world.proximity import Proximity
from bd_ros.core.world.ticker import DynamicsTicker
from bd_ros.nodes.cdr_patch import StateMessages
from bd_ros.nodes.cell_topics import CellTopics
from bd_ros.nodes.common import SchemaParameters, ThrottledWarnings, run_node
from bd_ros.nodes.qos import FORCING_APPLIED_QOS, STREAM_QOS
from bd_ros.nodes.tick_scheduler import (LockstepWait, OutputSchedule, OwnedClock, RateMeter,
                                         TickScheduler)
from bd_ros.nodes.view_glue import NodeView

__all__ = ['DynamicsNode', 'main', 'FORCING_APPLIED_QOS']

#: The outputs published "when due" after a tick, with the parameter giving their rate.
_OUTPUT_RATES = {'markers': 'marker_rate_hz', 'path': 'path_rate_hz',
                 'diagnostics': 'diagnostics_rate_hz'}
#: A real-time factor (own clock) or tick rate (wall clock) achieved below this fraction of
#: the one asked for is logged, once per value asked for ...
_SHORTFALL_FRACTION = 0.9
#: ... in this many checks in a row, a wall-clock second apart.
_SHORTFALL_CHECKS = 3
_NS = 1_000_000_000
#: Cells up to this many robots are checked for close approaches at every tick (all pairs, a
#: few microseconds); larger ones at the diagnostics rate, where a tree query of thousands of
#: robots costs milliseconds.
_PROXIMITY_EVERY_TICK_MAX = 64


def _rejection_key(topic: str, reason: str) -> str:
    """One throttle bucket per kind of problem: the reason without its numbers."""
    return topic + ':' + re.sub(r'[-+]?[0-9][0-9.eE+-]*', '#', reason)


class DynamicsNode(Node):
    """The ROS side of :class:`~bd_ros.core.world.ticker.DynamicsTicker`: parameters, topics, service
    and the tick.

    The tick runs in its own thread (:class:`~bd_ros.nodes.tick_scheduler.TickScheduler`),
    paced by the node clock (system time, ``/clock`` under ``use_sim_time``, or the node's own
    simulated time with ``publish_clock``). The executor (the main thread) serves
    subscriptions, services and parameters; both sides meet under one lock.
    """

    def __init__(self, node_name: str = 'dynamics_node', **kwargs):
        super().__init__(node_name, **kwargs)
        self._lock = threading.Lock()
        self.exit_status = 0            # set to 1 if the tick loop fails (run_node returns it)
        self._warnings = ThrottledWarnings(self.get_logger(), period_s=1.0)
        self.params = SchemaParameters(self, DYNAMICS_PARAMS, extra_check=self._check_values)
        self.cell_params = self._declare_cell(self.params.values)
        self.ticker = DynamicsTicker(self._all_values())
        self._noise_problems: list[str] = []
        self._warn_noise_step()
        v = self.params.values

        self._publish_clock = v['publish_clock']
        self._owned_clock = OwnedClock(self._publish_time) if self._publish_clock else None
        self._ros_time_active = False
        self._scheduler = TickScheduler(
            self._tick, self._now_ns, lambda: self.params.values, clock=self._owned_clock,
            limit_ns=self._clock_limit_ns, clock_is_external=lambda: self._ros_time_active,
            on_failure=self._on_tick_failure, must_tick=self._at_lockstep_limit,
            name='dynamics_tick')
        self._lockstep = LockstepWait()
        self._ran_out: tuple[int, int] | None = None   # (end ns, steady ns) to report
        self._next_wait_diag_ns = 0     # steady time of the next /diagnostics while waiting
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
        self._cell = None
        self._proximity = None
        if self.ticker.is_cell:
            self._cell = CellTopics(self, self.ticker.sim, v, self._on_robot_initialpose)
            self._proximity = Proximity(self.ticker.sim.names)
        else:
            self._pose_pub = self.create_publisher(PoseStamped, 'pose', STREAM_QOS,
                                                   event_callbacks=quiet)
            self._twist_pub = self.create_publisher(TwistStamped, 'twist', STREAM_QOS,
                                                    event_callbacks=quiet)
            self._odom_pub = self.create_publisher(Odometry, 'odom', STREAM_QOS,
                                                   event_callbacks=quiet)
            self._tracked_pub = self.create_publisher(PoseWithCovarianceStamped, 'tracked_pose',
                                                      STREAM_QOS, event_callbacks=quiet)
        self._applied_pub = self.create_publisher(Vector3Stamped, 'forcing_applied',
                                                  FORCING_APPLIED_QOS, event_callbacks=quiet)
        self._output_pubs = {
            'markers': self.create_publisher(MarkerArray, 'markers', 1, event_callbacks=quiet),
            'path': self.create_publisher(Path, 'path', 1, event_callbacks=quiet),
            'diagnostics': self.create_publisher(DiagnosticArray, '/diagnostics', 10,
                                                 event_callbacks=quiet)}
        self.create_subscription(Float64MultiArray, 'forcing', self._on_forcing, 10)
        self.create_subscription(JointTrajectory, 'forcing_schedule', self._on_schedule, 10)
        if self._cell is None:
            self.create_subscription(PoseWithCovarianceStamped, 'initialpose',
                                     self._on_initialpose, 10)
        self.create_service(Trigger, '~/reset', self._on_reset)

        self._path = collections.deque(maxlen=v['path_max_length'])
        self._state_msgs = StateMessages(v['odom_frame_id'], v['base_frame_id'])
        self._published_ticks = 0       # pose/twist/odom triples published (for loss checks)
        self._tick_rates = RateMeter()  # achieved tick rate and real-time factor
        self._next_rate_check_ns = 0
        self._shortfalls_logged: set[tuple[str, float]] = set()
        self._shortfall_count = 0
        self._outputs = OutputSchedule(_OUTPUT_RATES)
        if self._cell is not None:
            what = (f'cell of {self.ticker.sim.n} robots ({", ".join(v["robots"][:5])}'
                    f'{", ..." if self.ticker.sim.n > 5 else ""}), {v["model"]} model, '
                    f'{v["update_rate_hz"]:g} Hz')
        else:
            x, y, h = self.ticker.sim.pose
            what = (f'{v["robot_type"]} robot, {v["model"]} model, {v["update_rate_hz"]:g} Hz, '
                    f'pose ({x:g} m, {y:g} m, {h:g} rad)')
        self.get_logger().info(
            f'{what}, forcing {self.ticker.sim.forcing_command}'
            + (f', owning /clock at {v["real_time_factor"]:g}x real time'
               if self._publish_clock else ''))
        self._view = NodeView.create(self, self.ticker.sim, v)     # foxglove_port 0: None
        self.context.on_shutdown(self._scheduler.stop)
        self._scheduler.start()

    def destroy_node(self) -> None:
        self._scheduler.stop()
        self._scheduler.join(2.0)
        if self._view is not None:
            self._view.close()
        super().destroy_node()

    def _on_tick_failure(self, text: str) -> None:
        if self.context.ok():
            self.get_logger().fatal('tick loop failed:\n' + text)
            self.exit_status = 1
            self.context.try_shutdown()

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
        # Reliable, depth 1: matches rclpy's best-effort TimeSource and reliable readers alike.
        self._clock_pub = self.create_publisher(
            ClockMsg, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        self.add_on_set_parameters_callback(self._refuse_use_sim_time)

    def _publish_time(self, sim_ns: int) -> None:
        msg = ClockMsg(clock=conv.stamp_to_msg(sim_ns))
        self._sim_time.clock_callback(msg)
        self._clock_pub.publish(msg)

    def _clock_limit_ns(self) -> int | None:
        """The latest time an owned clock may reach (None: no limit): at most the ticker's
        lead ahead of the state, and in lockstep the end of the latest schedule. Called by
        the tick thread before each clock step, so it also keeps lockstep's account of the
        wait and gives up waiting after ``lockstep_timeout_s``."""
        with self._lock:
            ticker = self.ticker
            state_ns, lead_ns = ticker.state_ns, ticker.lead_ns
            limits = [] if state_ns is None or lead_ns is None else [state_ns + lead_ns]
            lockstep = ticker.lockstep_limit_ns
            if lockstep is not None:
                limits.append(lockstep)
            now_steady = monotonic_ns()
            self._lockstep.account(ticker.lockstep_waiting, now_steady)
            timeout_s = self.params.values['lockstep_timeout_s']
            self._report_ran_out(now_steady, timeout_s)
            waited = self._lockstep.waited_s(now_steady)
            if ticker.lockstep_waiting and timeout_s > 0 and waited >= timeout_s:
                at_start = ticker.holding_start
                ticker.release_lockstep(ticker.state_ns)
                self.get_logger().warning(
                    f'lockstep: no forcing_schedule for {waited:.3g} s of wall time at '
                    f'{ticker.state_ns / _NS:.9g} s: going on with '
                    f'{"the forcing in force" if at_start else "zero forcing"} '
                    f'(lockstep_timeout_s); time waits again once a schedule comes')
                limits = limits[:1]
            if ticker.lockstep_waiting:
                self._diagnostics_while_waiting(now_steady)
            return min(limits) if limits else None

    def _diagnostics_while_waiting(self, now_steady: int) -> None:
        """/diagnostics at its rate per wall second while lockstep waits (no ticks come to
        publish it then), so that the wait shows. While time stays at the start for the first
        schedule, the state there goes out again as often (at least once a wall second), for
        the nodes that start later (the controller to send it)."""
        rate = self.params.values['diagnostics_rate_hz']
        if self.ticker.holding_start:
            rate = max(rate, 1.0)
        if rate <= 0 or now_steady < self._next_wait_diag_ns:
            return
        self._next_wait_diag_ns = now_steady + int(_NS / rate)
        if self.params.values['diagnostics_rate_hz'] > 0:
            self._publish_diagnostics()
        if self.ticker.holding_start:
            self._publish_state(self.ticker)

    def _publish_state(self, ticker) -> None:
        """pose, twist and odom (a cell's poses and per-robot topics) at the state's time."""
        sim = ticker.sim
        if self._cell is not None:
            self._cell.publish_state(sim, ticker.state_ns)
            return
        # Serialized once by the node: much cheaper than publishing message objects.
        pose_msg, twist_msg, odom_msg = self._state_msgs.serialized(
            sim.pose, sim.body_twist, ticker.state_ns)
        self._pose_pub.publish(pose_msg)
        self._twist_pub.publish(twist_msg)
        self._odom_pub.publish(odom_msg)

    def _at_lockstep_limit(self, now: int) -> bool:
        """The clock has reached the lockstep limit and the state is not there yet: tick,
        so the state there is published before the wait."""
        limit, state = self.ticker.lockstep_limit_ns, self.ticker.state_ns
        return limit is not None and now >= limit and (state is None or state < limit)

    def _report_ran_out(self, now_steady: int, timeout_s: float) -> None:
        """Log a schedule that ran out and was not followed by another within a wall
        second (with a controller alive, the next comes well before), or half the lockstep
        time-out if that is shorter (so the log says so before the time-out acts)."""
        ended = self.ticker.take_ran_out()
        if ended:
            self._ran_out = (ended[-1], now_steady)
        if self._ran_out is None:
            return
        if self.ticker.schedule_running:
            self._ran_out = None
        elif now_steady - self._ran_out[1] >= min(_NS, _NS * timeout_s / 2 or _NS):
            end_s = self._ran_out[0] / _NS
            what = ('zero forcing' if self.params.values['schedule_end'] == 'zero'
                    else 'its last forcing held (schedule_end: hold)')
            wait = (', waiting for the next (lockstep)' if self.ticker.lockstep_waiting
                    else '')
            self.get_logger().info(f'forcing schedule ran out at {end_s:.9g} s and no new '
                                   f'one came: {what}{wait}')
            self._ran_out = None

    def _refuse_use_sim_time(self, params) -> SetParametersResult:
        if any(p.name == 'use_sim_time' for p in params):
            return SetParametersResult(
                successful=False, reason='use_sim_time: this node owns /clock (publish_clock) '
                                         'and always runs on the simulated time it publishes')
        return SetParametersResult(successful=True)

    def _now_ns(self) -> int:
        """The node clock's time, without building a Time object where it can be helped: the
        simulated time this node owns, or the system time the ROS clock reads while ROS time
        is inactive (both CLOCK_REALTIME)."""
        if self._owned_clock is not None:
            return self._owned_clock.sim_ns
        if self._ros_time_active:
            return self.get_clock().now().nanoseconds
        return time_ns()

    def _on_clock_jump(self, _jump) -> None:
        # Each /clock message under use_sim_time, and use_sim_time switched on or off.
        self._ros_time_active = self.get_clock().ros_time_is_active
        self._scheduler.wake()

    # ------------------------------------------------------------------ the tick
    def _tick(self, now: int) -> None:
        changed = self.params.take_update()
        if self.cell_params is not None:
            changed |= self.cell_params.take_update()
        with self._lock:
            if changed:
                self._apply(changed)
            was_timed_out = self.ticker.timed_out
            if not self.ticker.tick(now):
                return
            # A wait begins when the state reaches the lockstep limit.
            self._lockstep.account(self.ticker.lockstep_waiting, monotonic_ns())
            ticker = self.ticker
            v = self.params.values
            applied = ticker.take_applied()
            if applied:
                frame = v['odom_frame_id']
                for a in applied:
                    self._applied_pub.publish(conv.forcing_applied_to_msg(a.t_ns, a.forcing,
                                                                          frame))
            sim = ticker.sim
            self._publish_state(ticker)
            if self._cell is not None and sim.n <= _PROXIMITY_EVERY_TICK_MAX:
                self._watch_proximity()
            self._publish_tracked(now)
            self._published_ticks += 1
            steady_ns = monotonic_ns()
            self._tick_rates.record(steady_ns, ticker.state_ns)
            for name in self._outputs.due(now, v, steady_ns):
                getattr(self, f'_publish_{name}')()
            if self._view is not None:
                self._view.feed(ticker)
        if steady_ns >= self._next_rate_check_ns:
            self._next_rate_check_ns = steady_ns + _NS
            self._log_shortfall()
        if self.ticker.timed_out and not was_timed_out:
            self.get_logger().warning(
                f'no forcing command for {self.params.values["forcing_timeout_s"]:g} s: '
                f'forcing set to zero')
        lag = self.ticker.lag_s
        if lag > 0.0:
            self._warnings.warn('lag', f'the {self.ticker.sim.model} model is slower than the '
                                       f'clock: the state lags it by {lag:.3g} s (stamps show '
                                       f'the state\'s time)')

    def _log_shortfall(self) -> None:
        """Log once (per value asked for) a real-time factor (own clock) or tick rate (wall
        clock) achieved below the one asked for in :data:`_SHORTFALL_CHECKS` checks in a row
        (a second apart: a start-up or a passing stall is not logged); under an external clock
        its pace is not this node's to keep."""
        meter, v = self._tick_rates, self.params.values
        if not meter.full or (self._ros_time_active and not self._publish_clock):
            return
        if self._publish_clock:
            key, achieved = ('real_time_factor', v['real_time_factor']), meter.node_rate()
        else:
            key, achieved = ('update_rate_hz', v['update_rate_hz']), meter.event_rate_hz()
        if key in self._shortfalls_logged or achieved >= _SHORTFALL_FRACTION * key[1]:
            self._shortfall_count = 0
            return
        self._shortfall_count += 1
        if self._shortfall_count < _SHORTFALL_CHECKS:
            return
        self._shortfalls_logged.add(key)
        if self._publish_clock:
            text = (f'simulated time runs at {achieved:.3g}x the wall clock '
                    f'({self._shortfall_reason(achieved)}); /diagnostics reports '
                    f'achieved_real_time_factor')
        else:
            text = (f'{achieved:.4g} ticks per second (each integrates the time since the '
                    f'last); /diagnostics reports achieved_tick_rate_hz')
        self.get_logger().warning(f'{key[0]} {key[1]:g} is not achieved: {text}')

    def _shortfall_reason(self, achieved: float) -> str:
        """Why an owned clock runs slower than asked: the model's step cap, or the CPU."""
        v, lead_ns = self.params.values, self.ticker.lead_ns
        if lead_ns is not None:
            rate = OwnedClock.step_rate_hz(v['update_rate_hz'], v['real_time_factor'],
                                           v['max_tick_rate_hz'])
            if achieved >= 0.8 * lead_ns / _NS * rate:
                return (f'the {self.ticker.sim.model} model integrates at most '
                        f'{lead_ns / _NS:g} s a tick, and at most max_tick_rate_hz '
                        f'{v["max_tick_rate_hz"]:g} ticks run a second; a lower update_rate_hz '
                        f'gives longer ticks')
        return f'the {self.ticker.sim.model} model on this machine integrates no faster'

    def _publish_tracked(self, now: int) -> None:
        """The tracker's frames due by ``now`` (captured earlier, delayed by the latency)."""
        frames = self.ticker.take_tracked(now)
        if not frames:
            return
        frame_id = self.params.values['odom_frame_id']
        cov = self.ticker.tracker.settings.covariance
        for stamp_ns, frame in frames:
            if self._cell is not None:
                self._cell.publish_tracked(frame, stamp_ns, cov)
            else:
                self._tracked_pub.publish(conv.tracked_pose_to_msg(frame.poses[0], cov,
                                                                   stamp_ns, frame_id))

    def _apply(self, changed: set[str]) -> None:
        """Make accepted parameter changes current (at a tick, under the lock)."""
        v = self.params.values
        self.ticker.apply_values(self._all_values(), changed)
        if 'path_max_length' in changed:
            self._path = collections.deque(self._path, maxlen=v['path_max_length'])
        if changed & {'odom_frame_id', 'base_frame_id'}:
            self._state_msgs.set_frames(v['odom_frame_id'], v['base_frame_id'])
            if self._cell is not None:
                self._cell.set_frames(v['odom_frame_id'], v['base_frame_id'])
        for name, param in _OUTPUT_RATES.items():
            if param in changed:
                self._outputs.restart(name)     # due now, then at the new rate
        self._warn_noise_step()
        self.get_logger().info(f'parameters applied: {", ".join(sorted(changed))}')

    def _warn_noise_step(self) -> None:
        """Log (once per change) a noise grid too coarse for the model."""
        problems = self.ticker.noise_step_problems()
        for problem in problems:
            if problem not in self._noise_problems:
                self.get_logger().warning(problem)
        self._noise_problems = problems

    # ------------------------------------------------------------------ parameters
    def _declare_cell(self, values) -> SchemaParameters | None:
        """A cell's nested parameters (``None`` without ``robots``); ``ValueError`` naming the
        robot and parameter at fault, or a nested override of a robot not in ``robots``."""
        # rclpy keeps the start-up overrides (command line, params file) here.
        check_nested_names(values['robots'], getattr(self, '_parameter_overrides', {}))
        if not values['robots']:
            return None
        return SchemaParameters(self, cell_params(values), extra_check=self._check_cell_values)

    def _all_values(self, top=None, nested=None) -> dict:
        """The top-level parameters and, for a cell, the robots' nested ones, in one set."""
        top = self.params.values if top is None else top
        cell = getattr(self, 'cell_params', None)
        if cell is None:
            return dict(top)
        return {**top, **(cell.values if nested is None else nested)}

    def _check_cell_values(self, nested) -> str | None:
        """The robots of a cell, built from the (new) nested parameters, must be valid."""
        try:
            make_simulator(self._all_values(self.params.latest, nested))
        except ValueError as exc:
            return str(exc)
        return None

    def _check_values(self, values) -> str | None:
        """Node rules on a whole parameter set: the initial forcing and every command in force
        must satisfy the (new) limits and the core's rules for the (new) robot."""
        limits = ForcingLimits.from_values(values)
        try:
            limits.check(*initial_forcing(values))
            cell = getattr(self, 'cell_params', None)
            if cell is not None:
                make_simulator(self._all_values(values, cell.latest))
            elif not values['robots']:
                make_simulator(values)      # a cell is checked once its robots are declared
        except ValueError as exc:
            return f'initial forcing or pose: {exc}'
        if values['lockstep'] and not values['publish_clock']:
            return ('lockstep needs publish_clock: only a node that owns /clock can stop time '
                    'until the next forcing_schedule')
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
    def _reject(self, topic: str, reason: str) -> None:
        self.ticker.reject(f'{topic}: {reason}')
        self._warnings.warn(_rejection_key(topic, reason),
                            f'rejected {topic} command: {reason}; nothing changed '
                            f'({self.ticker.rejected_commands} rejected so far)')

    def _on_forcing(self, msg: Float64MultiArray) -> None:
        with self._lock:
            try:
                limits = ForcingLimits.from_values(self.params.latest)
                forcing = conv.forcing_from_msg(msg, limits)
                self.ticker.command_forcing(
                    forcing, self._now_ns(),
                    values=self.params.latest if self.params.pending else None)
            except InputError as exc:
                self._reject('forcing', str(exc))

    def _on_schedule(self, msg: JointTrajectory) -> None:
        with self._lock:
            try:
                start_ns, names, points = conv.forcing_schedule_from_msg(msg)
                schedule = self.ticker.schedule_from_points(start_ns, names, points)
                warning = self.ticker.command_schedule(
                    schedule, self._now_ns(),
                    values=self.params.latest if self.params.pending else None)
            except InputError as exc:
                self._reject('forcing_schedule', str(exc))
                return
            self._ran_out = None
            # A wait ends when the schedule arrives (the tick thread may look later).
            self._lockstep.account(self.ticker.lockstep_waiting, monotonic_ns())
        if warning:
            self._warnings.warn('late_schedule', f'forcing_schedule: {warning}')
        self._scheduler.wake()

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        with self._lock:
            try:
                pose = conv.initialpose_from_msg(msg, self.params.latest['odom_frame_id'])
                self.ticker.command_pose(pose, self._now_ns())
            except InputError as exc:
                self._reject('initialpose', str(exc))

    def _on_robot_initialpose(self, robot: int, msg: PoseWithCovarianceStamped) -> None:
        name = self.ticker.sim.names[robot]
        with self._lock:
            try:
                pose = conv.initialpose_from_msg(msg, self.params.latest['odom_frame_id'])
                self.ticker.command_pose(pose, self._now_ns(), robot=robot)
            except InputError as exc:
                self._reject(f'{name}/initialpose', str(exc))

    def _on_reset(self, request, response):
        with self._lock:
            self.ticker.request_reset(self._now_ns())
            self._path.clear()
        v = self.params.latest
        response.success = True
        where = (f'{self.ticker.sim.n} robots to their initial poses' if self._cell is not None
                 else f'to pose {initial_pose(v)}')
        response.message = f'reset {where} and forcing {initial_forcing(v)} at the next tick'
        return response

    # ------------------------------------------------------------------ low-rate outputs
    def _state_stamp(self):
        return conv.stamp_to_msg(self.ticker.state_ns)

    def _publish_markers(self) -> None:
        sim, v = self.ticker.sim, self.params.values
        if self._cell is not None:
            markers = self._cell.markers(sim, self.ticker.state_ns)
            if markers is not None:
                self._output_pubs['markers'].publish(markers)
            return
        self._output_pubs['markers'].publish(conv.dumbbell_to_msg(
            sim.sphere_centres(), (v['radius1_m'], v['radius2_m']), self._state_stamp(),
            v['odom_frame_id'], ns=self.get_name()))

    def _publish_path(self) -> None:
        if self._cell is not None:
            return      # a cell's trajectories: poses (or NAME/pose)
        frame = self.params.values['odom_frame_id']
        if not self._path or conv.stamp_from_msg(self._path[-1].header.stamp) != \
                self.ticker.state_ns:
            self._path.append(conv.pose_stamped_to_msg(self.ticker.sim.pose,
                                                       self.ticker.state_ns, frame))
        self._output_pubs['path'].publish(conv.path_to_msg(self._path, self._state_stamp(),
                                                           frame))

    def _rate_values(self) -> dict:
        """What the node achieves: ticks published, the real-time factor and tick rate over
        the last seconds, and the simulated seconds between successive stamps."""
        meter = self._tick_rates
        factor, rate = meter.node_rate(), meter.event_rate_hz()
        ticker, now_steady = self.ticker, monotonic_ns()
        return {'published_ticks': self._published_ticks,
                'achieved_real_time_factor': factor, 'achieved_tick_rate_hz': rate,
                'stamp_interval_s': factor / rate if rate > 0 else math.nan,
                'schedules_received': ticker.schedules_received,
                'schedule_running': ticker.schedule_running,
                'schedule_remaining_s': ticker.schedule_remaining_s(ticker.state_ns or 0),
                'lockstep_waiting': ticker.lockstep_waiting,
                'lockstep_wait_s': self._lockstep.total_s(now_steady),
                'lockstep_wait_share': self._lockstep.share(now_steady)}

    def _watch_proximity(self) -> None:
        """The closest approach so far, and a warning the first time each pair of robots
        comes closer than the larger of their rest lengths."""
        sim = self.ticker.sim
        for a in self._proximity.update(sim.poses, sim.rest_length_m, self.ticker.sim_time_s):
            self.get_logger().warning(
                f'robots {sim.names[a.i]} and {sim.names[a.j]} are {a.distance_m:.3g} m apart '
                f'at {a.t_s:.6g} s, closer than their rest length: the cell model ignores '
                f'interactions between robots (said once per pair; the cell status counts '
                f'the pairs)')

    def _publish_cell_diagnostics(self) -> None:
        if self.ticker.sim.n > _PROXIMITY_EVERY_TICK_MAX:
            self._watch_proximity()
        pairs = self.ticker.sim.close_pairs()
        statuses = self._cell.statuses(self.ticker, self.get_fully_qualified_name(), pairs,
                                       {**self._proximity.values(), **self._rate_values()})
        self._output_pubs['diagnostics'].publish(
            conv.diagnostic_array_to_msg(statuses, self.ticker.state_ns))

    def _publish_diagnostics(self) -> None:
        if self._cell is not None:
            self._publish_cell_diagnostics()
            return
        values = self.ticker.diagnostic_values()
        values.update(self._rate_values())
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
        status = conv.diagnostic_status_to_msg(f'{self.get_fully_qualified_name()}: dynamics',
                                               level, message, values,
                                               hardware_id='bd_ros simulator')
        self._output_pubs['diagnostics'].publish(
            conv.diagnostic_array_to_msg([status], self.ticker.state_ns))


def main(args=None) -> int:
    return run_node(DynamicsNode, 'dynamics_node',
                    'Simulate one BD micro-robot: forcing commands in, pose, twist and odometry '
                    'out (topics relative to the node namespace).',
                    schema=DYNAMICS_PARAMS, args=args)


if __name__ == '__main__':
    raise SystemExit(main())
