"""The cell controller's closed loop in one process: plans sent as schedules, executed exactly.

:class:`ScheduleLoop` is what ``cell_controller_node`` and ``dynamics_node`` do together in
lockstep, without ROS: the planner
(:class:`~bd_ros.core.control.ensemble.EnsemblePlanner`) is handed the robots' poses, its next
``horizon_s`` seconds become one forcing schedule (:mod:`bd_ros.core.world.schedule`, by the
node's rule :func:`.cell_controller.next_schedule`), the dynamics node's tick
(:class:`~bd_ros.core.world.ticker.DynamicsTicker`) executes it to its end, and the poses there,
as the node publishes them (:func:`as_published`), are the next update's. The planner's clock
is the simulated time the schedules have run.

So a lockstep run of the nodes and this loop, from the same configuration, goals and seeds,
end at the same positions (noise-free: to rounding), at any real-time factor.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ..control.ensemble import EnsemblePlanner
from ..model.angles import yaw_from_quaternion
from ..world.proximity import closest_pair
from ..world.ticker import DynamicsTicker
from .cell_controller import DONE_MODES, next_schedule

__all__ = ['LoopResult', 'ScheduleLoop', 'as_published']

_NS = 1_000_000_000


@dataclass
class LoopResult:
    """How a :meth:`ScheduleLoop.run` ended."""

    poses: np.ndarray               #: (N, 3) final poses (x_m, y_m, heading_rad)
    status: dict[str, Any]          #: the planner's last status
    time_s: float                   #: simulated time from the first update to the end
    updates: int                    #: planner updates (one per schedule)
    planning_wall_s: list[float] = field(default_factory=list)   #: wall time of each update
    closest_approach_m: float = math.inf    #: least distance of any two robots at any update
    #: Simulated time [s] of each update and the poses it was made from ((N, 3) each).
    times_s: list[float] = field(default_factory=list)
    history: list[np.ndarray] = field(default_factory=list)

    @property
    def reached(self) -> bool:
        return self.status.get('mode') == 'reached'


class ScheduleLoop:
    """The planner's schedules executed by the dynamics node's tick.

    Parameters
    ----------
    dynamics_values : mapping
        The dynamics node's parameter set of a cell (``robots`` and the nested builds, as
        ``bd_ros.config.load_params_file`` gives it).
    planner : EnsemblePlanner
        The controller's planner (its own model of the robots).
    horizon_s : float
        Simulated seconds of the plan sent as one schedule.
    retry_s : float
        Zero forcing sent when an update found no plan (the controller's control period).
    """

    def __init__(self, dynamics_values: Mapping[str, Any], planner: EnsemblePlanner,
                 horizon_s: float, retry_s: float):
        if not horizon_s > 0 or not retry_s > 0:
            raise ValueError(f'horizon_s and retry_s must be positive, got {horizon_s!r}, '
                             f'{retry_s!r}')
        # The loop is lockstep's: the ticker integrates on lockstep's grid (ticker rule 6),
        # as the dynamics node does in lockstep.
        self.ticker = DynamicsTicker({**dynamics_values, 'lockstep': True,
                                      'publish_clock': True})
        if not self.ticker.is_cell:
            raise ValueError('the dynamics parameters describe one robot: a ScheduleLoop '
                             'needs a cell (robots)')
        self.planner = planner
        self.horizon_s, self.retry_s = float(horizon_s), float(retry_s)
        self._t_ns = _NS           # node-clock time (a tick needs a positive clock)
        self.ticker.tick(self._t_ns)

    def run(self, goals: Sequence[Sequence[float] | None], t_max_s: float) -> LoopResult:
        """Update, send, execute until the planner stops commanding or ``t_max_s`` simulated
        seconds have passed."""
        t0, plan_t = self._t_ns, 0.0
        walls: list[float] = []
        closest = math.inf
        times, history = [], []
        while True:
            poses = as_published(self.ticker.sim.poses)
            pair = closest_pair(poses[:, :2])
            closest = min(closest, pair[2] if pair else math.inf)
            elapsed = (self._t_ns - t0) / _NS
            times.append(elapsed)
            history.append(poses)
            wall0 = time.perf_counter()
            cmd = self.planner.update(plan_t, poses, goals)
            walls.append(time.perf_counter() - wall0)
            if cmd.status['mode'] in DONE_MODES or elapsed >= t_max_s:
                return LoopResult(np.array(poses), cmd.status, elapsed, len(walls), walls,
                                  closest, times, history)
            schedule = next_schedule(self.planner, cmd, self.horizon_s, self.retry_s)
            self.ticker.command_schedule(schedule, self._t_ns)
            self._t_ns += schedule.duration_ns
            self.ticker.tick(self._t_ns)
            plan_t += schedule.duration_ns / _NS


def as_published(poses: np.ndarray) -> np.ndarray:
    """Poses as a controller node reads them from the cell's ``poses``: positions exact
    (float64), headings through the orientation quaternion. The planner's refinement
    turns a last-bit change of its input into a visible change of its plan, so the loop sees
    what the node sees."""
    out = np.array(poses, float)
    # The cell's PoseArray fills its quaternions with numpy over all robots.
    half = 0.5 * out[:, 2]
    out[:, 2] = [yaw_from_quaternion(0.0, 0.0, z, w)
                 for z, w in zip(np.sin(half), np.cos(half))]
    return out
