"""Messages <-> core types: the only place ROS messages and the core meet.

Core side: plain tuples in SI units, as :class:`bd_ros.core.simulator.Simulator` produces them —
a planar pose ``(x_m, y_m, heading_rad)``, a body twist ``(v_axis_m_s, v_sigma_m_s,
yaw_rate_rad_s)`` (``base_link``: x along the axis from sphere 2 to sphere 1, y along sigma), a
forcing command ``(a_m_s2, b_m_s2, third)`` (``third``: stiffness in N/m for the spring robot,
rod amplitude in m for the rod robot), and a :class:`~bd_ros.core.simulator.Prediction`.

Message side: ``geometry_msgs``, ``nav_msgs``, ``visualization_msgs``, ``diagnostic_msgs`` and
``std_msgs`` types, following REP 103/105 (SI units, yaw counter-clockwise, poses in ``odom``,
twists in the child frame).

Parsers raise :class:`InputError` (a ``ValueError``) whose message says what was wrong, so nodes
can reject a command and log the reason; builders never raise for finite inputs.
"""
from __future__ import annotations

import copy
import math
import struct
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (Point, Pose, PoseStamped, PoseWithCovarianceStamped, Quaternion,
                               TwistStamped)
from nav_msgs.msg import Odometry, Path
from rclpy.serialization import serialize_message
from std_msgs.msg import ColorRGBA, Float64MultiArray, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

__all__ = [
    'InputError', 'ForcingLimits', 'FORCING_LAYOUT',
    'yaw_to_quaternion', 'quaternion_to_yaw', 'stamp_to_ns', 'ns_to_stamp', 'stamp_to_s',
    'planar_pose', 'pose_msg', 'pose_stamped', 'pose_from_pose_stamped', 'pose_from_odometry',
    'pose_from_initialpose', 'twist_stamped', 'body_twist_from_twist_stamped', 'odometry',
    'StateMessages', 'CdrPatcher',
    'forcing_from_msg', 'forcing_to_msg', 'dumbbell_markers', 'path_msg', 'diagnostic_status',
    'diagnostic_array', 'dynamics_diagnostic_values',
]


class InputError(ValueError):
    """An input message that cannot be used; the message says why."""


# --------------------------------------------------------------------------- angles and time

def yaw_to_quaternion(yaw_rad: float) -> Quaternion:
    """Rotation by ``yaw_rad`` about +z (counter-clockwise seen from above)."""
    h = 0.5 * yaw_rad
    return Quaternion(x=0.0, y=0.0, z=math.sin(h), w=math.cos(h))


def quaternion_to_yaw(q: Quaternion) -> float:
    """Yaw in ``(-pi, pi]`` of a quaternion (any roll and pitch are dropped).

    Raises :class:`InputError` for non-finite components or a zero quaternion. The quaternion
    need not be normalised.
    """
    comps = (q.x, q.y, q.z, q.w)
    if not all(math.isfinite(c) for c in comps):
        raise InputError(f'orientation has non-finite components {comps}')
    if math.fsum(c * c for c in comps) == 0.0:
        raise InputError('orientation is the zero quaternion')
    n = math.sqrt(math.fsum(c * c for c in comps))
    x, y, z, w = (c / n for c in comps)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))   # ZYX Euler yaw


def stamp_to_ns(stamp: TimeMsg) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> TimeMsg:
    ns = int(ns)
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_to_s(stamp: TimeMsg) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _stamp(stamp) -> TimeMsg:
    """Accept a ``builtin_interfaces/Time``, an ``rclpy.time.Time`` or integer nanoseconds."""
    if isinstance(stamp, TimeMsg):
        return stamp
    if isinstance(stamp, int):
        return ns_to_stamp(stamp)
    return stamp.to_msg()


def _finite(what: str, *values: float) -> None:
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
        raise InputError(f'{what} must be finite, got {values}')


# --------------------------------------------------------------------------- poses and twists

def planar_pose(pose: Pose) -> tuple[float, float, float]:
    """``(x_m, y_m, heading_rad)`` of a ``geometry_msgs/Pose``; :class:`InputError` if not
    finite."""
    _finite('position', pose.position.x, pose.position.y, pose.position.z)
    return float(pose.position.x), float(pose.position.y), quaternion_to_yaw(pose.orientation)


