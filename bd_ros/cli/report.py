"""bd-report: summary table and plots of a recorded run.

``bd-report <log> [--out DIR] [--json FILE] [--no-plots]``

Prints the duration, per-topic message counts and rates, distance travelled, mean speed and, for
each heading (course) goal, the heading (course) reached; writes ``trajectory.png`` (path in
micrometres with the dumbbell drawn at a few instants, to the logged robot's proportions),
``heading.png`` (heading, heading goals and the controller's commanded ``phi0`` against time) and
``forcing.png`` (a, b and stiffness against time: the ``forcing`` commands, else the forcings the
dynamics node applied, ``forcing_applied``). For a fluid cell (a ``poses`` topic,
``geometry_msgs/PoseArray``), ``trajectory.png`` draws every robot's path, one colour each, with a
legend of the robots' names (those of the logged ``robots`` parameter; each path from its own start
when the robots are far apart for how far they travel) and, from the latest ``goals``
(``PoseArray``, robots in order), each robot's goal as a cross of its colour; the table gives each
robot's distance and mean speed and, with goals, its distance from its goal at the end. A cell
log of the nodes and one of ``bd-sim --goals --log`` are drawn alike.

The numbers come from :func:`analyse`, which needs only :mod:`bd_ros.logio` (no ROS); the plots
from :func:`plot`. A bad log gives a one-line error and exit status 2.
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from bd_ros import logio
from bd_ros.extras import require
from bd_ros.common import ArgumentParser, json_safe
from bd_ros.core.model.angles import wrap_angle, yaw_from_quaternion

#: Heading tolerance used when the log holds no controller configuration, rad (1 degree).
DEFAULT_HEADING_TOLERANCE_RAD = math.radians(1.0)


def _yaw(q: dict) -> float:
    return yaw_from_quaternion(q['x'], q['y'], q['z'], q['w'])


@dataclasses.dataclass
class HeldGoal:
    """A heading or course goal held from ``start_s`` to ``end_s`` (log time from the log
    start, s), and what the robot reached by its end."""

    start_s: float
    end_s: float
    goal_rad: float
    reached_rad: float
    error_rad: float
    within_tolerance: bool


@dataclasses.dataclass
class Series:
    t_s: np.ndarray
    values: dict[str, np.ndarray]


@dataclasses.dataclass
class CellPaths:
    """The robots of a cell from its ``poses`` topic: ``xy_m`` has shape ``(len(t_s), n, 2)``;
    ``goals_m`` (shape ``(n, 2)``, NaN for a robot without one) the latest ``goals``, if logged."""

    topic: str
    names: list[str]
    t_s: np.ndarray
    xy_m: np.ndarray
    goals_m: np.ndarray | None = None

    def goal_distances_m(self) -> np.ndarray | None:
        """Each robot's distance from its goal at the end (NaN: no goal; None: no goals)."""
        if self.goals_m is None:
            return None
        return np.hypot(*(self.xy_m[-1] - self.goals_m).T)

    def distances_m(self) -> np.ndarray:
        return np.sum(np.hypot(*np.diff(self.xy_m, axis=0).transpose(2, 0, 1)), axis=0)

    def mean_speeds_m_s(self) -> np.ndarray:
        span = self.t_s[-1] - self.t_s[0] if len(self.t_s) > 1 else 0.0
        return self.distances_m() / span if span > 0 else np.zeros(len(self.names))


