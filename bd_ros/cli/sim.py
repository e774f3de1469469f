"""``bd-sim``: simulate one BD-robot offline and summarise the run.

The robot comes from the same YAML the nodes read with ``--ros-args --params-file`` (section
``dynamics_node``), overridden by flags, and is built and checked exactly as the dynamics node
builds and checks it (:func:`bd_ros.config.load_params_file`,
:func:`bd_ros.core.world.build.make_simulator`, :class:`bd_ros.core.world.limits.ForcingLimits`),
so both simulate the same robot from the same initial state. ``--dimensionless`` runs the
paper's cases in its own units instead (``R1 + R2 = 2``, lengths in ``L``, time in ``1/omega``,
stiffness as ``k*``).

The run itself uses the core's long-run integrators: :func:`~bd_ros.core.model.averaged.
integrate_averaged` for the ``averaged`` and ``printed`` models and :meth:`~bd_ros.core.model.full.
FullModel.simulate` for ``full`` (which starts at rest length, as the node's does).

A configuration with ``robots`` (a fluid cell) runs every robot of the cell under the one
forcing (:mod:`bd_ros.cli.sim_cell`), with a summary per robot.

``--forcing-from LOG`` instead replays a run recorded by ``recorder_node``: the logged
``dynamics_node`` configuration, its logged ``forcing_applied`` and ``pose`` re-simulated by the
node's own tick (:mod:`bd_ros.forcing_replay`), with the largest position and heading
differences from the logged poses (rounding level, on any clock).

Exit status: 0; 2 for bad input (one line on stderr naming the problem); 1 if an integration
fails.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings
from dataclasses import asdict, dataclass
from typing import Any, Sequence

from bd_ros.cli.common import override_values, reject_flags
from bd_ros.cli.sim_case import PROG, SI_FLAGS, Case, UsageError
from bd_ros.cli.sim_text import text_compare, text_replay, text_single
from bd_ros.common import ArgumentParser, json_safe, one_line, progress_bar
from bd_ros.core.model.angles import wrap_angle
from bd_ros.core.model.params import finite_number
from bd_ros.core.world.simulator import MODELS
from bd_ros.view.cli_flags import add_view_flags

# Defaults of --dimensionless: physics.md section 5's measured case (the paper's robot).
DIMLESS_A, DIMLESS_B = 1.0, 0.4
DEFAULT_DURATION_S = 120.0                  # ~5 time constants of the default robot
DEFAULT_DURATION_DIMLESS = 2 * math.pi * 1000   # 1000 forcing periods
# Full-model runs at least this long (forcing periods, ~0.05 ms each) show progress by default.
PROGRESS_MIN_PERIODS = 10000
_MEAN_SAMPLES = 16      # samples of the last forcing period for the full model's mean heading

_EPILOG = """\
units: SI by default (lengths m, time s, forcing m/s^2, stiffness N/m). With --dimensionless the
paper's units: lengths in L (rest length), time in 1/omega (a forcing period is 2*pi), forcing
amplitudes a*, stiffness k*; the robot defaults to physics.md section 5 (R1=1.3, R2=0.7,
delta=0.01, eps=0.05, alpha=1, k*=0.2) with a=1, b=0.4.

forcing file (--forcing-file): harmonics: [{order: j, x: [re, im], y: [re, im]}, ...] meaning
g_x(t) = sum Re((re + i im) exp(i j omega t)) and likewise g_y (m/s^2, or a* with
--dimensionless); optional rod: [{order: j, value: [re, im]}] for the rod's length oscillation
(default sin(omega t)). The elliptic forcing is order 1 with x: [0, a], y: [b, 0].