def pose_msg(pose: Sequence[float]) -> Pose:
    """``geometry_msgs/Pose`` at ``(x_m, y_m)`` (z = 0) with yaw ``heading_rad``."""
    x, y, heading = pose
    return Pose(position=Point(x=float(x), y=float(y), z=0.0),
                orientation=yaw_to_quaternion(heading))


def pose_stamped(pose: Sequence[float], stamp, frame_id: str) -> PoseStamped:
    msg = PoseStamped(pose=pose_msg(pose))
    msg.header.stamp = _stamp(stamp)
    msg.header.frame_id = frame_id
    return msg


def _check_frame(what: str, frame_id: str, expected_frame: str | None) -> None:
    if expected_frame is not None and frame_id.lstrip('/') != expected_frame.lstrip('/'):
        raise InputError(f"{what} is in frame '{frame_id}', expected '{expected_frame}'")


def pose_from_pose_stamped(msg: PoseStamped, expected_frame: str | None = None
                           ) -> tuple[float, float, float]:
    """Planar pose of a ``PoseStamped``; :class:`InputError` if non-finite or in another
    frame than ``expected_frame`` (when given)."""
    _check_frame('pose', msg.header.frame_id, expected_frame)
    return planar_pose(msg.pose)


def pose_from_odometry(msg: Odometry, expected_frame: str | None = None
                       ) -> tuple[float, float, float]:
    _check_frame('odometry pose', msg.header.frame_id, expected_frame)
    return planar_pose(msg.pose.pose)


def pose_from_initialpose(msg: PoseWithCovarianceStamped, expected_frame: str
                          ) -> tuple[float, float, float]:
    """Planar pose of an RViz "2D Pose Estimate"; :class:`InputError` if non-finite or not in
    ``expected_frame`` (the covariance is ignored: the simulator knows its pose exactly)."""
    _check_frame('initialpose', msg.header.frame_id, expected_frame)
    return planar_pose(msg.pose.pose)


def twist_stamped(body_twist: Sequence[float], stamp, frame_id: str) -> TwistStamped:
    """Body-frame ``(v_axis, v_sigma, yaw_rate)`` as ``TwistStamped`` in ``frame_id``."""
    vx, vy, w = body_twist
    msg = TwistStamped()
    msg.header.stamp = _stamp(stamp)
    msg.header.frame_id = frame_id
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z = float(vx), float(vy), float(w)
    return msg


def body_twist_from_twist_stamped(msg: TwistStamped) -> tuple[float, float, float]:
    return msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z


def odometry(pose: Sequence[float], body_twist: Sequence[float], stamp, frame_id: str,
             child_frame_id: str) -> Odometry:
    """``nav_msgs/Odometry``: pose in ``frame_id``, twist in ``child_frame_id`` (REP 105).

    Covariances stay zero: the simulated state is exact.
    """
    msg = Odometry(child_frame_id=child_frame_id)
    msg.header.stamp = _stamp(stamp)
    msg.header.frame_id = frame_id
    msg.pose.pose = pose_msg(pose)
    vx, vy, w = body_twist
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = float(vx), float(vy)
    msg.twist.twist.angular.z = float(w)
    return msg