@dataclasses.dataclass
class RunAnalysis:
    """Everything the report shows. Times are log times from the log start, s; SI units."""

    log: str
    duration_s: float
    message_count: int
    topics: list[dict[str, Any]]      # name, type, count, rate_hz
    pose_topic: str | None
    pose: Series | None               # x_m, y_m, heading_rad
    distance_m: float
    mean_speed_m_s: float
    heading_goals: list[HeldGoal]
    course_goals: list[HeldGoal]
    forcing: Series | None            # a_m_s2, b_m_s2, stiffness_n_m
    phi0: Series | None               # phi0_rad
    robot: dict[str, Any]             # radius1_m, radius2_m, rest_length_m if logged
    software: dict[str, Any]
    heading_tolerance_rad: float
    cell: CellPaths | None = None
    forcing_topic: str | None = None

    def to_json(self) -> dict[str, Any]:
        out = {
            'log': self.log, 'duration_s': self.duration_s, 'message_count': self.message_count,
            'topics': self.topics, 'pose_topic': self.pose_topic, 'distance_m': self.distance_m,
            'mean_speed_m_s': self.mean_speed_m_s,
            'heading_goals': [dataclasses.asdict(g) for g in self.heading_goals],
            'course_goals': [dataclasses.asdict(g) for g in self.course_goals],
            'robot': self.robot, 'software': self.software,
            'heading_tolerance_rad': self.heading_tolerance_rad,
        }
        if self.cell is not None:
            out['cell'] = {'topic': self.cell.topic, 'robots': [
                {'name': n, 'distance_m': float(d), 'mean_speed_m_s': float(v)}
                for n, d, v in zip(self.cell.names, self.cell.distances_m(),
                                   self.cell.mean_speeds_m_s())]}
            to_goal = self.cell.goal_distances_m()
            if to_goal is not None:
                for r, g, d in zip(out['cell']['robots'], self.cell.goals_m, to_goal):
                    ok = bool(np.all(np.isfinite(g)))
                    r['goal_m'] = [float(g[0]), float(g[1])] if ok else None
                    r['final_distance_to_goal_m'] = float(d) if ok else None
        return out


def _find_topic(reader: logio.LogReader, basename: str, types: Sequence[str]) -> str | None:
    """The topic named ``/<basename>`` (else ``.../<basename>``) with one of ``types``."""
    candidates = [t for t in reader.topics.values()
                  if t.type_name in types and (t.name == '/' + basename
                                               or t.name.endswith('/' + basename))]
    if not candidates:
        return None
    candidates.sort(key=lambda t: (t.name != '/' + basename, len(t.name), t.name))
    return candidates[0].name


def _segments(t_s: np.ndarray, values: np.ndarray, end_s: float) -> list[tuple[float, float,
                                                                               float]]:
    """Runs of equal consecutive values as ``(start, end, value)``; a run ends at the next one."""
    out: list[list[float]] = []
    for t, v in zip(t_s, values):
        if not out or v != out[-1][2]:
            if out:
                out[-1][1] = t
            out.append([t, end_s, v])
    return [tuple(s) for s in out]


def _robot_config(reader: logio.LogReader) -> tuple[dict[str, Any], float]:
    robot: dict[str, Any] = {}
    tolerance = DEFAULT_HEADING_TOLERANCE_RAD
    for name, values in sorted(reader.metadata.items()):
        if not name.startswith(logio.RUN_CONFIG_PREFIX):
            continue
        for key in ('radius1_m', 'radius2_m', 'rest_length_m', 'robot_type', 'model', 'robots'):
            if key in values and key not in robot:
                robot[key] = values[key]
        if isinstance(values.get('heading_tolerance_rad'), (int, float)):
            tolerance = float(values['heading_tolerance_rad'])
    return robot, tolerance