heading is the axis angle phi (from sphere 2 to sphere 1, the pose's yaw); the robot travels
perpendicular to it, in the direction called course.

replay (--forcing-from LOG): the log needs /pose, /forcing_applied (the forcings the dynamics
node applied, each stamped with the time it took effect) and the dynamics node's parameters
(recorder_node records all three by default: query_nodes or run_config_file). Not in a log, so
not replayed: initialpose, the pose part of a reset, and parameter changes made during the run.
"""


def _finite(text: str) -> float:
    """A flag's value: a finite number."""
    try:
        return finite_number('value', float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'expected a finite number, got {text!r}') from None


def build_parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0].split(': ', 1)[1],
                 epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--config', metavar='F',
                    help='parameter YAML in --params-file form (section dynamics_node); '
                         'default: the parameter defaults a node uses without a file')
    ap.add_argument('--model', choices=MODELS,
                    help='averaged (corrected, physics.md sec. 3), printed (the paper\'s eq. '
                         'X-phi-final) or full (every forcing period); default: the config\'s')
    ap.add_argument('--robot', choices=('spring', 'rod'), help='robot type (default: config\'s)')
    ap.add_argument('--a', type=_finite, help='forcing amplitude a: g_x = -a sin(omega t) '
                    '[m/s^2; a* with --dimensionless]')
    ap.add_argument('--b', type=_finite, help='forcing amplitude b: g_y = b cos(omega t) '
                    '[m/s^2; b* with --dimensionless]')
    ap.add_argument('--forcing-file', metavar='F',
                    help='periodic forcing as Fourier harmonics (YAML, format below); '
                         'replaces --a/--b')
    ap.add_argument('--stiffness', type=_finite, help='spring stiffness [N/m] (SI mode)')
    ap.add_argument('--rod-amplitude', type=_finite,
                    help='rod length oscillation amplitude [m] (SI mode)')
    ap.add_argument('--heading', type=_finite, help='initial heading phi [rad]')
    ap.add_argument('--x', type=_finite, help='initial x of the centre of reaction '
                    '[m; L with --dimensionless]')
    ap.add_argument('--y', type=_finite, help='initial y [m; L with --dimensionless]')
    ap.add_argument('--duration', type=_finite,
                    help=f'simulated time: seconds in SI mode (default {DEFAULT_DURATION_S:g} '
                         f's); in units of 1/omega with --dimensionless (default '
                         f'{DEFAULT_DURATION_DIMLESS:.6g} = 1000 forcing periods)')
    dim = ap.add_argument_group('dimensionless mode (the paper\'s units)')
    dim.add_argument('--dimensionless', action='store_true',
                     help='give the robot by the paper\'s groups instead of a config file')
    dim.add_argument('--eps', type=_finite, help='oscillation amplitude eps (default 0.05; '
                     'the spring robot depends on eps*alpha only)')
    dim.add_argument('--delta', type=_finite, help='3R/(4L) (default 0.01)')
    dim.add_argument('--alpha', type=_finite, help='buoyancy group over eps (default 1)')
    dim.add_argument('--R1', type=_finite, help='radius of sphere 1 in units of the mean '
                     'radius (default 1.3; R1 + R2 = 2, the other follows if one is given)')
    dim.add_argument('--R2', type=_finite, help='radius of sphere 2 (default 0.7)')
    dim.add_argument('--k', type=_finite, help='spring stiffness k* (default 0.2)')
    noise = ap.add_argument_group('thermal noise (SI mode; docs/noise.md)')
    noise.add_argument('--temperature', type=_finite, metavar='K',
                       help='temperature of the fluid [K] (default: the config\'s '
                            'temperature_k; 0 = no noise)')
    noise.add_argument('--seed', type=int, metavar='S',
                       help='seed of the noise (default: the config\'s noise_seed)')
    noise.add_argument('--runs', type=int, metavar='N',
                       help='an ensemble of N independent runs (noise streams 0 .. N-1 of the '
                            'seed); the summary adds displacement statistics and D_t fitted '
                            'against the theory')
    sch = ap.add_argument_group('forcing schedule')
    sch.add_argument('--schedule', metavar='S',
                     help='run the config\'s robot or cell under the forcing schedule in YAML '
                          'file S (joint_names, points: time_from_start [s], positions), as the '
                          'dynamics node executes a forcing_schedule; --duration: how long past '
                          'its end (default 0)')
    sch.add_argument('--goals', metavar='G',
                     help='steer the cell of --config to the goals of YAML file G (robot name: '
                          '[x_m, y_m]) with the cell controller\'s planner, in one process, as '
                          'the two nodes do in lockstep; --duration: the most simulated time')
    sch.add_argument('--log', metavar='PATH',
                     help='with --goals: write the run as the nodes\' cell log (poses at every '
                          'tick, goals, forcing_applied, schedules, the controller\'s status, '
                          'the configuration): a bag directory, or a bare .mcap file if PATH '
                          'ends in .mcap; bd-report PATH draws it')
    rep = ap.add_argument_group('replay of a recorded run')
    rep.add_argument('--forcing-from', metavar='LOG',
                     help='re-simulate the forcing commands of a log (bag directory or .mcap '
                          'of recorder_node) with its logged dynamics_node configuration and '
                          'report the largest difference from the logged poses')
    out = ap.add_argument_group('output')
    out.add_argument('--compare', action='store_true',
                     help='run all three models on the same case and show how far apart '
                          'they are (the full model is the reference)')
    out.add_argument('--json', action='store_true', help='print a JSON summary on stdout')
    out.add_argument('--progress', choices=('auto', 'always', 'never'), default='auto',
                     help=f'progress on stderr for the full model (auto: runs of '
                          f'{PROGRESS_MIN_PERIODS} forcing periods or more)')
    view = ap.add_argument_group('live view (the extra bd_ros[view]; docs/view.md)')
    add_view_flags(view, 'the run first (stepped as the dynamics node ticks, then the summary '
                         'is printed)')
    view.add_argument('--view-speed', type=_finite, default=10.0, metavar='X',
                      help='simulated seconds the view plays per wall-clock second '
                           '(default 10)')
    return ap


