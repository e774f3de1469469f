"""The nodes' side of the live view (:mod:`bd_ros.view.foxglove_server`): what feeds it and
where the goals come from.

The dynamics node does not know goals; the controllers take them on ``goal_pose`` (one robot,
the heading controller) and ``NAME/goal_pose`` (a cell, the cell controller). :class:`NodeView`
subscribes to the same topics, so the view draws a goal as soon as one is given to a
controller, whoever sends it (RViz's "2D Goal Pose", a script, the demo). A large cell without
per-robot topics (``robot_topics: false``) gets no goal subscriptions either.

The replay node feeds its view (:class:`ReplayView`) from the messages it republishes:
``pose`` or ``poses`` for the robots, ``forcing_applied`` for the forcing and the goal topics,
with the robots' build from the log's dynamics-node configuration.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from bd_ros.core.model.angles import yaw_from_quaternion
from bd_ros.view.foxglove_server import FoxgloveView
from bd_ros.view.scene import RobotLook, Snapshot, looks_of

__all__ = ['NodeView', 'ReplayView']


class NodeView:
    """The dynamics node's view: created with the node, fed after each published tick.

    Parameters
    ----------
    node : rclpy.node.Node
        The dynamics node (its name names the single robot; goal subscriptions go on it).
    sim : Simulator or Cell
        The ticker's simulator (names and builds).
    values : mapping
        The node's parameters (``foxglove_port``, ``foxglove_host``, frames, limits).

    Raises :class:`~bd_ros.view.foxglove_server.ViewError` (a ``ValueError``) when the view
    cannot start: the node then refuses to start, with that reason.
    """

    def __init__(self, node, sim, values: Mapping[str, Any]):
        from geometry_msgs.msg import PoseStamped
        cell = hasattr(sim, 'robots')
        looks = looks_of(sim, (node.get_name(),), values['base_frame_id'])
        self.view = FoxgloveView.for_values(looks, values, values['foxglove_port'],
                                            values['foxglove_host'],
                                            node.get_fully_qualified_name())
        self._odom = values['odom_frame_id']
        self._logger = node.get_logger()
        if not cell:
            node.create_subscription(PoseStamped, 'goal_pose',
                                     lambda msg: self._on_goal(0, msg), 10)
        elif values['robot_topics']:
            for i, look in enumerate(looks):
                node.create_subscription(PoseStamped, f'{look.name}/goal_pose',
                                         lambda msg, i=i: self._on_goal(i, msg), 10)
        self._logger.info(f'live view on {self.view.url} (Foxglove: Open connection; view '
                          f'only)')

    @classmethod
    def create(cls, node, sim, values: Mapping[str, Any]) -> 'NodeView | None':
        """The view the parameters ask for, or None (``foxglove_port`` 0)."""
        return cls(node, sim, values) if values['foxglove_port'] else None

    def _on_goal(self, i: int, msg) -> None:
        p = msg.pose.position
        if msg.header.frame_id not in ('', self._odom) or not (
                math.isfinite(p.x) and math.isfinite(p.y)):
            return      # the controller refuses such a goal too; the view shows none
        self.view.set_goal(i, p.x, p.y)

    def feed(self, ticker) -> None:
        """After a tick: the ticker's state, if a frame is due."""
        self.view.feed(ticker.sim, ticker.state_ns)

    def close(self) -> None:
        self.view.close()


def _planar(pose: Any) -> tuple[float, float, float]:
    q = pose.orientation
    return pose.position.x, pose.position.y, yaw_from_quaternion(q.x, q.y, q.z, q.w)


class ReplayView:
    """The replay node's view of the robots in a log.

    Parameters
    ----------
    values : mapping or None
        The logged dynamics-node configuration (validated, nested cell parameters included);
        None: the default robot.
    port, host : int, str
        Where the view listens.

    The robots' speeds are the finite differences of successive views' poses (a log need
    not hold twists).
    """

    def __init__(self, values: Mapping[str, Any], port: int, host: str):
        from bd_ros.core.world.build import make_simulator
        sim = make_simulator(values)
        self.cell = hasattr(sim, 'robots')
        self.looks: tuple[RobotLook, ...] = looks_of(sim, ('robot',), values['base_frame_id'])
        self.view = FoxgloveView.for_values(self.looks, values, port, host, 'bd_ros replay')
        self._odom = values['odom_frame_id']
        self._forcing = tuple(float(v) for v in sim.forcing_command)
        self._pose_msg = None           # the latest pose message, decoded when a frame is due
        self._last: tuple[int, np.ndarray] | None = None
        self.goal_topics = {('/goal_pose' if not self.cell else f'/{look.name}/goal_pose'): i
                            for i, look in enumerate(self.looks)}
        self.pose_topic = '/poses' if self.cell else '/pose'

    def on_message(self, topic: str, msg) -> None:
        """A message just republished (deserialized): keep what the view shows."""
        if topic == self.pose_topic:
            self._pose_msg = msg
            self._frame_due()
        elif topic == '/forcing_applied':
            v = msg.vector
            self._forcing = (v.x, v.y, v.z)
        elif topic in self.goal_topics:
            p = msg.pose.position
            if math.isfinite(p.x) and math.isfinite(p.y):
                self.view.set_goal(self.goal_topics[topic], p.x, p.y)

    def _frame_due(self) -> None:
        if not self.view.due():
            return
        msg = self._pose_msg
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        poses = np.array([_planar(p) for p in msg.poses] if self.cell else [_planar(msg.pose)])
        if len(poses) != len(self.looks):
            return      # not this configuration's cell: nothing sensible to draw
        n = np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
        # Sphere centres at rest length (the log has the centre of reaction only), as
        # Simulator.sphere_centres places them: R2/(R1+R2) L towards sphere 1.
        r1 = np.array([x.radius1_m for x in self.looks])
        r2 = np.array([x.radius2_m for x in self.looks])
        length = np.array([x.rest_length_m for x in self.looks])
        s1 = poses[:, :2] + (r2 / (r1 + r2) * length)[:, None] * n
        s2 = poses[:, :2] - (r1 / (r1 + r2) * length)[:, None] * n
        speeds = np.zeros(len(poses))
        if self._last is not None and stamp > self._last[0]:
            speeds = np.hypot(*(poses[:, :2] - self._last[1]).T) / ((stamp - self._last[0])
                                                                     / 1e9)
        self._last = (stamp, poses[:, :2].copy())
        self.view.show(Snapshot(stamp, poses, s1, s2, speeds, self._forcing))

    def close(self) -> None:
        self.view.close()
