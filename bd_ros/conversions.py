"""Messages <-> core types: the only place ROS messages and the core meet.

Every conversion is a function named after the core value it carries: ``x_to_msg`` builds the
message, ``x_from_msg`` reads it back (where the package reads that message).

Core side: plain tuples in SI units, as :class:`bd_ros.core.world.simulator.Simulator` produces them —
a planar pose ``(x_m, y_m, heading_rad)``, a body twist ``(v_axis_m_s, v_sigma_m_s,
yaw_rate_rad_s)`` (``base_link``: x along the axis from sphere 2 to sphere 1, y along sigma), a
forcing command ``(a_m_s2, b_m_s2, third)`` (``third``: stiffness in N/m for the spring robot,
rod amplitude in m for the rod robot), and times as integer nanoseconds.

Message side: ``geometry_msgs``, ``nav_msgs``, ``visualization_msgs``, ``diagnostic_msgs`` and
``std_msgs`` types, following REP 103/105 (SI units, yaw counter-clockwise, poses in ``odom``,
twists in the child frame).

Readers raise :class:`~bd_ros.core.world.limits.InputError` (a ``ValueError``) whose message says
what was wrong, so nodes can reject a command and log the reason; builders never raise for
finite inputs.
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (Point, Pose, PoseArray, PoseStamped, PoseWithCovarianceStamped,
                               Quaternion, TwistStamped, Vector3Stamped)
from nav_msgs.msg import Odometry, Path
from std_msgs.msg import ColorRGBA, Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from bd_ros.core.model.angles import quaternion_from_yaw, yaw_from_quaternion
from bd_ros.core.model.params import finite_number
from bd_ros.core.world.schedule import ForcingSchedule
from bd_ros.core.world.limits import ForcingLimits, InputError

__all__ = [
    'InputError', 'FORCING_LAYOUT',
    'yaw_to_msg', 'yaw_from_msg', 'stamp_to_msg', 'stamp_from_msg',
    'pose_to_msg', 'pose_from_msg', 'pose_stamped_to_msg', 'pose_stamped_from_msg',
    'pose_array_to_msg', 'pose_array_from_msg',
    'initialpose_to_msg', 'initialpose_from_msg', 'tracked_pose_to_msg',
    'tracked_pose_from_msg', 'twist_stamped_to_msg',
    'twist_stamped_from_msg', 'odometry_to_msg', 'odometry_from_msg',
    'forcing_to_msg', 'forcing_from_msg', 'forcing_applied_to_msg', 'forcing_applied_from_msg',
    'duration_to_msg', 'duration_from_msg', 'forcing_schedule_to_msg',
    'forcing_schedule_from_msg',
    'dumbbell_to_msg', 'path_to_msg', 'diagnostic_status_to_msg', 'diagnostic_array_to_msg',
]


# --------------------------------------------------------------------------- angles and time

def yaw_to_msg(yaw_rad: float) -> Quaternion:
    """Rotation by ``yaw_rad`` about +z (counter-clockwise seen from above)."""
    x, y, z, w = quaternion_from_yaw(yaw_rad)
    return Quaternion(x=x, y=y, z=z, w=w)


def yaw_from_msg(q: Quaternion) -> float:
    """Yaw in ``(-pi, pi]`` of a quaternion (:func:`bd_ros.core.model.angles.yaw_from_quaternion`:
    any length, roll and pitch dropped); :class:`InputError` for a non-finite or zero one."""
    try:
        return yaw_from_quaternion(q.x, q.y, q.z, q.w)
    except ValueError as exc:
        raise InputError(str(exc)) from None


def stamp_to_msg(stamp) -> TimeMsg:
    """A ``builtin_interfaces/Time`` from integer nanoseconds (or an ``rclpy.time.Time``; a
    ``Time`` message is returned as it is)."""
    if isinstance(stamp, TimeMsg):
        return stamp
    if isinstance(stamp, int):
        return TimeMsg(sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)
    return stamp.to_msg()


def stamp_from_msg(stamp: TimeMsg) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _finite(what: str, *values: float) -> None:
    try:
        for v in values:
            finite_number(what, v)
    except ValueError:
        raise InputError(f'{what} must be finite, got {values}') from None


def _check_frame(what: str, frame_id: str, expected_frame: str | None) -> None:
    if expected_frame is not None and frame_id.lstrip('/') != expected_frame.lstrip('/'):
        raise InputError(f"{what} is in frame '{frame_id}', expected '{expected_frame}'")


# --------------------------------------------------------------------------- poses and twists

def pose_to_msg(pose: Sequence[float]) -> Pose:
    """``geometry_msgs/Pose`` at ``(x_m, y_m)`` (z = 0) with yaw ``heading_rad``."""
    x, y, heading = pose
    return Pose(position=Point(x=float(x), y=float(y), z=0.0), orientation=yaw_to_msg(heading))


def pose_from_msg(pose: Pose) -> tuple[float, float, float]:
    """``(x_m, y_m, heading_rad)`` of a ``geometry_msgs/Pose``; :class:`InputError` if not
    finite."""
    _finite('position', pose.position.x, pose.position.y, pose.position.z)
    return float(pose.position.x), float(pose.position.y), yaw_from_msg(pose.orientation)


def pose_stamped_to_msg(pose: Sequence[float], stamp, frame_id: str) -> PoseStamped:
    """A ``PoseStamped`` of a planar pose; ``stamp`` as :func:`stamp_to_msg` takes it."""
    msg = PoseStamped(pose=pose_to_msg(pose))
    msg.header.stamp = stamp_to_msg(stamp)
    msg.header.frame_id = frame_id
    return msg


def pose_stamped_from_msg(msg: PoseStamped, expected_frame: str | None = None
                          ) -> tuple[float, float, float]:
    """Planar pose of a ``PoseStamped``; :class:`InputError` if non-finite or in another
    frame than ``expected_frame`` (when given)."""
    _check_frame('pose', msg.header.frame_id, expected_frame)
    return pose_from_msg(msg.pose)


def pose_array_to_msg(poses: Iterable[Sequence[float]], stamp, frame_id: str) -> PoseArray:
    """A ``PoseArray`` of planar poses ``(x_m, y_m, heading_rad)`` (a cell's ``poses``; the
    node publishes the same bytes built from arrays, :class:`bd_ros.nodes.cdr_patch.
    PoseArrayBytes`)."""
    msg = PoseArray(poses=[pose_to_msg(p) for p in poses])
    msg.header.stamp = stamp_to_msg(stamp)
    msg.header.frame_id = frame_id
    return msg


def pose_array_from_msg(msg: PoseArray, expected_frame: str | None = None
                        ) -> list[tuple[float, float, float]]:
    """The planar poses of a ``PoseArray``; :class:`InputError` if one is non-finite or the
    frame is not ``expected_frame`` (when given)."""
    _check_frame('poses', msg.header.frame_id, expected_frame)
    return [pose_from_msg(p) for p in msg.poses]


def initialpose_to_msg(pose: Sequence[float], stamp, frame_id: str
                       ) -> PoseWithCovarianceStamped:
    """An RViz "2D Pose Estimate" at a planar pose (zero covariance)."""
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = stamp_to_msg(stamp)
    msg.header.frame_id = frame_id
    msg.pose.pose = pose_to_msg(pose)
    return msg


def tracked_pose_to_msg(pose: Sequence[float], covariance: Sequence[float], stamp,
                        frame_id: str) -> PoseWithCovarianceStamped:
    """A tracker's measurement: planar pose, row-major 6x6 covariance of ``(x, y, z, roll,
    pitch, yaw)``, stamped with the capture time."""
    msg = initialpose_to_msg(pose, stamp, frame_id)
    msg.pose.covariance = [float(c) for c in covariance]
    return msg


def tracked_pose_from_msg(msg: PoseWithCovarianceStamped, expected_frame: str | None = None
                          ) -> tuple[int, tuple[float, float, float], tuple[float, ...]]:
    """``(stamp_ns, (x_m, y_m, heading_rad), covariance)`` of a tracker's measurement;
    :class:`InputError` if non-finite or not in ``expected_frame``."""
    if expected_frame is not None:
        _check_frame('tracked_pose', msg.header.frame_id, expected_frame)
    return (stamp_from_msg(msg.header.stamp), pose_from_msg(msg.pose.pose),
            tuple(float(c) for c in msg.pose.covariance))


def initialpose_from_msg(msg: PoseWithCovarianceStamped, expected_frame: str
                         ) -> tuple[float, float, float]:
    """Planar pose of an RViz "2D Pose Estimate"; :class:`InputError` if non-finite or not in
    ``expected_frame`` (the covariance is ignored: the simulator knows its pose exactly)."""
    _check_frame('initialpose', msg.header.frame_id, expected_frame)
    return pose_from_msg(msg.pose.pose)


def twist_stamped_to_msg(body_twist: Sequence[float], stamp, frame_id: str) -> TwistStamped:
    """Body-frame ``(v_axis, v_sigma, yaw_rate)`` as ``TwistStamped`` in ``frame_id``."""
    vx, vy, w = body_twist
    msg = TwistStamped()
    msg.header.stamp = stamp_to_msg(stamp)
    msg.header.frame_id = frame_id
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z = float(vx), float(vy), float(w)
    return msg


def twist_stamped_from_msg(msg: TwistStamped) -> tuple[float, float, float]:
    """Body-frame ``(v_axis, v_sigma, yaw_rate)`` of a ``TwistStamped``."""
    return msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z


def odometry_to_msg(pose: Sequence[float], body_twist: Sequence[float], stamp, frame_id: str,
                    child_frame_id: str) -> Odometry:
    """``nav_msgs/Odometry``: pose in ``frame_id``, twist in ``child_frame_id`` (REP 105).

    Covariances stay zero: the simulated state is exact.
    """
    msg = Odometry(child_frame_id=child_frame_id)
    msg.header.stamp = stamp_to_msg(stamp)
    msg.header.frame_id = frame_id
    msg.pose.pose = pose_to_msg(pose)
    vx, vy, w = body_twist
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = float(vx), float(vy)
    msg.twist.twist.angular.z = float(w)
    return msg


def odometry_from_msg(msg: Odometry, expected_frame: str | None = None
                      ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``(pose, body_twist)`` of an ``Odometry``; :class:`InputError` if the pose is not finite
    or in another frame than ``expected_frame`` (when given)."""
    _check_frame('odometry pose', msg.header.frame_id, expected_frame)
    t = msg.twist.twist
    return pose_from_msg(msg.pose.pose), (t.linear.x, t.linear.y, t.angular.z)