# --------------------------------------------------------------------------- the case
def _load_forcing_file(path: str, robot_type: str):
    """The harmonics of a forcing file for the ``robot_type`` robot; :class:`UsageError` for
    a bad file, or one with a section that robot does not use."""
    from bd_ros.config import read_yaml
    from bd_ros.core.model.forcing import Forcing
    try:
        doc = read_yaml(path)
    except ValueError as exc:
        raise UsageError(f'forcing file: {exc}') from None
    if robot_type != 'rod' and isinstance(doc, dict) and doc.get('rod') is not None:
        raise UsageError(f'{path}: section rod: is the rod robot\'s length oscillation, which '
                         f'the {robot_type} robot does not have: pass --robot rod to simulate '
                         f'the rod robot, or remove the section')
    try:
        return Forcing.from_dict(doc)
    except ValueError as exc:
        raise UsageError(f'{path}: {exc}') from None


def _si_case(args) -> Case:
    from bd_ros import config
    from bd_ros.core.model.noise import noise_step_problem
    from bd_ros.core.world.build import initial_forcing, make_simulator, noise_from_values
    from bd_ros.core.world.limits import ForcingLimits, InputError

    reject_flags(args, ('eps', 'delta', 'alpha', 'R1', 'R2', 'k'),
                 '{flag} is a dimensionless group: use it with --dimensionless', UsageError)
    if args.config:
        try:
            values = config.load_params_file(args.config, 'dynamics_node')
        except ValueError as exc:
            msg = str(exc)
            raise UsageError(msg if msg.startswith(args.config) or args.config in msg
                             else f'{args.config}: {msg}') from None
    else:
        values = config.defaults(config.DYNAMICS_PARAMS)
    override_values(values, args, SI_FLAGS, UsageError)
    try:
        robot = config.robot_from_values(values)
    except ValueError as exc:
        where = f'{args.config}: ' if args.config else ''
        raise UsageError(f'{where}invalid robot: {exc}') from None
    noise = noise_from_values(values)
    harmonics = (_load_forcing_file(args.forcing_file, values['robot_type'])
                 if args.forcing_file else None)
    # The dynamics node's construction: same robot, forcing command and initial pose; a
    # forcing file replaces the elliptic forcing (a, b), the third value stays the command's.
    sim = make_simulator(values)
    duration = DEFAULT_DURATION_S if args.duration is None else args.duration
    if not duration > 0:
        raise UsageError(f'--duration must be > 0 s, got {duration!r}')
    L = robot.rest_length_m
    x_m, y_m, heading = sim.pose
    notes = []
    # The node's own check of a forcing command, one value at a time (a note for each value
    # out of bounds); with a forcing file only the third value is a command.
    limits = ForcingLimits.from_values(values)
    a, b, third = initial_forcing(values)
    parts = ((0.0, 0.0, third),) if harmonics is not None else (
        (a, 0.0, 0.0), (0.0, b, 0.0), (0.0, 0.0, third))
    for command in parts:
        try:
            limits.check(*command)
        except InputError as exc:
            notes.append(f'the dynamics node would refuse this forcing: {exc}')
    problem = noise_step_problem(robot, values['model'], noise)
    if problem:
        notes.append(problem)
    return Case(mode='si', model=values['model'], p=sim.params,
                forcing=sim.forcing if harmonics is None else harmonics, notes=notes,
                state0=(x_m / L, y_m / L, heading), tau_end=duration * robot.omega_rad_s,
                elliptic=None if harmonics is not None else (values['forcing_a_m_s2'],
                                                             values['forcing_b_m_s2']),
                robot=robot, config=args.config, length_scale=L, omega=robot.omega_rad_s,
                noise=noise)


