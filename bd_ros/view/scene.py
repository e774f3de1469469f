"""What the live view shows, as plain arrays: robots, trails, goals and the forcing.

ROS-free and free of any drawing library: :class:`SceneState` is fed snapshots of a
:class:`~bd_ros.core.world.simulator.Simulator` or :class:`~bd_ros.core.world.cell.Cell` (or poses read
from a log) and keeps what a picture of the scene needs. The Foxglove server
(:mod:`bd_ros.view.foxglove_server`) and the PNG (:mod:`bd_ros.view.picture`) both draw from it,
so the two show the same scene.

Conventions: SI units (m, s, rad, m/s^2, N/m), positions in the odom frame, the heading the
axis angle from sphere 2 to sphere 1 (the pose's yaw), robots in the order of their names.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

__all__ = ['RobotLook', 'Snapshot', 'Trails', 'SceneState', 'snapshot_of', 'looks_of',
           'forcing_ellipse', 'robot_colour', 'THIRD_KEYS']

#: The forcing's third value, by the parameter that holds it (bd_ros.core.world.build.third_name).
THIRD_KEYS = {'stiffness_n_m': 'stiffness', 'rod_amplitude_m': 'rod amplitude'}

#: matplotlib's tab10 colours (RGB in [0, 1]): one per robot, cycled, the same in the
#: Foxglove scene and in the PNG.
_PALETTE = ((0.122, 0.467, 0.706), (1.0, 0.498, 0.055), (0.173, 0.627, 0.173),
            (0.839, 0.153, 0.157), (0.580, 0.404, 0.741), (0.549, 0.337, 0.294),
            (0.890, 0.467, 0.761), (0.498, 0.498, 0.498), (0.737, 0.741, 0.133),
            (0.090, 0.745, 0.812))


def robot_colour(i: int) -> tuple[float, float, float]:
    """RGB in ``[0, 1]`` of robot ``i`` (tab10, cycled)."""
    return _PALETTE[i % len(_PALETTE)]


@dataclass(frozen=True)
class RobotLook:
    """How one robot is drawn: its name, its frame and its build.

    Parameters
    ----------
    name : str
        The robot's name (a cell's ``robots`` entry, or the node's name for one robot).
    base_frame_id : str
        Its body frame (``NAME/base_link`` in a cell, ``base_link`` for one robot).
    radius1_m, radius2_m : float
        Radii of sphere 1 (the heavier, the axis points to it) and sphere 2, > 0.
    rest_length_m : float
        Rest distance between the sphere centres, > 0.
    """

    name: str
    base_frame_id: str
    radius1_m: float
    radius2_m: float
    rest_length_m: float

    def __post_init__(self):
        if not self.name or not isinstance(self.name, str):
            raise ValueError(f'name: expected a non-empty string, got {self.name!r}')
        if not self.base_frame_id or not isinstance(self.base_frame_id, str):
            raise ValueError(f'{self.name}: base_frame_id must be a non-empty string, got '
                             f'{self.base_frame_id!r}')
        for field in ('radius1_m', 'radius2_m', 'rest_length_m'):
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v > 0):
                raise ValueError(f'{self.name}: {field} must be a finite number > 0 m, got '
                                 f'{v!r}')


@dataclass(frozen=True)
class Snapshot:
    """The robots at one instant.

    Attributes
    ----------
    stamp_ns : int
        Node-clock time of the state [ns].
    poses : ndarray, shape (n, 3)
        ``x_m, y_m, heading_rad`` of each centre of reaction.
    sphere1, sphere2 : ndarray, shape (n, 2)
        World positions [m] of each robot's spheres 1 and 2.
    speeds : ndarray, shape (n,)
        Speed of each centre of reaction [m/s].
    forcing : tuple (a, b, third)
        The forcing command in force: ``a``, ``b`` in m/s^2, the third value in N/m
        (stiffness) or m (rod amplitude).
    """

    stamp_ns: int
    poses: np.ndarray
    sphere1: np.ndarray
    sphere2: np.ndarray
    speeds: np.ndarray
    forcing: tuple[float, float, float]


def looks_of(sim, names: Sequence[str] | None = None,
             base_frame_id: str = 'base_link') -> tuple[RobotLook, ...]:
    """The :class:`RobotLook` of every robot of a simulator.

    Parameters
    ----------
    sim : Simulator or Cell
    names : sequence of str, optional
        One robot: its name (default ``('robot',)``); a cell's are its own.
    base_frame_id : str
        The body frame: a cell's robot ``NAME`` gets ``NAME/base_frame_id``.
    """
    robots = getattr(sim, 'robots', None)
    if robots is not None:              # a Cell
        return tuple(RobotLook(r.name, f'{r.name}/{base_frame_id}', r.build.radius1_m,
                               r.build.radius2_m, r.build.rest_length_m) for r in robots)
    name = (names or ('robot',))[0]
    r = sim.robot
    return (RobotLook(name, base_frame_id, r.radius1_m, r.radius2_m, r.rest_length_m),)


def snapshot_of(sim, stamp_ns: int) -> Snapshot:
    """The state of a :class:`~bd_ros.core.world.simulator.Simulator` or
    :class:`~bd_ros.core.world.cell.Cell` stamped ``stamp_ns``."""
    if getattr(sim, 'robots', None) is not None:     # a Cell: arrays already
        s1, s2 = sim.sphere_centres()
        v = sim.velocities
        return Snapshot(int(stamp_ns), sim.poses, s1, s2, np.hypot(v[:, 0], v[:, 1]),
                        sim.forcing_command)
    s1, s2 = sim.sphere_centres()
    vx, vy, _ = sim.velocity
    return Snapshot(int(stamp_ns), np.array([sim.pose]), np.array([s1]), np.array([s2]),
                    np.array([math.hypot(vx, vy)]), sim.forcing_command)


class Trails:
    """Where each robot has been: at most ``capacity`` points per robot, over the whole run.

    Every point is kept until the buffer is full; then every other point is dropped and only
    every second point offered from then on is kept (and so on), so the trail always spans the
    whole run at an even spacing in time, in bounded memory and time per point.

    Parameters
    ----------
    n : int
        Number of robots, >= 1.
    capacity : int
        Most points kept per robot, >= 4 (even).
    """

    def __init__(self, n: int, capacity: int = 200):
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f'n: expected an integer >= 1, got {n!r}')
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 4:
            raise ValueError(f'capacity: expected an integer >= 4, got {capacity!r}')
        self.capacity = capacity - capacity % 2
        self._xy = np.empty((self.capacity, n, 2))
        self._count = 0
        self._stride = 1            # keep one point of every `stride` offered
        self._offered = 0

    def add(self, xy: np.ndarray) -> None:
        """Offer the positions ``xy`` (shape ``(n, 2)``, m) of every robot."""
        self._offered += 1
        if (self._offered - 1) % self._stride:
            return
        if self._count == self.capacity:
            half = self.capacity // 2
            self._xy[:half] = self._xy[0:self.capacity:2]
            self._count = half
            self._stride *= 2
            self._offered = 1
        self._xy[self._count] = xy
        self._count += 1

    def clear(self) -> None:
        """Forget every point (a reset: the robots start again)."""
        self._count, self._stride, self._offered = 0, 1, 0

    def __len__(self) -> int:
        return self._count

    @property
    def points(self) -> np.ndarray:
        """Shape ``(points, n, 2)``: the kept positions [m], oldest first (a copy)."""
        return self._xy[:self._count].copy()


def forcing_ellipse(a: float, b: float, scale_m_per_m_s2: float,
                    centre: tuple[float, float] = (0.0, 0.0), points: int = 65) -> np.ndarray:
    """The path of the oscillating gravity ``g = (-a sin wt, b cos wt)`` over one period,
    drawn as a closed curve of shape ``(points, 2)`` [m] around ``centre``, ``1 m/s^2`` drawn
    as ``scale_m_per_m_s2`` metres. Its first point is ``g`` at ``wt = 0``."""
    t = np.linspace(0.0, 2 * math.pi, points)
    return np.column_stack([centre[0] - a * np.sin(t) * scale_m_per_m_s2,
                            centre[1] + b * np.cos(t) * scale_m_per_m_s2])


class SceneState:
    """The latest snapshot, the trails, the goals and how the robots look.

    Parameters
    ----------
    looks : sequence of RobotLook
        One per robot, in the order of the snapshots' rows; unique names.
    odom_frame_id : str
        The frame of every pose.
    third_key : str
        The parameter holding the forcing's third value: ``stiffness_n_m`` or
        ``rod_amplitude_m`` (:data:`THIRD_KEYS`).
    reference_amplitude_m_s2 : float
        The forcing ellipse is drawn with this amplitude as the radius of its reference circle
        (the node's ``max_amplitude_m_s2``), > 0.
    trail_points : int
        Most points kept per trail (:class:`Trails`).
    """

    def __init__(self, looks: Sequence[RobotLook], odom_frame_id: str = 'odom',
                 third_key: str = 'stiffness_n_m', reference_amplitude_m_s2: float = 500.0,
                 trail_points: int = 200):
        looks = tuple(looks)
        if not looks or not all(isinstance(x, RobotLook) for x in looks):
            raise ValueError('looks: expected one RobotLook per robot, at least one')
        names = [x.name for x in looks]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ValueError(f'looks: robot name {name!r} appears twice')
        if not odom_frame_id or not isinstance(odom_frame_id, str):
            raise ValueError(f'odom_frame_id: expected a non-empty string, got '
                             f'{odom_frame_id!r}')
        if third_key not in THIRD_KEYS:
            raise ValueError(f'third_key: must be one of {", ".join(THIRD_KEYS)}, got '
                             f'{third_key!r}')
        if isinstance(reference_amplitude_m_s2, bool) or not isinstance(
                reference_amplitude_m_s2, (int, float)) or not (
                math.isfinite(reference_amplitude_m_s2) and reference_amplitude_m_s2 > 0):
            raise ValueError(f'reference_amplitude_m_s2: must be a finite number > 0 m/s^2, '
                             f'got {reference_amplitude_m_s2!r}')
        self.looks, self.names = looks, tuple(names)
        self.n = len(looks)
        self.odom_frame_id, self.third_key = odom_frame_id, third_key
        self.reference_amplitude_m_s2 = float(reference_amplitude_m_s2)
        self.trails = Trails(self.n, trail_points)
        self.latest: Snapshot | None = None
        self._goals: dict[int, tuple[float, float]] = {}
        self._ellipse_centre: tuple[float, float] | None = None
        self.ellipse_radius_m = max(x.rest_length_m for x in looks)

    def update(self, snap: Snapshot) -> None:
        """Make ``snap`` the latest state and add it to the trails; ``ValueError`` (nothing
        changed) if its arrays do not have one row per robot."""
        for field, width in (('poses', 3), ('sphere1', 2), ('sphere2', 2)):
            shape = np.shape(getattr(snap, field))
            if shape != (self.n, width):
                raise ValueError(f'snapshot {field}: expected shape ({self.n}, {width}), got '
                                 f'{shape}')
        if np.shape(snap.speeds) != (self.n,):
            raise ValueError(f'snapshot speeds: expected shape ({self.n},), got '
                             f'{np.shape(snap.speeds)}')
        if self.latest is not None and snap.stamp_ns < self.latest.stamp_ns:
            self.trails.clear()         # the clock went back: a new run
        if self._ellipse_centre is None:
            # Below the robots where they start, clear of them; fixed, so that it stays put.
            c = snap.poses[:, :2].mean(axis=0)
            self._ellipse_centre = (float(c[0]), float(c[1]) - 2.0 * self.ellipse_radius_m)
        self.latest = snap
        self.trails.add(snap.poses[:, :2])

    def set_goal(self, i: int, x_m: float, y_m: float) -> None:
        """Robot ``i``'s goal point [m, odom]; ``ValueError`` (nothing changed) for a robot
        index out of range or a non-finite position."""
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < self.n:
            raise ValueError(f'robot index must be in [0, {self.n - 1}], got {i!r}')
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise ValueError(f'goal of {self.names[i]}: position must be finite, got '
                             f'({x_m!r}, {y_m!r})')
        goals = dict(self._goals)       # replaced whole: readers in another thread see
        goals[i] = (float(x_m), float(y_m))    # the old set or the new one
        self._goals = goals

    def clear_goal(self, i: int) -> None:
        goals = dict(self._goals)
        goals.pop(i, None)
        self._goals = goals

    @property
    def goals(self) -> Mapping[int, tuple[float, float]]:
        """Robot index -> goal point ``(x_m, y_m)``, for the robots that have one."""
        return self._goals

    @property
    def ellipse_centre(self) -> tuple[float, float]:
        return self._ellipse_centre or (0.0, 0.0)

    def ellipse(self, points: int = 65) -> tuple[np.ndarray, np.ndarray]:
        """The forcing's ellipse and its reference circle (the reference amplitude), each
        shape ``(points, 2)`` [m]; both of radius :attr:`ellipse_radius_m` at the reference
        amplitude."""
        a, b, _ = self.latest.forcing if self.latest is not None else (0.0, 0.0, 0.0)
        scale = self.ellipse_radius_m / self.reference_amplitude_m_s2
        ref = self.reference_amplitude_m_s2
        return (forcing_ellipse(a, b, scale, self.ellipse_centre, points),
                forcing_ellipse(ref, ref, scale, self.ellipse_centre, points))

    def forcing_text(self) -> str:
        """``a = .. m/s^2, b = .. m/s^2, stiffness = .. N/m`` of the latest forcing."""
        if self.latest is None:
            return 'no state yet'
        a, b, third = self.latest.forcing
        unit = 'N/m' if self.third_key == 'stiffness_n_m' else 'm'
        return (f'a = {a:.4g} m/s^2, b = {b:.4g} m/s^2, {THIRD_KEYS[self.third_key]} = '
                f'{third:.4g} {unit}')

    def series(self) -> dict:
        """The numbers a plot panel shows, JSON-ready: time, forcing and, per robot, position,
        heading and speed (keys with units)."""
        s = self.latest
        if s is None:
            return {}
        a, b, third = s.forcing
        return {
            'timestamp': {'sec': s.stamp_ns // 1_000_000_000,
                          'nsec': s.stamp_ns % 1_000_000_000},
            'time_s': s.stamp_ns / 1e9, 'a_m_s2': float(a), 'b_m_s2': float(b),
            self.third_key: float(third),
            'robots': [{'name': name, 'x_m': float(p[0]), 'y_m': float(p[1]),
                        'heading_rad': float(p[2]), 'speed_m_s': float(v)}
                       for name, p, v in zip(self.names, s.poses, s.speeds)]}
