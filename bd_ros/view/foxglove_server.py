"""The live view: a Foxglove WebSocket server of the scene (``foxglove-sdk``, extra
``bd_ros[view]``).

ROS-free: :class:`FoxgloveView` is fed a simulator (or a :class:`~bd_ros.view.scene.Snapshot`)
and serves, at most ``rate_hz`` frames per wall-clock second:

==========  ====================================  ===============================================
``/tf``     ``foxglove.FrameTransforms``          every frame: ``odom`` -> each robot's frame
            (protobuf)                            (``NAME/base_link``; ``base_link`` for one)
``/state``  JSON                                  every frame: time, ``a_m_s2``, ``b_m_s2``, the
                                                  third value (``stiffness_n_m`` or
                                                  ``rod_amplitude_m``) and per robot ``name``,
                                                  ``x_m``, ``y_m``, ``heading_rad``,
                                                  ``speed_m_s`` (the Plot panel's series)
``/scene``  ``foxglove.SceneUpdate``              once a second: each robot's spheres, spring
            (protobuf)                            and name (entity ``NAME``, in its own frame and
                                                  locked to it, so the frames move it), its
                                                  trail (``NAME/trail``), its goal
                                                  (``NAME/goal``) and the forcing ellipse
                                                  (``forcing``); a goal or forcing that changes,
                                                  at the next frame
==========  ====================================  ===============================================

Every message is stamped (and logged) with the state's node-clock time, the time the robot's
``pose`` topic carries; the server also tells clients that time (capability ``time``).

View only: the server advertises no client publishing, no services, no parameters, so a client
cannot command anything. It listens on 127.0.0.1 unless told otherwise.

The throttle runs first in :meth:`FoxgloveView.feed`: between frames a call costs a clock read.
Messages are built only while a client subscribes to them; the trails are kept either way, so a
client that connects late sees the whole run.
"""
from __future__ import annotations

import json
import math
import time
from typing import Sequence

import numpy as np

from bd_ros.view.scene import RobotLook, SceneState, Snapshot, robot_colour, snapshot_of

__all__ = ['ViewError', 'FoxgloveView', 'SCENE_TOPIC', 'TF_TOPIC', 'STATE_TOPIC',
           'DEFAULT_PORT', 'DEFAULT_HOST', 'DEFAULT_RATE_HZ', 'load_foxglove']

SCENE_TOPIC, TF_TOPIC, STATE_TOPIC = '/scene', '/tf', '/state'
#: The Foxglove app's default connection is ws://localhost:8765.
DEFAULT_PORT = 8765
DEFAULT_HOST = '127.0.0.1'
#: Frames per wall-clock second: smooth to the eye, a small cost to the simulation.
DEFAULT_RATE_HZ = 20.0
#: Wall-clock seconds between two publications of the whole scene (bodies, trails, goals,
#: forcing); in between, frames move the bodies through their frames' transforms.
SCENE_PERIOD_S = 1.0
#: Trail points of all robots together, by default: the trails are the scene's largest part
#: (one message object per point), so a large cell gets coarser trails, a small one fine ones.
TRAIL_POINT_BUDGET = 8000
_NS = 1_000_000_000
_INSTALL_HINT = ('the live view needs the package foxglove-sdk: pip install "bd_ros[view]" '
                 '(in a checkout: pip install -e ".[view]"; or pip install foxglove-sdk)')

_STATE_SCHEMA = {
    'type': 'object', 'title': 'bd_ros.ViewState',
    'properties': {
        'timestamp': {'type': 'object', 'properties': {'sec': {'type': 'integer'},
                                                       'nsec': {'type': 'integer'}}},
        'time_s': {'type': 'number'}, 'a_m_s2': {'type': 'number'},
        'b_m_s2': {'type': 'number'}, 'stiffness_n_m': {'type': 'number'},
        'rod_amplitude_m': {'type': 'number'},
        'robots': {'type': 'array', 'items': {'type': 'object', 'properties': {
            'name': {'type': 'string'}, 'x_m': {'type': 'number'}, 'y_m': {'type': 'number'},
            'heading_rad': {'type': 'number'}, 'speed_m_s': {'type': 'number'}}}}}}


class ViewError(ValueError):
    """The view cannot start (package missing, bad address, port taken); the message says why
    in one line."""


