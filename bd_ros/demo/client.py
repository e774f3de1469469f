"""The demo's own ROS nodes: :class:`DemoClient` (the single-robot scenario: goals to the
heading controller; poses, forcing and status back) and :class:`CellDemoClient` (the cell
scenario: goals to the cell controller; the cell's poses and the controller's status back),
both a :class:`ClientNode` in its own rclpy context."""
from __future__ import annotations

import json
import math
import time
from typing import Callable, Sequence

import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory

from bd_ros.conversions import (InputError, forcing_schedule_from_msg, pose_array_from_msg,
                                pose_array_to_msg, pose_stamped_from_msg, pose_stamped_to_msg,
                                stamp_from_msg)
from bd_ros.core.model.angles import angle_difference

__all__ = ['Sample', 'ClientNode', 'DemoClient', 'CellDemoClient']

#: One pose sample: (simulated time s, x m, y m).
Sample = tuple[float, float, float]


def _make_executor(context):
    # The events executor takes a message for a fraction of the single-threaded one's CPU
    # time: at 100x the dynamics node publishes hundreds of poses a wall second, which a
    # loaded machine's client must keep up with.
    try:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    except ImportError:  # older rclpy
        return SingleThreadedExecutor(context=context)


class ClientNode:
    """A node of the demo's own in its own rclpy context, spun by its own executor.

    A context manager: entering creates the context and the node (:meth:`_create_node`, with
    its endpoints); leaving destroys both. Every wait first takes what has arrived
    (:meth:`drain`), so that a condition is judged on the latest state the nodes published,
    not on what the subscriptions had queued.

    Parameters
    ----------
    check : callable, optional
        Called while waiting; raises to stop the wait (e.g. :meth:`~bd_ros.demo.processes.
        NodeProcesses.check` when a node has died).
    """

    _context = _node = _executor = None
    #: Wall seconds one :meth:`drain` may take before the wait checks on the nodes again.
    DRAIN_LIMIT_S = 0.5

    def __init__(self, check: Callable[[], None] = lambda: None):
        self._check = check
        self.received = 0       # messages taken by the subscriptions' callbacks

    def _create_node(self, context) -> Node:
        raise NotImplementedError

    def __enter__(self):
        self._context = rclpy.Context()
        self._context.init()
        try:
            self._node = self._create_node(self._context)
            self._executor = _make_executor(self._context)
            self._executor.add_node(self._node)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._executor is not None:
            self._executor.shutdown()
        if self._node is not None:
            self._node.destroy_node()
        self._context.try_shutdown()

    # ---- waiting
    def drain(self) -> None:
        """Take every message that has arrived (at most :data:`DRAIN_LIMIT_S` of wall time)."""
        limit = time.monotonic() + self.DRAIN_LIMIT_S
        while time.monotonic() < limit:
            before = self.received
            self._executor.spin_once(timeout_sec=0.0)
            if self.received == before:
                return

    def spin_until(self, condition: Callable[[], bool], wall_timeout_s: float) -> bool:
        """Process messages until ``condition()`` holds (True) or ``wall_timeout_s`` passes
        (False); ``check`` runs between rounds."""
        deadline = time.monotonic() + wall_timeout_s
        while True:
            self.drain()
            if condition():
                return True
            self._check()
            if time.monotonic() > deadline:
                return False
            self._executor.spin_once(timeout_sec=0.05)

    def wait_for(self, condition: Callable[[], bool], wall_timeout_s: float, what: str) -> None:
        """:meth:`spin_until`, with ``RuntimeError`` (:meth:`_timed_out`) on time-out."""
        if not self.spin_until(condition, wall_timeout_s):
            raise RuntimeError(self._timed_out(what, wall_timeout_s))

    def _timed_out(self, what: str, wall_timeout_s: float) -> str:
        return f'timed out waiting for {what}'