def analyse(reader: logio.LogReader) -> RunAnalysis:
    """Compute the report's numbers from a log (``LogError`` if a message does not decode)."""
    t0 = reader.start_ns
    seen: dict[str, list[int]] = {}  # topic -> [count, first, last] log time
    for m in reader.messages():
        s = seen.get(m.topic)
        if s is None:
            seen[m.topic] = [1, m.log_time_ns, m.log_time_ns]
        else:
            s[0] += 1
            s[2] = m.log_time_ns
    topics = []
    for name in sorted(reader.topics):
        n, first, last = seen.get(name, (0, 0, 0))
        rate = (n - 1) / ((last - first) / 1e9) if n > 1 and last > first else 0.0
        topics.append({'name': name, 'type': reader.topics[name].type_name, 'count': n,
                       'rate_hz': rate})
    end_s = reader.duration_ns / 1e9

    pose_topic = _find_topic(reader, 'pose', ['geometry_msgs/msg/PoseStamped'])
    pose_topic = pose_topic or _find_topic(reader, 'odom', ['nav_msgs/msg/Odometry'])
    pose = None
    distance = speed = 0.0
    if pose_topic:
        rows = []
        for m, d in reader.decoded(pose_topic):
            p = d['pose']['pose'] if 'child_frame_id' in d else d['pose']
            rows.append(((m.log_time_ns - t0) / 1e9, p['position']['x'], p['position']['y'],
                         _yaw(p['orientation'])))
        if rows:
            a = np.array(rows, dtype=float)
            pose = Series(a[:, 0], {'x_m': a[:, 1], 'y_m': a[:, 2],
                                    'heading_rad': np.unwrap(a[:, 3])})
            distance = float(np.sum(np.hypot(np.diff(a[:, 1]), np.diff(a[:, 2]))))
            span = a[-1, 0] - a[0, 0]
            speed = distance / span if span > 0 else 0.0

    robot, tolerance = _robot_config(reader)
    # A goal holds until the controller takes a goal of another kind (its status says which).
    goal_kinds = _status_goal_kinds(reader)

    def others(kind):
        return np.array([t for t, k in goal_kinds if k != kind])

    heading_goals = _goal_results(reader, 'heading_goal', pose, end_s, tolerance, course=False,
                                  other_goals_s=others('heading'))
    course_goals = _goal_results(reader, 'course_goal', pose, end_s, tolerance, course=True,
                                 other_goals_s=others('course'))

    forcing = None
    ftopic = _find_topic(reader, 'forcing', ['std_msgs/msg/Float64MultiArray'])
    if ftopic:
        rows = []
        for m, d in reader.decoded(ftopic):
            v = list(d['data'])[:3] + [math.nan] * (3 - min(3, len(d['data'])))
            rows.append([(m.log_time_ns - t0) / 1e9] + v)
        if rows:
            a = np.array(rows, dtype=float)
            forcing = Series(a[:, 0], {'a_m_s2': a[:, 1], 'b_m_s2': a[:, 2],
                                       'stiffness_n_m': a[:, 3]})
    if forcing is None:
        # No commands (a cell steered by schedules): the forcings the dynamics node applied.
        ftopic = _find_topic(reader, 'forcing_applied', ['geometry_msgs/msg/Vector3Stamped'])
        rows = [[(m.log_time_ns - t0) / 1e9, d['vector']['x'], d['vector']['y'],
                 d['vector']['z']] for m, d in reader.decoded(ftopic)] if ftopic else []
        # Of forcings applied at one instant (a schedule's end, the next one's start) the
        # last holds: the others held for no time.
        rows = [r for r, nxt in zip(rows, rows[1:] + [None]) if nxt is None or nxt[0] != r[0]]
        if rows:
            a = np.array(rows, dtype=float)
            forcing = Series(a[:, 0], {'a_m_s2': a[:, 1], 'b_m_s2': a[:, 2],
                                       'stiffness_n_m': a[:, 3]})
    forcing_topic = ftopic if forcing is not None else None

    phi0 = None
    stopic = _find_topic(reader, 'status', ['std_msgs/msg/String'])
    if stopic:
        rows = []
        for m, d in reader.decoded(stopic):
            try:
                v = json.loads(d['data']).get('phi0')
            except (ValueError, AttributeError):
                continue
            if isinstance(v, (int, float)) and math.isfinite(v):
                rows.append(((m.log_time_ns - t0) / 1e9, float(v)))
        if rows:
            a = np.array(rows, dtype=float)
            phi0 = Series(a[:, 0], {'phi0_rad': a[:, 1]})

    software = dict(reader.metadata.get(logio.RECORDER_METADATA, {}))
    software.pop('parameters', None)
    software.pop('topics_resolved', None)
    return RunAnalysis(str(reader.bag_dir or reader.path), end_s, reader.message_count, topics,
                       pose_topic, pose, distance, speed, heading_goals, course_goals, forcing,
                       phi0, robot, software, tolerance, _cell_paths(reader, robot, t0),
                       forcing_topic)


