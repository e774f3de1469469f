"""Benchmark: ensemble steering of N robots of distinct builds to seeded random goals, in a
physical cell.

The robots: for N up to 5, the shipped robot of config/bd_ros.yaml with the radii and springs
of :data:`BUILDS`, starting on a row 4 mm apart; for N = 10, the ten robots of
config/cell_ten.yaml (builds and starts read from the file); for N = 20, twenty robots of
distinct build over the same range of steering ratios (:func:`twenty`), four rows of five. A robot is 1.5 mm long, so the
starts are more than two lengths apart. Each seed draws the headings at random and a goal set:
each goal 0.3 to 1 mm from its start (uniform over that ring), the goals at least two lengths
(3 mm) from one another (a set that breaks this is drawn again from the same generator). The
plant is the core's averaged :class:`~bd_ros.core.world.simulator.Simulator`, one per robot,
all given the one commanded forcing; the planner is the core's
:class:`~bd_ros.core.control.ensemble.EnsemblePlanner` (the logic a cell controller node
wraps), the model exact, called every control period of simulated time. Its budget is work
(``planning_candidates``), so a run is a function of its seed.

Printed per run and per N: success (every robot within the goal tolerance), final errors,
simulated time to all goals and its ratio to the straight-line bound (the longest of the
robots' distances over their top speeds, at ``|a| = |b|`` = the amplitude bound), time with
some robot in the rotating regime, the closest approach of any two robots, and the wall time
of the planner per call (mean, p95, max) and in all per run; and the baseline: the
single-robot :class:`~bd_ros.core.control.controller.HeadingController` steering one robot at
a time to its goal through the same shared forcing (how far from their goals all robots end
up).

Run: ``python bench/bench_ensemble.py [--robots 2,3,5,10,20] [--seeds 3] [--only-seeds 1,5]
[--no-baseline] [--period 2] [--t-max 60000] [--robust]``. With ``--robust`` the plant is at
room temperature and the planner's model of every robot 10% off (radii and spring).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bd_ros.config import load_params_file, robot_from_values  # noqa: E402
from bd_ros.core.control.controller import HeadingController  # noqa: E402
from bd_ros.core.control.ensemble import EnsemblePlanner  # noqa: E402
from bd_ros.core.control.ensemble_response import CellResponse, ModelRobot  # noqa: E402
from bd_ros.core.control.steering import Steering, SteeringBounds  # noqa: E402
from bd_ros.core.model.noise import NoiseSettings  # noqa: E402
from bd_ros.core.model.params import G_SCALE  # noqa: E402
from bd_ros.core.world.build import cell_robots_from_values  # noqa: E402
from bd_ros.core.world.proximity import Proximity, closest_pair  # noqa: E402
from bd_ros.core.world.simulator import Simulator  # noqa: E402

UM = 1e-6
MM = 1e-3
BOUNDS = SteeringBounds(max_amplitude_m_s2=300.0, min_stiffness_n_m=1e-7,
                        max_stiffness_n_m=1e-4)
TOLERANCE_M = 5 * UM
#: Distinct builds for N <= 5: sphere radii [um] (mean radius kept) and stiffness_scale.
BUILDS = [(26, 14, 1.0), (24, 16, 2.0), (28, 12, 0.5), (25, 15, 1.4), (27, 13, 0.7)]
#: The ten-robot cell, for N = 10.
CELL_TEN = ROOT / 'config' / 'cell_ten.yaml'
#: Spacing of the starts for N <= 5 [m].
START_PITCH_M = 4 * MM
#: Goals lie this far from their starts [m].
GOAL_RING_M = (0.3 * MM, 1.0 * MM)
#: Least distance between two goals: two robot lengths [m].
GOAL_SPACING_M = 3 * MM
#: Goal sets drawn before giving up on the spacing.
GOAL_DRAWS = 10000
#: The robust runs (--robust): the plant at room temperature, the planner's model of every
#: robot this fraction off.
ROBUST_TEMPERATURE_K = 293.0
MODEL_ERROR = 0.1


def cell(n: int) -> tuple[list[ModelRobot], np.ndarray]:
    """The robots of an ``n``-robot bench cell and their start positions (shape ``(n, 2)``)."""
    if n == 10:
        robots = cell_robots_from_values(load_params_file(str(CELL_TEN)))
        return ([ModelRobot(r.build, r.stiffness_scale) for r in robots],
                np.array([r.initial_pose[:2] for r in robots]))
    if n == 20:
        return twenty()
    if not 1 <= n <= len(BUILDS):
        raise ValueError(f'the bench has cells of 1 to {len(BUILDS)} robots, of 10 and of 20, '
                         f'got {n}')
    base = robot_from_values(load_params_file(str(ROOT / 'config' / 'bd_ros.yaml')))
    return ([ModelRobot(dataclasses.replace(base, radius1_m=r1 * UM, radius2_m=r2 * UM), k)
             for r1, r2, k in BUILDS[:n]],
            np.array([(START_PITCH_M * i, 0.0) for i in range(n)]))


def twenty() -> tuple[list[ModelRobot], np.ndarray]:
    """Twenty robots of distinct build: the radii of config/cell_ten.yaml's robots, each
    pair used twice, and springs such that the steering ratios ``stiffness_scale / (R1 R2)``
    are evenly spaced in their logarithm over the ten-robot cell's range (about 1.11 times
    apart, where the ten are 1.25); four rows of five, 4 mm apart."""
    ten = cell_robots_from_values(load_params_file(str(CELL_TEN)))
    ratio = [r.stiffness_scale / (r.build.radius1_m * r.build.radius2_m) for r in ten]
    ratios = np.geomspace(ratio[0], ratio[-1], 20)
    robots = []
    for i, q in enumerate(ratios):
        build = ten[i % 10].build
        robots.append(ModelRobot(build, float(q * build.radius1_m * build.radius2_m)))
    starts = np.array([(START_PITCH_M * (i % 5), START_PITCH_M * (i // 5)) for i in range(20)])
    return robots, starts


def scenario(n: int, seed: int):
    """Starts ``[(x, y, heading)]`` and goals ``[(x, y)]`` of seed ``seed`` for ``n`` robots."""
    _, xy = cell(n)
    rng = np.random.default_rng(seed)
    starts = [(float(x), float(y), float(rng.uniform(-math.pi, math.pi))) for x, y in xy]
    lo, hi = GOAL_RING_M
    for _ in range(GOAL_DRAWS):
        r = np.sqrt(rng.uniform(lo ** 2, hi ** 2, n))
        ang = rng.uniform(-math.pi, math.pi, n)
        goals = xy + np.stack([r * np.cos(ang), r * np.sin(ang)], axis=-1)
        pair = closest_pair(goals)
        if pair is None or pair[2] >= GOAL_SPACING_M:
            return starts, [(float(x), float(y)) for x, y in goals]
    raise RuntimeError(f'no goal set {GOAL_SPACING_M / MM:g} mm apart in {GOAL_DRAWS} draws')


def straight_line_bound(robots, starts, goals) -> float:
    """The longest of the robots' straight-line times to their goals at their top speed
    (``|a| = |b|`` = the amplitude bound, physics.md sec. 4) [s]."""
    ab = (BOUNDS.max_amplitude_m_s2 / G_SCALE) ** 2
    speed = CellResponse(robots).speed_per_ab * ab
    dist = np.hypot(*(np.array(goals) - np.array(starts)[:, :2]).T)
    return float(np.max(dist / speed))


def plants(robots, starts, noise: NoiseSettings | None = None):
    return [Simulator(r.params, forcing=(0.0, 0.0, r.params.stiffness_n_m), pose=p,
                      noise=noise, robot_index=i)
            for i, (r, p) in enumerate(zip(robots, starts))]


def model_off(robots) -> list[ModelRobot]:
    """The planner's model in the robust runs: every robot's radii and spring 10% off,
    alternately too large and too small."""
    out = []
    for i, r in enumerate(robots):
        f = 1.0 + MODEL_ERROR if i % 2 == 0 else 1.0 - MODEL_ERROR
        p = dataclasses.replace(r.params, radius1_m=r.params.radius1_m * f,
                                radius2_m=r.params.radius2_m * f)
        out.append(ModelRobot(p, r.stiffness_scale * f))
    return out


def apply(robots, sims, forcing, dt):
    a, b, s = forcing
    for r, sim in zip(robots, sims):
        sim.set_forcing(a, b, s * r.stiffness_scale)
        sim.advance(dt)


def run_ensemble(robots, starts, goals, period, t_max, robust_seed: int | None = None):
    """The planner's run; with ``robust_seed``, at ROBUST_TEMPERATURE_K (that noise seed)
    and with the model of :func:`model_off`."""
    names = [f'r{i + 1}' for i in range(len(robots))]
    robust = robust_seed is not None
    planner = EnsemblePlanner(model_off(robots) if robust else robots, BOUNDS,
                              goal_tolerance_m=TOLERANCE_M, control_period_s=period,
                              names=names)
    sims = plants(robots, starts, NoiseSettings(ROBUST_TEMPERATURE_K, robust_seed)
                  if robust else None)
    proximity = Proximity(names)
    lengths = [r.params.rest_length_m for r in robots]
    t, rotating, walls = 0.0, 0.0, []
    while True:
        poses = np.array([s.pose for s in sims])
        proximity.update(poses, lengths, t)
        w0 = time.perf_counter()
        cmd = planner.update(t, poses, goals)
        walls.append(time.perf_counter() - w0)
        if cmd.status['mode'] not in ('planning', 'waiting') or t >= t_max:
            break
        if any(r['regime'] == 'rotating' for r in cmd.status['robots']):
            rotating += period
        apply(robots, sims, cmd.forcing, period)
        t += period
    err = np.hypot(*(poses[:, :2] - np.array(goals)).T)
    return {'ok': cmd.status['mode'] == 'reached', 'err': err, 't': t, 'rot': rotating,
            'walls': np.array(walls), 'closest': proximity.values(),
            'bound': straight_line_bound(robots, starts, goals),
            'mode': cmd.status['mode'], 'reason': cmd.status['reason'],
            'search': cmd.status['search']}


def run_baseline(robots, starts, goals, period, t_max):
    """One robot at a time with the single-robot heading controller (its exact model)."""
    sims = plants(robots, starts)
    t = 0.0
    for i, r in enumerate(robots):
        # Robot i's own spring is stiffness_scale times the cell's command.
        k = r.stiffness_scale
        own = SteeringBounds(BOUNDS.max_amplitude_m_s2, BOUNDS.min_stiffness_n_m * k,
                             BOUNDS.max_stiffness_n_m * k)
        ctl = HeadingController(Steering(r.params, own), period, goal_tolerance_m=TOLERANCE_M)
        ctl.set_goal_pose(*goals[i])
        t_end = t + t_max / len(robots)
        while t < t_end and not ctl.arrived:
            x, y, yaw = sims[i].pose
            ctl.add_pose(t, x, y, yaw)
            out = ctl.update(t)
            a, b, st = (out.forcing if out.forcing is not None
                        else (0.0, 0.0, own.min_stiffness_n_m))
            apply(robots, sims, (a, b, st / k), period)
            t += period
    err = np.hypot(*(np.array([s.pose[:2] for s in sims]) - np.array(goals)).T)
    return {'err': err, 't': t}


def robot_counts(text: str) -> list[int]:
    try:
        out = [int(v) for v in text.split(',')]
    except ValueError:
        raise argparse.ArgumentTypeError(f'a comma-separated list of robot counts, got '
                                         f'{text!r}') from None
    bad = [n for n in out if not (1 <= n <= len(BUILDS) or n in (10, 20))]
    if bad:
        raise argparse.ArgumentTypeError(f'robot counts are 1 to {len(BUILDS)}, 10 or 20, '
                                         f'got {bad[0]}')
    return out


def robot_seeds(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(',')]
    except ValueError:
        raise argparse.ArgumentTypeError(f'a comma-separated list of seeds, got '
                                         f'{text!r}') from None


def print_run(seed, r, b):
    c = r['closest']
    print(f"  seed {seed:>3}: {r['mode']:>11} t {r['t']:>7.0f} s, bound {r['bound']:>5.0f} s "
          f"(x{r['t'] / r['bound']:.1f}), err max {r['err'].max() / UM:.1f} um, closest "
          f"{c['closest_approach_m'] / MM:.2f} mm ({c['closest_approach_pair']}), planning "
          f"{r['walls'].sum():.1f} s in {len(r['walls'])} calls (max "
          f"{1e3 * r['walls'].max():.0f} ms)"
          + ('' if b is None else f"; baseline err max {b['err'].max() / UM:.0f} um"),
          flush=True)
    if not r['ok']:
        why = (f"infeasible: {r['reason']}" if r['reason']
               else f"feasible, a planner miss: {r['search']}")
        print(f"     miss: errors {np.round(r['err'] / UM, 1)} um; {why[:240]}", flush=True)


def print_summary(n, res, base):
    errs = np.concatenate([r['err'] for r in res]) / UM
    base = [b for b in base if b is not None]
    berrs = np.concatenate([b['err'] for b in base]) / UM if base else np.full(1, math.nan)
    ok = [r for r in res if r['ok']]
    walls = np.concatenate([r['walls'] for r in res])
    t_ok = np.mean([r['t'] for r in ok]) if ok else math.nan
    ratio = np.mean([r['t'] / r['bound'] for r in ok]) if ok else math.nan
    closest = min(r['closest']['closest_approach_m'] for r in res) / MM
    plan = (f'{1e3 * np.mean(walls):.1f}/{1e3 * np.percentile(walls, 95):.0f}/'
            f'{1e3 * walls.max():.0f}')
    print(f"{n:>2} {f'{len(ok)}/{len(res)}':>8} "
          f"{f'{np.median(errs):.1f}/{errs.max():.1f}':>15} {t_ok:>9.0f} {ratio:>7.1f} "
          f"{np.mean([r['rot'] for r in res]):>10.0f} {closest:>10.2f} {plan:>20} "
          f"{np.mean([r['walls'].sum() for r in res]):>10.1f} | "
          f"{f'{np.median(berrs):.0f}/{berrs.max():.0f}':>23} "
          f"{np.mean([b['t'] for b in base]) if base else math.nan:>7.0f}", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--robots', type=robot_counts, default=[2, 3, 4, 5],
                    help='robot counts, comma-separated (1 to 5; 10: config/cell_ten.yaml; 20: '
                    'its builds twice, the steering ratios spaced between theirs)')
    ap.add_argument('--seeds', type=int, default=3)
    ap.add_argument('--only-seeds', type=robot_seeds, default=None,
                    help='run only these of the seeds, comma-separated (e.g. 1,5)')
    ap.add_argument('--no-baseline', action='store_true',
                    help='skip the one-robot-at-a-time baseline')
    ap.add_argument('--period', type=float, default=2.0, help='control period [s]')
    ap.add_argument('--t-max', type=float, default=60000.0,
                    help='longest run [simulated s]')
    ap.add_argument('--robust', action='store_true',
                    help=f'the plant at {ROBUST_TEMPERATURE_K:g} K (noise seeded by the goal '
                    f'set), the planner\'s model of every robot {100 * MODEL_ERROR:g}%% off '
                    '(radii and spring, alternately too large and too small)')
    args = ap.parse_args(argv)
    print(f'goal tolerance {TOLERANCE_M / UM:g} um, control period {args.period:g} s, '
          f'|a|,|b| <= {BOUNDS.max_amplitude_m_s2:g} m/s^2, stiffness '
          f'{BOUNDS.min_stiffness_n_m:g}..{BOUNDS.max_stiffness_n_m:g} N/m, '
          f'{args.seeds} seeds per N, at most {args.t_max:g} s simulated; goals '
          f'{GOAL_RING_M[0] / MM:g} to {GOAL_RING_M[1] / MM:g} mm from the starts, '
          f'{GOAL_SPACING_M / MM:g} mm apart or more'
          + (f'; {ROBUST_TEMPERATURE_K:g} K, the model {100 * MODEL_ERROR:g}% off'
             if args.robust else '; noise-free, the model exact'), flush=True)
    rows = []
    for n in args.robots:
        robots, _ = cell(n)
        print(f'N = {n}', flush=True)
        res, base = [], []
        seeds = range(args.seeds) if args.only_seeds is None else args.only_seeds
        for seed in seeds:
            starts, goals = scenario(n, 1000 * n + seed)
            res.append(run_ensemble(robots, starts, goals, args.period, args.t_max,
                                    1000 * n + seed if args.robust else None))
            base.append(None if args.no_baseline
                        else run_baseline(robots, starts, goals, args.period, args.t_max))
            print_run(seed, res[-1], base[-1])
        rows.append((n, res, base))
    print(f"{'N':>2} {'success':>8} {'err med/max um':>15} {'t goals s':>9} {'x bound':>7} "
          f"{'rotating s':>10} {'closest mm':>10} {'plan ms mean/p95/max':>20} "
          f"{'plan s/run':>10} | {'baseline err med/max um':>23} {'t s':>7}")
    for row in rows:
        print_summary(*row)


if __name__ == '__main__':
    main()