class CdrPatcher:
    """A message serialized once whose numeric fields are then rewritten in place.

    ``fields`` names fields by attribute path (``'header.stamp.sec'``) with their ``struct``
    code (``'d'`` float64, ``'i'`` int32, ``'I'`` uint32). Their byte offsets in the ROS 2 CDR
    serialization of ``template`` are found, not assumed: each field is set to a sentinel in a
    copy, the copy serialized, the sentinel located (it must occur exactly once, else
    ``ValueError``). :meth:`serialize` then writes the values at those offsets and returns the
    bytes that :func:`rclpy.serialization.serialize_message` would give for the template with
    those values - what ``Publisher.publish`` accepts as a serialized message, at a fifth of
    the cost of publishing the message object (no Python-to-C conversion of every field).
    Only fixed-size fields can be patched; the template fixes everything else (strings,
    covariances), so rebuild the patcher when those change.
    """

    _SENTINELS = {'d': lambda i: -1.0471975511965976e-301 * (i + 3),
                  'i': lambda i: 0x5EC0D1A0 + i, 'I': lambda i: 0x0ABCDE00 + i}

    def __init__(self, template, fields: Sequence[tuple[str, str]]):
        base = serialize_message(template)
        self._fields = [(st.pack_into, offset)
                        for st, offset in self.locate(template, fields, base)]
        self._buffer = bytearray(base)
        self.msg_type = type(template)

    @classmethod
    def locate(cls, template, fields: Sequence[tuple[str, str]], serialized: bytes | None = None
               ) -> list[tuple[struct.Struct, int]]:
        """``(struct.Struct, byte offset)`` of each field in the serialization of ``template``
        (``serialized``, if already at hand): what ``unpack_from`` needs to read those fields
        from a raw message of the same layout (same strings and sequence lengths)."""
        base = serialize_message(template) if serialized is None else serialized
        if len(base) < 4 or base[0] != 0:
            raise ValueError(f'not a CDR serialization: {base[:4]!r}')
        order = '<' if base[1] & 1 else '>'
        probe = copy.deepcopy(template)
        for i, (path, code) in enumerate(fields):
            *parents, leaf = path.split('.')
            obj = probe
            for name in parents:
                obj = getattr(obj, name)
            setattr(obj, leaf, cls._SENTINELS[code](i))
        marked = serialize_message(probe)
        if len(marked) != len(base):
            raise ValueError('patched fields changed the serialized size')
        out = []
        for i, (path, code) in enumerate(fields):
            st = struct.Struct(order + code)
            pattern = st.pack(cls._SENTINELS[code](i))
            offset = marked.find(pattern)
            if offset < 0 or marked.find(pattern, offset + 1) >= 0:
                raise ValueError(f'cannot locate {path} in the serialized message')
            out.append((st, offset))
        return out

    def serialize(self, *values) -> bytes:
        """The serialized message with the fields, in the order given, set to ``values``."""
        buf = self._buffer
        for (pack_into, offset), v in zip(self._fields, values):
            pack_into(buf, offset, v)
        return bytes(buf)


_STAMP_FIELDS = (('header.stamp.sec', 'i'), ('header.stamp.nanosec', 'I'))
_POSE_FIELDS = ('position.x', 'position.y', 'orientation.z', 'orientation.w')
_TWIST_FIELDS = ('linear.x', 'linear.y', 'angular.z')