def _cell_paths(reader: logio.LogReader, robot: dict[str, Any], t0: int) -> CellPaths | None:
    """Every robot's path from a cell's ``poses`` (``None`` without one); the names are the
    logged ``robots`` if they match the poses' count, else ``robot 1``, ``robot 2``, ..."""
    topic = _find_topic(reader, 'poses', ['geometry_msgs/msg/PoseArray'])
    if topic is None:
        return None
    t, rows = [], []
    for m, d in reader.decoded(topic):
        xy = [(p['position']['x'], p['position']['y']) for p in d['poses']]
        if rows and len(xy) != len(rows[0]):
            continue            # another cell size (a restarted node): keep the first
        t.append((m.log_time_ns - t0) / 1e9)
        rows.append(xy)
    if not rows or not rows[0]:
        return None
    n = len(rows[0])
    names = robot.get('robots')
    if not (isinstance(names, list) and len(names) == n):
        names = [f'robot {i + 1}' for i in range(n)]
    goals = None
    gtopic = _find_topic(reader, 'goals', ['geometry_msgs/msg/PoseArray'])
    for _, d in reader.decoded(gtopic) if gtopic else ():
        if len(d['poses']) == n:
            goals = np.array([(p['position']['x'], p['position']['y']) for p in d['poses']],
                             dtype=float)
    return CellPaths(topic, [str(x) for x in names], np.array(t, dtype=float),
                     np.array(rows, dtype=float), goals)


def _status_goal_kinds(reader) -> list[tuple[float, str]]:
    """``(time, kind)`` where the controller's status starts reporting a goal of a new kind."""
    topic = _find_topic(reader, 'status', ['std_msgs/msg/String'])
    out: list[tuple[float, str]] = []
    if not topic:
        return out
    for m, d in reader.decoded(topic):
        try:
            goal = json.loads(d['data']).get('goal')
        except (ValueError, AttributeError):
            continue
        kind = goal.get('kind') if isinstance(goal, dict) else None
        if isinstance(kind, str) and (not out or out[-1][1] != kind):
            out.append(((m.log_time_ns - reader.start_ns) / 1e9, kind))
    return out


