"""``bd-sim --goals ... --log PATH``: a goals run written as the nodes' cell log.

The log holds what the recorder keeps of the cell scenario (``bd_ros.demo.cell.CELL_TOPICS``),
with the nodes' topic names, message types and bytes (``bd_ros.conversions``,
``rclpy.serialization``), so ``bd-report`` and every MCAP reader take it as they take a log of
the nodes:

=================================  =====================================  ======================
topic                              type                                   when
=================================  =====================================  ======================
``/goals``                         ``geometry_msgs/msg/PoseArray``        once, at the start
``/poses``                         ``geometry_msgs/msg/PoseArray``        every dynamics tick
``/forcing_applied``               ``geometry_msgs/msg/Vector3Stamped``   each forcing in force
``/forcing_schedule``              ``trajectory_msgs/msg/JointTrajectory`` each schedule sent
``/cell_controller_node/status``   ``std_msgs/msg/String`` (JSON)         each planner update
=================================  =====================================  ======================

Log times are the node clock of the loop (simulated, from 1 s), as a recorder with
``use_sim_time`` logs them; a ``forcing_applied`` is logged at the time it took effect (its
stamp). The poses are taken at every tick period of the dynamics node
(``1 / update_rate_hz``) inside each schedule and at its end: in lockstep the state does not
depend on where the ticks fall (rule 6 of :mod:`bd_ros.core.world.ticker`), so the run is the one
without a log. The ``full`` model is the exception (a tick there integrates at most four tick
periods): its poses are logged at each schedule's end only. A robot without a goal has ``NaN``
coordinates in ``goals`` (the nodes are never sent one).

The run's configuration is stored as the recorder stores it: ``bd_ros.recorder`` (software,
version, host, start, and what was run) and ``bd_ros.run_config.dynamics_node`` /
``bd_ros.run_config.cell_controller_node`` (the parameters of the file, as run).
"""
from __future__ import annotations

import datetime
import json
import math
import os
import socket
from typing import Any, Mapping, Sequence

from bd_ros import logio
from bd_ros.common import json_safe

__all__ = ['GoalsLog', 'TOPICS']

#: Topic -> (message type, durability the publishing node offers).
TOPICS = {
    '/goals': ('geometry_msgs/msg/PoseArray', 'volatile'),
    '/poses': ('geometry_msgs/msg/PoseArray', 'volatile'),
    '/forcing_applied': ('geometry_msgs/msg/Vector3Stamped', 'transient_local'),
    '/forcing_schedule': ('trajectory_msgs/msg/JointTrajectory', 'volatile'),
    '/cell_controller_node/status': ('std_msgs/msg/String', 'volatile'),
}

#: Simulated seconds of one chunk (the file is written at once: no wall-time bound needed).
CHUNK_S = 60.0


