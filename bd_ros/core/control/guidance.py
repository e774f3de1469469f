"""Line-of-sight guidance of the heading controller: the course to steer for a course or a
goal point.

Once the heading is on the goal's, a track is laid along the goal's course and the controller
steers the course that points a lookahead ahead on it, less a cross flow an observer
estimates; a goal point whose bearing is near a degenerate course is reached by tacking
(docs/model.md, sec. 7; docs/noise.md, sec. 6). :class:`LineOfSightGuidance` is a part of
:class:`~bd_ros.core.control.controller.HeadingController`: it reads the controller's goal,
filtered position (``_position``), steering, gain (``_gain``), heading tolerance, feedback
switch, control period and last measurements (``_rate_prev``, ``_guidance_dt``,
``_heading_err_prev``, ``_solution``), and keeps the guidance's own state (the track, the
observer, the tack), reset by :meth:`_reset_guidance`.
"""
from __future__ import annotations

import math

import numpy as np

from ..model.angles import wrap_angle

__all__ = ['LineOfSightGuidance']


class LineOfSightGuidance:
    """The guidance part of the heading controller (see the module's docstring)."""

    #: Line-of-sight guidance (course and goal-point goals; docs/noise.md, sec. 6): lookahead
    #: time and the cross-flow observer's time constant in units of 1/k (the cross-track loop
    #: is critically damped at a lookahead of 4/k), and the heading error (rad) within which
    #: the track is laid and the flow estimated.
    LOS_LOOKAHEAD_TAU = 4.0
    LOS_OBSERVER_TAU = 4.0
    LOS_ALIGN_RAD = math.radians(5.0)
    #: No guidance while the updates come more than this many times the configured control
    #: period apart (a simulation faster than the controller: see control_period_s).
    LOS_SLOW_UPDATES = 10.0
    #: Courses tabulated across a sector for the guidance's inversion (_lateral_branch), and
    #: on either side of the track's course the table ends where the cross-track speed grows
    #: at less than this fraction of its rate at the track's course (0: where it stops
    #: growing).
    LOS_TABLE_POINTS = 91
    LOS_MIN_SLOPE = 0.0
    #: Largest cross flow the guidance's estimate may take, as the course offset (rad) that
    #: cancels it: up to half the speed (asin 0.5), a background flow or a bias of the model.
    DRIFT_OFFSET_MAX_RAD = math.asin(0.5)
    #: Goal pose: a goal whose bearing is this close to a degenerate course is reached by
    #: tacking (see _pose_course).
    NO_GO_RAD = math.radians(5.0)


    def _reset_guidance(self):
        self._tack: tuple[float, int] | None = None   # goal pose: (degenerate course, side)
        # Line-of-sight guidance: the track (origin x, y, course, the steering solution of
        # that course, and its _lateral_branch), the integral, the last cross-track error.
        self._track: tuple | None = None
        self._offset = 0.0          # cross-flow estimate: cross-track velocity to cancel [m/s]
        self._e_hat = 0.0           # the observer's cross-track error [m]
        self._flow = (0.0, 0.0)     # flow estimate of a previous track of the goal [m/s]
        self._cross_track: float | None = None

    def _guided_course(self, phi: float | None) -> float:
        """The course to steer for a course or goal-pose goal: line-of-sight guidance along
        the track once it is laid, else the goal course, or straight at (or tacking to) the
        goal pose (docs/model.md, sec. 7; docs/noise.md, sec. 6)."""
        self._cross_track = None
        px, py, _ = self._position
        if self.goal_kind == 'course':
            c_line = self.goal_value
        else:
            gx, gy = self.goal_value
            if self._track is not None:
                c_line = self._track[2]
                if ((gx - px) * math.cos(c_line) + (gy - py) * math.sin(c_line)) <= 0.0:
                    # Passed the goal without arriving: aim again (keeping the flow).
                    self._flow = (-math.sin(c_line) * self._offset,
                                  math.cos(c_line) * self._offset)
                    self._track = None
            if self._track is None:
                c_line = self._pose_course(math.atan2(gy - py, gx - px), phi)
                if self._tack is not None:
                    return c_line
        if self._track is None:
            if not self.feedback or phi is None:
                return c_line
            line = self.steering.for_course(c_line, phi)
            if (not line.feasible or line.travel_side == 0 or line.speed_m_s <= 0
                    or not self._updates_keep_up()):
                # A course the forcing cannot give (degenerate) is steered as the nearest one
                # the inversion offers; with updates far sparser than configured the course
                # is left to the heading loop.
                return c_line
            flow = -math.sin(c_line) * self._flow[0] + math.cos(c_line) * self._flow[1]
            rate = self._rate_prev
            # Lay the track once the heading is on it (within the heading tolerance, at most
            # LOS_ALIGN_RAD) and no longer turning faster than the loop would for that error.
            align = min(self.LOS_ALIGN_RAD, max(self.heading_tol, 1e-3))
            if (abs(wrap_angle(phi - line.heading_rad)) > align
                    or rate is None or abs(rate) > self._gain(line) * align):
                # Meanwhile steer off the line's course against the flow known so far.
                return wrap_angle(c_line - math.asin(min(max(flow / line.speed_m_s, -0.5),
                                                         0.5)))
            self._track = (px, py, c_line, line, *self._lateral_branch(c_line, phi))
            self._e_hat, self._offset = 0.0, flow
        ox, oy, c_line, line, rel, lat = self._track
        k = self._gain(line)
        if k <= 0 or not self._updates_keep_up():
            self._track = None
            return c_line
        v = line.speed_m_s
        delta = v * self.LOS_LOOKAHEAD_TAU / k
        e = -math.sin(c_line) * (px - ox) + math.cos(c_line) * (py - oy)
        self._cross_track = e
        # Cross-flow observer: the cross-track error predicted from the robot's own travel
        # (the measured heading, the commanded state's speed) plus the flow estimate, both
        # corrected by the measured error (double pole at the rate 1/LOS_OBSERVER_TAU k).
        # The estimate is everything the model does not predict: a background flow across
        # the track and any bias of the model; saturation does not wind it up.
        prev, dt = self._solution, self._guidance_dt
        if dt > 0 and prev is not None and prev.speed_m_s > 0 and phi is not None:
            own = prev.speed_m_s * math.sin(phi + prev.course_rad - prev.heading_rad - c_line)
            w_o = k / self.LOS_OBSERVER_TAU
            r = e - self._e_hat
            self._e_hat += (own + self._offset + 2.0 * w_o * r) * dt
            he = self._heading_err_prev
            if he is not None and abs(he) <= self.LOS_ALIGN_RAD:
                lim = v * math.sin(self.DRIFT_OFFSET_MAX_RAD)
                self._offset = min(max(self._offset + w_o * w_o * r * dt, -lim), lim)
        # Cross-track velocity wanted of the robot's own motion: line of sight to a point
        # delta ahead on the track, less the flow estimate.
        u = e / delta
        w = -v * u / math.sqrt(1.0 + u * u) - self._offset
        return wrap_angle(c_line + float(np.interp(w, lat, rel)))

    def _updates_keep_up(self) -> bool:
        """Whether the updates come at about the configured period (see LOS_SLOW_UPDATES)."""
        return self.control_period_s <= self.LOS_SLOW_UPDATES * self.dt

    def _lateral_branch(self, c_line: float, phi: float) -> tuple[np.ndarray, np.ndarray]:
        """The courses (relative to ``c_line``) the guidance may steer and the cross-track
        speed each gives, ``speed(c) sin(c - c_line)`` from the steering, increasing: within
        the sector of ``c_line`` (across a degenerate course the heading would jump by half a
        turn) and on either side only as far as the cross-track speed still grows (beyond,
        turning further would slow the robot more than it turns the travel)."""
        step = self.steering.degenerate_step_rad
        m = self.steering.bounds.margin_rad + 1e-6
        base = step * math.floor(c_line / step)
        rel = np.union1d(np.linspace(base + m, base + step - m, self.LOS_TABLE_POINTS)
                         - c_line, [0.0])
        lat = np.array([self.steering.for_course(c_line + r, phi).speed_m_s * math.sin(r)
                        for r in rel])
        i0 = int(np.searchsorted(rel, 0.0))
        slope = np.diff(lat) / np.diff(rel)
        s_min = self.LOS_MIN_SLOPE * slope[min(i0, len(slope) - 1)]
        hi = i0
        while hi + 1 < len(rel) and slope[hi] > s_min:
            hi += 1
        lo = i0
        while lo > 0 and slope[lo - 1] > s_min:
            lo -= 1
        return rel[lo:hi + 1], lat[lo:hi + 1]

    def _pose_course(self, bearing: float, phi: float | None) -> float:
        """The course to steer for a goal pose at ``bearing`` from the robot: straight at
        it, or tacking when the bearing is within NO_GO_RAD of a degenerate course (a multiple
        of pi/4, pi/2 for the rod; docs/model.md, sec. 7)."""
        step = self.steering.degenerate_step_rad
        if self._tack is not None:
            line, side = self._tack
            off = side * wrap_angle(bearing - line)
            if -0.5 * step <= off <= self.NO_GO_RAD:
                return wrap_angle(line + side * 0.5 * step)
            self._tack = None
        line = step * round(bearing / step)
        if abs(wrap_angle(bearing - line)) >= self.NO_GO_RAD:
            return bearing
        options = (1, -1)
        if phi is not None:
            options = sorted(options, key=lambda sd: (round(abs(wrap_angle(
                self.steering.heading_for_course(line + sd * 0.5 * step) - phi)), 9),
                abs(wrap_angle(line + sd * 0.5 * step - bearing))))
        self._tack = (line, options[0])
        return wrap_angle(line + options[0] * 0.5 * step)