# --------------------------------------------------------------------------- forcing

#: Order of ``Float64MultiArray.data`` on the ``forcing`` topic (ros2_control forward-command
#: style: a fixed, documented order).
FORCING_LAYOUT = ('a_m_s2', 'b_m_s2', 'third')
#: The layout label of a ``forcing`` command: the three values and their units.
FORCING_LABEL = 'a [m/s^2], b [m/s^2], stiffness [N/m] (rod robot: rod amplitude [m])'


def forcing_to_msg(a_m_s2: float, b_m_s2: float, third: float) -> Float64MultiArray:
    """A ``forcing`` command, with its layout labelled."""
    msg = Float64MultiArray(data=[float(a_m_s2), float(b_m_s2), float(third)])
    # The label is what `ros2 topic echo` shows next to the numbers: it says what they are.
    msg.layout.dim = [MultiArrayDimension(label=FORCING_LABEL, size=3, stride=3)]
    return msg


def forcing_from_msg(msg: Float64MultiArray, limits: ForcingLimits | None = None
                     ) -> tuple[float, float, float]:
    """``(a_m_s2, b_m_s2, third)`` from a ``forcing`` command.

    ``data`` must hold exactly three finite numbers in :data:`FORCING_LAYOUT` order (the layout
    field is not used). With ``limits``, they must lie within them. Raises :class:`InputError`
    saying what was wrong.
    """
    data = list(msg.data)
    if len(data) != 3:
        raise InputError(f'forcing must have 3 values [a_m_s2, b_m_s2, third], '
                         f'got {len(data)}')
    for name, v in zip(('a', 'b', limits.third_name if limits else 'third'), data):
        try:
            finite_number(name, v)
        except ValueError:
            raise InputError(f'forcing {name} is {v!r}: not a finite number') from None
    a, b, third = (float(v) for v in data)
    if limits is not None:
        limits.check(a, b, third)
    return a, b, third