def _dimensionless_case(args) -> Case:
    from bd_ros.core.model.forcing import Forcing
    from bd_ros.core.model.params import Dimensionless

    reject_flags(args, ('config',), '{flag} describes an SI robot: it cannot be combined with '
                 '--dimensionless (give --eps --delta --alpha --R1 --R2 --k)', UsageError)
    reject_flags(args, ('stiffness',), '{flag} is in N/m: with --dimensionless give k* with --k',
                 UsageError)
    reject_flags(args, ('temperature', 'seed', 'runs'), '{flag} needs an SI robot: the thermal '
                 'noise is not available with --dimensionless', UsageError)
    reject_flags(args, ('rod_amplitude',), '{flag} is in m: with --dimensionless the rod '
                 'amplitude is --eps', UsageError)
    kw: dict[str, Any] = {}
    for name in ('eps', 'delta', 'alpha', 'k'):
        if getattr(args, name) is not None:
            kw[name] = getattr(args, name)
    R1, R2 = args.R1, args.R2
    if R1 is not None or R2 is not None:
        kw['R1'] = 2.0 - R2 if R1 is None else R1
        kw['R2'] = 2.0 - R1 if R2 is None else R2
    if args.robot:
        kw['robot_type'] = args.robot
    p = Dimensionless(**kw)
    if args.forcing_file:
        f, elliptic = _load_forcing_file(args.forcing_file, p.robot_type), None
    else:
        a = DIMLESS_A if args.a is None else args.a
        b = DIMLESS_B if args.b is None else args.b
        f, elliptic = Forcing.elliptic(a, b), (a, b)
    duration = DEFAULT_DURATION_DIMLESS if args.duration is None else args.duration
    if not duration > 0:
        raise UsageError(f'--duration must be > 0 (units of 1/omega), got {duration!r}')
    state0 = (args.x or 0.0, args.y or 0.0, wrap_angle(args.heading or 0.0))
    return Case(mode='dimensionless', model=args.model or 'averaged', p=p, forcing=f,
                state0=state0, tau_end=duration, elliptic=elliptic)


def build_case(args) -> Case:
    if args.forcing_file and (args.a is not None or args.b is not None):
        raise UsageError('--a/--b give the elliptic forcing: they cannot be combined with '
                         '--forcing-file')
    return _dimensionless_case(args) if args.dimensionless else _si_case(args)


# --------------------------------------------------------------------------- running
class _FractionBar:
    """The full model's ``progress(fraction)`` callback on a :func:`~bd_ros.common.
    progress_bar` of 100 percent."""

    def __init__(self, label: str):
        self._bar = progress_bar(100, label, unit='%')

    def __call__(self, fraction: float) -> None:
        n = int(100 * min(max(fraction, 0.0), 1.0))
        if n > self._bar.n:
            self._bar.update(n - self._bar.n)

    def close(self) -> None:
        self._bar.close()


@dataclass
class RunResult:
    model: str
    x: float                # final state, dimensionless
    y: float
    phi_unwrapped: float    # final heading, continuous from the start
    mean_heading: float | None = None   # full model: heading averaged over the last period


