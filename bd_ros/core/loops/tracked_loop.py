"""The heading controller closed on a tracked pose, in-process: plant, tracker, controller.

What the dynamics node (``tracked_pose``) and the heading controller node
(``pose_source: tracked_pose``) do over DDS, without it: the
:class:`~bd_ros.core.world.simulator.Simulator` advances frame by frame, the
:class:`~bd_ros.core.world.tracker.PoseTracker` captures each frame, which reaches the
:class:`~bd_ros.core.control.controller.HeadingController` after the latency (lost frames
never), and the controller commands the forcing every ``control_every`` frames.
Used by tests and benchmarks of the controller under noise.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from ..control.controller import ControlOutput, HeadingController
from ..world.simulator import Simulator
from ..world.tracker import PoseTracker

__all__ = ['run_tracked_loop']


def run_tracked_loop(controller: HeadingController, sim: Simulator, tracker: PoseTracker,
                     duration_s: float, control_every: int = 3,
                     on_update: Callable[[float, ControlOutput], None] | None = None
                     ) -> np.ndarray:
    """Run the loop for ``duration_s``; return the true path, rows ``(t_s, x_m, y_m,
    heading_rad)`` at every frame. ``on_update(t_s, output)`` sees each control update."""
    s = tracker.settings
    frame_s = 1.0 / s.rate_hz
    pending: list = []
    path = []
    t0 = sim.time_s
    for k in range(1, int(round(duration_s / frame_s)) + 1):
        sim.advance(t0 + k * frame_s - sim.time_s)
        t = sim.time_s
        frame = tracker.capture(k, [sim.pose])
        if frame.seen[0]:
            pending.append((t, frame.poses[0]))
        while pending and pending[0][0] + s.latency_s <= t + 1e-9:
            tc, pose = pending.pop(0)
            controller.add_pose(tc, *pose)
        if k % control_every == 0:
            out = controller.update(t)
            if on_update is not None:
                on_update(t, out)
            if out.forcing is not None:
                sim.set_forcing(*out.forcing)
        path.append((t, *sim.pose))
    return np.array(path)
