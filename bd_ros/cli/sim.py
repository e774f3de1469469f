"""``bd-sim``: simulate one BD-robot offline and summarise the run.

The robot comes from the same YAML the nodes read with ``--ros-args --params-file`` (section
``dynamics_node``), overridden by flags, and is built exactly as the dynamics node builds it
(:func:`bd_ros.config.load_params_file`, :func:`bd_ros.config.robot_from_values`,
:class:`bd_ros.core.simulator.Simulator`), so both simulate the same robot from the same initial
state. ``--dimensionless`` runs the paper's cases in its own units instead (``R1 + R2 = 2``,
lengths in ``L``, time in ``1/omega``, stiffness as ``k*``).

The run itself uses the core's long-run integrators: :func:`~bd_ros.core.averaged.
integrate_averaged` for the ``averaged`` and ``printed`` models and :meth:`~bd_ros.core.full.
FullModel.simulate` for ``full`` (which starts at rest length, as the node's does).

``--forcing-from LOG`` instead replays a run recorded by ``recorder_node``: from the first
logged pose, the logged ``dynamics_node`` configuration and the logged ticks (pose stamps), the
node's tick logic re-simulates the logged forcing commands, each applied when the node applied
it, and the largest position and heading differences from the logged poses are reported (see
:class:`ForcingReplay`; with the averaged model they are at rounding level).

Exit status: 0; 2 for bad input (one line on stderr naming the problem); 1 if an integration
fails.
"""
from __future__ import annotations

import argparse
import bisect
import copy
import json
import math
import os
import sys
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any, Sequence

PROG = 'bd-sim'
MODELS = ('averaged', 'printed', 'full')

# Defaults of --dimensionless: physics.md section 5's measured case (the paper's robot).
DIMLESS_A, DIMLESS_B = 1.0, 0.4
DEFAULT_DURATION_S = 120.0                  # ~5 time constants of the default robot
DEFAULT_DURATION_DIMLESS = 2 * math.pi * 1000   # 1000 forcing periods
# Full-model runs at least this long (forcing periods, ~0.05 ms each) show progress by default.
PROGRESS_MIN_PERIODS = 10000
_MEAN_SAMPLES = 16      # samples of the last forcing period for the full model's mean heading

SI_UNITS = {'length': 'm', 'time': 's', 'angle': 'rad', 'velocity': 'm/s',
            'rotation_rate': 'rad/s', 'acceleration': 'm/s^2', 'stiffness': 'N/m'}
DIMLESS_UNITS = {'length': 'L', 'time': '1/omega', 'angle': 'rad', 'velocity': 'L*omega',
                 'rotation_rate': 'omega', 'acceleration': 'dimensionless',
                 'stiffness': '6*pi*eta*R*omega (k*)'}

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

replay (--forcing-from LOG): the log needs /pose, /forcing and the dynamics node's parameters
(recorder_node stores them: query_nodes or run_config_file); /clock, when the node owned it,
gives the exact times the node applied the commands. Otherwise a command's time within its tick
is fitted to the poses that follow, and bd-sim says so. Not in a log, so not replayed: reset
service calls, initialpose and parameter changes made during the run.
"""


class UsageError(ValueError):
    """Bad command-line input (reported in one line, exit status 2)."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block)."""

    def error(self, message: str):
        self.exit(2, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f'must be finite, got {text!r}')
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog=PROG, description=__doc__.splitlines()[0].split(': ', 1)[1],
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
    return ap


# --------------------------------------------------------------------------- the case
@dataclass
class Case:
    """One robot, forcing and initial state, in the core's dimensionless terms, plus scales."""

    mode: str                       # 'si' or 'dimensionless'
    model: str
    p: Any                          # core.params.Dimensionless
    forcing: Any                    # core.forcing.Forcing
    state0: tuple[float, float, float]  # x, y (units of L), heading
    tau_end: float                  # dimensionless end time
    elliptic: tuple[float, float] | None
    robot: Any = None               # core.params.RobotParams (SI mode)
    config: str | None = None
    notes: list[str] = field(default_factory=list)   # warnings beyond the model's validity
    length_scale: float = 1.0       # m per L (1 in dimensionless mode)
    omega: float = 1.0              # rad/s (1 in dimensionless mode)

    @property
    def velocity_scale(self) -> float:
        return self.length_scale * self.omega

    @property
    def units(self) -> dict[str, str]:
        return dict(SI_UNITS if self.mode == 'si' else DIMLESS_UNITS)

    @property
    def end_time(self) -> float:
        return self.tau_end / self.omega

    @property
    def periods(self) -> float:
        return self.tau_end / (2 * math.pi)


def _load_forcing_file(path: str):
    from bd_ros.config import read_yaml
    from bd_ros.core.forcing import Forcing
    try:
        doc = read_yaml(path)
    except ValueError as exc:
        raise UsageError(f'forcing file: {exc}') from None
    try:
        return Forcing.from_dict(doc)
    except ValueError as exc:
        raise UsageError(f'{path}: {exc}') from None


def _reject(args, names: Sequence[str], why: str) -> None:
    for name in names:
        if getattr(args, name.lstrip('-').replace('-', '_')) is not None:
            raise UsageError(f'{name} {why}')