def run_model(case: Case, model: str, progress: _FractionBar | None = None) -> RunResult:
    """Integrate ``model`` over the case with the core's long-run integrators."""
    import numpy as np

    from bd_ros.core.model.averaged import MeanRates, integrate_averaged
    from bd_ros.core.model.full import FullModel

    x0, y0, phi0 = case.state0
    if model == 'full':
        fm = FullModel(case.p, case.forcing)
        state0 = fm.initial_state(x0, y0, phi0)          # spring at rest length
        # 100 output times (progress is reported per chunk of them), plus 16 per period over
        # the last period for the mean heading there: the instantaneous heading carries the
        # O(eps) fast oscillation that the averaged models do not have.
        T = 2 * math.pi
        last = case.tau_end - T + T * np.arange(_MEAN_SAMPLES + 1) / _MEAN_SAMPLES
        last[-1] = case.tau_end
        t_eval = np.unique(np.concatenate([np.linspace(0.0, case.tau_end, 101)[1:],
                                           last[last > 0.0]]))
        if progress is not None:
            progress(0.0)
        Y = fm.simulate(state0, t_eval, progress=progress)
        if progress is not None:
            progress.close()
        phi_end = float(Y[-1, 2])
        mean_heading = None
        if case.tau_end >= T:
            # Trapezoid over one period: spectrally accurate for the periodic part.
            t_all = np.concatenate([[0.0], t_eval])
            phi_all = np.concatenate([[state0[2]], Y[:, 2]])
            w = phi_all[np.searchsorted(t_all, last)]
            mean_heading = float((w.sum() - 0.5 * (w[0] + w[-1])) / _MEAN_SAMPLES)
        return RunResult(model, float(Y[-1, 0]), float(Y[-1, 1]), phi_end, mean_heading)
    # integrate_averaged returns wrapped headings: sample densely enough (at most 0.5 rad of
    # turn between samples) to unwrap the total rotation exactly.
    rates = MeanRates(case.p, case.forcing, model)
    n = int(min(math.ceil(rates.rate_bound * case.tau_end / 0.5), 10_000_000)) + 2
    t, Y = integrate_averaged(case.p, case.forcing, (x0, y0, phi0), case.tau_end,
                              t_eval=np.linspace(0.0, case.tau_end, n), variant=model)
    phi = np.unwrap(Y[2])
    phi_end = float(phi0 + phi[-1] - phi[0])
    return RunResult(model, float(Y[0, -1]), float(Y[1, -1]), phi_end, phi_end)


def prediction(case: Case, model: str) -> dict[str, Any]:
    """Regime and rectilinear states the averaged model in use predicts, in the case's units."""
    from bd_ros.core.model.averaged import MeanRates, motion_regime
    variant = 'printed' if model == 'printed' else 'averaged'
    rates = MeanRates(case.p, case.forcing, variant)
    found = rates.rectilinear_states()
    states = []
    for s in found:
        vx, vy = (float(c) * case.velocity_scale for c in s.velocity)
        states.append({'heading': float(s.heading), 'stable': bool(s.stable),
                       'velocity': [vx, vy], 'course': math.atan2(vy, vx),
                       'speed': math.hypot(vx, vy),
                       'time_constant': float(s.time_constant / case.omega)})
    return {'prediction_model': variant, 'regime': motion_regime(rates, found),
            'rectilinear_states': states}


def summarise(case: Case, r: RunResult) -> dict[str, Any]:
    L, V, T = case.length_scale, case.velocity_scale, case.tau_end
    x0, y0, phi0 = case.state0
    out = {'model': r.model, 'end_time': case.end_time,
           'final': {'x': r.x * L, 'y': r.y * L, 'heading': wrap_angle(r.phi_unwrapped),
                     'mean_heading': (None if r.mean_heading is None
                                      else wrap_angle(r.mean_heading))},
           'mean_velocity': [(r.x - x0) / T * V, (r.y - y0) / T * V],
           'mean_rotation_rate': (r.phi_unwrapped - phi0) / T * case.omega}
    out['mean_speed'] = math.hypot(*out['mean_velocity'])
    out.update(prediction(case, r.model))
    return out