def _goal_results(reader, basename, pose, end_s, tolerance, course,
                  other_goals_s=np.empty(0)) -> list[HeldGoal]:
    topic = _find_topic(reader, basename, ['std_msgs/msg/Float64'])
    if not topic or pose is None or len(pose.t_s) == 0:
        return []
    rows = [((m.log_time_ns - reader.start_ns) / 1e9, d['data']) for m, d in
            reader.decoded(topic)]
    if not rows:
        return []
    t = np.array([r[0] for r in rows])
    v = np.array([r[1] for r in rows], dtype=float)
    out = []
    for start, end, goal in _segments(t, v, end_s):
        later = other_goals_s[other_goals_s > start]
        if later.size:
            end = min(end, float(later[0]))
        inside = np.nonzero((pose.t_s >= start) & (pose.t_s <= end))[0]
        if len(inside) == 0:
            continue
        if course:
            # Direction of travel over the last quarter of the segment (at least two poses).
            k = inside[max(0, len(inside) - max(2, len(inside) // 4)):]
            dx = pose.values['x_m'][k[-1]] - pose.values['x_m'][k[0]]
            dy = pose.values['y_m'][k[-1]] - pose.values['y_m'][k[0]]
            if len(k) < 2 or (dx == 0 and dy == 0):
                continue
            reached = math.atan2(dy, dx)
        else:
            reached = float(pose.values['heading_rad'][inside[-1]])
        err = float(wrap_angle(reached - goal))
        out.append(HeldGoal(float(start), float(end), float(goal),
                              float(wrap_angle(reached)), err, abs(err) <= tolerance))
    return out


# --- presentation ------------------------------------------------------------------------------

def format_table(a: RunAnalysis) -> str:
    """The summary table as text."""
    lines = [f'log:       {a.log}']
    sw = a.software
    if sw:
        lines.append(f'software:  {sw.get("software", "?")} {sw.get("software_version", "?")}'
                     + (f', model {a.robot["model"]}' if 'model' in a.robot else ''))
    lines.append(f'duration:  {a.duration_s:.3f} s, {a.message_count} messages')
    w = max([len('topic')] + [len(t['name']) for t in a.topics])
    tw = max([len('type')] + [len(t['type']) for t in a.topics])
    lines.append('')
    lines.append(f'{"topic":<{w}}  {"type":<{tw}}  {"count":>7}  {"rate (Hz)":>9}')
    for t in a.topics:
        lines.append(f'{t["name"]:<{w}}  {t["type"]:<{tw}}  {t["count"]:>7}  '
                     f'{t["rate_hz"]:>9.2f}')
    lines.append('')
    if a.pose is not None:
        lines.append(f'distance travelled: {a.distance_m * 1e6:.4f} um   (from {a.pose_topic})')
        lines.append(f'mean speed:         {a.mean_speed_m_s * 1e6:.4f} um/s')
    elif a.cell is None:
        lines.append('no pose topic: no distance or speed')
    if a.cell is not None:
        w = max(len('robot'), *(len(n) for n in a.cell.names))
        lines.append(f'cell of {len(a.cell.names)} robots (from {a.cell.topic}):')
        lines.append(f'  {"robot":<{w}}  {"distance (um)":>14}  {"mean speed (um/s)":>18}')
        to_goal = a.cell.goal_distances_m()
        if to_goal is not None:
            lines[-1] += f'  {"to goal at end (um)":>19}'
        for i, (n, d, v) in enumerate(zip(a.cell.names, a.cell.distances_m(),
                                          a.cell.mean_speeds_m_s())):
            lines.append(f'  {n:<{w}}  {d * 1e6:>14.4f}  {v * 1e6:>18.4f}')
            if to_goal is not None:
                g = f'{to_goal[i] * 1e6:.4f}' if math.isfinite(to_goal[i]) else '-'
                lines[-1] += f'  {g:>19}'
    for title, goals in (('heading', a.heading_goals), ('course', a.course_goals)):
        if not goals:
            continue
        lines.append('')
        lines.append(f'{title} goals (tolerance {math.degrees(a.heading_tolerance_rad):.2f} deg):')
        lines.append(f'  {"from (s)":>9} {"to (s)":>9} {"goal (deg)":>11} '
                     f'{"reached (deg)":>14} {"error (deg)":>12}  reached')
        for g in goals:
            lines.append(f'  {g.start_s:>9.3f} {g.end_s:>9.3f} {math.degrees(g.goal_rad):>11.3f} '
                         f'{math.degrees(g.reached_rad):>14.3f} '
                         f'{math.degrees(g.error_rad):>12.3f}  '
                         f'{"yes" if g.within_tolerance else "no"}')
    return '\n'.join(lines)


def plot(a: RunAnalysis, out_dir: Path) -> list[Path]:
    """Write the PNG plots into ``out_dir``; return their paths."""
    matplotlib = require('matplotlib', 'plots', 'bd-report\'s plots')
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    plt.rcParams.update({'font.size': 11, 'axes.grid': True, 'grid.alpha': 0.3})

    fig, ax = plt.subplots(figsize=(8, 7))
    relative = False
    if a.cell is not None:
        relative = _draw_cell(ax, a.cell, plt)
    elif a.pose is not None and len(a.pose.t_s):
        x = a.pose.values['x_m'] * 1e6
        y = a.pose.values['y_m'] * 1e6
        h = a.pose.values['heading_rad']
        ax.plot(x, y, '-', color='tab:blue', lw=1.8, label=f'path ({a.pose_topic})', zorder=4)
        ax.plot(x[0], y[0], 'o', color='tab:green', ms=8, label='start', zorder=5)
        ax.plot(x[-1], y[-1], 's', color='tab:red', ms=8, label='end', zorder=5)
        _draw_dumbbells(ax, a, x, y, h, Circle)
        ax.set_aspect('equal', adjustable='datalim')
    else:
        _say_missing(ax, 'no pose topic in the log')
    ax.set_xlabel('x - x(start) (um)' if relative else 'x (um)')
    ax.set_ylabel('y - y(start) (um)' if relative else 'y (um)')
    ax.set_title('Trajectory of the centre of reaction' if a.cell is None else
                 f'Trajectories of the {len(a.cell.names)} robots of the cell'
                 + (', each from its own start' if relative else ''))
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc='best', fontsize=9)
    written.append(_save(fig, out_dir / 'trajectory.png', plt))

    fig, ax = plt.subplots(figsize=(9, 5))
    have_pose = a.pose is not None and len(a.pose.t_s)

    def near_heading(t, angle):
        # The heading is unwrapped; draw other angles on the turn nearest to it at time t.
        if not have_pose:
            return np.asarray(angle, dtype=float)
        ref = np.interp(t, a.pose.t_s, a.pose.values['heading_rad'])
        return angle + 2 * np.pi * np.round((ref - angle) / (2 * np.pi))

    if have_pose:
        ax.plot(a.pose.t_s, np.degrees(a.pose.values['heading_rad']), color='tab:blue',
                lw=1.8, label='heading (pose)')
    for i, g in enumerate(a.heading_goals):
        ax.hlines(math.degrees(near_heading(g.end_s, g.goal_rad)), g.start_s, g.end_s,
                  colors='tab:orange', lw=2, label='heading goal' if i == 0 else None)
    for i, g in enumerate(a.course_goals):
        ax.hlines(math.degrees(near_heading(g.end_s, g.goal_rad)), g.start_s, g.end_s,
                  colors='tab:purple', lw=2, linestyles='dotted',
                  label='course goal' if i == 0 else None)
    if a.phi0 is not None:
        ax.step(a.phi0.t_s, np.degrees(near_heading(a.phi0.t_s, a.phi0.values['phi0_rad'])),
                where='post', color='tab:green', lw=1.2, ls='--',
                label='commanded phi0 (controller status)')
    ax.set_xlabel('time since log start (s)')
    ax.set_ylabel('angle (deg)')
    ax.set_title('Heading, goals and commanded phi0')
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc='best', fontsize=9)
    else:
        _say_missing(ax, 'no heading data in the log')
    written.append(_save(fig, out_dir / 'heading.png', plt))

    fig, ax = plt.subplots(figsize=(9, 5))
    if a.forcing is not None:
        f = a.forcing
        ax.step(f.t_s, f.values['a_m_s2'], where='post', color='tab:blue', lw=1.8,
                label='a (g_x amplitude)')
        ax.step(f.t_s, f.values['b_m_s2'], where='post', color='tab:orange', lw=1.8,
                label='b (g_y amplitude)')
        ax.set_ylabel('forcing amplitude (m/s^2)')
        ax2 = ax.twinx()
        ax2.step(f.t_s, f.values['stiffness_n_m'], where='post', color='tab:gray', lw=1.2,
                 ls='--', label='stiffness')
        ax2.set_ylabel('stiffness (N/m)')
        ax2.grid(False)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc='best', fontsize=9)
    else:
        _say_missing(ax, 'no forcing topic in the log')
        ax.set_ylabel('forcing amplitude (m/s^2)')
    ax.set_xlabel('time since log start (s)')
    ax.set_title('Forcing applied (forcing_applied)' if a.forcing_topic
                 and a.forcing_topic.endswith('forcing_applied') else 'Forcing commands')
    written.append(_save(fig, out_dir / 'forcing.png', plt))
    return written