class GoalsLog:
    """The log of one goals run; :meth:`attach` it to the loop before ``run``.

    Everything that can fail does so in the constructor, before anything is written: the
    message packages (``ValueError`` if they are missing) and the output path (``ValueError``
    with the writer's one-line message). ``path`` is a bag directory, or a bare ``.mcap`` file
    when it ends in ``.mcap``.
    """

    def __init__(self, path: str, names: Sequence[str], goals: Sequence[Sequence[float] | None],
                 dyn: Mapping[str, Any], ctl: Mapping[str, Any], run: Mapping[str, Any]):
        try:
            from rclpy.serialization import serialize_message
            from std_msgs.msg import String
            from bd_ros import conversions
        except ImportError as exc:
            raise ValueError(f'--log needs the ROS 2 message packages (rclpy, geometry_msgs, '
                             f'...): {exc}') from None
        try:
            definitions = {t: logio.message_definition(t) for t, _ in TOPICS.values()}
        except LookupError as exc:
            raise ValueError(f'--log: {exc}') from None
        self._serialize, self._String, self._conv = serialize_message, String, conversions
        self.names = list(names)
        self.goals = list(goals)
        self.frame = dyn['odom_frame_id']
        self.horizon_s = float(ctl['schedule_horizon_s'])
        self.full_model = dyn['model'] == 'full'
        self.period_ns = int(1e9 / dyn['update_rate_hz'])
        try:
            self.writer = logio.LogWriter(path, bag=not str(path).endswith('.mcap'),
                                          chunk_duration_s=CHUNK_S)
        except logio.LogError as exc:
            raise ValueError(str(exc)) from None
        self.path = str(self.writer.bag_dir or self.writer.path)
        self._channels = {
            topic: self.writer.add_topic(topic, type_name, definition=definitions[type_name],
                                         qos_profiles=[logio.default_qos_profile(
                                             durability=durability)])
            for topic, (type_name, durability) in TOPICS.items()}
        self.writer.add_metadata(logio.RECORDER_METADATA, {
            'software': 'bd_ros', 'software_version': logio.software_version(),
            'host': socket.gethostname(),
            'started': datetime.datetime.now(datetime.timezone.utc).isoformat(),
            'node': 'bd-sim --goals', 'pid': os.getpid(), **json_safe(dict(run)),
            'topics_resolved': list(TOPICS),
        })
        for node, values in (('dynamics_node', dyn), ('cell_controller_node', ctl)):
            self.writer.add_metadata(logio.RUN_CONFIG_PREFIX + node,
                                     {'source': 'file:' + str(run.get('config', '')),
                                      **json_safe(dict(values))})
        self._ticker = None
        self._pending: tuple | None = None      # the last update's status, not yet written

    # ------------------------------------------------------------------ wiring
    def attach(self, loop) -> None:
        """Log ``loop`` (a :class:`~bd_ros.core.loops.ensemble_loop.ScheduleLoop`): its
        ticker and planner are wrapped so that every tick, schedule and update is written;
        the goals, the first poses and the forcing in force are written now."""
        ticker = loop.ticker
        self._ticker = ticker
        t_ns = ticker.last_tick_ns
        self._write('/goals', self._conv.pose_array_to_msg(
            [(g[0], g[1], 0.0) if g is not None else (math.nan, math.nan, 0.0)
             for g in self.goals], t_ns, self.frame), t_ns)
        self._state(t_ns)
        loop.ticker = _LoggedTicker(ticker, self, 0 if self.full_model else self.period_ns)
        loop.planner = _LoggedPlanner(loop.planner, self)

    def close(self) -> None:
        """Write what is pending and finish the file (idempotent)."""
        if not self.writer.closed:
            self._flush_status()
        self.writer.close()

    # ------------------------------------------------------------------ messages
    def _write(self, topic: str, msg, log_ns: int, stamp_ns: int | None = None) -> None:
        self.writer.write(self._channels[topic], self._serialize(msg), int(log_ns),
                          None if stamp_ns is None else int(stamp_ns))

    def _state(self, t_ns: int) -> None:
        """The forcings that took effect up to ``t_ns`` and the poses at ``t_ns``."""
        for a in self._ticker.take_applied():
            self._write('/forcing_applied',
                        self._conv.forcing_applied_to_msg(a.t_ns, a.forcing, self.frame),
                        a.t_ns)
        self._write('/poses', self._conv.pose_array_to_msg(self._ticker.sim.poses, t_ns,
                                                           self.frame), t_ns)

    def _schedule(self, schedule, now_ns: int) -> None:
        self._flush_status()
        self._write('/forcing_schedule', self._conv.forcing_schedule_to_msg(schedule), now_ns)

    def _status(self, status: Mapping[str, Any], plan_t_s: float) -> None:
        """Keep one update's status, written with the schedule it gives (or at the end): the
        loop times the planner's update, and the writing is not planning."""
        self._pending = (status, plan_t_s, self._ticker.last_tick_ns)

    def _flush_status(self) -> None:
        """Write the pending status as the cell controller publishes it."""
        if self._pending is None:
            return
        status, plan_t_s, t_ns = self._pending
        self._pending = None
        doc = json_safe(dict(status))
        for name, goal, robot in zip(self.names, self.goals, doc.get('robots', [])):
            robot['name'] = name
            robot['goal'] = list(goal) if goal is not None else None
        doc['schedule_horizon_s'] = self.horizon_s
        doc['scheduled_time_s'] = plan_t_s
        doc['stamp_s'] = t_ns * 1e-9
        self._write('/cell_controller_node/status',
                    self._String(data=json.dumps(doc, allow_nan=False)), t_ns)


class _LoggedTicker:
    """A ticker that logs each tick, with ticks every ``period_ns`` inside a long one."""

    def __init__(self, ticker, log: GoalsLog, period_ns: int):
        self._ticker, self._log, self._period_ns = ticker, log, period_ns

    def __getattr__(self, name):
        return getattr(self._ticker, name)

    def command_schedule(self, schedule, now_ns: int, *args, **kwargs):
        out = self._ticker.command_schedule(schedule, now_ns, *args, **kwargs)
        self._log._schedule(schedule, now_ns)
        return out

    def tick(self, now_ns: int) -> bool:
        t = self._ticker.last_tick_ns
        if self._period_ns > 0 and t is not None and t > 0:
            while t + self._period_ns < now_ns:
                t += self._period_ns
                self._ticker.tick(t)
                self._log._state(t)
        ok = self._ticker.tick(now_ns)
        if ok:
            self._log._state(now_ns)
        return ok


class _LoggedPlanner:
    """A planner whose every update is logged as the controller's status."""

    def __init__(self, planner, log: GoalsLog):
        self._planner, self._log = planner, log

    def __getattr__(self, name):
        return getattr(self._planner, name)

    def update(self, t_s: float, poses, goals=None):
        cmd = self._planner.update(t_s, poses, goals)
        self._log._status(cmd.status, t_s)
        return cmd
