"""Publishing the per-tick state fast: messages serialized once, numbers patched in the bytes.

:class:`CdrPatcher` finds where fixed-size fields sit in a message's CDR serialization and
rewrites only those; :class:`StateMessages` uses it for the dynamics node's ``pose``, ``twist``
and ``odom`` of every tick. :class:`PoseArrayBytes` writes a cell's ``poses`` from arrays, without
a Python object per robot. ``Publisher.publish`` accepts the bytes as a serialized message,
far cheaper than publishing message objects (no Python-to-C conversion of every field).
The messages are those :mod:`bd_ros.conversions` builds (same fields, same values).
"""
from __future__ import annotations

import copy
import math
import struct
from typing import Sequence

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message

__all__ = ['CdrPatcher', 'StateMessages', 'PoseArrayBytes']


class CdrPatcher:
    """A message serialized once whose numeric fields are then rewritten in place.

    ``fields`` names fields by attribute path (``'header.stamp.sec'``) with their ``struct``
    code (``'d'`` float64, ``'i'`` int32, ``'I'`` uint32). Their byte offsets in the ROS 2 CDR
    serialization of ``template`` are found, not assumed: each field is set to a sentinel in a
    copy, the copy serialized, the sentinel located (it must occur exactly once, else
    ``ValueError``). :meth:`serialize` then writes the values at those offsets and returns the
    bytes that :func:`rclpy.serialization.serialize_message` would give for the template with
    those values - what ``Publisher.publish`` accepts as a serialized message.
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

    Building three messages from scratch is the costliest part of a fast tick; refilling the
    fields of the same objects costs a fraction of that, and :meth:`serialized` (the same
    messages already serialized, for ``Publisher.publish``) a fraction again. ``publish``
    serializes a message at once, so reusing the objects after publishing is safe; keep a copy (:func:`bd_ros.conversions.pose_stamped_to_msg`) of
    anything stored for later, e.g. the path.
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


class PoseArrayBytes:
    """``geometry_msgs/PoseArray`` of planar poses serialized straight from arrays.

    The header's bytes and the place of the pose sequence are found from a serialized
    template (one pose of sentinel values), not assumed; the poses are then written as one
    block of float64 (``x, y, 0, 0, 0, sin(h/2), cos(h/2)`` each).
    """

    _SENTINEL = -1.0471975511965976e-301

    def __init__(self, frame_id: str = 'odom'):
        probe = PoseArray()
        probe.header.frame_id = frame_id
        probe.poses = [Pose()]
        probe.poses[0].position.x = self._SENTINEL
        raw = serialize_message(probe)
        if len(raw) < 4 or raw[0] != 0:
            raise ValueError(f'not a CDR serialization: {raw[:4]!r}')
        order = '<' if raw[1] & 1 else '>'
        offset = raw.find(struct.pack(order + 'd', self._SENTINEL))
        if offset < 0 or len(raw) != offset + 56:
            raise ValueError('cannot locate the poses in the serialized PoseArray')
        u32 = struct.Struct(order + 'I')
        # The count follows the frame id, aligned to 4 bytes from the end of the 4-byte
        # encapsulation header (CDR alignment).
        text_end = 16 + len(frame_id.encode()) + 1
        count_at = 4 + -(-(text_end - 4) // 4) * 4
        if count_at + 4 > offset or u32.unpack_from(raw, count_at)[0] != 1:
            raise ValueError('cannot locate the pose count in the serialized PoseArray')
        self._head = bytearray(raw[:offset])
        # Alignment padding (after the frame id, after the count) is left undefined by the
        # serializer: zero it, so equal messages give equal bytes.
        self._head[text_end:count_at] = bytes(count_at - text_end)
        self._head[count_at + 4:offset] = bytes(offset - count_at - 4)
        self._count_at = count_at
        self._u32 = u32
        self._stamp = struct.Struct(order + 'iI')
        self._dtype = np.dtype(order + 'f8')
        self.frame_id = frame_id

    def serialize(self, poses: np.ndarray, stamp_ns: int) -> bytes:
        """CDR bytes of the PoseArray of ``poses`` (shape ``(n, 3)``: x_m, y_m, heading_rad)
        stamped ``stamp_ns`` (integer ns)."""
        poses = np.asarray(poses, dtype=float)
        n = poses.shape[0]
        head = self._head
        self._stamp.pack_into(head, 4, *divmod(int(stamp_ns), 1_000_000_000))
        self._u32.pack_into(head, self._count_at, n)
        block = np.zeros((n, 7), dtype=self._dtype)
        block[:, 0] = poses[:, 0]
        block[:, 1] = poses[:, 1]
        half = 0.5 * poses[:, 2]
        block[:, 5] = np.sin(half)
        block[:, 6] = np.cos(half)
        return bytes(head) + block.tobytes()