#: Robots named in the trajectory's legend at most (a large cell is drawn without names).
_LEGEND_MAX = 20


#: Robots further apart than this many times the longest path are drawn from a common start.
_SPREAD_OVER_PATH = 20.0


def _draw_cell(ax, cell: CellPaths, plt) -> bool:
    """Each robot's path in its own colour, start dot and end square, names in the legend.

    Robots far apart for how little they move (a dilute cell) are drawn as displacements
    from their own starts, so that the courses can be compared; returns True then."""
    n = len(cell.names)
    cmap = plt.get_cmap('tab10' if n <= 10 else 'tab20' if n <= 20 else 'viridis')
    xy = cell.xy_m * 1e6
    starts = xy[0]
    spread = max(np.ptp(starts[:, 0]), np.ptp(starts[:, 1]))
    path = max(float(np.max(np.hypot(*(xy - starts).transpose(2, 0, 1)))), 1e-12)
    relative = spread > _SPREAD_OVER_PATH * path
    if relative:
        xy = xy - starts
    drew_goal = False
    for i, name in enumerate(cell.names):
        colour = cmap(i if n <= 20 else i / max(n - 1, 1))
        x, y = xy[:, i, 0], xy[:, i, 1]
        ax.plot(x, y, '-', color=colour, lw=1.6, label=name if n <= _LEGEND_MAX else None)
        ax.plot(x[0], y[0], 'o', color=colour, ms=5)
        ax.plot(x[-1], y[-1], 's', color=colour, ms=6)
        if cell.goals_m is not None and np.all(np.isfinite(cell.goals_m[i])):
            g = cell.goals_m[i] * 1e6 - (starts[i] if relative else 0.0)
            ax.plot(g[0], g[1], 'x', color=colour, ms=11, mew=2.2, zorder=6)
            drew_goal = True
    if drew_goal:
        ax.plot([], [], 'x', color='0.3', ms=9, mew=2, label='goal (robot\'s colour)')
    ax.set_aspect('equal', adjustable='datalim')
    return relative


