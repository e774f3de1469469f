"""The live view's scene drawn to PNG with matplotlib: what the Foxglove 3D panel shows, seen
from above (``docs/view.md``).

Drawn from the same :class:`~bd_ros.view.scene.SceneState` the server publishes: each robot's
spheres (to scale) and spring, its trail, its goal, the forcing ellipse inside its reference
circle, and a panel of the series a Plot panel shows (heading and speed against time), when
given.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from bd_ros.view.scene import SceneState, robot_colour

__all__ = ['draw_scene']


def draw_scene(state: SceneState, path: str, series: Sequence[dict] = (),
               title: str = 'bd_ros live view') -> str:
    """Write the scene ``state`` (and, if given, the plot of ``series``: the
    :meth:`~bd_ros.view.scene.SceneState.series` of successive frames) to the PNG ``path``;
    return ``path``. ``ValueError`` if the state has no snapshot yet."""
    if state.latest is None:
        raise ValueError('the scene has no state yet: feed it a snapshot first')
    from bd_ros.extras import require
    matplotlib = require('matplotlib', 'plots', 'the view\'s picture')
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    snap = state.latest
    um = 1e6        # drawn in micrometres: the robots' own scale
    fig = plt.figure(figsize=(11, 5.2) if series else (6.5, 5.2), dpi=110)
    ax = fig.add_subplot(1, 2, 1) if series else fig.add_subplot(1, 1, 1)
    ax.set_facecolor('#20242b')
    trails = state.trails.points
    for i, look in enumerate(state.looks):
        colour = robot_colour(i)
        pale = tuple(0.5 + c / 2 for c in colour)
        if len(trails):
            ax.plot(trails[:, i, 0] * um, trails[:, i, 1] * um, color=colour, lw=1.2)
        s1, s2 = snap.sphere1[i] * um, snap.sphere2[i] * um
        ax.plot([s2[0], s1[0]], [s2[1], s1[1]], color='#d9d9d9', lw=1.5, zorder=3)
        ax.add_patch(Circle(tuple(s1), look.radius1_m * um, color=colour, zorder=4))
        ax.add_patch(Circle(tuple(s2), look.radius2_m * um, color=pale, zorder=4))
        ax.annotate(look.name, tuple(s1), xytext=(6, 6), textcoords='offset points',
                    color=colour, fontsize=9, zorder=5)
    for i, (gx, gy) in state.goals.items():
        ax.plot([gx * um], [gy * um], marker='x', ms=10, mew=2, color=robot_colour(i),
                zorder=5)
    ellipse, circle = state.ellipse()
    ax.plot(circle[:, 0] * um, circle[:, 1] * um, color='#999999', lw=0.8)
    ax.plot(ellipse[:, 0] * um, ellipse[:, 1] * um, color='#d9d9d9', lw=1.5)
    cx, cy = state.ellipse_centre
    ax.text(cx * um, (cy + 1.15 * state.ellipse_radius_m) * um,
            'forcing g(t): ' + state.forcing_text(), color='#d9d9d9', ha='center',
            va='bottom', fontsize=8)
    ax.set_aspect('equal')
    ax.margins(0.08)
    ax.set_xlabel(f'x in {state.odom_frame_id} [um]')
    ax.set_ylabel(f'y in {state.odom_frame_id} [um]')
    ax.set_title(f'{title}: 3D panel from above, t = {snap.stamp_ns / 1e9:.1f} s',
                 fontsize=10)
    if series:
        _plot_series(fig, state, series)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _plot_series(fig, state: SceneState, series: Sequence[dict]) -> None:
    """The Plot panel's view: heading [deg] and speed [um/s] of each robot against time."""
    t = np.array([s['time_s'] for s in series])
    t = t - t[0]
    head = fig.add_subplot(2, 2, 2)
    speed = fig.add_subplot(2, 2, 4, sharex=head)
    for i, name in enumerate(state.names):
        h = np.unwrap([s['robots'][i]['heading_rad'] for s in series])
        v = np.array([s['robots'][i]['speed_m_s'] for s in series])
        head.plot(t, np.degrees(h), color=robot_colour(i), label=name)
        speed.plot(t, v * 1e6, color=robot_colour(i), label=name)
    head.set_ylabel('heading_rad [deg]')
    speed.set_ylabel('speed_m_s [um/s]')
    speed.set_xlabel('time [s]')
    head.set_title('Plot panel: /state.robots[:].heading_rad, .speed_m_s', fontsize=10)
    head.legend(fontsize=8, loc='best')
    for ax in (head, speed):
        ax.grid(alpha=0.3)


def run_and_draw(values, duration_s: float, path: str, frames: int = 150,
                 goals: dict[int, tuple[float, float]] | None = None) -> str:
    """Simulate the dynamics-node parameters ``values`` (the node's simulator, from its
    initial state) for ``duration_s`` simulated seconds, feeding a scene ``frames`` times as the
    view would, and draw it to ``path`` with its series."""
    from bd_ros.core.world.build import make_simulator, third_name
    from bd_ros.view.scene import looks_of, snapshot_of
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f'duration_s: must be > 0 s, got {duration_s!r}')
    sim = make_simulator(values)
    state = SceneState(looks_of(sim, ('robot',), values['base_frame_id']),
                       values['odom_frame_id'], third_name(values),
                       values['max_amplitude_m_s2'])
    for i, (x, y) in (goals or {}).items():
        state.set_goal(i, x, y)
    series = []
    dt = duration_s / frames
    for k in range(frames + 1):
        if k:
            sim.advance(dt)
        state.update(snapshot_of(sim, int(round(k * dt * 1e9))))
        series.append(state.series())
    return draw_scene(state, path, series)


def main(argv=None) -> int:
    """``python -m bd_ros.view.picture --config F --duration S --out PNG``: the picture of
    ``docs/view.md``."""
    from bd_ros import config
    from bd_ros.common import ArgumentParser
    p = ArgumentParser(prog='python -m bd_ros.view.picture',
                       description='Draw the live view\'s scene of a simulated run to PNG.')
    p.add_argument('--config', help='parameter YAML (section dynamics_node)')
    p.add_argument('--duration', type=float, default=300.0, help='simulated seconds')
    p.add_argument('--goal', nargs=3, action='append', default=[],
                   metavar=('ROBOT', 'X_M', 'Y_M'), help='draw a goal point of robot ROBOT')
    p.add_argument('--out', default='view.png', help='PNG to write')
    args = p.parse_args(argv)
    values = (config.load_params_file(args.config) if args.config
              else config.defaults(config.DYNAMICS_PARAMS))
    names = list(values['robots']) or ['robot']
    goals = {}
    for name, x, y in args.goal:
        if name not in names:
            p.error(f'--goal: no robot {name!r} (robots: {", ".join(names)})')
        goals[names.index(name)] = (float(x), float(y))
    print(run_and_draw(values, args.duration, args.out, goals=goals))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
