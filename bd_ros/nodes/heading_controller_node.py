"""The heading controller node: steer the robot by tuning Phi.

Given a wanted heading, course or point, it chooses the forcing ``(a, b, stiffness)`` whose
stable straight-line state gives it (:class:`~bd_ros.core.control.steering.Steering`), commands it to the
dynamics node and corrects from the measured pose
(:class:`~bd_ros.core.control.controller.HeadingController`). Topic names are relative, like the dynamics
node's, so a namespace steers one robot of several:

========================  ==============================================  ==================
``heading_goal``          ``std_msgs/Float64`` (rad, odom, CCW from +x)   in
``course_goal``           ``std_msgs/Float64`` (rad: direction of travel)  in
``goal_pose``             ``geometry_msgs/PoseStamped`` (RViz 2D Goal)    in: go there, stop
``pose``                  ``geometry_msgs/PoseStamped``                   in (dynamics node)
``tracked_pose``          ``geometry_msgs/PoseWithCovarianceStamped``     in instead, with
                                                                          pose_source
``forcing_applied``       ``geometry_msgs/Vector3Stamped``                in (lockstep: when a
                                                                          schedule started)
``forcing_schedule``      ``trajectory_msgs/JointTrajectory``              out, control_rate_hz
``~/status``              ``std_msgs/String`` (JSON)                      out, control_rate_hz
``/diagnostics``          ``diagnostic_msgs/DiagnosticArray``             out, 1 Hz (node clock
                                                                          and wall clock)
========================  ==============================================  ==================

The status JSON holds ``mode`` (idle, heading, course, pose, arrived), ``goal``, the chosen
straight-line state (``phi0``, ``Phi``, ``course_rad``, ``predicted_speed_m_s``,
``time_constant_s``, ``travel_side``), the measured ``heading_rad``, ``heading_error_rad``,
``course_measured_rad``, ``course_error_rad`` (over a window of some 16 heading-loop time
constants), ``distance_to_goal_m`` (from the filtered position), ``tacking`` (a goal pose
along a course the forcing cannot give, reached round it), for course and goal-pose goals the
guidance's ``cross_track_error_m``, ``cross_flow_m_s`` (its estimate of the flow across the
track), ``track_course_rad`` and ``position_se_m`` (the filtered position's standard error;
docs/noise.md, sec. 6), ``feasible`` with ``reason``,
``settled``, ``arrived`` and the commanded ``forcing``, and ``achieved_control_rate_hz``: the
control updates per second of the node clock over the last two wall-clock seconds. Before the
first goal nothing is commanded (the dynamics node keeps its own forcing).

Each update's forcing goes out as a forcing schedule of one segment: it holds for
``schedule_horizon_s`` and then the dynamics node sets it to zero, so a controller that dies or
stalls leaves the robot moving at most that long; the next update replaces it first. With
``lockstep`` (beside a dynamics node in lockstep) each segment is exactly one control period and
the next update is made from the pose stamped at its end, where the dynamics node stops time to
wait for it: the loop is then the one a real-time run has, at any real-time factor. Before the
first schedule the dynamics node keeps time at its start and repeats the pose there, on which
this node reports its status (no timer fires then). Before the first update (and after a
schedule the dynamics node did not start) the controller sends a hold (zero ``a`` and ``b`` for
a millisecond: :func:`~bd_ros.nodes.schedule_client.hold_schedule`) and makes the update from
the pose at its end, where time stops. The controller learns each command's start from
``forcing_applied`` and counts the next control period from it, not from the update.

On simulated time faster than the wall clock the timer fires at most once per ``/clock``
message, so a simulator stepping its clock fewer than ``real_time_factor * control_rate_hz``
times a wall second gives fewer updates per simulated second than ``control_rate_hz``: the
controller then uses the period it measures (a smaller gain: see
``HeadingController.control_period_s``), reports the rate it achieves, and logs it once.

A goal replaces the previous one; a non-finite goal (or a goal pose in another frame than the
poses) is rejected with a warning and the current goal kept. Every timer runs on the node
clock: with a dynamics node that owns ``/clock`` (``publish_clock``), run this one with
``use_sim_time:=true``.
"""
from __future__ import annotations