class DemoClient(ClientNode):
    """The demo's own node: sends goals to the heading controller, reads what the nodes publish.

    A context manager: entering creates an rclpy context and the node ``bd_demo``; leaving
    destroys both. It subscribes to ``pose`` (kept as :attr:`samples`), ``forcing_schedule``
    (the latest command) and ``heading_controller_node/status`` (the latest status), and publishes
    ``course_goal`` and ``goal_pose``.
    """

    #: Wall seconds between two sends of a goal the controller has not shown yet, and sends
    #: before giving up.
    RESEND_PERIOD_S = 0.5
    MAX_SENDS = 40
    #: Poses the subscription queues: several wall seconds of the dynamics node's output at
    #: 100x, so that a client busy for a moment loses none (it would measure a course across
    #: the gap).
    POSE_DEPTH = 2000

    def __init__(self, check: Callable[[], None] = lambda: None):
        super().__init__(check)
        self.samples: list[Sample] = []
        self.forcing: tuple[float, float, float] | None = None
        self.status: dict | None = None
        # The goal being sent and the stamp of the first status showing it (_send_until_taken).
        self._taken: Callable[[dict], bool] = lambda goal: False
        self._goal_stamp_s: float | None = None
        self._first_wall = self._last_wall = None      # (wall s, simulated s) of a pose

    def _create_node(self, context) -> Node:
        # Wall-clock time: everything the demo measures is stamped by the nodes, and a node
        # on simulated time would also take every /clock step (one per dynamics tick).
        node = Node('bd_demo', context=context)
        node.create_subscription(PoseStamped, 'pose', self._on_pose, self.POSE_DEPTH)
        node.create_subscription(JointTrajectory, 'forcing_schedule', self._on_schedule, 10)
        node.create_subscription(String, 'heading_controller_node/status', self._on_status, 10)
        self._course_pub = node.create_publisher(Float64, 'course_goal', 10)
        self._goal_pub = node.create_publisher(PoseStamped, 'goal_pose', 10)
        return node

    # ---- what the nodes publish
    def _on_pose(self, msg: PoseStamped) -> None:
        self.received += 1
        try:
            x, y, _ = pose_stamped_from_msg(msg)
        except InputError:
            return
        t = stamp_from_msg(msg.header.stamp) * 1e-9
        self.samples.append((t, x, y))
        self._last_wall = (time.monotonic(), t)
        if self._first_wall is None:
            self._first_wall = self._last_wall

    def _on_schedule(self, msg: JointTrajectory) -> None:
        self.received += 1
        # The heading controller sends each command as a one-segment schedule (a, b, third).
        _, _, points = forcing_schedule_from_msg(msg)
        if points and len(points[0][1]) == 3:
            self.forcing = tuple(points[0][1])

    def _on_status(self, msg: String) -> None:
        self.received += 1
        try:
            self.status = json.loads(msg.data)
            if self._goal_stamp_s is None and self._taken(self.goal):
                self._goal_stamp_s = float(self.status.get('stamp_s', math.nan))
        except ValueError:
            pass

    @property
    def now(self) -> float:
        """Simulated time of the latest pose, s (0 before the first)."""
        return self.samples[-1][0] if self.samples else 0.0

    @property
    def achieved_factor(self) -> float:
        """Simulated seconds per wall second from the first pose to the latest (NaN before
        two)."""
        if self._first_wall is None or self._last_wall[0] <= self._first_wall[0]:
            return math.nan
        (w0, t0), (w1, t1) = self._first_wall, self._last_wall
        return (t1 - t0) / (w1 - w0)

    @property
    def goal(self) -> dict:
        """The goal the controller's latest status shows (empty if none)."""
        return (self.status or {}).get('goal') or {}

    def wait_for_nodes(self, wall_timeout_s: float = 30.0) -> None:
        """Wait until poses arrive and the controller subscribes to both goal topics."""
        self.wait_for(lambda: len(self.samples) > 2
                      and self._course_pub.get_subscription_count() > 0
                      and self._goal_pub.get_subscription_count() > 0,
                      wall_timeout_s, 'the nodes to start')

    # ---- goals
    def send_course_goal(self, course_rad: float) -> float:
        """Send a course goal (rad) until the controller's status shows it; the simulated
        time of the first status that does (s)."""
        return self._send_until_taken(
            lambda: self._course_pub.publish(Float64(data=course_rad)),
            lambda g: g.get('kind') == 'course'
            and abs(angle_difference(g.get('rad', math.nan), course_rad)) < 1e-9,
            f'course goal {math.degrees(course_rad) % 360:.0f}')

    def send_goal_point(self, x_m: float, y_m: float, frame_id: str) -> float:
        """Send a goal pose at ``(x_m, y_m)`` in ``frame_id`` until the controller shows it;
        the simulated time of the first status that does (s)."""
        msg = pose_stamped_to_msg((x_m, y_m, 0.0), 0, frame_id)
        return self._send_until_taken(lambda: self._goal_pub.publish(msg),
                               lambda g: g.get('kind') == 'pose'
                               and abs(g.get('x_m', math.nan) - x_m) < 1e-12,
                               'goal point')

    def _send_until_taken(self, publish: Callable[[], None], taken: Callable[[dict], bool],
                          what: str) -> float:
        # A message sent just after discovery can be lost (the subscriber may not have matched
        # the publisher yet): send until the controller's status shows the goal. The goal's
        # time is the stamp of the first status showing it (the status callback notes it),
        # not the latest one read: a busy client may take several at once.
        self.drain()
        self._taken, self._goal_stamp_s = taken, None
        deadline = time.monotonic()
        for _ in range(self.MAX_SENDS):
            publish()
            deadline += self.RESEND_PERIOD_S
            if self.spin_until(lambda: self._goal_stamp_s is not None,
                               max(0.0, deadline - time.monotonic())):
                return self._goal_stamp_s
        raise RuntimeError(f'the controller did not take the {what}')