def _say_missing(ax, text: str) -> None:
    """Write ``text`` in the middle of an empty plot."""
    ax.text(0.5, 0.5, text, ha='center', va='center', transform=ax.transAxes)


def _draw_dumbbells(ax, a: RunAnalysis, x, y, h, Circle) -> None:
    """The dumbbell at five instants: sphere 1 at X + L R2/(R1+R2) n, sphere 2 at
    X - L R1/(R1+R2) n (physics.md sec. 1), scaled as a whole when it would dwarf the path."""
    r = a.robot
    nominal = not all(isinstance(r.get(k), (int, float)) for k in
                      ('radius1_m', 'radius2_m', 'rest_length_m'))
    r1, r2, length = ((1.3, 0.7, 75.0) if nominal else
                      (r['radius1_m'] * 1e6, r['radius2_m'] * 1e6, r['rest_length_m'] * 1e6))
    extent = max(np.ptp(x), np.ptp(y), 1e-9)
    footprint = length + r1 + r2
    scale = min(1.0, 0.3 * extent / footprint) if extent > 1e-6 else 1.0
    # Spheres far smaller than the arm would be invisible dots: give them a floor, and say so.
    floor = 0.012 * max(extent, scale * footprint)
    enlarged = scale * min(r1, r2) < floor
    label = 'dumbbell (sphere 1 dark, sphere 2 light)'
    label += ', nominal shape' if nominal else ''
    label += ', to scale' if scale == 1.0 else f', drawn x{scale:.2g}'
    label += ', spheres enlarged' if enlarged else ''
    picks = np.unique(np.linspace(0, len(x) - 1, 5).round().astype(int))
    drawn: list[tuple] = []
    for i in picks:
        n = np.array([math.cos(h[i]), math.sin(h[i])])
        c = np.array([x[i], y[i]])
        if any(np.hypot(*(c - c0)) < 0.05 * scale * footprint and abs(h[i] - h0) < 0.05
               for c0, h0 in drawn):
            continue  # a robot at rest: one drawing, not five on top of each other
        j = len(drawn)
        drawn.append((c, h[i]))
        p1 = c + scale * length * r2 / (r1 + r2) * n
        p2 = c - scale * length * r1 / (r1 + r2) * n
        ax.plot([p1[0], p2[0]], [p1[1], p2[1]], '-', color='0.35', lw=1.2,
                label=label if j == 0 else None)
        ax.add_patch(Circle(tuple(p1), max(scale * r1, floor * r1 / min(r1, r2)),
                            facecolor='0.15', edgecolor='0.15', alpha=0.55, zorder=2))
        ax.add_patch(Circle(tuple(p2), max(scale * r2, floor * r2 / min(r1, r2)),
                            facecolor='0.85', edgecolor='0.15', alpha=0.75, zorder=2))
        t = a.pose.t_s[i]
        ax.annotate(f't={t:.1f} s', tuple(c), textcoords='offset points', xytext=(10, -16),
                    fontsize=8, color='0.1', zorder=6,
                    bbox=dict(boxstyle='round,pad=0.2', fc='white', ec='none', alpha=0.7))


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def default_out_dir(log: str) -> Path:
    p = Path(log)
    base = p.with_suffix('') if p.suffix == '.mcap' else p
    return base.with_name(base.name + '_report')


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``bd-report``; exit status 0, or 2 with a one-line error."""
    p = ArgumentParser(prog='bd-report', description=__doc__.splitlines()[0])
    p.add_argument('log', help='bag directory or .mcap file, or the JSON of bd-sim --runs N '
                               '--json (an ensemble: msd.png)')
    p.add_argument('--out', help='directory for the plots (default <log>_report)')
    p.add_argument('--json', help='also write the numbers to this JSON file')
    p.add_argument('--no-plots', action='store_true', help='only the table')
    args = p.parse_args(argv)
    from bd_ros.cli import report_ensemble
    if report_ensemble.is_ensemble_file(args.log):
        return _ensemble_main(args, report_ensemble)
    try:
        reader = logio.LogReader(args.log)
        result = analyse(reader)
    except logio.LogError as exc:
        print(f'bd-report: error: {exc}', file=sys.stderr)
        return 2
    except (KeyError, TypeError, ValueError) as exc:  # a schema unlike the standard message's
        print(f'bd-report: error: {args.log}: unexpected message layout ({exc!r})',
              file=sys.stderr)
        return 2
    print(format_table(result))
    try:
        if args.json:
            Path(args.json).write_text(json.dumps(json_safe(result.to_json()), indent=2))
        if not args.no_plots:
            out = Path(args.out) if args.out else default_out_dir(args.log)
            paths = plot(result, out)
            print('\nplots: ' + ', '.join(str(q) for q in paths))
    except OSError as exc:
        print(f'bd-report: error: cannot write {exc.filename}: {exc.strerror}', file=sys.stderr)
        return 2
    except ValueError as exc:               # an extra that is not installed
        print(f'bd-report: error: {exc}', file=sys.stderr)
        return 2
    return 0


def _ensemble_main(args, report_ensemble) -> int:
    """``bd-report ENSEMBLE.json``: the ensemble's numbers and ``msd.png``."""
    try:
        ens = report_ensemble.load_ensemble(args.log)
        print(report_ensemble.format_ensemble(ens))
        if args.json:
            Path(args.json).write_text(json.dumps(ens, indent=2))
        if not args.no_plots:
            out = Path(args.out) if args.out else Path(args.log).with_suffix('').with_name(
                Path(args.log).stem + '_report')
            print(f'\nplots: {report_ensemble.plot_msd(ens, out)}')
    except ValueError as exc:
        print(f'bd-report: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'bd-report: error: cannot access {exc.filename}: {exc.strerror}',
              file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