def forcing_applied_to_msg(t_ns: int, forcing: Sequence[float], frame_id: str
                           ) -> Vector3Stamped:
    """A ``forcing_applied`` message: the forcing that took effect at node-clock ``t_ns``.

    ``vector`` = ``(a_m_s2, b_m_s2, third)``; ``frame_id`` is the frame of the fluid's
    oscillation ``g = (-a sin wt, b cos wt)`` (the odom frame).
    """
    msg = Vector3Stamped()
    msg.header.stamp = stamp_to_msg(int(t_ns))
    msg.header.frame_id = frame_id
    a, b, third = forcing
    msg.vector.x, msg.vector.y, msg.vector.z = float(a), float(b), float(third)
    return msg


def forcing_applied_from_msg(msg: Vector3Stamped) -> tuple[int, tuple[float, float, float]]:
    """``(t_ns, (a_m_s2, b_m_s2, third))`` of a ``forcing_applied`` message."""
    v = msg.vector
    return stamp_from_msg(msg.header.stamp), (v.x, v.y, v.z)


def duration_to_msg(t_ns: int):
    """A ``builtin_interfaces/Duration`` of ``t_ns`` >= 0 nanoseconds."""
    from builtin_interfaces.msg import Duration
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return Duration(sec=sec, nanosec=nanosec)


def duration_from_msg(d) -> int:
    """Nanoseconds of a ``builtin_interfaces/Duration`` (negative if ``sec`` is)."""
    return int(d.sec) * 1_000_000_000 + int(d.nanosec)