def _si_case(args) -> Case:
    from bd_ros import config
    from bd_ros.core.simulator import Simulator

    _reject(args, ('--eps', '--delta', '--alpha', '--R1', '--R2', '--k'),
            'is a dimensionless group: use it with --dimensionless')
    if args.config:
        try:
            values = config.load_params_file(args.config, 'dynamics_node')
        except ValueError as exc:
            msg = str(exc)
            raise UsageError(msg if msg.startswith(args.config) or args.config in msg
                             else f'{args.config}: {msg}') from None
    else:
        values = config.defaults(config.DYNAMICS_PARAMS)
    specs = {s.name: s for s in config.DYNAMICS_PARAMS}
    overrides = (('model', 'model'), ('robot', 'robot_type'), ('a', 'forcing_a_m_s2'),
                 ('b', 'forcing_b_m_s2'), ('stiffness', 'stiffness_n_m'),
                 ('rod_amplitude', 'rod_amplitude_m'), ('x', 'initial_x_m'),
                 ('y', 'initial_y_m'), ('heading', 'initial_heading_rad'))
    for flag, name in overrides:
        v = getattr(args, flag)
        if v is not None:
            try:
                values[name] = specs[name].check(v)
            except ValueError as exc:
                raise UsageError(f'--{flag.replace("_", "-")}: {exc}') from None
    try:
        robot = config.robot_from_values(values)
    except ValueError as exc:
        where = f'{args.config}: ' if args.config else ''
        raise UsageError(f'{where}invalid robot: {exc}') from None
    harmonics = _load_forcing_file(args.forcing_file) if args.forcing_file else None
    # The dynamics node's construction: same robot, forcing command and initial pose.
    third = 'rod_amplitude_m' if values['robot_type'] == 'rod' else 'stiffness_n_m'
    sim = Simulator(robot, values['model'],
                    (values['forcing_a_m_s2'], values['forcing_b_m_s2'], values[third]),
                    (values['initial_x_m'], values['initial_y_m'],
                     values['initial_heading_rad']),
                    harmonics=harmonics)
    duration = DEFAULT_DURATION_S if args.duration is None else args.duration
    if not duration > 0:
        raise UsageError(f'--duration must be > 0 s, got {duration!r}')
    L = robot.rest_length_m
    x_m, y_m, heading = sim.pose
    notes = []
    limits = [('forcing_a_m_s2', 'max_amplitude_m_s2'), ('forcing_b_m_s2', 'max_amplitude_m_s2'),
              (third, 'max_rod_amplitude_m' if third == 'rod_amplitude_m'
               else 'max_stiffness_n_m')]
    for name, limit in limits:
        if harmonics is None or name == third:
            if abs(values[name]) > values[limit]:
                notes.append(f'the dynamics node would refuse this forcing: |{name}| = '
                             f'{abs(values[name]):g} > {limit} = {values[limit]:g}')
    return Case(mode='si', model=values['model'], p=sim.params, forcing=sim.forcing, notes=notes,
                state0=(x_m / L, y_m / L, heading), tau_end=duration * robot.omega_rad_s,
                elliptic=None if harmonics is not None else (values['forcing_a_m_s2'],
                                                             values['forcing_b_m_s2']),
                robot=robot, config=args.config, length_scale=L, omega=robot.omega_rad_s)


def _dimensionless_case(args) -> Case:
    from bd_ros.core.forcing import Forcing
    from bd_ros.core.params import Dimensionless

    _reject(args, ('--config',), 'describes an SI robot: it cannot be combined with '
                                 '--dimensionless (give --eps --delta --alpha --R1 --R2 --k)')
    _reject(args, ('--stiffness',), 'is in N/m: with --dimensionless give k* with --k')
    _reject(args, ('--rod-amplitude',), 'is in m: with --dimensionless the rod amplitude '
                                        'is --eps')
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
        f, elliptic = _load_forcing_file(args.forcing_file), None
    else:
        a = DIMLESS_A if args.a is None else args.a
        b = DIMLESS_B if args.b is None else args.b
        f, elliptic = Forcing.elliptic(a, b), (a, b)
    duration = DEFAULT_DURATION_DIMLESS if args.duration is None else args.duration
    if not duration > 0:
        raise UsageError(f'--duration must be > 0 (units of 1/omega), got {duration!r}')
    state0 = (args.x or 0.0, args.y or 0.0, math.remainder(args.heading or 0.0, 2 * math.pi))
    return Case(mode='dimensionless', model=args.model or 'averaged', p=p, forcing=f,
                state0=state0, tau_end=duration, elliptic=elliptic)


def build_case(args) -> Case:
    if args.forcing_file and (args.a is not None or args.b is not None):
        raise UsageError('--a/--b give the elliptic forcing: they cannot be combined with '
                         '--forcing-file')
    return _dimensionless_case(args) if args.dimensionless else _si_case(args)


# --------------------------------------------------------------------------- running
class Progress:
    """A tiny progress indicator on a stream: a bar on a terminal, else lines every 10%."""

    def __init__(self, stream, label: str):
        self.stream, self.label = stream, label
        self.tty = bool(getattr(stream, 'isatty', lambda: False)())
        self._shown = -1

    def __call__(self, fraction: float) -> None:
        pct = int(100 * min(max(fraction, 0.0), 1.0))
        if self.tty:
            n = pct // 4
            self.stream.write(f'\r{self.label} [{"#" * n}{"." * (25 - n)}] {pct:3d}%')
        elif pct // 10 > self._shown:
            self._shown = pct // 10
            self.stream.write(f'{self.label}: {pct}%\n')
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write('\n')
            self.stream.flush()


@dataclass
class RunResult:
    model: str
    x: float                # final state, dimensionless
    y: float
    phi_unwrapped: float    # final heading, continuous from the start
    mean_heading: float | None = None   # full model: heading averaged over the last period


def run_model(case: Case, model: str, progress: Progress | None = None) -> RunResult:
    """Integrate ``model`` over the case with the core's long-run integrators."""
    import numpy as np

    from bd_ros.core.averaged import MeanRates, integrate_averaged
    from bd_ros.core.full import FullModel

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


def _wrap(a: float) -> float:
    return math.remainder(a, 2 * math.pi)