class CellDemoClient(ClientNode):
    """The cell scenario's own node ``bd_cell_demo``: sends the goals, reads the cell's
    ``poses`` and the controller's status. A context manager, like :class:`DemoClient`.

    Parameters
    ----------
    names : sequence of str
        The robots, in the cell's order.
    check : callable, optional
        As :class:`ClientNode`'s.
    """

    def __init__(self, names: Sequence[str], check: Callable[[], None] = lambda: None):
        super().__init__(check)
        self.names = list(names)
        #: Every received ``poses``: stamp (ns) -> [(x_m, y_m), ...] in robot order.
        self.samples: dict[int, list[tuple[float, float]]] = {}
        self.statuses: list[dict] = []

    def _create_node(self, context) -> Node:
        node = Node('bd_cell_demo', context=context)
        node.create_subscription(PoseArray, 'poses', self._on_poses, 1000)
        node.create_subscription(String, 'cell_controller_node/status', self._on_status, 1000)
        self._goals_pub = node.create_publisher(PoseArray, 'goals', 10)
        return node

    def _on_poses(self, msg: PoseArray) -> None:
        self.received += 1
        try:
            poses = pose_array_from_msg(msg)
        except InputError:
            return
        self.samples[stamp_from_msg(msg.header.stamp)] = [(x, y) for x, y, _ in poses]

    def _on_status(self, msg: String) -> None:
        self.received += 1
        try:
            self.statuses.append(json.loads(msg.data))
        except ValueError:
            pass

    @property
    def status(self) -> dict:
        return self.statuses[-1] if self.statuses else {}

    def _timed_out(self, what: str, wall_timeout_s: float) -> str:
        return (f'timed out after {wall_timeout_s:g} s waiting for {what} '
                f'(last status: {json.dumps(self.status)[:500]})')

    def start(self, wall_timeout_s: float = 30.0) -> None:
        """Wait until the controller reports on poses (it has discovered the dynamics node)."""
        self.wait_for(lambda: bool(self.samples) and self.status.get('mode') == 'idle',
                      wall_timeout_s, 'the cell nodes to start')

    def _goals_in(self, status: dict) -> list:
        return [r.get('goal') for r in status.get('robots', [])]

    def send_goals(self, goals: dict, frame_id: str) -> int:
        """Send every robot's goal (one message, resent until the controller's status shows
        them all); the index of the first status that does."""
        want = [list(goals[n]) for n in self.names]
        msg = pose_array_to_msg([(*goals[n], 0.0) for n in self.names], 0, frame_id)
        for _ in range(10):
            self._goals_pub.publish(msg)
            if self.spin_until(lambda: any(self._goals_in(s) == want for s in self.statuses),
                               2.0):
                break
        else:
            raise RuntimeError('the cell controller did not take the goals')
        return next(k for k, s in enumerate(self.statuses) if self._goals_in(s) == want)

    def run_until_done(self, since: int, t_max_s: float, wall_timeout_s: float) -> dict:
        """The first status from index ``since`` on in which the controller stopped (every
        goal reached, or its best effort), or the last once ``t_max_s`` simulated seconds of
        schedules have run."""
        def done(s: dict) -> bool:
            return (s.get('mode') in ('reached', 'best_effort')
                    or s.get('scheduled_time_s', 0.0) > t_max_s)
        self.wait_for(lambda: any(done(s) for s in self.statuses[since:]), wall_timeout_s,
                      'the robots to reach their corners')
        return next(s for s in self.statuses[since:] if done(s))
