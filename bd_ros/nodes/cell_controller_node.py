"""The cell controller node: several robots of one fluid cell to their own goals.

All robots of a cell feel the one forcing ``(a, b, stiffness)``; robots of different build
answer it differently, which is what steers them apart. Each control update this node hands
the measured poses and the goals to :class:`~bd_ros.core.ensemble.EnsemblePlanner` (its model
of each robot is built by the nested parameters ``NAME.radius1_m``, ``NAME.stiffness_scale``,
...) and commands the forcing it returns to the cell's dynamics node. Topic names are relative,
like the dynamics node's:

=======================  ==============================================  ====================
``NAME/goal_pose``       ``geometry_msgs/PoseStamped`` (RViz 2D Goal)    in, one per robot
``poses``                ``geometry_msgs/PoseArray`` (robots in order)   in (pose_source poses)
``NAME/pose``            ``geometry_msgs/PoseStamped``                   in (pose_source pose)
``forcing``              ``std_msgs/Float64MultiArray`` ``[a, b, s]``    out, control_rate_hz
``~/status``             ``std_msgs/String`` (JSON)                      out, control_rate_hz
``/diagnostics``         ``diagnostic_msgs/DiagnosticArray``             out, 1 Hz node clock
=======================  ==============================================  ====================

The status JSON is the planner's (:meth:`~bd_ros.core.ensemble.EnsemblePlanner.update`:
``mode``, ``feasible`` with ``reason``, ``plan_step`` of ``plan_steps``, and per robot
``distance_to_goal_m``, ``reached``, ``feasible``/``reason``, ...) with each robot's ``name``
and ``goal`` and the node-clock ``stamp_s``. A robot without a goal is held near where it was
first seen. Nothing is commanded before the first goal (the dynamics node keeps its own
forcing); once every robot with a goal is within ``goal_tolerance_m`` the forcing is zero.

A goal replaces the robot's previous one; a non-finite goal or one in another frame than the
poses is rejected with a throttled warning and nothing changed, as are poses that do not match
``robots``. Every timer runs on the node clock: with a dynamics node that owns ``/clock``
(``publish_clock``), run this one with ``use_sim_time:=true``.
"""
from __future__ import annotations

import json
from typing import Any, Mapping

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

from bd_ros import conversions as conv
from bd_ros.cli.common import json_safe
from bd_ros.config import CELL_CONTROLLER_PARAMS, CELL_MODEL_FIELDS, cell_params, \
    check_nested_names
from bd_ros.core.ensemble import EnsemblePlanner
from bd_ros.core.ensemble_response import ModelRobot
from bd_ros.core.steering import SteeringBounds
from bd_ros.core.ticker import cell_robots_from_values
from bd_ros.nodes.common import (SchemaParameters, ThrottledWarnings, construction_problem,
                                 rearm_control_timer, run_node)

__all__ = ['CellControllerNode', 'make_planner', 'main']

#: Period of /diagnostics on the node clock [s] (the status topic carries every update).
DIAGNOSTICS_PERIOD_S = 1.0


def make_planner(values: Mapping[str, Any]) -> EnsemblePlanner:
    """The planner a parameter set describes: top-level and nested (``NAME.field``) values in
    one mapping, a missing nested value taking the top-level one. ``ValueError`` naming the
    broken rule (and the robot)."""
    if not values['robots']:
        raise ValueError('robots: name the robots of the cell (in the dynamics node\'s order)')
    model = []
    for robot in cell_robots_from_values(values):
        try:
            model.append(ModelRobot(robot.build, robot.stiffness_scale))
        except ValueError as exc:
            raise ValueError(f'robot {robot.name}: {exc}') from None
    bounds = SteeringBounds(max_amplitude_m_s2=values['max_amplitude_m_s2'],
                            min_stiffness_n_m=values['min_stiffness_n_m'],
                            max_stiffness_n_m=values['max_stiffness_n_m'])
    if bounds.min_stiffness_n_m > bounds.max_stiffness_n_m:
        raise ValueError('min_stiffness_n_m must not exceed max_stiffness_n_m')
    return EnsemblePlanner(model, bounds, goal_tolerance_m=values['goal_tolerance_m'],
                           full_replan_interval_s=values['full_replan_interval_s'],
                           control_period_s=1.0 / values['control_rate_hz'],
                           planning_budget_s=values['planning_budget_s'],
                           seed=values['planner_seed'])