def _num(v: float | None) -> float | None:
    """JSON-safe float (infinite -> null)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def prediction(case: Case, model: str) -> dict[str, Any]:
    """Regime and rectilinear states the averaged model in use predicts, in the case's units."""
    from bd_ros.core.averaged import MeanRates
    variant = 'printed' if model == 'printed' else 'averaged'
    rates = MeanRates(case.p, case.forcing, variant)
    states = []
    for s in rates.rectilinear_states():
        vx, vy = (float(c) * case.velocity_scale for c in s.velocity)
        states.append({'heading': float(s.heading), 'stable': bool(s.stable),
                       'velocity': [vx, vy], 'course': math.atan2(vy, vx),
                       'speed': math.hypot(vx, vy),
                       'time_constant': _num(s.time_constant / case.omega)})
    if rates.is_zero:
        regime = 'still'
    else:
        regime = 'straight' if any(s['stable'] for s in states) else 'rotating'
    return {'prediction_model': variant, 'regime': regime, 'rectilinear_states': states}


def summarise(case: Case, r: RunResult) -> dict[str, Any]:
    L, V, T = case.length_scale, case.velocity_scale, case.tau_end
    x0, y0, phi0 = case.state0
    out = {'model': r.model, 'end_time': case.end_time,
           'final': {'x': r.x * L, 'y': r.y * L, 'heading': _wrap(r.phi_unwrapped),
                     'mean_heading': (None if r.mean_heading is None
                                      else _wrap(r.mean_heading))},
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
            'final_heading_difference': _wrap(s['final'][key] - ref['final'][key]),
            'mean_velocity_difference': dv,
            'mean_velocity_relative': dv / speed_ref if speed_ref > 0 else None,
            'mean_rotation_rate_difference': dw,
            'mean_rotation_rate_relative': dw / abs(wr) if wr != 0 else None,
        }
    return out


# --------------------------------------------------------------------------- text output
def _deg(a: float) -> str:
    return f'{math.degrees(a):8.2f} deg'


class _Fmt:
    """Number formatting in the case's units: um and um/s in SI mode, L and L*omega otherwise."""

    def __init__(self, case: Case):
        self.si = case.mode == 'si'

    def length(self, v: float) -> str:
        return f'{v * 1e6:.4g} um' if self.si else f'{v:.4g} L'

    def speed(self, v: float) -> str:
        return f'{v * 1e6:.4g} um/s' if self.si else f'{v:.4g} L*omega'

    def velocity(self, v) -> str:
        if self.si:
            return f'({v[0] * 1e6:.4g}, {v[1] * 1e6:.4g}) um/s'
        return f'({v[0]:.4g}, {v[1]:.4g}) L*omega'

    def time(self, v: float | None) -> str:
        if v is None:
            return 'inf'
        return f'{v:.4g} s' if self.si else f'{v:.4g} /omega'

    def rate(self, v: float) -> str:
        return f'{v:.4g} rad/s' if self.si else f'{v:.4g} omega'


_REGIME_TEXT = {
    'straight': 'straight motion: the heading settles on a stable rectilinear state',
    'rotating': 'rotation: no stable rectilinear state, the robot keeps turning',
    'still': 'still: zero forcing, no mean motion',
}
_MODEL_TEXT = {'averaged': 'averaged model (corrected, physics.md sec. 3)',
               'printed': "printed model (the paper's eq. X-phi-final as printed)",
               'full': 'full model (every forcing period resolved)'}


def _describe_text(case: Case, desc: dict[str, Any], title: str) -> list[str]:
    fm, p = _Fmt(case), case.p
    lines = [title]
    g = desc['robot']['groups']
    if case.robot is not None:
        r = case.robot
        third = (f'stiffness {r.stiffness_n_m:.4g} N/m' if r.robot_type == 'spring'
                 else f'rod amplitude {fm.length(r.rod_amplitude_m)}')
        lines.append(f'robot     {r.robot_type}: R1 = {fm.length(r.radius1_m)}, '
                     f'R2 = {fm.length(r.radius2_m)}, L = {r.rest_length_m * 1e3:.4g} mm, '
                     f'eta = {r.viscosity_pa_s:.4g} Pa s, omega = {r.omega_rad_s:.4g} rad/s '
                     f'({r.omega_rad_s / (2 * math.pi):.4g} Hz), M = {r.excess_mass_kg:.4g} kg, '
                     f'{third}')
        lines.append(f'          paper\'s groups: R1* = {g["R1"]:.4g}, R2* = {g["R2"]:.4g}, '
                     f'delta = {g["delta"]:.4g}, m = eps*alpha = {g["m"]:.4g}'
                     + (f', k* = {g["k"]:.4g}' if p.robot_type == 'spring'
                        else f', eps = {g["eps"]:.4g}'))
    else:
        lines.append(f'robot     {p.robot_type} (dimensionless): R1 = {g["R1"]:.4g}, '
                     f'R2 = {g["R2"]:.4g}, delta = {g["delta"]:.4g}, eps = {g["eps"]:.4g}, '
                     f'alpha = {g["alpha"]:.4g}'
                     + (f', k* = {g["k"]:.4g}' if p.robot_type == 'spring' else ''))
    acc = 'm/s^2' if case.mode == 'si' else '(dimensionless)'
    if case.elliptic is not None:
        lines.append(f'forcing   g = (-a sin wt, b cos wt), a = {case.elliptic[0]:.4g}, '
                     f'b = {case.elliptic[1]:.4g} {acc}')
    else:
        h = desc['forcing']['harmonics']
        lines.append(f'forcing   {len(h)} harmonic(s) of orders '
                     f'{", ".join(str(e["order"]) for e in h)}, |g| <= '
                     f'{case.forcing.g_max:.4g} {acc}')
    x0, y0, phi0 = desc['initial'].values()
    lines.append(f'run       {fm.time(case.end_time)} ({case.periods:.6g} forcing periods) '
                 f'from x = {fm.length(x0)}, y = {fm.length(y0)}, heading {_deg(phi0).strip()}')
    return lines