def describe(case: Case) -> dict[str, Any]:
    """What was simulated: units, robot, forcing, start (shared by single runs and --compare)."""
    p = case.p
    groups = {'robot_type': p.robot_type, 'R1': p.R1, 'R2': p.R2, 'delta': p.delta,
              'eps': p.eps, 'alpha': p.alpha, 'k': p.k, 'm': p.m, 'K': p.K,
              'gamma': p.gamma, 'mu': p.mu}
    robot: dict[str, Any] = {'groups': groups}
    if case.robot is not None:
        robot = {**asdict(case.robot), 'groups': groups}
    forcing = case.forcing.to_dict()
    if case.elliptic is not None:
        forcing = {'a': case.elliptic[0], 'b': case.elliptic[1], **forcing}
    forcing['g_max'] = case.forcing.g_max
    x0, y0, phi0 = case.state0
    return {'mode': case.mode, 'units': case.units, 'config': case.config, 'robot': robot,
            'forcing': forcing,
            'initial': {'x': x0 * case.length_scale, 'y': y0 * case.length_scale,
                        'heading': phi0},
            'duration': case.end_time, 'periods': case.periods,
            'validity_problems': list(p.validity_problems(case.forcing.g_max))}


def compare(summaries: dict[str, dict[str, Any]], reference: str = 'full') -> dict[str, Any]:
    """How far each model is from ``reference``: final heading, mean velocity, rotation rate."""
    ref = summaries[reference]
    vr, wr = ref['mean_velocity'], ref['mean_rotation_rate']
    speed_ref = math.hypot(*vr)
    # Mean headings over the last period where the reference has one (the full model's
    # instantaneous heading oscillates with the forcing).
    key = 'mean_heading' if ref['final']['mean_heading'] is not None else 'heading'
    out = {}
    for name, s in summaries.items():
        if name == reference:
            continue
        dv = math.hypot(s['mean_velocity'][0] - vr[0], s['mean_velocity'][1] - vr[1])
        dw = abs(s['mean_rotation_rate'] - wr)
        out[name] = {
            'final_heading_difference': wrap_angle(s['final'][key] - ref['final'][key]),
            'mean_velocity_difference': dv,
            'mean_velocity_relative': dv / speed_ref if speed_ref > 0 else None,
            'mean_rotation_rate_difference': dw,
            'mean_rotation_rate_relative': dw / abs(wr) if wr != 0 else None,
        }
    return out


# --------------------------------------------------------------------------- replay
_REPLAY_EXCLUSIVE = ('config', 'model', 'robot', 'a', 'b', 'forcing_file', 'stiffness',
                     'rod_amplitude', 'heading', 'x', 'y', 'duration', 'eps', 'delta', 'alpha',
                     'R1', 'R2', 'k', 'temperature', 'seed', 'runs')


def _run_replay(args) -> int:
    reject_flags(args, _REPLAY_EXCLUSIVE + ('dimensionless', 'compare'), '{flag} cannot be '
                 'combined with --forcing-from (the log gives the robot, model, forcing and '
                 'start)', UsageError)
    from bd_ros.forcing_replay import load_log, replay
    doc = replay(load_log(args.forcing_from))
    if doc['model'] == 'full':
        print(f'{PROG}: warning: the full model\'s state beyond the pose (spring length, forcing '
              f'phase) is not in the log: the replay starts it at rest length and phase 0, as '
              f'the node does at its first tick, so it is exact only from that tick',
              file=sys.stderr)
    if doc['clock_went_back']:
        print(f'{PROG}: warning: the node clock goes back after t = {doc["end_time"]:.6g} s '
              f'(a restart): only the run before it is replayed', file=sys.stderr)
    if args.json:
        print(json.dumps(json_safe(doc), indent=2, allow_nan=False))
    else:
        print(text_replay(doc))
    return 0


def _run_noisy(case: Case, desc: dict[str, Any], args) -> int:
    """A run (or ``--runs N``) with thermal noise or a background flow: the summary of run 0
    and, for an ensemble, its statistics (:mod:`bd_ros.cli.sim_ensemble`)."""
    from bd_ros.cli.sim_ensemble import run_ensemble, text_ensemble
    runs = 1 if args.runs is None else args.runs
    if runs < 1:
        raise UsageError(f'--runs must be >= 1, got {runs}')
    if args.compare:
        raise UsageError('--compare runs the deterministic models: it cannot be combined '
                         'with thermal noise, a background flow or --runs')
    if case.elliptic is None:
        raise UsageError('--forcing-file cannot be combined with thermal noise, a background '
                         'flow or --runs (noisy runs use the elliptic forcing --a/--b)')
    ens, final = run_ensemble(case, runs)
    L = case.length_scale
    x, y, phi = final[0]
    s = summarise(case, RunResult(case.model, x / L, y / L, phi,
                                  None if case.model == 'full' else phi))
    doc = {**desc, **s, 'noise': {k: ens[k] for k in ('temperature_k', 'seed', 'noise_step_s',
                                                    'background_velocity_m_s')}}
    if args.runs is not None:
        doc['ensemble'] = {k: v for k, v in ens.items() if k != 'runs'}
        doc['runs'] = ens['runs']
    if args.json:
        print(json.dumps(json_safe(doc), indent=2, allow_nan=False))
    else:
        lines = [text_single(case, desc, s)]
        if args.runs is not None:
            lines += text_ensemble(ens)
        print('\n'.join(lines))
    return 0