def load_foxglove():
    """The ``foxglove`` module, or :class:`ViewError` naming the extra that installs it."""
    try:
        import foxglove
        from foxglove import channels, messages     # noqa: F401 (the parts used here)
    except ImportError as exc:
        raise ViewError(f'{_INSTALL_HINT} ({exc})') from None
    return foxglove


def _check_address(host: str, port: int) -> None:
    if not isinstance(host, str) or not host.strip() or any(c.isspace() for c in host):
        raise ViewError(f'view host: expected a host name or address, got {host!r}')
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ViewError(f'view port: expected an integer in [0, 65535], got {port!r}')


class FoxgloveView:
    """A Foxglove WebSocket server showing the robots of one simulation.

    Parameters
    ----------
    looks : sequence of RobotLook
        The robots, in the order of the snapshots' rows (:func:`~bd_ros.view.scene.looks_of`).
    port : int
        TCP port, 0 to let the system choose one (:attr:`port` tells which).
    host : str
        Address to listen on: ``127.0.0.1`` (this machine only) by default.
    rate_hz : float
        Most frames per wall-clock second, in ``(0, 1000]``.
    odom_frame_id : str
        The frame of the poses: the parent of every robot's frame.
    third_key, reference_amplitude_m_s2
        As :class:`~bd_ros.view.scene.SceneState`.
    trail_points : int, optional
        Most points kept per trail; default :data:`TRAIL_POINT_BUDGET` shared by the robots,
        between 32 and 200 each.
    name : str
        The server's name, shown by the app.

    Raises :class:`ViewError` if ``foxglove-sdk`` is missing or the server cannot listen, and
    ``ValueError`` for a bad argument; nothing is left running then.
    """

    def __init__(self, looks: Sequence[RobotLook], port: int = DEFAULT_PORT,
                 host: str = DEFAULT_HOST, rate_hz: float = DEFAULT_RATE_HZ,
                 odom_frame_id: str = 'odom',
                 third_key: str = 'stiffness_n_m', reference_amplitude_m_s2: float = 500.0,
                 trail_points: int | None = None, name: str = 'bd_ros'):
        _check_address(host, port)
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not (
                math.isfinite(rate_hz) and 0 < rate_hz <= 1000):
            raise ValueError(f'rate_hz: must be a number in (0, 1000] Hz, got {rate_hz!r}')
        if trail_points is None:
            trail_points = max(32, min(200, TRAIL_POINT_BUDGET // max(len(looks), 1)))
        self.state = SceneState(looks, odom_frame_id, third_key, reference_amplitude_m_s2,
                                trail_points)
        fg = load_foxglove()
        from foxglove import messages as m
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
        self._m = m
        self._period_ns = int(round(_NS / rate_hz))
        self._next_ns = 0
        self._next_scene_ns = 0
        self._goals_sent: dict[int, tuple[float, float]] = {}
        self._forcing_sent = None
        # A context of its own: these channels reach this server only, never another sink of
        # the process (an MCAP writer of the SDK's global context, say).
        self._context = fg.Context()
        try:
            # No capabilities beyond the clock: no client publishing, services or parameters.
            self._server = fg.start_server(
                name=name, host=host, port=port, capabilities=[fg.Capability.Time],
                context=self._context)
        except Exception as exc:     # the SDK raises its own error types for bind failures
            raise ViewError(f'cannot serve the view on {host}:{port}: '
                            f'{" ".join(str(exc).split())}') from None
        self._scene = SceneUpdateChannel(SCENE_TOPIC, context=self._context)
        self._tf = FrameTransformsChannel(TF_TOPIC, context=self._context)
        self._series = fg.Channel(STATE_TOPIC, schema=_STATE_SCHEMA, context=self._context)
        self.host = host
        self.frames = 0                 # frames taken (throttle passed)
        rgb = [robot_colour(i) for i in range(self.state.n)]
        self._colours = [m.Color(r=c[0], g=c[1], b=c[2], a=1.0) for c in rgb]
        # Sphere 1 (the heavier) in the robot's colour, sphere 2 paler: the axis runs from
        # sphere 2 to sphere 1, so the heading reads off the picture.
        self._pale = [m.Color(r=0.5 + c[0] / 2, g=0.5 + c[1] / 2, b=0.5 + c[2] / 2, a=1.0)
                      for c in rgb]
        self._identity = m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        self._white = m.Color(r=0.85, g=0.85, b=0.85, a=1.0)

    @classmethod
    def for_values(cls, looks: Sequence[RobotLook], values, port: int, host: str,
                   name: str = 'bd_ros') -> 'FoxgloveView':
        """The view of robots ``looks`` with the frame, forcing limit and third value of the
        dynamics-node parameters ``values`` (a mapping, ``bd_ros.config.DYNAMICS_PARAMS``)."""
        from bd_ros.core.world.build import third_name
        return cls(looks, port=port, host=host, odom_frame_id=values['odom_frame_id'],
                   third_key=third_name(values),
                   reference_amplitude_m_s2=max(values['max_amplitude_m_s2'], 1e-9),
                   name=name)

    # ------------------------------------------------------------------ feeding
    @property
    def port(self) -> int:
        """The TCP port the server listens on."""
        return self._server.port

    @property
    def url(self) -> str:
        """``ws://host:port``, what the app's "Open connection" takes."""
        return f'ws://{self.host}:{self.port}'

    def due(self, wall_ns: int | None = None) -> bool:
        """True (and the next frame scheduled) if a frame is due at steady time ``wall_ns``
        (default: now)."""
        now = time.monotonic_ns() if wall_ns is None else wall_ns
        if now < self._next_ns:
            return False
        self._next_ns = max(self._next_ns + self._period_ns, now)
        return True

    def feed(self, sim, stamp_ns: int, wall_ns: int | None = None) -> bool:
        """Show ``sim`` (a Simulator or Cell) at node-clock time ``stamp_ns`` if a frame is
        due; return whether it was."""
        if not self.due(wall_ns):
            return False
        self.show(snapshot_of(sim, stamp_ns), wall_ns)
        return True

    def show(self, snap: Snapshot, wall_ns: int | None = None) -> None:
        """Add ``snap`` to the scene and publish it now (no throttle)."""
        self.state.update(snap)
        self.frames += 1
        now = time.monotonic_ns() if wall_ns is None else wall_ns
        self._server.broadcast_time(snap.stamp_ns)
        if self._tf.has_sinks():
            self._tf.log(self._transforms(snap), log_time=snap.stamp_ns)
        if self._series.has_sinks():
            self._series.log(json.dumps(self.state.series()).encode('utf-8'),
                             log_time=snap.stamp_ns)
        if self._scene.has_sinks():
            # Everything but the frames goes out every SCENE_PERIOD_S (entities persist in the
            # app, and a client joining while another is subscribed needs them too); between,
            # only a goal or forcing that changed.
            full = now >= self._next_scene_ns
            if full:
                self._next_scene_ns = now + int(SCENE_PERIOD_S * _NS)
            update = self._scene_update(snap, full)
            if update is not None:
                self._scene.log(update, log_time=snap.stamp_ns)
        else:
            self._next_scene_ns = 0     # all of it for the next client

    def set_goal(self, i: int, x_m: float, y_m: float) -> None:
        """Robot ``i``'s goal point (m, odom frame), drawn from the next frame on."""
        self.state.set_goal(i, x_m, y_m)

    def close(self) -> None:
        """Stop the server (the port is free again); safe to call twice."""
        server, self._server = getattr(self, '_server', None), None
        if server is not None:
            server.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ messages
    def _stamp(self, stamp_ns: int):
        return self._m.Timestamp(sec=stamp_ns // _NS, nsec=stamp_ns % _NS)

    def _quaternion(self, yaw: float):
        return self._m.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))

    def _transforms(self, snap: Snapshot):
        m, stamp, odom = self._m, self._stamp(snap.stamp_ns), self.state.odom_frame_id
        return m.FrameTransforms(transforms=[
            m.FrameTransform(timestamp=stamp, parent_frame_id=odom,
                             child_frame_id=look.base_frame_id,
                             translation=m.Vector3(x=float(p[0]), y=float(p[1]), z=0.0),
                             rotation=self._quaternion(float(p[2])))
            for look, p in zip(self.state.looks, snap.poses)])

    def _point(self, x: float, y: float):
        return self._m.Point3(x=float(x), y=float(y), z=0.0)

    def _sphere(self, x: float, y: float, radius: float, colour):
        m = self._m
        d = 2.0 * radius
        return m.SpherePrimitive(pose=m.Pose(position=m.Vector3(x=float(x), y=float(y), z=0.0),
                                             orientation=self._identity),
                                 size=m.Vector3(x=d, y=d, z=d), color=colour)

    def _scene_update(self, snap: Snapshot, full: bool):
        """The entities to send: all with ``full``, else those that changed (None: none)."""
        m, st = self._m, self.state
        stamp = self._stamp(snap.stamp_ns)
        entities = []
        if full:
            entities += [self._body(i, look, snap, stamp) for i, look in enumerate(st.looks)]
            entities += self._trails(stamp)
        goals = st.goals
        entities += [self._goal(i, gx, gy, stamp) for i, (gx, gy) in goals.items()
                     if full or self._goals_sent.get(i) != (gx, gy)]
        self._goals_sent = dict(goals)
        if full or snap.forcing != self._forcing_sent:
            entities.append(self._forcing_entity(stamp))
            self._forcing_sent = snap.forcing
        return m.SceneUpdate(entities=entities) if entities else None

    def _body(self, i: int, look: RobotLook, snap: Snapshot, stamp):
        """Robot ``i``'s spheres, spring and name in its own frame, locked to it: the frame's
        transform moves it, so it is sent once a period, not every frame. The distances of the
        sphere centres from the centre of reaction are the snapshot's (the full model's
        spring length changes)."""
        m, colour = self._m, self._colours[i]
        c = snap.poses[i, :2]
        d1 = float(np.hypot(*(snap.sphere1[i] - c)))
        d2 = float(np.hypot(*(snap.sphere2[i] - c)))
        return m.SceneEntity(
            timestamp=stamp, frame_id=look.base_frame_id, id=look.name, frame_locked=True,
            spheres=[self._sphere(d1, 0.0, look.radius1_m, colour),
                     self._sphere(-d2, 0.0, look.radius2_m, self._pale[i])],
            lines=[m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip,
                                   thickness=0.3 * min(look.radius1_m, look.radius2_m),
                                   points=[self._point(-d2, 0.0), self._point(d1, 0.0)],
                                   color=self._white)],
            texts=[m.TextPrimitive(pose=m.Pose(position=m.Vector3(
                x=d1, y=0.0, z=2.0 * look.radius1_m), orientation=self._identity),
                billboard=True, font_size=12.0, scale_invariant=True, color=colour,
                text=look.name)])

    def _trails(self, stamp) -> list:
        m, st = self._m, self.state
        pts = st.trails.points
        return [m.SceneEntity(
            timestamp=stamp, frame_id=st.odom_frame_id, id=f'{look.name}/trail',
            lines=[m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip,
                                   thickness=0.2 * min(look.radius1_m, look.radius2_m),
                                   color=self._colours[i],
                                   points=[self._point(*p) for p in pts[:, i]])])
            for i, look in enumerate(st.looks)]

    def _goal(self, i: int, gx: float, gy: float, stamp):
        """A cross of twice sphere 1's radius at robot ``i``'s goal point."""
        m, look = self._m, self.state.looks[i]
        r = 2.0 * look.radius1_m
        return m.SceneEntity(
            timestamp=stamp, frame_id=self.state.odom_frame_id, id=f'{look.name}/goal',
            lines=[m.LinePrimitive(type=m.LinePrimitiveLineType.LineList,
                                   thickness=0.2 * look.radius2_m, color=self._colours[i],
                                   points=[self._point(gx - r, gy - r),
                                           self._point(gx + r, gy + r),
                                           self._point(gx - r, gy + r),
                                           self._point(gx + r, gy - r)])])

    def _forcing_entity(self, stamp):
        """The path of g(t) over a period inside the circle of the reference amplitude, with
        the forcing's values as text."""
        m, st = self._m, self.state
        ellipse, circle = st.ellipse()
        cx, cy = st.ellipse_centre
        grey = m.Color(r=0.6, g=0.6, b=0.6, a=1.0)
        return m.SceneEntity(
            timestamp=stamp, frame_id=st.odom_frame_id, id='forcing',
            lines=[m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip,
                                   thickness=0.01 * st.ellipse_radius_m, color=grey,
                                   points=[self._point(*p) for p in circle]),
                   m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip,
                                   thickness=0.02 * st.ellipse_radius_m, color=self._white,
                                   points=[self._point(*p) for p in ellipse])],
            texts=[m.TextPrimitive(pose=m.Pose(position=m.Vector3(
                x=cx, y=cy + 1.15 * st.ellipse_radius_m, z=0.0), orientation=self._identity),
                billboard=True, font_size=12.0, scale_invariant=True, color=self._white,
                text='forcing g(t): ' + st.forcing_text())])