def _states_text(case: Case, s: dict[str, Any]) -> list[str]:
    fm = _Fmt(case)
    lines = [f'regime    {_REGIME_TEXT[s["regime"]]} ({s["prediction_model"]} prediction)']
    if s['rectilinear_states']:
        lines.append(f'states    {"heading":>12} {"course":>12} {"speed":>16} {"stable":>7}'
                     f'  time constant')
        for st in s['rectilinear_states']:
            lines.append(f'          {_deg(st["heading"]):>12} {_deg(st["course"]):>12} '
                         f'{fm.speed(st["speed"]):>16} {"yes" if st["stable"] else "no":>7}'
                         f'  {fm.time(st["time_constant"])}')
    elif s['regime'] == 'still' and case.elliptic == (0.0, 0.0):
        lines.append('          (no forcing: give --a and --b, or a --config that sets '
                     'forcing_a_m_s2 / forcing_b_m_s2)')
    return lines


def _result_text(case: Case, s: dict[str, Any]) -> list[str]:
    fm = _Fmt(case)
    f = s['final']
    mean = ''
    if s['model'] == 'full' and f['mean_heading'] is not None:
        mean = f' (mean over the last period {_deg(f["mean_heading"]).strip()})'
    return [f'result    x = {fm.length(f["x"])}, y = {fm.length(f["y"])}, '
            f'heading {_deg(f["heading"]).strip()}{mean} after {fm.time(s["end_time"])}',
            f'          mean velocity {fm.velocity(s["mean_velocity"])}, speed '
            f'{fm.speed(s["mean_speed"])}, course '
            f'{_deg(math.atan2(s["mean_velocity"][1], s["mean_velocity"][0])).strip()}; '
            f'mean rotation rate {fm.rate(s["mean_rotation_rate"])}']


def text_single(case: Case, desc: dict[str, Any], s: dict[str, Any]) -> str:
    title = f'{PROG}: {_MODEL_TEXT[s["model"]]}, ' + (
        f'SI units{f" ({case.config})" if case.config else " (parameter defaults)"}'
        if case.mode == 'si' else "the paper's units (length L, time 1/omega)")
    lines = _describe_text(case, desc, title) + _states_text(case, s) + _result_text(case, s)
    return '\n'.join(lines)


def text_compare(case: Case, desc: dict[str, Any], runs: dict[str, dict[str, Any]],
                 diff: dict[str, dict[str, Any]]) -> str:
    fm = _Fmt(case)
    title = f'{PROG}: averaged, printed and full models on the same case ' + (
        '(SI units)' if case.mode == 'si' else "(the paper's units)")
    lines = _describe_text(case, desc, title)
    for name in MODELS:
        s = runs[name]
        lines.append('')
        lines.append(f'[{name}] {_MODEL_TEXT[name]}')
        if name != 'full':
            lines += _states_text(case, s)
        lines += _result_text(case, s)
    lines.append('')
    lines.append('differences from the full model:')
    lines.append('  model      final heading   mean velocity (relative)       '
                 'mean rotation rate (relative)')
    for name, d in diff.items():
        rel_v = ('-' if d['mean_velocity_relative'] is None
                 else f'{100 * d["mean_velocity_relative"]:.3g}%')
        rel_w = ('-' if d['mean_rotation_rate_relative'] is None
                 else f'{100 * d["mean_rotation_rate_relative"]:.3g}%')
        lines.append(f'  {name:<9}{_deg(d["final_heading_difference"])}   '
                     f'{fm.speed(d["mean_velocity_difference"]):>14} ({rel_v:>7})   '
                     f'{fm.rate(d["mean_rotation_rate_difference"]):>16} ({rel_w:>7})')
    return '\n'.join(lines)


# --------------------------------------------------------------------------- forcing replay
# ``--forcing-from LOG``: the dynamics node's run again, offline. The node (dynamics_node.py,
# DynamicsTicker) starts its state at its first tick, advances it on every tick to the tick's
# node-clock time (the pose stamp), and applies a forcing command at the node-clock time it
# arrived, splitting that tick's integration there; forcing_timeout_s zeroes the forcing at
# last command + timeout. The log holds the pose stamps (so every tick's dt) and each command,
# but not the time the node applied it: the recorder's log time of the command only says near
# which tick it arrived. The replay therefore identifies it: among the node-clock times near
# that tick where the node can have applied it (the logged pose stamps and /clock values), the
# one whose re-simulation reproduces the poses that follow. With publish_clock the node's clock
# only takes /clock values, so that is the exact time; otherwise the time is fitted between
# ticks (to the nanosecond) and the result says so.

REPLAY_POSE_TOPIC, REPLAY_FORCING_TOPIC, REPLAY_CLOCK_TOPIC = '/pose', '/forcing', '/clock'
_NS = 1_000_000_000
# Ticks either side of the one a command was logged after where the node may have applied it
# (recorder and node receive a command at slightly different times); widened while the best
# match lies on the edge.
_WINDOW_TICKS, _MAX_WINDOW_TICKS = 8, 256
# Ticks after the window over which a candidate time is judged.
_JUDGE_TICKS = 10
# Position error [m] below which a candidate is an exact match (rounding of um-scale positions
# is ~1e-21 m; what the start from a logged pose adds stays far below this).
_EXACT_M = 1e-13
# Candidates whose errors differ by less than this [m] match equally well.
_TIE_M = 1e-15
# Position error [m] above which the re-simulation no longer explains the log (far above what
# fitted times leave, far below the claim of 1e-9 m): later command times are not identified.
_MATCH_M = 1e-10


