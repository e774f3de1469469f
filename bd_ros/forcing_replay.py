"""Re-simulating a recorded run from the forcings the dynamics node applied.

The dynamics node publishes every forcing as it takes effect on ``forcing_applied``, stamped
with the node-clock time it did, and its state every tick on ``pose``, stamped with the state's
time. A log of both (``recorder_node`` records them by default) and of the node's parameters
(its run configuration) holds all the tick needs, on any clock: from the first logged pose at or
after the first logged ``forcing_applied``, the core's :class:`~bd_ros.core.world.ticker.
DynamicsTicker` applies each logged forcing at its stamp and ticks at each logged pose stamp,
which is what the node did; the differences from the logged poses are then rounding.

A cell's log (``robots`` in the logged parameters) is replayed the same way from its ``poses``
(``geometry_msgs/PoseArray``, every robot at every tick), robot by robot.

Not in these topics, so not replayed: ``initialpose`` and the pose part of a reset, and
parameter changes made during the run; the differences show where they happened.

ROS-free: reads through :class:`bd_ros.logio.LogReader`, never imports rclpy or messages.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from bd_ros import config, logio
from bd_ros.core.model.angles import angle_difference, yaw_from_quaternion
from bd_ros.core.world.build import third_name
from bd_ros.core.world.limits import InputError
from bd_ros.core.world.ticker import DynamicsTicker

__all__ = ['POSE_TOPIC', 'APPLIED_TOPIC', 'ReplayError', 'LoggedPose', 'ReplayLog',
           'load_log', 'logged_values', 'replay']

POSE_TOPIC, APPLIED_TOPIC, CELL_POSES_TOPIC = '/pose', '/forcing_applied', '/poses'
_TYPES = {POSE_TOPIC: 'geometry_msgs/msg/PoseStamped',
          APPLIED_TOPIC: 'geometry_msgs/msg/Vector3Stamped',
          CELL_POSES_TOPIC: 'geometry_msgs/msg/PoseArray'}
_NS = 1_000_000_000


class ReplayError(ValueError):
    """A log that cannot be replayed; the message (one line) says why."""


@dataclass(frozen=True)
class LoggedPose:
    """A logged ``pose``: the node-clock time of the state (its stamp) and the planar pose
    (for a cell: ``robots``, one ``(x, y, heading)`` per robot, and the first robot's above)."""

    t_ns: int
    x: float
    y: float
    heading: float
    robots: tuple[tuple[float, float, float], ...] | None = None


@dataclass
class ReplayLog:
    """What a replay needs from a log, in log order (each list ends where the clock first
    went back: a restarted node or ``/clock`` starts another run)."""

    path: str
    values: dict[str, Any]                  # the dynamics node's parameters (validated)
    config_source: str
    poses: list[LoggedPose]
    applied: list[tuple[int, tuple[float, float, float]]]   # (t_ns, forcing)
    clock_went_back: bool = False


def _stamp_ns(t: dict) -> int:
    return int(t['sec']) * _NS + int(t['nanosec'])


def _until_clock_goes_back(items: list, t_of) -> tuple[list, bool]:
    for i in range(1, len(items)):
        if t_of(items[i]) < t_of(items[i - 1]):
            return items[:i], True
    return items, False


def logged_values(path: str, reader) -> tuple[dict[str, Any], str]:
    """The validated dynamics-node parameters a log holds (nested cell ones included) and
    their source; :class:`ReplayError` if it holds none or they break a rule."""
    name = logio.RUN_CONFIG_PREFIX + 'dynamics_node'
    meta = reader.metadata.get(name)
    if meta is None:
        raise ReplayError(f'{path}: the log has no configuration of the dynamics node (metadata '
                          f'{name}): record with recorder_node, query_nodes including '
                          f'dynamics_node or run_config_file set')
    known = {s.name for s in config.DYNAMICS_PARAMS}
    try:
        values = config.validate_values(config.DYNAMICS_PARAMS,
                                        {k: v for k, v in meta.items() if k in known})
        config.robot_from_values(values).dimensionless()
        if values['robots']:
            values.update(config.cell_values(meta, values))
    except ValueError as exc:
        raise ReplayError(f'{path}: logged dynamics_node configuration: {exc}') from None
    return values, str(meta.get('source', ''))


def _check_topics(path: str, reader, pose_topic: str) -> None:
    for topic, type_name in _TYPES.items():
        if topic in (POSE_TOPIC, CELL_POSES_TOPIC) and topic != pose_topic:
            continue
        info = reader.topics.get(topic)
        if info is None and topic == APPLIED_TOPIC:
            raise ReplayError(f'{path}: the log has no {APPLIED_TOPIC} topic: it predates the '
                              f'dynamics node publishing the forcings it applies, so its run '
                              f'cannot be replayed exactly')
        if info is None:
            raise ReplayError(f'{path}: the log has no {topic} topic (it has: '
                              f'{", ".join(sorted(reader.topics)) or "none"})')
        if info.type_name != type_name:
            raise ReplayError(f'{path}: {topic} is {info.type_name}, expected {type_name}')


def load_log(path) -> ReplayLog:
    """The dynamics node's configuration, poses and applied forcings from a log (a bag
    directory or ``.mcap`` file).

    Raises :class:`ReplayError` (one line) for a missing or damaged log, or one without the
    ``pose`` and ``forcing_applied`` topics or the dynamics node's configuration.
    """
    path = str(path)
    try:
        reader = logio.LogReader(path)
    except logio.LogError as exc:
        raise ReplayError(str(exc)) from None
    values, source = logged_values(path, reader)
    cell = bool(values['robots'])
    _check_topics(path, reader, CELL_POSES_TOPIC if cell else POSE_TOPIC)
    try:
        poses = []
        for _, d in reader.decoded(CELL_POSES_TOPIC if cell else POSE_TOPIC):
            planar = [(float(p['position']['x']), float(p['position']['y']),
                       yaw_from_quaternion(p['orientation']['x'], p['orientation']['y'],
                                           p['orientation']['z'], p['orientation']['w']))
                      for p in (d['poses'] if cell else [d['pose']])]
            if cell and len(planar) != len(values['robots']):
                raise ReplayError(f'{path}: a {CELL_POSES_TOPIC} message has {len(planar)} '
                                  f'poses for {len(values["robots"])} robots')
            poses.append(LoggedPose(_stamp_ns(d['header']['stamp']), *planar[0],
                                    robots=tuple(planar) if cell else None))
        applied = []
        for _, d in reader.decoded(APPLIED_TOPIC):
            v = d['vector']
            applied.append((_stamp_ns(d['header']['stamp']),
                            (float(v['x']), float(v['y']), float(v['z']))))
    except logio.LogError as exc:
        raise ReplayError(str(exc)) from None
    except (KeyError, TypeError, ValueError) as exc:
        raise ReplayError(f'{path}: unexpected message content: '
                          f'{" ".join(str(exc).split())}') from None
    poses, back = _until_clock_goes_back(poses, lambda p: p.t_ns)
    applied, back_applied = _until_clock_goes_back(applied, lambda a: a[0])
    return ReplayLog(path, values, source, poses, applied, back or back_applied)


def _start(log: ReplayLog) -> tuple[int, int]:
    """Index of the first pose at or after the first applied forcing, and of the forcing in
    force there (before it the log does not say which forcing acted)."""
    if not log.applied:
        raise ReplayError(f'{log.path}: {APPLIED_TOPIC} has no message: nothing says which '
                          f'forcing acted')
    t_first = log.applied[0][0]
    i = next((i for i, p in enumerate(log.poses) if p.t_ns >= t_first), None)
    if i is None or i == len(log.poses) - 1:
        raise ReplayError(f'{log.path}: {POSE_TOPIC} has {len(log.poses) - (i or 0)} '
                          f'message(s) from the first {APPLIED_TOPIC} on: nothing to compare')
    t0 = log.poses[i].t_ns
    k = max(j for j, (t, _) in enumerate(log.applied) if t <= t0)
    return i, k


def _replay_values(log: ReplayLog, pose: LoggedPose, forcing) -> dict[str, Any]:
    """The logged parameters starting at ``pose`` with ``forcing``; no watchdog, since its
    zeroing is among the logged forcings."""
    a, b, third = forcing
    start = {}
    for name, (x, y, h) in zip(log.values['robots'], pose.robots or ()):
        start.update({f'{name}.initial_x_m': x, f'{name}.initial_y_m': y,
                      f'{name}.initial_heading_rad': h})
    return dict(log.values, initial_x_m=pose.x, initial_y_m=pose.y,
                initial_heading_rad=pose.heading, forcing_a_m_s2=a, forcing_b_m_s2=b,
                **{third_name(log.values): third}, forcing_timeout_s=0.0, **start)


def replay(log: ReplayLog) -> dict[str, Any]:
    """Re-simulate the log; what was replayed and the largest differences from the logged
    poses (SI units, times in s and ns of the node clock).

    Raises :class:`ReplayError` if a logged forcing breaks the logged configuration's rules
    (the parameters were changed during the run).
    """
    i0, k0 = _start(log)
    poses = log.poses[i0:]
    t_end = poses[-1].t_ns
    applied = [a for a in log.applied[k0:] if a[0] <= t_end]
    try:
        ticker = DynamicsTicker(_replay_values(log, poses[0], applied[0][1]))
    except ValueError as exc:
        raise ReplayError(f'{log.path}: the forcing in force at the start {applied[0][1]} '
                          f'breaks the logged configuration: {exc}') from None
    ticker.tick(poses[0].t_ns)
    k = 1
    dpos = dhead = 0.0
    at_pos = at_head = poses[0].t_ns
    cell = ticker.is_cell
    robot_dpos = [0.0] * (ticker.sim.n if cell else 0)
    for p in poses[1:]:
        while k < len(applied) and applied[k][0] <= p.t_ns:
            t, forcing = applied[k]
            try:
                ticker.command_forcing(forcing, t)
            except InputError as exc:
                raise ReplayError(f'{log.path}: the forcing applied at {t / _NS:.9f} s '
                                  f'{forcing} breaks the logged configuration ({exc}): were '
                                  f'parameters changed during the run?') from None
            k += 1
        ticker.tick(p.t_ns)
        if cell:
            sim_poses = ticker.sim.poses
            ds = [math.hypot(q[0] - r[0], q[1] - r[1]) for q, r in zip(sim_poses, p.robots)]
            robot_dpos = [max(a, b) for a, b in zip(robot_dpos, ds)]
            d = max(ds)
            h = max(abs(angle_difference(q[2], r[2])) for q, r in zip(sim_poses, p.robots))
        else:
            x, y, heading = ticker.sim.pose
            d = math.hypot(x - p.x, y - p.y)
            h = abs(angle_difference(heading, p.heading))
        if d > dpos:
            dpos, at_pos = d, p.t_ns
        if h > dhead:
            dhead, at_head = h, p.t_ns
    v = log.values
    out = {
        'log': log.path, 'model': v['model'], 'robot_type': v['robot_type'],
        'config_source': log.config_source,
        'units': {'length': 'm', 'time': 's', 'angle': 'rad'},
        'poses': len(poses), 'poses_before_first_forcing': i0,
        'clock_went_back': log.clock_went_back,
        'start_time': poses[0].t_ns / _NS, 'end_time': t_end / _NS,
        'start_time_ns': poses[0].t_ns, 'end_time_ns': t_end,
        'applications': [{'applied_at_ns': t, 'applied_at': t / _NS, 'forcing': list(f)}
                         for t, f in applied],
        'max_position_difference': dpos, 'max_position_difference_at': at_pos / _NS,
        'max_heading_difference': dhead, 'max_heading_difference_at': at_head / _NS,
    }
    if cell:
        # Per robot: its largest position difference (the rest is over all robots).
        out['robots'] = [{'name': n, 'max_position_difference': d}
                         for n, d in zip(v['robots'], robot_dpos)]
    return out