class CellControllerNode(Node):
    """The ROS side of :class:`~bd_ros.core.ensemble.EnsemblePlanner`."""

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
        self._pose_frame: str | None = None
        self._commanding = False        # a goal has been given: the forcing is ours
        self._last_diag_ns: int | None = None
        self._last_mode: str | None = None
        self._last_feasible: bool | None = None

        self._forcing_pub = self.create_publisher(Float64MultiArray, 'forcing', 10)
        self._status_pub = self.create_publisher(String, '~/status', 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        for i, name in enumerate(self.names):
            self.create_subscription(PoseStamped, f'{name}/goal_pose',
                                     lambda msg, i=i: self._on_goal(i, msg), 10)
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
            f'[{v["min_stiffness_n_m"]:g}, {v["max_stiffness_n_m"]:g}] N/m, '
            f'{v["control_rate_hz"]:g} Hz')

    def _all_values(self, top=None, nested=None) -> dict:
        """The top-level parameters and the robots' nested ones, in one set."""
        top = self.params.values if top is None else top
        cell = getattr(self, 'cell_params', None)
        if nested is None:
            nested = cell.values if cell is not None else {}
        return {**top, **nested}

    # ------------------------------------------------------------------ inputs
    def _on_goal(self, i: int, msg: PoseStamped) -> None:
        topic = f'{self.names[i]}/goal_pose'
        frame = msg.header.frame_id
        try:
            x, y, _ = conv.pose_stamped_from_msg(
                msg, self._pose_frame if frame and self._pose_frame else None)
        except conv.InputError as exc:
            self._warnings.warn(topic, f'rejected {topic}: {exc} (no transform is done); '
                                       'keeping the current goal')
            return
        self._goals[i] = (x, y)
        self._commanding = True
        self._last_diag_ns = None           # report the new goal at once
        self.get_logger().info(f'new goal for {self.names[i]}: ({x:.4g}, {y:.4g}) m')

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

    def _on_pose(self, i: int, msg: PoseStamped) -> None:
        try:
            pose = conv.pose_stamped_from_msg(msg)
        except conv.InputError as exc:
            self._warnings.warn(f'{self.names[i]}/pose', f'ignored {self.names[i]}/pose: {exc}')
            return
        self._pose_frame = msg.header.frame_id or self._pose_frame
        self._poses[i] = pose

    # ------------------------------------------------------------------ the loop
    def _apply_parameters(self) -> None:
        changed = self.params.take_update() | self.cell_params.take_update()
        if not changed:
            return
        # A new model or new bounds: plan afresh (the goals are handed over at each update).
        self.planner = make_planner(self._all_values())
        self._timer = rearm_control_timer(self, self._timer, changed,
                                          self.params.values['control_rate_hz'], self._on_timer)

    def _on_timer(self) -> None:
        self._apply_parameters()
        now_ns = self.get_clock().now().nanoseconds
        missing = [name for name, p in zip(self.names, self._poses) if p is None]
        if missing:
            status = {'mode': 'no_poses', 'feasible': None,
                      'reason': f'no pose yet of {", ".join(missing)}'}
        else:
            cmd = self.planner.update(now_ns * 1e-9, self._poses, self._goals)
            if self._commanding:
                self._forcing_pub.publish(conv.forcing_to_msg(*cmd.forcing))
            status = json_safe(cmd.status)
            for name, goal, robot in zip(self.names, self._goals, status['robots']):
                robot['name'] = name
                robot['goal'] = list(goal) if goal is not None else None
        status['stamp_s'] = now_ns * 1e-9
        self._status_pub.publish(String(data=json.dumps(status, allow_nan=False)))
        self._log_changes(status)
        if (self._last_diag_ns is None or now_ns - self._last_diag_ns
                >= DIAGNOSTICS_PERIOD_S * 1e9 or now_ns < self._last_diag_ns):
            self._last_diag_ns = now_ns
            self._publish_diagnostics(status, now_ns)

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