@dataclass
class LoggedPose:
    t_ns: int               # header stamp: the node-clock time of the state
    log_time_ns: int        # the recorder's receive time
    x: float
    y: float
    heading: float


@dataclass
class LoggedCommand:
    log_time_ns: int
    data: tuple
    forcing: tuple[float, float, float] | None = None   # None: the node rejects it
    rejected: str = ''
    applied_ns: int | None = None
    how: str = ''           # 'clock', 'tick', 'fitted', 'before the first pose', 'rejected'


@dataclass
class ReplayLog:
    path: str
    values: dict[str, Any]          # the dynamics node's parameters (validated)
    config_source: str
    poses: list[LoggedPose]
    commands: list[LoggedCommand]
    clock_ns: list[int]             # logged /clock values (sorted, unique)


def _yaw(q: dict) -> float:
    """Yaw of a decoded quaternion (as conversions.quaternion_to_yaw)."""
    comps = (q['x'], q['y'], q['z'], q['w'])
    n = math.sqrt(math.fsum(c * c for c in comps))
    if not all(math.isfinite(c) for c in comps) or n == 0.0:
        raise ValueError(f'orientation {comps} is not a rotation')
    x, y, z, w = (c / n for c in comps)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _stamp_ns(t: dict) -> int:
    return int(t['sec']) * _NS + int(t['nanosec'])


def load_replay_log(path: str) -> ReplayLog:
    """The dynamics node's configuration, poses, forcing commands and clock from a log.

    Raises :class:`UsageError` (one line) for a missing or damaged log, or one without the
    pose and forcing topics or the dynamics node's configuration.
    """
    from bd_ros import config, logio
    try:
        reader = logio.LogReader(path)
    except logio.LogError as exc:
        raise UsageError(str(exc)) from None
    name = logio.RUN_CONFIG_PREFIX + 'dynamics_node'
    meta = reader.metadata.get(name)
    if meta is None:
        raise UsageError(f'{path}: the log has no configuration of the dynamics node (metadata '
                         f'{name}): record with recorder_node, query_nodes including '
                         f'dynamics_node or run_config_file set')
    known = {s.name for s in config.DYNAMICS_PARAMS}
    try:
        values = config.validate_values(config.DYNAMICS_PARAMS,
                                        {k: v for k, v in meta.items() if k in known})
        config.robot_from_values(values).dimensionless()
    except ValueError as exc:
        raise UsageError(f'{path}: logged dynamics_node configuration: {exc}') from None
    wanted = {REPLAY_POSE_TOPIC: 'geometry_msgs/msg/PoseStamped',
              REPLAY_FORCING_TOPIC: 'std_msgs/msg/Float64MultiArray'}
    for topic, type_name in wanted.items():
        info = reader.topics.get(topic)
        if info is None:
            raise UsageError(f'{path}: the log has no {topic} topic (it has: '
                             f'{", ".join(sorted(reader.topics)) or "none"})')
        if info.type_name != type_name:
            raise UsageError(f'{path}: {topic} is {info.type_name}, expected {type_name}')
    try:
        poses = []
        for m, d in reader.decoded(REPLAY_POSE_TOPIC):
            p = d['pose']
            poses.append(LoggedPose(_stamp_ns(d['header']['stamp']), m.log_time_ns,
                                    float(p['position']['x']), float(p['position']['y']),
                                    _yaw(p['orientation'])))
        commands = [LoggedCommand(m.log_time_ns, tuple(float(v) for v in d['data']))
                    for m, d in reader.decoded(REPLAY_FORCING_TOPIC)]
        clock: list[int] = []
        info = reader.topics.get(REPLAY_CLOCK_TOPIC)
        if info is not None and info.type_name == 'rosgraph_msgs/msg/Clock':
            clock = sorted({_stamp_ns(d['clock']) for _, d in reader.decoded(REPLAY_CLOCK_TOPIC)})
    except logio.LogError as exc:
        raise UsageError(str(exc)) from None
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f'{path}: unexpected message content: {_one_line(exc)}') from None
    if len(poses) < 2:
        raise UsageError(f'{path}: {REPLAY_POSE_TOPIC} has {len(poses)} message(s): '
                         f'nothing to compare')
    return ReplayLog(str(path), values, str(meta.get('source', '')), poses, commands, clock)


class _Resim:
    """The dynamics node's tick logic on the core's Simulator (see the section comment)."""

    def __init__(self, values: dict[str, Any], pose, t_ns: int):
        from bd_ros import config
        from bd_ros.core.simulator import Simulator
        self.values = values
        third = 'rod_amplitude_m' if values['robot_type'] == 'rod' else 'stiffness_n_m'
        self.sim = Simulator(config.robot_from_values(values), values['model'],
                             (values['forcing_a_m_s2'], values['forcing_b_m_s2'], values[third]),
                             pose)
        self.t_ns = t_ns
        self.timeout_ns = int(round(values['forcing_timeout_s'] * _NS))
        # The node counts the timeout from its first tick; the log starts at most there.
        self.last_command_ns = t_ns
        self.timed_out = False

    def _set_forcing(self, forcing) -> None:
        if tuple(forcing) != self.sim.forcing_command:
            self.sim.set_forcing(*forcing)

    def _advance(self, t_ns: int) -> None:
        if t_ns > self.t_ns:
            self.sim.advance((t_ns - self.t_ns) / _NS)
            self.t_ns = t_ns

    def advance_to(self, t_ns: int) -> None:
        if self.timeout_ns > 0 and not self.timed_out:
            expiry = self.last_command_ns + self.timeout_ns
            if expiry <= t_ns:
                self._advance(expiry)
                self._set_forcing((0.0, 0.0, self.sim.forcing_command[2]))
                self.timed_out = True
        self._advance(t_ns)

    def apply(self, forcing, t_ns: int) -> None:
        self.advance_to(t_ns)
        self._set_forcing(forcing)
        self.last_command_ns, self.timed_out = t_ns, False

    def error_m(self, p: LoggedPose) -> float:
        x, y, _ = self.sim.pose
        return math.hypot(x - p.x, y - p.y)


