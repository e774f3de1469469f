"""The scene of an environment drawn to an RGB array (matplotlib's Agg canvas, no window).

Each robot is drawn as a dumbbell glyph at its pose: the axis from sphere 2 to sphere 1 along
the heading, the spheres' radii in the build's ratio, the glyph's size a fixed fraction of the
view (a real robot, 1.5 mm long, would hide the micrometre paths), with its trail and its goal
point (a cross) or, for a course goal, an arrow along the course.
"""
from __future__ import annotations

import numpy as np

__all__ = ['draw_scene']

#: Glyph length as a fraction of the view's width.
_GLYPH_FRACTION = 0.08
#: Colours of the robots, cycled.
_COLOURS = ('tab:blue', 'tab:orange', 'tab:green', 'tab:red', 'tab:purple', 'tab:brown')


def draw_scene(trails: np.ndarray, poses: np.ndarray, radii_m: np.ndarray,
               goals_m: np.ndarray | None = None, course_rad: float | None = None,
               time_s: float = 0.0, size_px: tuple[int, int] = (480, 480)) -> np.ndarray:
    """Draw the scene; return an array of shape ``(height, width, 3)``, dtype uint8.

    Parameters
    ----------
    trails : ndarray, shape (k, n, 2)
        Positions [m] of the ``n`` robots at ``k`` instants (the last is the current one).
    poses : ndarray, shape (n, 3)
        Current ``(x_m, y_m, heading_rad)``.
    radii_m : ndarray, shape (n, 2)
        Each robot's sphere radii ``(R1, R2)`` (only their ratio is drawn).
    goals_m : ndarray, shape (n, 2), optional
        Goal points.
    course_rad : float, optional
        A course goal, drawn as an arrow from the first robot's start.
    time_s : float
        Simulated time, shown in the title.
    size_px : (width, height)
    """
    from bd_ros.extras import require
    require('matplotlib', 'gym', 'render_mode rgb_array')
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    width, height = size_px
    dpi = 80
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.12, 0.1, 0.84, 0.8))
    um = 1e6
    pts = [trails.reshape(-1, 2)]
    if goals_m is not None:
        pts.append(goals_m)
    pts = np.concatenate(pts) * um
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = max(float(np.max(hi - lo)), 10.0) * 1.2
    mid = 0.5 * (lo + hi)
    ax.set_xlim(mid[0] - span / 2, mid[0] + span / 2)
    ax.set_ylim(mid[1] - span / 2, mid[1] + span / 2)
    ax.set_aspect('equal')
    glyph = _GLYPH_FRACTION * span
    for i in range(poses.shape[0]):
        colour = _COLOURS[i % len(_COLOURS)]
        ax.plot(trails[:, i, 0] * um, trails[:, i, 1] * um, color=colour, lw=1)
        x, y, h = poses[i, 0] * um, poses[i, 1] * um, poses[i, 2]
        r1, r2 = radii_m[i]
        n = np.array([np.cos(h), np.sin(h)])
        # Sphere 1 at R2/(R1+R2) of the length ahead of the centre of reaction (physics.md
        # sec. 1), sphere 2 behind it.
        p1 = np.array([x, y]) + glyph * r2 / (r1 + r2) * n
        p2 = np.array([x, y]) - glyph * r1 / (r1 + r2) * n
        ax.plot([p1[0], p2[0]], [p1[1], p2[1]], color='k', lw=1)
        scale = 0.3 * glyph / (r1 + r2)
        ax.add_patch(Circle(tuple(p1), r1 * scale, color=colour))
        ax.add_patch(Circle(tuple(p2), r2 * scale, color=colour, alpha=0.5))
        if goals_m is not None:
            ax.plot(goals_m[i, 0] * um, goals_m[i, 1] * um, 'x', color=colour, ms=10, mew=2)
    if course_rad is not None:
        x0, y0 = trails[0, 0] * um
        ax.annotate('', xy=(x0 + 0.4 * span * np.cos(course_rad),
                            y0 + 0.4 * span * np.sin(course_rad)), xytext=(x0, y0),
                    arrowprops=dict(arrowstyle='->', color='0.4', lw=1.5, ls='--'))
    ax.set_xlabel('x [um]')
    ax.set_ylabel('y [um]')
    ax.set_title(f't = {time_s:.1f} s')
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
