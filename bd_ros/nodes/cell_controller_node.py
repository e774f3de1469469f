"""The cell controller node: several robots of one fluid cell to their own goals.

All robots of a cell feel the one forcing ``(a, b, stiffness)``; robots of different build
answer it differently, which is what steers them apart. This node hands the measured poses and
the goals to :class:`~bd_ros.core.control.ensemble.EnsemblePlanner` (its model of each robot is built by
the nested parameters ``NAME.radius1_m``, ``NAME.stiffness_scale``, ...) and sends the cell's
dynamics node the next ``schedule_horizon_s`` seconds of the plan as one forcing schedule. Topic
names are relative, like the dynamics node's:

=======================  ==============================================  ====================
``goals``                ``geometry_msgs/PoseArray`` (robots in order)   in, every goal at once
``NAME/goal_pose``       ``geometry_msgs/PoseStamped`` (RViz 2D Goal)    in, one per robot
``poses``                ``geometry_msgs/PoseArray`` (robots in order)   in (pose_source poses)
``NAME/pose``            ``geometry_msgs/PoseStamped``                   in (pose_source pose)
``forcing_applied``      ``geometry_msgs/Vector3Stamped``                in (when a schedule
                                                                         started)
``forcing_schedule``     ``trajectory_msgs/JointTrajectory``             out, one per update
``~/status``             ``std_msgs/String`` (JSON)                      out, each update
``/diagnostics``         ``diagnostic_msgs/DiagnosticArray``             out, 1 Hz node clock
=======================  ==============================================  ====================

The loop is driven by the poses, not by a timer: an update is made from the first poses stamped
at or after the end of the schedule under way (its start is read from ``forcing_applied``, where
the dynamics node stamps its first switch). When the goals first come or change while a
schedule runs (or a schedule was not started), a hold goes first (zero ``a`` and ``b`` for a
millisecond: :func:`~bd_ros.nodes.schedule_client.hold_schedule`) and the update is made from
the poses at its end. A dynamics node
in lockstep stops time at each schedule's end after publishing the poses there, so the plans
are made from exactly where the robots are and, since the planner's budget is work
(``planning_candidates``), a run is the same at every real-time factor, and the same as
:class:`~bd_ros.core.loops.ensemble_loop.ScheduleLoop` in one process. Without lockstep the
schedule runs out while a plan is made, the robots stop (zero forcing) and the next plan starts
from where they stopped. A controller that dies leaves the robots moving at most one horizon.

The status JSON is the planner's (:meth:`~bd_ros.core.control.ensemble.EnsemblePlanner.update`:
``mode``, ``feasible`` with ``reason`` (only what the physics or the bounds forbid),
``searching`` with ``search`` (no plan found yet within the tolerance), ``plan_step`` of
``plan_steps``, and per robot ``distance_to_goal_m``, ``reached``, ...) with each robot's
``name`` and ``goal``, the node-clock ``stamp_s`` of the poses it was made from, and
``scheduled_time_s``, the simulated time the schedules have run since the first goal. A robot without a goal is held near where
it was first seen. Nothing is commanded before the first goal (the dynamics node keeps its own
forcing); once every robot with a goal is within ``goal_tolerance_m`` the schedules hold the
forcing at zero. Before the first goal and without poses a status is published at
``control_rate_hz``, and at once on the first poses and on each repeat of them (a dynamics node
in lockstep keeps time at its start until the first schedule, and no timer fires then).

A goal replaces the robot's previous one; a non-finite goal or one in another frame than the
poses is rejected with a throttled warning and nothing changed, as are poses that do not match
``robots``. Run this node with ``use_sim_time:=true`` beside a dynamics node that owns
``/clock`` (``publish_clock``).
"""
from __future__ import annotations

import json
import re
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, Vector3Stamped
from rclpy.node import Node
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from bd_ros import conversions as conv
from bd_ros.common import json_safe
from bd_ros.config import CELL_CONTROLLER_PARAMS, CELL_MODEL_FIELDS, cell_params, \
    check_nested_names
from bd_ros.core.loops.cell_controller import next_schedule, planner_from_values
from bd_ros.nodes.common import (SchemaParameters, ThrottledWarnings, construction_problem,
                                 rearm_control_timer, run_node)
from bd_ros.nodes.qos import FORCING_APPLIED_QOS, STREAM_QOS
from bd_ros.nodes.schedule_client import START_TIMEOUT_S, SentSchedule, hold_schedule

__all__ = ['CellControllerNode', 'make_planner', 'main']

#: Period of /diagnostics on the node clock [s] (the status topic carries every update).
DIAGNOSTICS_PERIOD_S = 1.0

#: The planner a parameter set describes (kept under its old name for the node's users).
make_planner = planner_from_values