def _check_command(values: dict[str, Any], sim, data: tuple) -> str:
    """Why the node rejects a forcing command, or '' (conversions.forcing_from_msg with the
    configured limits, then the core's rules)."""
    from bd_ros.conversions import ForcingLimits, InputError
    if len(data) != 3:
        return f'forcing must have 3 values [a_m_s2, b_m_s2, third], got {len(data)}'
    if not all(math.isfinite(v) for v in data):
        return f'forcing {data} is not finite'
    try:
        ForcingLimits.from_values(values).check(*data)
        sim.check_forcing(*data)
    except (InputError, ValueError) as exc:
        return str(exc)
    return ''


class ForcingReplay:
    """Re-simulate a logged run; see the section comment.

    Parameters
    ----------
    log : ReplayLog
    """

    def __init__(self, log: ReplayLog):
        self.log = log
        # A clock that goes back (a restarted node or /clock) starts another run: replay the
        # first one.
        back = next((i for i in range(1, len(log.poses))
                     if log.poses[i].t_ns < log.poses[i - 1].t_ns), None)
        self.poses = log.poses if back is None else log.poses[:back]
        self.truncated = back is not None
        self._stamps = [p.t_ns for p in self.poses]
        self._log_times = [p.log_time_ns for p in self.poses]
        self._identify()

    def _start(self) -> _Resim:
        p0 = self.poses[0]
        return _Resim(self.log.values, (p0.x, p0.y, p0.heading), p0.t_ns)

    # ------------------------------------------------------------------ application times
    def _candidates(self, k: int, w: int, after_ns: int) -> list[int]:
        """Node-clock times the node may have applied a command logged after pose ``k`` at:
        pose stamps and /clock values within ``w`` ticks, not before ``after_ns``."""
        lo = self._stamps[max(0, k - w)]
        hi = self._stamps[min(len(self._stamps) - 1, k + w)]
        clock = self.log.clock_ns[bisect.bisect_left(self.log.clock_ns, lo):
                                  bisect.bisect_right(self.log.clock_ns, hi)]
        return sorted({t for t in self._stamps[max(0, k - w):k + w + 1] + clock
                       if t >= after_ns})

    def _prefixes(self, base: _Resim, base_i: int, cands: list[int], end_i: int) -> dict:
        """For each candidate ``t`` (ascending): the state with the old forcing at the last
        pose before ``t``, the first pose from ``base_i`` on that it does not match (index and
        error, or None) and the index of the next pose (one pass for all candidates)."""
        r, i, miss = copy.deepcopy(base), base_i, None
        out = {}
        for t in cands:
            while i <= end_i and self.poses[i].t_ns < t:
                r.advance_to(self.poses[i].t_ns)
                if miss is None and r.error_m(self.poses[i]) > _EXACT_M:
                    miss = (i, r.error_m(self.poses[i]))
                i += 1
            out[t] = (copy.deepcopy(r), miss, i)
        return out

    def _judge(self, prefix, forcing, t_ns: int, end_i: int) -> tuple[int, float, float]:
        """How well applying the command at ``t_ns`` reproduces the poses up to ``end_i``:
        ``(n, e, e1)``: the index of the first pose it does not match (``end_i + 1`` if none),
        that pose's error, and the error at the first pose after ``t_ns`` (the first it moves;
        0 if none). ``prefix``: from :meth:`_prefixes`."""
        engine, miss, i = prefix
        if miss is not None:
            return miss[0], miss[1], math.inf
        r = copy.deepcopy(engine)
        r.apply(forcing, t_ns)
        first = None
        for i in range(i, end_i + 1):
            p = self.poses[i]
            r.advance_to(p.t_ns)
            e = r.error_m(p)
            if first is None and p.t_ns > t_ns:
                first = e
            if e > _EXACT_M:
                return i, e, e if first is None else first
        return end_i + 1, 0.0, first or 0.0

    def _fit_between(self, prefix, forcing, lo: int, hi: int, end_i: int):
        """Golden-section search (integer ns) in ``(lo, hi]`` (consecutive candidates: no pose
        between them; ``prefix`` is ``hi``'s) for the time whose first moved pose matches best;
        returns it and that error."""
        g = (math.sqrt(5) - 1) / 2
        f = {}

        def err(u):                     # u: ns after lo (stamps ~1e18 ns exceed a float's
            if u not in f:              # integer precision)
                f[u] = self._judge(prefix, forcing, lo + u, end_i)[2]
            return f[u]
        a, b = 1, hi - lo
        while b - a > 2:
            c, d = b - int(round(g * (b - a))), a + int(round(g * (b - a)))
            if c >= d:
                d = c + 1
            if err(c) <= err(d):
                b = d
            else:
                a = c
        best = min(range(a, b + 1), key=err)
        return lo + best, err(best)

    def _identify(self) -> None:
        """Decide, command by command, when the node applied it: the candidate time whose
        re-simulation matches the logged poses longest (the right one matches until the next
        command takes effect, a wrong one parts from them at the first pose it moves)."""
        base = self._start()
        base_i = 1                      # the next pose the base state has not reached
        after_ns = self.poses[0].t_ns   # commands apply in order
        self.departs_ns = None          # where the log departs from the re-simulation
        last = len(self.poses) - 1
        cmds = self.log.commands
        ks = [bisect.bisect_right(self._log_times, c.log_time_ns) - 1 for c in cmds]
        for cmd, k in zip(cmds, ks):
            reason = _check_command(self.log.values, base.sim, cmd.data)
            if reason:
                cmd.rejected, cmd.how = reason, 'rejected'
                continue
            cmd.forcing = cmd.data
            if k < 0:                   # logged before the first pose: in force from there
                cmd.applied_ns, cmd.how = after_ns, 'before the first pose'
                base.apply(cmd.forcing, after_ns)
                continue
            k = min(k, last)
            t_est = self.poses[k].t_ns
            while self.departs_ns is None and base_i <= last and \
                    self.poses[base_i].t_ns <= min(t_est, self.poses[max(k - _WINDOW_TICKS,
                                                                         0)].t_ns):
                p = self.poses[base_i]
                if p.t_ns >= base.t_ns:     # (not one before the last command's time)
                    base.advance_to(p.t_ns)
                    if base.error_m(p) > _MATCH_M:
                        self.departs_ns = p.t_ns
                base_i += 1
            if self.departs_ns is not None:
                # The poses before it are not explained already (a reset, a parameter change
                # or another run): nothing to identify its time by; the tick it was logged
                # after.
                cmd.applied_ns, cmd.how = max(t_est, after_ns), 'unmatched'
                base.apply(cmd.forcing, cmd.applied_ns)
                after_ns = cmd.applied_ns
                continue
            w = _WINDOW_TICKS
            while True:
                cands = self._candidates(k, w, after_ns)
                if not cands:           # logged after the last pose: no effect to see
                    cands = [max(after_ns, self.poses[k].t_ns)]
                # The base state goes to the last pose at or before every candidate.
                while base_i <= last and self.poses[base_i].t_ns <= cands[0]:
                    base.advance_to(self.poses[base_i].t_ns)
                    base_i += 1
                end_i = min(last, k + w + _JUDGE_TICKS)
                prefixes = self._prefixes(base, base_i, cands, end_i)
                # Nearest to the tick it was logged after first, so that among equal matches
                # (e.g. a command that changes nothing) that one wins.
                best, score = cands[0], None
                for t in sorted(cands, key=lambda t: (abs(t - t_est), t)):
                    n, e, e1 = self._judge(prefixes[t], cmd.forcing, t, end_i)
                    if score is None or n > score[0] or (n == score[0]
                                                         and e < score[1] - _TIE_M):
                        best, score = t, (n, e, e1)
                exact = score[2] <= _EXACT_M
                j = cands.index(best)
                on_edge = ((j == 0 and k - w > 0 and cands[0] > after_ns)
                           or (j == len(cands) - 1 and k + w < last))
                if exact or not on_edge or w >= _MAX_WINDOW_TICKS:
                    break
                w *= 2
            how = 'clock' if best in set(self.log.clock_ns) else 'tick'
            if not exact:
                # Not at a logged time: between ticks (a node on a continuous clock).
                e_best = score[2]
                for jj in (j, j + 1):
                    if 0 < jj < len(cands) and cands[jj] - cands[jj - 1] > 1:
                        t, e = self._fit_between(prefixes[cands[jj]], cmd.forcing,
                                                 cands[jj - 1], cands[jj], end_i)
                        if e < e_best:
                            best, e_best, how = t, e, 'fitted'
            cmd.applied_ns, cmd.how = best, how
            base.apply(cmd.forcing, best)
            after_ns = best

    # ------------------------------------------------------------------ the result
    def run(self) -> dict[str, Any]:
        """Re-simulate with the identified times; the differences from the logged poses."""
        r = self._start()
        events = sorted((c.applied_ns, i) for i, c in enumerate(self.log.commands)
                        if c.forcing is not None)
        e = 0
        dpos = dhead = 0.0
        at_pos = at_head = self.poses[0].t_ns
        for p in self.poses:
            while e < len(events) and events[e][0] <= p.t_ns:
                r.apply(self.log.commands[events[e][1]].forcing, events[e][0])
                e += 1
            r.advance_to(p.t_ns)
            d = r.error_m(p)
            h = abs(_wrap(r.sim.pose[2] - p.heading))
            if d > dpos:
                dpos, at_pos = d, p.t_ns
            if h > dhead:
                dhead, at_head = h, p.t_ns
        v = self.log.values
        hows = [c.how for c in self.log.commands]
        return {
            'log': self.log.path, 'model': v['model'], 'robot_type': v['robot_type'],
            'config_source': self.log.config_source,
            'units': {'length': 'm', 'time': 's', 'angle': 'rad'},
            'poses': len(self.poses), 'clock_went_back': self.truncated,
            'start_time': self.poses[0].t_ns / _NS, 'end_time': self.poses[-1].t_ns / _NS,
            'start_time_ns': self.poses[0].t_ns, 'end_time_ns': self.poses[-1].t_ns,
            'commands': {'logged': len(hows), 'applied': sum(c.forcing is not None
                                                             for c in self.log.commands),
                         'rejected': hows.count('rejected'),
                         'at_logged_time': hows.count('clock') + hows.count('tick'),
                         'fitted_between_ticks': hows.count('fitted'),
                         'not_identified': hows.count('unmatched')},
            'log_departs_at': None if self.departs_ns is None else self.departs_ns / _NS,
            'applications': [{'log_time_ns': c.log_time_ns, 'forcing': list(c.data),
                              'applied_at': None if c.applied_ns is None else c.applied_ns / _NS,
                              'applied_at_ns': c.applied_ns, 'how': c.how,
                              'rejected': c.rejected or None} for c in self.log.commands],
            'max_position_difference': dpos, 'max_position_difference_at': at_pos / _NS,
            'max_heading_difference': dhead, 'max_heading_difference_at': at_head / _NS,
        }