# --------------------------------------------------------------------------- main
def _progress_for(case: Case, args, model: str) -> _FractionBar | None:
    if model != 'full' or args.progress == 'never':
        return None
    if args.progress == 'auto' and case.periods < PROGRESS_MIN_PERIODS:
        return None
    return _FractionBar(f'{PROG}: full model')


def _run(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    if args.log is not None and args.goals is None:
        raise UsageError('--log writes a --goals run only (the nodes\' recorder_node logs the '
                         'others)')
    if args.forcing_from is not None:
        if args.foxglove_port:
            raise UsageError('--foxglove-port cannot be combined with --forcing-from (the '
                             'replay node plays a log to the view: replay_node LOG '
                             '--foxglove-port P)')
        return _run_replay(args)
    if args.goals is not None:
        from bd_ros.cli import sim_goals
        doc = sim_goals.run_goals(args)
        print(sim_goals.dumps(doc) if args.json else sim_goals.text_goals(doc))
        return 0
    if args.schedule is not None:
        from bd_ros.cli import sim_schedule
        doc = sim_schedule.run_schedule(args)
        print(sim_schedule.dumps(doc) if args.json else sim_schedule.text_schedule(doc))
        return 0
    if args.foxglove_port:
        from bd_ros.cli.sim_view import play_view
        play_view(args, DEFAULT_DURATION_S if args.duration is None else args.duration)
    if args.config and not args.dimensionless:
        from bd_ros.cli import sim_cell
        if sim_cell.is_cell_config(args.config):
            doc = sim_cell.run_cell(args, DEFAULT_DURATION_S if args.duration is None
                                    else args.duration)
            print(sim_cell.dumps(doc) if args.json else sim_cell.text_cell(doc))
            return 0
    case = build_case(args)
    from bd_ros.core.model.params import ModelValidityWarning
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always', ModelValidityWarning)
        case.p.warn_if_invalid(case.forcing.g_max)
    for msg in [str(w.message) for w in caught] + case.notes:
        print(f'{PROG}: warning: {" ".join(msg.split())}', file=sys.stderr)
    desc = describe(case)
    if case.noise is not None and (case.noise.thermal or case.noise.drifting
                                   or args.runs is not None):
        return _run_noisy(case, desc, args)
    if args.compare:
        runs = {m: summarise(case, run_model(case, m, _progress_for(case, args, m)))
                for m in MODELS}
        diff = compare(runs)
        doc = {**desc, 'compare': True, 'reference': 'full', 'models': runs,
               'differences': diff}
        text = None if args.json else text_compare(case, desc, runs, diff)
    else:
        s = summarise(case, run_model(case, case.model, _progress_for(case, args, case.model)))
        doc = {**desc, **s}
        text = None if args.json else text_single(case, desc, s)
    if args.json:
        print(json.dumps(json_safe(doc), indent=2, allow_nan=False))
    else:
        print(text)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``bd-sim``: 0, 2 for bad input (one line on stderr), 1 if a run fails."""
    try:
        return _run(argv)
    except BrokenPipeError:                   # e.g. piped into head: not an error of ours
        try:
            sys.stdout = open(os.devnull, 'w')   # nothing more to flush at exit
        except OSError:
            pass
        return 0
    except (ValueError, OSError) as exc:      # bad input: config, flags, forcing, parameters
        print(f'{PROG}: error: {one_line(exc)}', file=sys.stderr)
        return 2
    except RuntimeError as exc:               # an integration failed
        print(f'{PROG}: error: {one_line(exc)}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