import json
import math
import time
from typing import Any, Mapping

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, Vector3Stamped
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory

from bd_ros import conversions as conv
from bd_ros.config import CONTROLLER_PARAMS, robot_from_values
from bd_ros.common import json_safe
from bd_ros.core.control.controller import HeadingController
from bd_ros.core.world.schedule import ForcingSchedule, joint_names_for
from bd_ros.core.control.steering import Steering, SteeringBounds
from bd_ros.nodes.common import (SchemaParameters, ThrottledWarnings, construction_problem,
                                 rearm_control_timer, run_node)
from bd_ros.nodes.qos import FORCING_APPLIED_QOS, STREAM_QOS
from bd_ros.nodes.schedule_client import SentSchedule, hold_schedule
from bd_ros.nodes.tick_scheduler import RateMeter

from rclpy.node import Node

__all__ = ['HeadingControllerNode', 'make_steering', 'make_controller', 'main']

#: Period of /diagnostics [s], on the node clock and at least as long on the wall clock (the
#: status topic carries every update).
DIAGNOSTICS_PERIOD_S = 1.0
#: An achieved control rate below this fraction of control_rate_hz is logged (once per value)
#: when seen at this many diagnostics in a row.
SHORTFALL_FRACTION = 0.9
SHORTFALL_CHECKS = 3
#: Distance kept from degenerate headings, as a fraction of the heading tolerance, so that the
#: nearest achievable heading of a degenerate goal is still within the tolerance of it.
MARGIN_FRACTION = 0.5


def make_steering(values: Mapping[str, Any]) -> Steering:
    """The steering a parameter set describes (``ValueError`` naming a broken rule)."""
    margin = min(MARGIN_FRACTION * values['heading_tolerance_rad'], math.radians(5.0))
    bounds = SteeringBounds(
        max_amplitude_m_s2=values['max_amplitude_m_s2'],
        min_stiffness_n_m=values['min_stiffness_n_m'],
        max_stiffness_n_m=values['max_stiffness_n_m'],
        speed_mode=values['speed_mode'], target_speed_m_s=values['target_speed_m_s'],
        margin_rad=max(margin, 1e-6))
    return Steering(robot_from_values(values), bounds)


def make_controller(values: Mapping[str, Any]) -> HeadingController:
    return HeadingController(
        make_steering(values), 1.0 / values['control_rate_hz'],
        heading_tolerance_rad=values['heading_tolerance_rad'],
        course_tolerance_rad=values['course_tolerance_rad'],
        goal_tolerance_m=values['goal_tolerance_m'], travel_side=values['travel_side'],
        arrival_action=values['arrival_action'])