_HOW_TEXT = {'clock': 'at a logged /clock time', 'tick': 'at a logged tick',
             'fitted': 'fitted between ticks', 'before the first pose': 'before the first pose',
             'unmatched': 'not identified: the tick it was logged after'}


def text_replay(doc: dict[str, Any]) -> str:
    c, t0 = doc['commands'], doc['start_time_ns']
    span = (doc['end_time_ns'] - t0) / _NS
    lines = [f'{PROG}: forcing replay of {doc["log"]} ({_MODEL_TEXT[doc["model"]]}, '
             f'{doc["robot_type"]} robot, configuration {doc["config_source"] or "logged"})',
             f'run       {doc["poses"]} poses over {span:.6g} s of node clock from t0 = '
             f'{t0 // _NS}.{t0 % _NS:09d} s',
             f'commands  {c["logged"]} logged: {c["applied"]} applied ({c["at_logged_time"]} '
             f'at a logged tick or /clock time, {c["fitted_between_ticks"]} fitted between '
             f'ticks), {c["rejected"]} rejected as the node does']
    for a in doc['applications']:
        f = ', '.join(f'{v:.6g}' for v in a['forcing'])
        when = (f'rejected: {a["rejected"]}' if a['rejected']
                else f'applied at t0 + {(a["applied_at_ns"] - t0) / _NS:.9f} s '
                     f'({_HOW_TEXT[a["how"]]})')
        lines.append(f'          [{f}] {when}')
    lines.append(f'largest difference from the logged poses: position '
                 f'{doc["max_position_difference"]:.3g} m (at t0 + '
                 f'{doc["max_position_difference_at"] - doc["start_time"]:.6g} s), heading '
                 f'{doc["max_heading_difference"]:.3g} rad (at t0 + '
                 f'{doc["max_heading_difference_at"] - doc["start_time"]:.6g} s)')
    return '\n'.join(lines)