class StateMessages:
    """The per-tick ``pose``, ``twist`` and ``odom`` messages, allocated once and refilled.

    Building three messages from scratch is the costliest part of a 1 kHz tick (~100 us);
    refilling the fields of the same objects costs a fraction of that, and
    :meth:`serialized` (the same messages already serialized, for ``Publisher.publish``) a
    fraction again. ``publish`` serializes a message at once, so reusing the objects after
    publishing is safe; keep a copy (:func:`pose_stamped`) of anything stored for later, e.g.
    the path.
    """

    def __init__(self, frame_id: str = 'odom', child_frame_id: str = 'base_link'):
        self.pose = PoseStamped()
        self.twist = TwistStamped()
        self.odom = Odometry()
        self.set_frames(frame_id, child_frame_id)

    def set_frames(self, frame_id: str, child_frame_id: str) -> None:
        self.pose.header.frame_id = frame_id
        self.odom.header.frame_id = frame_id
        self.twist.header.frame_id = child_frame_id
        self.odom.child_frame_id = child_frame_id
        self._frames = (frame_id, child_frame_id)
        self._patchers = None       # built on first use of serialized()

    def _values(self, pose, body_twist, stamp_ns):
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        x, y, heading = float(pose[0]), float(pose[1]), float(pose[2])
        vx, vy, w = float(body_twist[0]), float(body_twist[1]), float(body_twist[2])
        return (sec, nanosec), (x, y, math.sin(0.5 * heading), math.cos(0.5 * heading)), \
            (vx, vy, w)

    def _frames_for(self, frame_id, child_frame_id) -> None:
        frames = (frame_id or self._frames[0], child_frame_id or self._frames[1])
        if frames != self._frames:
            self.set_frames(*frames)

    def fill(self, pose: Sequence[float], body_twist: Sequence[float], stamp_ns: int,
             frame_id: str | None = None, child_frame_id: str | None = None
             ) -> tuple[PoseStamped, TwistStamped, Odometry]:
        """Refill with a planar pose, a body twist and a stamp (integer ns); return the three
        messages (the same objects every call)."""
        self._frames_for(frame_id, child_frame_id)
        (sec, nanosec), (x, y, qz, qw), (vx, vy, w) = self._values(pose, body_twist, stamp_ns)
        for header in (self.pose.header, self.twist.header, self.odom.header):
            header.stamp.sec, header.stamp.nanosec = sec, nanosec
        for p in (self.pose.pose, self.odom.pose.pose):
            p.position.x, p.position.y = x, y
            p.orientation.z, p.orientation.w = qz, qw
        for t in (self.twist.twist, self.odom.twist.twist):
            t.linear.x, t.linear.y, t.angular.z = vx, vy, w
        return self.pose, self.twist, self.odom

    def serialized(self, pose: Sequence[float], body_twist: Sequence[float], stamp_ns: int,
                   frame_id: str | None = None, child_frame_id: str | None = None
                   ) -> tuple[bytes, bytes, bytes]:
        """What :meth:`fill` gives, serialized (CDR bytes of the three messages)."""
        self._frames_for(frame_id, child_frame_id)
        if self._patchers is None:
            self._patchers = (
                CdrPatcher(self.pose, _STAMP_FIELDS + tuple(
                    ('pose.' + f, 'd') for f in _POSE_FIELDS)),
                CdrPatcher(self.twist, _STAMP_FIELDS + tuple(
                    ('twist.' + f, 'd') for f in _TWIST_FIELDS)),
                CdrPatcher(self.odom, _STAMP_FIELDS + tuple(
                    ('pose.pose.' + f, 'd') for f in _POSE_FIELDS) + tuple(
                    ('twist.twist.' + f, 'd') for f in _TWIST_FIELDS)))
        stamp, p, t = self._values(pose, body_twist, stamp_ns)
        pose_p, twist_p, odom_p = self._patchers
        return (pose_p.serialize(*stamp, *p), twist_p.serialize(*stamp, *t),
                odom_p.serialize(*stamp, *p, *t))


# --------------------------------------------------------------------------- forcing commands

#: Order of ``Float64MultiArray.data`` on the ``forcing`` topic (ros2_control forward-command
#: style: a fixed, documented order).
FORCING_LAYOUT = ('a_m_s2', 'b_m_s2', 'third')


@dataclass(frozen=True)
class ForcingLimits:
    """Bounds on a forcing command: ``|a|, |b| <= max_amplitude_m_s2``, ``0 <= third <=
    max_third`` (``third_name`` and ``third_units`` name it in messages)."""

    max_amplitude_m_s2: float
    max_third: float
    third_name: str = 'stiffness'
    third_units: str = 'N/m'

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> 'ForcingLimits':
        """The limits a parameter set configures (``max_amplitude_m_s2`` and, by
        ``robot_type``, ``max_stiffness_n_m`` or ``max_rod_amplitude_m``)."""
        if values.get('robot_type', 'spring') == 'rod':
            return cls(values['max_amplitude_m_s2'], values['max_rod_amplitude_m'],
                       'rod amplitude', 'm')
        return cls(values['max_amplitude_m_s2'], values['max_stiffness_n_m'])

    def check(self, a: float, b: float, third: float) -> None:
        """Raise :class:`InputError` naming the first value outside the limits."""
        for name, v in (('a', a), ('b', b)):
            if abs(v) > self.max_amplitude_m_s2:
                raise InputError(f'forcing {name} = {v:g} m/s^2 exceeds max_amplitude_m_s2 = '
                                 f'{self.max_amplitude_m_s2:g} m/s^2')
        if third < 0:
            raise InputError(f'{self.third_name} = {third:g} {self.third_units} is negative')
        if third > self.max_third:
            raise InputError(f'{self.third_name} = {third:g} {self.third_units} exceeds the '
                             f'maximum {self.max_third:g} {self.third_units}')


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
        if not math.isfinite(v):
            raise InputError(f'forcing {name} is {v!r}: not a finite number')
    a, b, third = (float(v) for v in data)
    if limits is not None:
        limits.check(a, b, third)
    return a, b, third