def forcing_schedule_to_msg(schedule: ForcingSchedule,
                            joint_names: Sequence[str] = ('a', 'b', 'stiffness')
                            ) -> JointTrajectory:
    """A ``forcing_schedule``: ``header.stamp`` the start (0: on arrival), one point per
    switch and the end point, ``positions`` ordered as ``joint_names`` (the schedule's
    three values: a [m/s^2], b [m/s^2], stiffness [N/m] or rod amplitude [m])."""
    msg = JointTrajectory()
    msg.header.stamp = stamp_to_msg(schedule.start_ns)
    msg.joint_names = list(joint_names)
    msg.points = [JointTrajectoryPoint(positions=[float(v) for v in forcing],
                                       time_from_start=duration_to_msg(t_ns))
                  for t_ns, forcing in zip(schedule.offsets_ns, schedule.forcings)]
    return msg


def forcing_schedule_from_msg(msg: JointTrajectory
                              ) -> tuple[int, list[str], list[tuple[int, list[float]]]]:
    """``(start_ns, joint_names, [(time_from_start_ns, positions), ...])`` of a
    ``forcing_schedule``, unchecked (:meth:`ForcingSchedule.from_points` checks); the
    velocities, accelerations and efforts of the points are not used."""
    return (stamp_from_msg(msg.header.stamp), list(msg.joint_names),
            [(duration_from_msg(p.time_from_start), list(p.positions)) for p in msg.points])


# --------------------------------------------------------------------------- visualisation

_SPHERE1_COLOUR = ColorRGBA(r=0.85, g=0.25, b=0.2, a=1.0)   # heavy sphere: red
_SPHERE2_COLOUR = ColorRGBA(r=0.2, g=0.45, b=0.9, a=1.0)    # light sphere: blue
_LINK_COLOUR = ColorRGBA(r=0.7, g=0.7, b=0.7, a=1.0)


def dumbbell_to_msg(centres: Sequence[Sequence[float]], radii_m: Sequence[float], stamp,
                     frame_id: str, ns: str = 'dumbbell') -> MarkerArray:
    """Two spheres at their true radii and centres and the link between them.

    ``centres``: ``((x1, y1), (x2, y2))`` in m (sphere 1 the heavier); ``radii_m``: ``(R1, R2)``.
    Marker ids: 0 sphere 1, 1 sphere 2, 2 the link (a ``LINE_LIST`` between the sphere
    surfaces, as wide as a fifth of the smaller sphere).
    """
    stamp = stamp_to_msg(stamp)
    (x1, y1), (x2, y2) = centres
    r1, r2 = radii_m
    out = MarkerArray()
    for i, (x, y, r, colour) in enumerate(((x1, y1, r1, _SPHERE1_COLOUR),
                                           (x2, y2, r2, _SPHERE2_COLOUR))):
        m = Marker(ns=ns, id=i, type=Marker.SPHERE, action=Marker.ADD, color=colour)
        m.header.stamp, m.header.frame_id = stamp, frame_id
        m.pose.position = Point(x=float(x), y=float(y), z=0.0)
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 2.0 * float(r)    # scale is the diameter
        out.markers.append(m)
    link = Marker(ns=ns, id=2, type=Marker.LINE_LIST, action=Marker.ADD, color=_LINK_COLOUR)
    link.header.stamp, link.header.frame_id = stamp, frame_id
    link.pose.orientation.w = 1.0
    d = math.hypot(x1 - x2, y1 - y2) or 1.0
    ux, uy = (x1 - x2) / d, (y1 - y2) / d                   # unit vector sphere 2 -> 1
    link.points = [Point(x=float(x2 + r2 * ux), y=float(y2 + r2 * uy), z=0.0),
                   Point(x=float(x1 - r1 * ux), y=float(y1 - r1 * uy), z=0.0)]
    link.scale.x = 0.2 * float(min(r1, r2))
    out.markers.append(link)
    return out


def path_to_msg(poses: Iterable[PoseStamped], stamp, frame_id: str) -> Path:
    msg = Path(poses=list(poses))
    msg.header.stamp = stamp_to_msg(stamp)
    msg.header.frame_id = frame_id
    return msg


# --------------------------------------------------------------------------- diagnostics

_LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
           'error': DiagnosticStatus.ERROR, 'stale': DiagnosticStatus.STALE}


def _text(v: Any) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return repr(v)          # round-trips exactly
    return str(v)


def diagnostic_status_to_msg(name: str, level: str, message: str, values: Mapping[str, Any],
                      hardware_id: str = '') -> DiagnosticStatus:
    """A ``DiagnosticStatus``; ``level`` is ``ok``, ``warn``, ``error`` or ``stale``; values
    become key/value strings (floats as ``repr``, so they parse back exactly)."""
    return DiagnosticStatus(level=_LEVELS[level], name=name, message=message,
                            hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=_text(v)) for k, v in values.items()])


def diagnostic_array_to_msg(statuses: Iterable[DiagnosticStatus], stamp) -> DiagnosticArray:
    msg = DiagnosticArray(status=list(statuses))
    msg.header.stamp = stamp_to_msg(stamp)
    return msg
