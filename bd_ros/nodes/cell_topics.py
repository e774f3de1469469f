"""The dynamics node's topics for a fluid cell (parameter ``robots`` not empty).

=========================  =============================================  ====================
``poses``                  ``geometry_msgs/PoseArray`` (odom)             out, every tick,
                                                                          robots in order
``NAME/pose``              ``geometry_msgs/PoseStamped`` (odom)           out, every tick
``NAME/twist``             ``geometry_msgs/TwistStamped`` (NAME/base)     out, every tick
``NAME/odom``              ``nav_msgs/Odometry`` (odom -> NAME/base)      out, every tick
``NAME/initialpose``       ``geometry_msgs/PoseWithCovarianceStamped``    in
``NAME/tracked_pose``      ``geometry_msgs/PoseWithCovarianceStamped``    out, tracking_rate_hz
                                                                          (stamp: capture)
``markers``                ``visualization_msgs/MarkerArray``             out, marker_rate_hz,
                                                                          namespace NAME
``/diagnostics``           one status per robot and one for the cell     out
=========================  =============================================  ====================

``NAME/...`` and ``markers`` exist only with ``robot_topics`` (a large cell publishes ``poses``
alone, without a publisher, subscription, marker or diagnostics status per robot: the markers
are message objects, a few hundred microseconds per robot); ``NAME/base`` is ``NAME/`` followed
by ``base_frame_id``. The forcing, ``~/reset``, ``forcing_applied`` and ``/clock`` are the node's.
This module only makes and fills the cell's messages; the node owns the lock and the tick.
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

from geometry_msgs.msg import PoseArray, PoseStamped, PoseWithCovarianceStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.event_handler import PublisherEventCallbacks
from visualization_msgs.msg import MarkerArray

from bd_ros import conversions as conv
from bd_ros.nodes.cdr_patch import PoseArrayBytes, StateMessages
from bd_ros.nodes.qos import STREAM_QOS

__all__ = ['CellTopics']


class CellTopics:
    """Publishers and subscriptions of a cell, created on ``node`` for the robots of ``sim``.

    Parameters
    ----------
    node : rclpy.node.Node
    sim : bd_ros.core.world.cell.Cell
        The cell (only its names and radii are read here; the state is passed at each call).
    values : mapping
        The node's parameters (frames, ``robot_topics``).
    on_initialpose : callable
        ``on_initialpose(robot_index, msg)``, called from the executor for ``NAME/initialpose``.
    """

    def __init__(self, node, sim, values: Mapping[str, Any],
                 on_initialpose: Callable[[int, PoseWithCovarianceStamped], None]):
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        self.names = sim.names
        self.robot_topics = bool(values['robot_topics'])
        self._poses_pub = node.create_publisher(PoseArray, 'poses', STREAM_QOS,
                                                event_callbacks=quiet)
        self._pubs = []
        self._tracked_pubs = []
        self._state_msgs = []
        if self.robot_topics:
            for i, name in enumerate(self.names):
                self._pubs.append(tuple(
                    node.create_publisher(t, f'{name}/{topic}', STREAM_QOS,
                                          event_callbacks=quiet)
                    for t, topic in ((PoseStamped, 'pose'), (TwistStamped, 'twist'),
                                     (Odometry, 'odom'))))
                self._tracked_pubs.append(node.create_publisher(
                    PoseWithCovarianceStamped, f'{name}/tracked_pose', STREAM_QOS,
                    event_callbacks=quiet))
                node.create_subscription(PoseWithCovarianceStamped, f'{name}/initialpose',
                                         lambda msg, i=i: on_initialpose(i, msg), 10)
        self.set_frames(values['odom_frame_id'], values['base_frame_id'])

    def set_frames(self, odom_frame_id: str, base_frame_id: str) -> None:
        self._odom_frame = odom_frame_id
        self._poses_bytes = PoseArrayBytes(odom_frame_id)
        self._state_msgs = [StateMessages(odom_frame_id, f'{name}/{base_frame_id}')
                            for name in (self.names if self.robot_topics else ())]

    def publish_state(self, sim, stamp_ns: int) -> None:
        """The tick's ``poses`` and, with ``robot_topics``, every robot's pose/twist/odom."""
        poses = sim.poses
        self._poses_pub.publish(self._poses_bytes.serialize(poses, stamp_ns))
        if not self.robot_topics:
            return
        twists = sim.body_twists
        for i, (pubs, msgs) in enumerate(zip(self._pubs, self._state_msgs)):
            for pub, raw in zip(pubs, msgs.serialized(poses[i], twists[i], stamp_ns)):
                pub.publish(raw)

    def publish_tracked(self, frame, stamp_ns: int, covariance) -> None:
        """A tracker frame: ``NAME/tracked_pose`` of every robot seen in it (with
        ``robot_topics``)."""
        for i in frame.seen.nonzero()[0] if self.robot_topics else ():
            self._tracked_pubs[i].publish(conv.tracked_pose_to_msg(
                frame.poses[i], covariance, stamp_ns, self._odom_frame))

    def markers(self, sim, stamp_ns: int) -> MarkerArray | None:
        """Every dumbbell, in a marker namespace named after its robot (``None`` without
        ``robot_topics``)."""
        if not self.robot_topics:
            return None
        c1, c2 = sim.sphere_centres()
        out = MarkerArray()
        stamp = conv.stamp_to_msg(stamp_ns)
        for i, (name, robot) in enumerate(zip(self.names, sim.robots)):
            out.markers.extend(conv.dumbbell_to_msg(
                (c1[i], c2[i]), (robot.build.radius1_m, robot.build.radius2_m), stamp,
                self._odom_frame, ns=name).markers)
        return out

    def statuses(self, ticker, node_name: str, close_pairs, node_values=None) -> list:
        """The ``DiagnosticStatus`` of the cell (with the close-approach warning, and the
        node's own ``node_values`` such as the rates it achieves) and, with ``robot_topics``,
        one per robot."""
        values = {**ticker.cell_diagnostic_values(), **(node_values or {})}
        names = self.names
        if close_pairs:
            i, j, d = close_pairs[0]
            level = 'warn'
            message = (f'{len(close_pairs)} pair(s) closer than their rest length, closest '
                       f'{names[i]} and {names[j]} at {d:.3g} m: the dilute-cell model (no '
                       f'interaction between robots) does not hold there')
        else:
            level = 'ok'
            message = (f'{values["robots"]} robots: {values["robots_straight"]} straight, '
                       f'{values["robots_rotating"]} rotating, {values["robots_still"]} still')
        if ticker.timed_out:
            message += ' (forcing timed out)'
        out = [conv.diagnostic_status_to_msg(f'{node_name}: cell', level, message, values,
                                             hardware_id='bd_ros simulator')]
        if self.robot_topics:
            for v in ticker.robot_diagnostic_values():
                if v['regime'] == 'straight':
                    text = (f'straight: stable heading {v["stable_heading_rad"]:.4g} rad, '
                            f'speed {v["predicted_speed_m_s"]:.4g} m/s')
                elif v['regime'] == 'rotating':
                    text = 'rotating: no stable straight motion for this forcing'
                else:
                    text = 'still: zero forcing'
                out.append(conv.diagnostic_status_to_msg(
                    f'{node_name}/{v["robot"]}: dynamics', 'ok', text, v,
                    hardware_id='bd_ros simulator'))
        return out