class CellControllerNode(Node):
    """The ROS side of :class:`~bd_ros.core.control.ensemble.EnsemblePlanner`: goals and poses in,
    forcing schedules out (see the module)."""

    def __init__(self, node_name: str = 'cell_controller_node', **kwargs):
        super().__init__(node_name, **kwargs)
        self._warnings = ThrottledWarnings(self.get_logger(), period_s=1.0)
        self.params = SchemaParameters(self, CELL_CONTROLLER_PARAMS,
                                       extra_check=lambda v: construction_problem(
                                           make_planner, self._all_values(top=v)))
        v = self.params.values
        # rclpy keeps the start-up overrides (command line, params file) here.
        check_nested_names(v['robots'], getattr(self, '_parameter_overrides', {}))
        self.cell_params = SchemaParameters(
            self, cell_params(v, CELL_MODEL_FIELDS),
            extra_check=lambda n: construction_problem(
                make_planner, self._all_values(self.params.latest, n)))
        self.names = list(v['robots'])
        self.planner = make_planner(self._all_values())
        n = len(self.names)
        self._goals: list[tuple[float, float] | None] = [None] * n
        self._poses: list[tuple[float, float, float] | None] = [None] * n
        self._pose_stamps: list[int | None] = [None] * n
        self._poses_ns: int | None = None       # the oldest stamp of the latest poses
        self._pose_frame: str | None = None
        self._commanding = False        # a goal has been given: the forcing is ours
        self._goals_changed = False
        self._sent: SentSchedule | None = None     # the schedule under way
        self._plan_t_s = 0.0            # the planner's clock: simulated time executed
        self._applied_stiffness: float | None = None   # in force (forcing_applied)
        self._last_diag_ns: int | None = None
        self._last_mode: str | None = None
        self._last_feasible: bool | None = None

        self._schedule_pub = self.create_publisher(JointTrajectory, 'forcing_schedule',
                                                    STREAM_QOS)
        self._status_pub = self.create_publisher(String, '~/status', STREAM_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(PoseArray, 'goals', self._on_goals, 10)
        for i, name in enumerate(self.names):
            self.create_subscription(PoseStamped, f'{name}/goal_pose',
                                     lambda msg, i=i: self._on_goal(i, msg), 10)
        self.create_subscription(Vector3Stamped, 'forcing_applied', self._on_applied,
                                 FORCING_APPLIED_QOS)
        # Poses can arrive in bursts when the simulation runs faster than real time.
        if v['pose_source'] == 'poses':
            self.create_subscription(PoseArray, 'poses', self._on_poses, 100)
        else:
            for i, name in enumerate(self.names):
                self.create_subscription(PoseStamped, f'{name}/pose',
                                         lambda msg, i=i: self._on_pose(i, msg), 100)
        self._timer = self.create_timer(1.0 / v['control_rate_hz'], self._on_timer)
        self.get_logger().info(
            f'{n} robots ({", ".join(self.names)}), poses from {v["pose_source"]}; '
            f'|a|, |b| <= {v["max_amplitude_m_s2"]:g} m/s^2, stiffness in '
            f'[{v["min_stiffness_n_m"]:g}, {v["max_stiffness_n_m"]:g}] N/m, schedules of '
            f'{v["schedule_horizon_s"]:g} s')

    def _all_values(self, top=None, nested=None) -> dict:
        """The top-level parameters and the robots' nested ones, in one set."""
        top = self.params.values if top is None else top
        cell = getattr(self, 'cell_params', None)
        if nested is None:
            nested = cell.values if cell is not None else {}
        return {**top, **nested}

    # ------------------------------------------------------------------ inputs
    def _goal_xy(self, topic: str, msg_pose, frame: str):
        """``(x, y)`` of a goal, or None (rejected with a warning) if it cannot be used."""
        try:
            stamped = PoseStamped(pose=msg_pose)
            stamped.header.frame_id = frame
            x, y, _ = conv.pose_stamped_from_msg(
                stamped, self._pose_frame if frame and self._pose_frame else None)
        except conv.InputError as exc:
            # One throttle bucket per kind of problem (its text without the numbers).
            key = topic + ':' + re.sub(r'[-+]?[0-9][0-9.eE+-]*', '#', str(exc))
            self._warnings.warn(key, f'rejected {topic}: {exc} (no transform is done); '
                                     'keeping the current goal')
            return None
        return x, y

    def _on_goal(self, i: int, msg: PoseStamped) -> None:
        xy = self._goal_xy(f'{self.names[i]}/goal_pose', msg.pose, msg.header.frame_id)
        if xy is None:
            return
        self._set_goals({i: xy})

    def _on_goals(self, msg: PoseArray) -> None:
        if len(msg.poses) != len(self.names):
            self._warnings.warn('goals:count', f'rejected goals: {len(msg.poses)} poses, but robots '
                                         f'names {len(self.names)} ({", ".join(self.names)}); '
                                         'keeping the current goals')
            return
        goals = {}
        for i, pose in enumerate(msg.poses):
            xy = self._goal_xy('goals', pose, msg.header.frame_id)
            if xy is None:
                return
            goals[i] = xy
        self._set_goals(goals)

    def _set_goals(self, goals: dict) -> None:
        """New goals (robot index -> (x, y)): planned for at once. Goals the robots already
        have change nothing (a resent message must not start a plan in the middle of a
        schedule: the run would then depend on when it came)."""
        goals = {i: xy for i, xy in goals.items() if self._goals[i] != xy}
        if not goals:
            return
        for i, xy in goals.items():
            self._goals[i] = xy
            self.get_logger().info(f'new goal for {self.names[i]}: ({xy[0]:.4g}, {xy[1]:.4g}) m')
        self._commanding = True
        self._goals_changed = True
        self._last_diag_ns = None           # report the new goal at once
        if self._poses_ns is not None:
            self._update()

    def _on_poses(self, msg: PoseArray) -> None:
        try:
            poses = conv.pose_array_from_msg(msg)
            if len(poses) != len(self.names):
                raise conv.InputError(f'{len(poses)} poses, but robots names '
                                      f'{len(self.names)} ({", ".join(self.names)})')
        except conv.InputError as exc:
            self._warnings.warn('poses', f'ignored poses: {exc}')
            return
        self._pose_frame = msg.header.frame_id or self._pose_frame
        self._poses = list(poses)
        self._on_new_poses(conv.stamp_from_msg(msg.header.stamp))

    def _on_pose(self, i: int, msg: PoseStamped) -> None:
        try:
            pose = conv.pose_stamped_from_msg(msg)
        except conv.InputError as exc:
            self._warnings.warn(f'{self.names[i]}/pose', f'ignored {self.names[i]}/pose: {exc}')
            return
        self._pose_frame = msg.header.frame_id or self._pose_frame
        self._poses[i] = pose
        self._pose_stamps[i] = conv.stamp_from_msg(msg.header.stamp)
        if all(t is not None for t in self._pose_stamps):
            # A tick's poses come one robot at a time: the set is as new as its oldest.
            self._on_new_poses(min(self._pose_stamps))

    def _on_applied(self, msg: Vector3Stamped) -> None:
        """The dynamics node's first switch of the schedule sent: when it started."""
        self._applied_stiffness = float(msg.vector.z)
        if self._sent is not None and self._sent.on_applied(*conv.forcing_applied_from_msg(msg)):
            if self._poses_ns is not None:
                self._on_new_poses(self._poses_ns)

    def _on_new_poses(self, stamp_ns: int) -> None:
        standing = self._poses_ns is None or stamp_ns == self._poses_ns
        self._poses_ns = stamp_ns
        if not self._commanding:
            if standing:
                # A status at once: a dynamics node in lockstep keeps time at the start until
                # the first goal's schedule (repeating the poses there), and no timer fires.
                self._on_timer()
            return
        sent = self._sent
        if sent is None or sent.ended_by(stamp_ns):
            self._update()
        elif sent.lost_by(stamp_ns):
            self._warnings.warn('not_started', (
                f'the dynamics node did not start the schedule sent {START_TIMEOUT_S:g} s '
                'ago (no forcing_applied of its first forcing; rejected? see its log): '
                'stopping the robots to plan again'))
            self._update()

    # ------------------------------------------------------------------ the loop
    def _apply_parameters(self) -> None:
        changed = self.params.take_update() | self.cell_params.take_update()
        if not changed:
            return
        # A new model or new bounds: plan afresh (the goals are handed over at each update).
        self.planner = make_planner(self._all_values())
        self._timer = rearm_control_timer(self, self._timer, changed,
                                          self.params.values['control_rate_hz'], self._on_timer)

    def _update(self) -> None:
        """One planner update from the latest poses, and its schedule sent."""
        self._apply_parameters()
        v = self.params.values
        sent, stamp_ns = self._sent, self._poses_ns
        if sent is None or not sent.ended_by(stamp_ns):
            # No schedule of ours ends at these poses (the first goals, goals changed while
            # a schedule runs, a schedule lost): stop the robots first, plan at the hold's end.
            if sent is not None and sent.hold and not sent.lost_by(stamp_ns):
                return      # a hold under way: its end makes the plan (with the new goals)
            if sent is not None and not sent.hold:
                self._plan_t_s += sent.executed_s(stamp_ns)
            hold = hold_schedule(self._applied_stiffness if self._applied_stiffness is not None
                                 else v['min_stiffness_n_m'])
            self._schedule_pub.publish(conv.forcing_schedule_to_msg(hold))
            self._sent = SentSchedule.of(hold, stamp_ns, hold=True)
            return
        if not sent.hold:
            # The planner's clock runs with the forcing the robots felt (a hold's zero
            # forcing is no part of a plan).
            self._plan_t_s += sent.executed_s(stamp_ns)
        goals = self._goals if self._goals_changed else None
        self._goals_changed = False
        cmd = self.planner.update(self._plan_t_s, self._poses, goals)
        schedule = next_schedule(self.planner, cmd, v['schedule_horizon_s'],
                                 1.0 / v['control_rate_hz'])
        self._schedule_pub.publish(conv.forcing_schedule_to_msg(schedule))
        self._sent = SentSchedule.of(schedule, stamp_ns)
        self._publish_status(cmd.status, stamp_ns)

    def _publish_status(self, planner_status: dict | None, stamp_ns: int) -> None:
        if planner_status is None:
            missing = [name for name, p in zip(self.names, self._poses) if p is None]
            status = {'mode': 'no_poses', 'feasible': None,
                      'reason': f'no pose yet of {", ".join(missing)}'}
        else:
            status = json_safe(planner_status)
            for name, goal, robot in zip(self.names, self._goals, status['robots']):
                robot['name'] = name
                robot['goal'] = list(goal) if goal is not None else None
            status['schedule_horizon_s'] = self.params.values['schedule_horizon_s']
            status['scheduled_time_s'] = self._plan_t_s
        status['stamp_s'] = stamp_ns * 1e-9
        self._status_pub.publish(String(data=json.dumps(status, allow_nan=False)))
        self._log_changes(status)
        if (self._last_diag_ns is None or stamp_ns - self._last_diag_ns
                >= DIAGNOSTICS_PERIOD_S * 1e9 or stamp_ns < self._last_diag_ns):
            self._last_diag_ns = stamp_ns
            self._publish_diagnostics(status, stamp_ns)

    def _on_timer(self) -> None:
        """Status while nothing is commanded: no poses yet, or no goal (idle)."""
        if self._commanding and self._poses_ns is not None:
            return
        self._apply_parameters()
        now_ns = self.get_clock().now().nanoseconds
        if self._poses_ns is None:
            self._publish_status(None, now_ns)
        else:
            cmd = self.planner.update(self._plan_t_s, self._poses)
            self._publish_status(cmd.status, now_ns)

    def _log_changes(self, status: dict) -> None:
        mode, feasible = status.get('mode'), status.get('feasible')
        if feasible is False and feasible != self._last_feasible:
            self._warnings.warn('infeasible', f'goals not reachable independently: '
                                              f'{status.get("reason")}')
        self._last_feasible = feasible
        if mode != self._last_mode and mode in ('reached', 'best_effort'):
            worst = max((r['distance_to_goal_m'] for r in status['robots'] if r['has_goal']),
                        default=0.0)
            self.get_logger().info(f'{mode}: every robot with a goal within {worst:.3g} m of '
                                   'it; zero forcing')
        self._last_mode = mode

    def _publish_diagnostics(self, status: dict, now_ns: int) -> None:
        mode = status.get('mode', 'no_poses')
        if status.get('feasible') is False:
            level, message = 'warn', f'{mode}, infeasible: {status.get("reason")}'
        elif mode == 'no_poses':
            level, message = 'ok', status.get('reason', '')
        else:
            level, message = 'ok', {'idle': 'no goal', 'planning': 'steering to the goals',
                                    'reached': 'every goal reached',
                                    'waiting': 'no plan found this update, trying again',
                                    'best_effort': 'best effort reached'}.get(mode, mode)
        values: dict[str, Any] = {}
        for k, v in status.items():
            if k == 'robots':
                for r in v:
                    for rk, rv in r.items():
                        if rk != 'name':
                            values[f'{r["name"]}.{rk}'] = _diagnostic_text(rv)
            else:
                values[k] = _diagnostic_text(v)
        st = conv.diagnostic_status_to_msg(
            f'{self.get_fully_qualified_name()}: cell controller', level, message, values,
            hardware_id='bd_ros controller')
        self._diag_pub.publish(conv.diagnostic_array_to_msg([st], now_ns))


def _diagnostic_text(v: Any) -> Any:
    if isinstance(v, (dict, list)):
        return json.dumps(v)
    return '' if v is None else v


def main(args=None) -> int:
    return run_node(CellControllerNode, 'cell_controller_node',
                    'Steer the robots of a fluid cell to their own goals through the one '
                    'shared forcing: NAME/goal_pose and the cell\'s poses in, forcing '
                    'commands out (topics relative to the node namespace).',
                    schema=CELL_CONTROLLER_PARAMS, args=args)


if __name__ == '__main__':
    raise SystemExit(main())