class HeadingControllerNode(Node):
    """The ROS side of :class:`~bd_ros.core.control.controller.HeadingController`."""

    def __init__(self, node_name: str = 'heading_controller_node', **kwargs):
        super().__init__(node_name, **kwargs)
        self._warnings = ThrottledWarnings(self.get_logger(), period_s=1.0)
        self.params = SchemaParameters(
            self, CONTROLLER_PARAMS,
            extra_check=lambda v: construction_problem(make_controller, v))
        self.controller = make_controller(self.params.values)
        self._pose_frame: str | None = None
        self._last_diag_ns: int | None = None
        self._last_diag_steady_ns = 0
        self._update_rates = RateMeter()
        self._shortfalls_logged: set[float] = set()
        self._shortfall_count = 0
        self._last_feasible: bool | None = None
        self._arrived_logged = False

        self._sent: SentSchedule | None = None     # the schedule under way
        self._last_pose_ns: int | None = None
        self._applied_third: float | None = None
        third = 'rod_amplitude' if self.params.values['robot_type'] == 'rod' else 'stiffness'
        self._joints = joint_names_for(third)
        self._schedule_pub = self.create_publisher(JointTrajectory, 'forcing_schedule',
                                                    STREAM_QOS)
        self.create_subscription(Vector3Stamped, 'forcing_applied', self._on_applied,
                                 FORCING_APPLIED_QOS)
        self._status_pub = self.create_publisher(String, '~/status', STREAM_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(Float64, 'heading_goal', self._on_heading_goal, 10)
        self.create_subscription(Float64, 'course_goal', self._on_course_goal, 10)
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal_pose, 10)
        # Depth 10: a controller that falls behind a fast simulation steers on the latest
        # poses, not on a backlog of old ones (a delay of many control periods would make the
        # loop unstable); the trend fits need recent poses, not every one.
        if self.params.values['pose_source'] == 'tracked_pose':
            self.create_subscription(PoseWithCovarianceStamped, 'tracked_pose',
                                     self._on_tracked_pose, 10)
        else:
            self.create_subscription(PoseStamped, 'pose', self._on_pose, 10)
        self._timer = self.create_timer(1.0 / self.params.values['control_rate_hz'],
                                        self._on_timer)
        v = self.params.values
        self.get_logger().info(
            f'{v["robot_type"]} robot model; |a|, |b| <= {v["max_amplitude_m_s2"]:g} m/s^2, '
            f'stiffness in [{v["min_stiffness_n_m"]:g}, {v["max_stiffness_n_m"]:g}] N/m, '
            f'speed {v["speed_mode"]}, {v["control_rate_hz"]:g} Hz')

    # ------------------------------------------------------------------ inputs
    def _reject(self, topic: str, reason: str) -> None:
        self._warnings.warn(topic, f'rejected {topic}: {reason}; keeping the current goal')

    def _on_heading_goal(self, msg: Float64) -> None:
        self._angle_goal('heading', self.controller.set_heading_goal, msg.data)

    def _on_course_goal(self, msg: Float64) -> None:
        self._angle_goal('course', self.controller.set_course_goal, msg.data)

    def _angle_goal(self, kind: str, set_goal, value: float) -> None:
        try:
            set_goal(value)
        except ValueError as exc:
            self._reject(f'{kind}_goal', str(exc))
            return
        self._new_goal(f'{kind} {math.degrees(self.controller.goal_value):.2f} deg')

    def _on_goal_pose(self, msg: PoseStamped) -> None:
        try:
            frame = msg.header.frame_id
            if frame and self._pose_frame and frame.lstrip('/') != self._pose_frame.lstrip('/'):
                raise ValueError(f"goal_pose is in frame '{frame}', the poses in "
                                 f"'{self._pose_frame}' (no transform is done)")
            x, y, _ = conv.pose_from_msg(msg.pose)
            self.controller.set_goal_pose(x, y)
        except ValueError as exc:
            self._reject('goal_pose', str(exc))
            return
        self._new_goal(f'point ({x:.4g}, {y:.4g}) m')

    def _new_goal(self, text: str) -> None:
        self._last_feasible = None
        self._arrived_logged = False
        self._last_diag_ns = None           # report the new goal at once
        self.get_logger().info(f'new goal: {text}')
        if self._last_pose_ns is not None:
            # In lockstep, at once (time may stand still at the latest pose until then).
            self._on_new_pose(self._last_pose_ns)

    def _on_pose(self, msg: PoseStamped) -> None:
        try:
            x, y, yaw = conv.pose_stamped_from_msg(msg)
        except conv.InputError as exc:
            self._warnings.warn('pose', f'ignored pose: {exc}')
            return
        self._pose_frame = msg.header.frame_id or self._pose_frame
        stamp_ns = conv.stamp_from_msg(msg.header.stamp)
        if stamp_ns == self._last_pose_ns:
            # The same state again: a dynamics node in lockstep waiting at the start repeats
            # it for late subscribers; a status goes with it while there is no goal.
            if self.params.values['lockstep'] and self.controller.goal_kind is None:
                self._update(stamp_ns)
            return
        self.controller.add_pose(stamp_ns * 1e-9, x, y, yaw)
        self._on_new_pose(stamp_ns)

    def _on_tracked_pose(self, msg: PoseWithCovarianceStamped) -> None:
        """A tracker's measurement, at its capture time (the stamp)."""
        try:
            stamp_ns, (x, y, yaw), _ = conv.tracked_pose_from_msg(msg)
        except conv.InputError as exc:
            self._warnings.warn('tracked_pose', f'ignored tracked_pose: {exc}')
            return
        self._pose_frame = msg.header.frame_id or self._pose_frame
        self.controller.add_pose(stamp_ns * 1e-9, x, y, yaw)
        self._on_new_pose(stamp_ns)

    def _on_new_pose(self, stamp_ns: int) -> None:
        """In lockstep, the pose at the end of the schedule under way makes the next update."""
        first = self._last_pose_ns is None
        self._last_pose_ns = stamp_ns
        if not self.params.values['lockstep']:
            return
        if self.controller.goal_kind is None:
            if first:       # a status at once: time stands still until the first schedule
                self._update(stamp_ns)
            return
        sent = self._sent
        if sent is not None and sent.ended_by(stamp_ns):
            self._update(stamp_ns)
        elif sent is None or sent.lost_by(stamp_ns):
            # No command of ours ends here: stop time first (a hold), update at its end.
            hold = hold_schedule(self._third_in_force())
            self._schedule_pub.publish(conv.forcing_schedule_to_msg(hold, self._joints))
            self._sent = SentSchedule.of(hold, stamp_ns, hold=True)

    def _third_in_force(self) -> float:
        """The dynamics node's stiffness (rod amplitude) in force, as its forcing_applied
        last said; before any, the least the bounds allow (a rod: none)."""
        if self._applied_third is not None:
            return self._applied_third
        return 0.0 if self.params.values['robot_type'] == 'rod' \
            else self.params.values['min_stiffness_n_m']

    def _on_applied(self, msg: Vector3Stamped) -> None:
        self._applied_third = float(msg.vector.z)
        if self._sent is not None and self._sent.on_applied(*conv.forcing_applied_from_msg(msg)):
            if self._last_pose_ns is not None:
                self._on_new_pose(self._last_pose_ns)

    # ------------------------------------------------------------------ the loop
    def _apply_parameters(self) -> None:
        changed = self.params.take_update()
        if not changed:
            return
        old = self.controller
        self.controller = make_controller(self.params.values)
        self.controller.carry_over(old)
        self._timer = rearm_control_timer(self, self._timer, changed,
                                          self.params.values['control_rate_hz'], self._on_timer)

    def _on_timer(self) -> None:
        if self.params.values['lockstep'] and self.controller.goal_kind is not None \
                and self._last_pose_ns is not None:
            return          # the poses make the updates (see _on_new_pose)
        self._update(self.get_clock().now().nanoseconds)

    def _update(self, now_ns: int) -> None:
        """One control update at node-clock time ``now_ns``, its command sent as a
        schedule."""
        self._apply_parameters()
        steady_ns = time.monotonic_ns()
        self._update_rates.record(steady_ns, now_ns)
        sent = self._sent
        if self.params.values['lockstep'] and sent is not None and sent.start_ns is not None \
                and not sent.hold:
            # The last command ran from when the dynamics node started it.
            self.controller.command_started(sent.start_ns * 1e-9)
        out = self.controller.update(now_ns * 1e-9)
        if out.forcing is not None:
            v = self.params.values
            hold_s = (1.0 / v['control_rate_hz'] if v['lockstep']
                      else max(v['schedule_horizon_s'], 1.0 / v['control_rate_hz']))
            schedule = ForcingSchedule.from_segments([(hold_s, out.forcing)])
            self._schedule_pub.publish(conv.forcing_schedule_to_msg(schedule, self._joints))
            self._sent = SentSchedule.of(schedule, self._last_pose_ns or now_ns)
        status = json_safe(out.status)
        status['stamp_s'] = now_ns * 1e-9
        status['achieved_control_rate_hz'] = json_safe(
            self._update_rates.events_per_node_second())
        self._status_pub.publish(String(data=json.dumps(status, allow_nan=False)))
        self._log_changes(status)
        period_ns = DIAGNOSTICS_PERIOD_S * 1e9
        if (self._last_diag_ns is None or now_ns < self._last_diag_ns
                or (now_ns - self._last_diag_ns >= period_ns
                    and steady_ns - self._last_diag_steady_ns >= period_ns)):
            self._last_diag_ns, self._last_diag_steady_ns = now_ns, steady_ns
            self._publish_diagnostics(status, now_ns)
            self._log_shortfall()

    def _log_changes(self, status: dict) -> None:
        feasible = status.get('feasible')
        if feasible is not None and feasible != self._last_feasible:
            if not feasible:        # throttled: a goal pose's bearing can cross back and forth
                self._warnings.warn('infeasible', f'goal infeasible within the bounds: '
                                                  f'{status.get("reason")}')
            self._last_feasible = feasible
        if status.get('arrived') and not self._arrived_logged:
            self._arrived_logged = True
            d = status.get('distance_to_goal_m')
            where = f' ({d:.3g} m from it)' if d is not None else ''
            self.get_logger().info(f'arrived at goal_pose{where}; '
                                   f'{self.params.values["arrival_action"]}')

    def _log_shortfall(self) -> None:
        """Log once (per control_rate_hz) an achieved rate below the one configured at
        SHORTFALL_CHECKS diagnostics in a row (a start-up or a passing stall is not logged)."""
        wanted = self.params.values['control_rate_hz']
        achieved = self._update_rates.events_per_node_second()
        if (not self._update_rates.full or wanted in self._shortfalls_logged
                or not achieved < SHORTFALL_FRACTION * wanted):
            self._shortfall_count = 0
            return
        self._shortfall_count += 1
        if self._shortfall_count >= SHORTFALL_CHECKS:
            self._shortfalls_logged.add(wanted)
            self.get_logger().warning(
                f'control_rate_hz {wanted:g} is not achieved: {achieved:.3g} updates per '
                f'second of the node clock (its clock steps less often, or this process '
                f'cannot keep up); the loop uses the period it measures, and ~/status and '
                f'/diagnostics report achieved_control_rate_hz')

    def _publish_diagnostics(self, status: dict, now_ns: int) -> None:
        mode = status.get('mode', 'idle')
        feasible = status.get('feasible')
        if mode == 'idle' or feasible is None:
            level, message = 'ok', status.get('reason') or 'no goal'
        elif not feasible:
            level, message = 'warn', f'infeasible goal: {status.get("reason")}'
        elif mode == 'arrived':
            level, message = 'ok', 'arrived at goal_pose'
        else:
            level = 'ok'
            message = (f'{mode} goal, settled' if status.get('settled')
                       else f'{mode} goal, settling')
        values = {}
        for k, v in status.items():
            if isinstance(v, (dict, list)):
                v = json.dumps(v)
            values[k] = '' if v is None else v
        st = conv.diagnostic_status_to_msg(
            f'{self.get_fully_qualified_name()}: heading controller', level, message, values,
            hardware_id='bd_ros controller')
        self._diag_pub.publish(conv.diagnostic_array_to_msg([st], now_ns))


def main(args=None) -> int:
    return run_node(HeadingControllerNode, 'heading_controller_node',
                    'Steer a BD micro-robot: heading_goal, course_goal or goal_pose in, forcing '
                    'commands out, closing the loop on the pose (topics relative to the node '
                    'namespace).', schema=CONTROLLER_PARAMS, args=args)


if __name__ == '__main__':
    raise SystemExit(main())