def forcing_to_msg(a_m_s2: float, b_m_s2: float, third: float) -> Float64MultiArray:
    """A ``forcing`` command, with its layout labelled."""
    msg = Float64MultiArray(data=[float(a_m_s2), float(b_m_s2), float(third)])
    msg.layout.dim = [MultiArrayDimension(label='a_m_s2,b_m_s2,third', size=3, stride=3)]
    return msg


# --------------------------------------------------------------------------- visualisation

_SPHERE1_COLOUR = ColorRGBA(r=0.85, g=0.25, b=0.2, a=1.0)   # heavy sphere: red
_SPHERE2_COLOUR = ColorRGBA(r=0.2, g=0.45, b=0.9, a=1.0)    # light sphere: blue
_LINK_COLOUR = ColorRGBA(r=0.7, g=0.7, b=0.7, a=1.0)


def dumbbell_markers(centres: Sequence[Sequence[float]], radii_m: Sequence[float], stamp,
                     frame_id: str, ns: str = 'dumbbell') -> MarkerArray:
    """Two spheres at their true radii and centres and the link between them.

    ``centres``: ``((x1, y1), (x2, y2))`` in m (sphere 1 the heavier); ``radii_m``: ``(R1, R2)``.
    Marker ids: 0 sphere 1, 1 sphere 2, 2 the link (a ``LINE_LIST`` between the sphere
    surfaces, as wide as a fifth of the smaller sphere).
    """
    stamp = _stamp(stamp)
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


def path_msg(poses: Iterable[PoseStamped], stamp, frame_id: str) -> Path:
    msg = Path(poses=list(poses))
    msg.header.stamp = _stamp(stamp)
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


def diagnostic_status(name: str, level: str, message: str, values: Mapping[str, Any],
                      hardware_id: str = '') -> DiagnosticStatus:
    """A ``DiagnosticStatus``; ``level`` is ``ok``, ``warn``, ``error`` or ``stale``; values
    become key/value strings (floats as ``repr``, so they parse back exactly)."""
    return DiagnosticStatus(level=_LEVELS[level], name=name, message=message,
                            hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=_text(v)) for k, v in values.items()])


def diagnostic_array(statuses: Iterable[DiagnosticStatus], stamp) -> DiagnosticArray:
    msg = DiagnosticArray(status=list(statuses))
    msg.header.stamp = _stamp(stamp)
    return msg


def dynamics_diagnostic_values(prediction, forcing_command: Sequence[float], model: str,
                               sim_time_s: float, rejected_commands: int,
                               last_rejection: str = '') -> dict[str, Any]:
    """Key/values of the dynamics node's status: validity, regime, predicted stable state(s).

    ``prediction`` is a :class:`~bd_ros.core.simulator.Prediction`. Keys with a value of NaN
    mean "does not exist" (no stable straight state in the rotating regime).
    """
    stable = prediction.stable_states
    first = stable[0] if stable else None
    a, b, third = forcing_command
    return {
        'model': model,
        'valid': not prediction.validity_problems,
        'validity_problems': '; '.join(prediction.validity_problems),
        'regime': prediction.regime,
        'stable_heading_rad': first.heading_rad if first else math.nan,
        'stable_headings_rad': ' '.join(repr(s.heading_rad) for s in stable),
        'predicted_speed_m_s': first.speed_m_s if first else math.nan,
        'predicted_course_rad': first.course_rad if first else math.nan,
        'time_constant_s': first.time_constant_s if first else math.nan,
        'forcing_a_m_s2': a,
        'forcing_b_m_s2': b,
        'forcing_third': third,
        'sim_time_s': sim_time_s,
        'rejected_commands': rejected_commands,
        'last_rejection': last_rejection,
    }