_REPLAY_EXCLUSIVE = ('config', 'model', 'robot', 'a', 'b', 'forcing_file', 'stiffness',
                     'rod_amplitude', 'heading', 'x', 'y', 'duration', 'eps', 'delta', 'alpha',
                     'R1', 'R2', 'k')


def _run_replay(args) -> int:
    given = [f'--{n.replace("_", "-")}' for n in _REPLAY_EXCLUSIVE if getattr(args, n) is not None]
    given += [f'--{n}' for n in ('dimensionless', 'compare') if getattr(args, n)]
    if given:
        raise UsageError(f'{given[0]} cannot be combined with --forcing-from (the log gives '
                         f'the robot, model, forcing and start)')
    log = load_replay_log(args.forcing_from)
    doc = ForcingReplay(log).run()
    if doc['model'] == 'full':
        print(f'{PROG}: warning: the full model\'s state beyond the pose (spring length, forcing '
              f'phase) is not in the log: the replay starts it at rest length and phase 0, as '
              f'the node does at its first tick, so it is exact only from that tick',
              file=sys.stderr)
    if doc['log_departs_at'] is not None:
        print(f'{PROG}: warning: the logged poses depart from the re-simulation at t0 + '
              f'{doc["log_departs_at"] - doc["start_time"]:.6g} s (a reset, a parameter change '
              f'or another configuration?): the times of '
              f'{doc["commands"]["not_identified"]} later command(s) are not identified',
              file=sys.stderr)
    if doc['clock_went_back']:
        print(f'{PROG}: warning: the node clock goes back after t = {doc["end_time"]:.6g} s '
              f'(a restart): only the run before it is replayed', file=sys.stderr)
    fitted = doc['commands']['fitted_between_ticks']
    if fitted:
        print(f'{PROG}: warning: {fitted} command(s) applied between logged ticks: their '
              f'application times are fitted to the poses (the log does not hold them)',
              file=sys.stderr)
    if args.json:
        print(json.dumps(_json_safe(doc), indent=2, allow_nan=False))
    else:
        print(text_replay(doc))
    return 0


# --------------------------------------------------------------------------- main
def _progress_for(case: Case, args, model: str) -> Progress | None:
    if model != 'full' or args.progress == 'never':
        return None
    if args.progress == 'auto' and case.periods < PROGRESS_MIN_PERIODS:
        return None
    return Progress(sys.stderr, f'{PROG}: full model')


def _run(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    if args.forcing_from is not None:
        return _run_replay(args)
    case = build_case(args)
    from bd_ros.core.params import ModelValidityWarning
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always', ModelValidityWarning)
        case.p.warn_if_invalid(case.forcing.g_max)
    for msg in [str(w.message) for w in caught] + case.notes:
        print(f'{PROG}: warning: {" ".join(msg.split())}', file=sys.stderr)
    desc = describe(case)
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
        print(json.dumps(_json_safe(doc), indent=2, allow_nan=False))
    else:
        print(text)
    return 0


def _json_safe(v):
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, float) or type(v).__module__ == 'numpy':
        if isinstance(v, bool) or type(v).__name__ == 'bool_':
            return bool(v)
        f = float(v)
        return f if math.isfinite(f) else None
    return v


def _one_line(exc: BaseException) -> str:
    return ' '.join(str(exc).split()) or type(exc).__name__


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
        print(f'{PROG}: error: {_one_line(exc)}', file=sys.stderr)
        return 2
    except RuntimeError as exc:               # an integration failed
        print(f'{PROG}: error: {_one_line(exc)}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
