"""A sweep specification (YAML) read, checked and expanded into its points.

Format (docs/sweep.md)::

    base: config/bd_ros.yaml          # a params file (its dynamics_node section), or
    # base: {dimensionless: {eps: 0.05, delta: 0.01, alpha: 1, R1: 1.3, R2: 0.7, k: 0.2,
    #                        a: 1, b: 0.4}}
    model: averaged                   # averaged | printed | full | compare
    vary:
      stiffness_n_m: {logspace: [1.0e-7, 1.0e-4, 40]}
      forcing_b_m_s2: {linspace: [-300, 300, 61]}
      radius1_m: [2.0e-5, 2.6e-5, 3.0e-5]
      # {random: {low: .., high: .., n: .., seed: .., log: false}}: random ones draw jointly
    duration_s: 600                   # full model runs (duration: in 1/omega, dimensionless)
    plot:
      - {x: forcing_b_m_s2, y: stiffness_n_m, value: course_rad}

Every problem is a :class:`SpecError` whose message is one line naming the key (and, for a
value the core rejects, the point).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from bd_ros import config

__all__ = ['SpecError', 'Axis', 'PlotSpec', 'SweepSpec', 'load_spec', 'parse_spec', 'MODELS',
           'SI_SWEEPABLE', 'DIMENSIONLESS_PARAMS']

MODELS = ('averaged', 'printed', 'full', 'compare')

#: dynamics_node parameters that change what a sweep computes: the robot, the elliptic
#: forcing and the initial heading (the full model's start).
SI_SWEEPABLE = tuple(p.name for p in config.ROBOT_PARAMS) + (
    'forcing_a_m_s2', 'forcing_b_m_s2', 'initial_heading_rad')

#: The dimensionless base's names (bd-sim --dimensionless flags), with bd-sim's defaults.
DIMENSIONLESS_PARAMS: dict[str, Any] = {
    'robot_type': 'spring', 'R1': 1.3, 'R2': 0.7, 'delta': 0.01, 'eps': 0.05, 'alpha': 1.0,
    'k': 0.2, 'a': 1.0, 'b': 0.4, 'heading': 0.0}

_TOP_KEYS = ('base', 'model', 'vary', 'duration_s', 'duration', 'plot', 'batch_size')
DEFAULT_DURATION_S = 120.0                 # as bd-sim: ~5 time constants of the shipped robot
DEFAULT_DURATION_DIMLESS = 2 * math.pi * 1000


class SpecError(ValueError):
    """A bad sweep specification (one line, naming the key)."""


@dataclass(frozen=True)
class Axis:
    """One varied parameter: its values on the grid (or its random draws)."""

    name: str
    values: np.ndarray          # float, or object (strings) for robot_type
    random: bool = False
    log: bool = False           # logspace or log-uniform: plotted on a log axis


@dataclass(frozen=True)
class PlotSpec:
    """One PNG: ``value`` (one column, or several side by side) over ``x`` (and ``y``)."""

    x: str
    y: str | None
    values: tuple[str, ...]
    at: Mapping[str, Any] = field(default_factory=dict)
    x_per: str | None = None    # show x (y) divided by this base parameter (b/a, say)
    y_per: str | None = None

    @property
    def file_name(self) -> str:
        parts = ['_'.join(self.values), 'over', self.x] + ([self.y] if self.y else [])
        return '_'.join(parts) + '.png'


@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep: base values, model, axes, duration and plots.

    ``mode`` is ``'si'`` (a params file: ``base_values`` are the dynamics_node parameters) or
    ``'dimensionless'`` (``base_values`` are the paper's groups, :data:`DIMENSIONLESS_PARAMS`).
    ``duration`` is dimensionless (units of ``1/omega``) for a dimensionless base and seconds
    for an SI one.
    """

    path: str
    doc: dict
    mode: str
    base_source: str
    base_values: dict
    model: str
    axes: tuple[Axis, ...]
    duration: float
    plots: tuple[PlotSpec, ...]
    batch_size: int | None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    def points(self) -> dict[str, np.ndarray]:
        """Columns of the varied values, one row per point.

        Random axes give ``n`` joint draws; each is combined with every point of the grid of
        the other axes (first grid axis slowest).
        """
        grid = [a for a in self.axes if not a.random]
        rand = [a for a in self.axes if a.random]
        n_rand = len(rand[0].values) if rand else 1
        shape = [len(a.values) for a in grid]
        n_grid = int(np.prod(shape)) if grid else 1
        cols: dict[str, np.ndarray] = {}
        idx = np.indices(shape).reshape(len(shape), -1) if grid else np.zeros((0, 1), int)
        for a in self.axes:
            if a.random:
                cols[a.name] = np.repeat(a.values, n_grid)
            else:
                cols[a.name] = np.tile(a.values[idx[grid.index(a)]], n_rand)
        return cols

    @property
    def n_points(self) -> int:
        grid = [len(a.values) for a in self.axes if not a.random]
        rand = [len(a.values) for a in self.axes if a.random]
        return int(np.prod(grid)) * (rand[0] if rand else 1)

    def fingerprint(self) -> str:
        """Hash of everything the results depend on (base values, model, points, duration)."""
        doc = {'mode': self.mode, 'base': self.base_values, 'model': self.model,
               'duration': self.duration, 'batch_size': self.batch_size,
               'axes': [[a.name, [str(v) if isinstance(v, str) else repr(float(v))
                                  for v in a.values], a.random] for a in self.axes]}
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()
                              ).hexdigest()[:16]


# --------------------------------------------------------------------------- reading
def load_spec(path: str) -> SweepSpec:
    """Read and check the YAML sweep specification at ``path``."""
    try:
        doc = config.read_yaml(path)
    except ValueError as exc:
        raise SpecError(str(exc)) from None
    return parse_spec(doc, path)


def parse_spec(doc: Any, path: str = '<spec>') -> SweepSpec:
    """Check a parsed specification; ``path`` names it in errors and resolves a relative
    ``base`` file (relative to the working directory first, then to the spec's folder)."""
    if not isinstance(doc, dict):
        raise SpecError(f'{path}: expected a mapping with base, model, vary')
    unknown = sorted(set(doc) - set(_TOP_KEYS))
    if unknown:
        raise SpecError(f'{path}: {unknown[0]}: unknown key (known: {", ".join(_TOP_KEYS)})')
    mode, source, base = _base(doc.get('base'), path)
    model = doc.get('model', 'averaged')
    if model not in MODELS:
        raise SpecError(f'{path}: model: must be one of {", ".join(MODELS)}, got {model!r}')
    axes = _axes(doc.get('vary'), mode, path)
    duration = _duration(doc, mode, model, path)
    batch = doc.get('batch_size')
    if batch is not None and (isinstance(batch, bool) or not isinstance(batch, int)
                              or batch < 1):
        raise SpecError(f'{path}: batch_size: must be an integer >= 1, got {batch!r}')
    spec = SweepSpec(path=path, doc=doc, mode=mode, base_source=source, base_values=base,
                     model=model, axes=axes, duration=duration, plots=(), batch_size=batch)
    plots = _plots(doc.get('plot'), spec, path)
    return SweepSpec(**{**spec.__dict__, 'plots': plots})


def _base(base: Any, path: str) -> tuple[str, str, dict]:
    if base is None:
        raise SpecError(f'{path}: base: missing (a params file, or {{dimensionless: {{...}}}})')
    if isinstance(base, str):
        candidates = [base]
        if not os.path.isabs(base):
            candidates.append(os.path.join(os.path.dirname(os.path.abspath(path)), base))
        found = next((c for c in candidates if os.path.isfile(c)), None)
        if found is None:
            raise SpecError(f'{path}: base: no such params file {base!r}')
        try:
            values = config.load_params_file(found, 'dynamics_node')
        except ValueError as exc:
            raise SpecError(f'{path}: base: {" ".join(str(exc).split())}') from None
        try:
            config.robot_from_values(values)
        except ValueError as exc:
            raise SpecError(f'{path}: base: {found}: invalid robot: {exc}') from None
        return 'si', found, values
    if isinstance(base, dict) and set(base) == {'dimensionless'}:
        groups = base['dimensionless'] or {}
        if not isinstance(groups, dict):
            raise SpecError(f'{path}: base.dimensionless: expected a mapping of groups')
        values = dict(DIMENSIONLESS_PARAMS)
        for name, v in groups.items():
            values[name] = _dimensionless_value(name, v, f'{path}: base.dimensionless.{name}')
        if 'R1' in groups and 'R2' not in groups:
            values['R2'] = 2.0 - values['R1']
        elif 'R2' in groups and 'R1' not in groups:
            values['R1'] = 2.0 - values['R2']
        try:
            _dimensionless_robot(values)
        except ValueError as exc:
            raise SpecError(f'{path}: base.dimensionless: {exc}') from None
        return 'dimensionless', 'dimensionless', values
    raise SpecError(f'{path}: base: expected a params file path or {{dimensionless: {{...}}}}, '
                    f'got {base!r}')


def _dimensionless_robot(values: Mapping[str, Any]):
    from bd_ros.core.model.params import Dimensionless
    return Dimensionless(robot_type=values['robot_type'], R1=values['R1'], R2=values['R2'],
                         delta=values['delta'], eps=values['eps'], alpha=values['alpha'],
                         k=values['k'])


def _number(v: Any) -> Any:
    """YAML 1.1 reads ``1e-7`` (no dot) as a string: take such strings as the number."""
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            return v
    return v


def _dimensionless_value(name: str, v: Any, where: str) -> Any:
    if name not in DIMENSIONLESS_PARAMS:
        raise SpecError(f'{where}: unknown group (known: {", ".join(DIMENSIONLESS_PARAMS)})')
    v = _number(v)
    if name == 'robot_type':
        if v not in ('spring', 'rod'):
            raise SpecError(f"{where}: must be 'spring' or 'rod', got {v!r}")
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SpecError(f'{where}: expected a finite number, got {v!r}')
    return float(v)


def _check_value(name: str, v: Any, mode: str, where: str) -> Any:
    if mode == 'dimensionless':
        return _dimensionless_value(name, v, where)
    spec = next(p for p in config.DYNAMICS_PARAMS if p.name == name)
    v = _number(v)
    if spec.type is float and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    try:
        return spec.check(v)
    except ValueError as exc:
        raise SpecError(f'{where}: {exc}') from None


def _axes(vary: Any, mode: str, path: str) -> tuple[Axis, ...]:
    if not isinstance(vary, dict) or not vary:
        raise SpecError(f'{path}: vary: expected a mapping of parameter names to values')
    known = SI_SWEEPABLE if mode == 'si' else tuple(DIMENSIONLESS_PARAMS)
    all_names = {p.name for p in config.DYNAMICS_PARAMS}
    axes = []
    random_n = random_seed = None
    for name, entry in vary.items():
        where = f'{path}: vary.{name}'
        if name not in known:
            if mode == 'si' and name in all_names:
                raise SpecError(f'{where}: does not enter a sweep (vary the robot, '
                                f'forcing_a_m_s2, forcing_b_m_s2 or initial_heading_rad)')
            what = ('dynamics_node has no parameter of that name' if mode == 'si'
                    else f'not a group of the dimensionless base '
                         f'({", ".join(DIMENSIONLESS_PARAMS)})')
            raise SpecError(f'{where}: unknown parameter ({what})')
        text = name == 'robot_type'
        log = False
        is_random = False
        if isinstance(entry, list):
            values = [_check_value(name, v, mode, f'{where}[{i}]') for i, v in enumerate(entry)]
        elif isinstance(entry, dict) and len(entry) == 1 and not text:
            kind, arg = next(iter(entry.items()))
            if kind in ('linspace', 'logspace'):
                values = _space(kind, arg, where)
                log = kind == 'logspace'
            elif kind == 'random':
                values, n, seed, log = _random(arg, where)
                if random_n is not None and n != random_n:
                    raise SpecError(f'{where}: random.n = {n}, but another random parameter '
                                    f'has n = {random_n} (random parameters draw jointly)')
                if seed is not None and random_seed is not None and seed != random_seed:
                    raise SpecError(f'{where}: random.seed = {seed}, but another random '
                                    f'parameter has seed = {random_seed} (one joint draw)')
                random_n = n
                random_seed = seed if seed is not None else random_seed
                is_random = True
            else:
                raise SpecError(f'{where}: expected a list, {{linspace: [lo, hi, n]}}, '
                                f'{{logspace: [lo, hi, n]}} or {{random: {{...}}}}, '
                                f'got {kind!r}')
            values = [_check_value(name, v, mode, f'{where}') for v in values]
        else:
            raise SpecError(f'{where}: expected a list of values, {{linspace: [lo, hi, n]}}, '
                            f'{{logspace: [lo, hi, n]}} or {{random: {{...}}}}')
        if not values:
            raise SpecError(f'{where}: empty range (no values)')
        arr = np.array(values, dtype=object if text else float)
        axes.append(Axis(name, arr, is_random, log))
    # Joint random draws: one generator for all random axes, columns in spec order (until
    # here a random axis holds its bounds).
    rand = [a for a in axes if a.random]
    if rand:
        rng = np.random.default_rng(0 if random_seed is None else random_seed)
        u = rng.random((random_n, len(rand)))
        out = []
        for a in axes:
            if a.random:
                lo, hi = a.values
                col = u[:, rand.index(a)]
                vals = (np.exp(np.log(lo) + col * (np.log(hi) - np.log(lo))) if a.log
                        else lo + col * (hi - lo))
                vals = np.array([_check_value(a.name, float(v), mode, f'{path}: vary.{a.name}')
                                 for v in vals])
                a = Axis(a.name, vals, True, a.log)
            out.append(a)
        axes = out
    return tuple(axes)


def _space(kind: str, arg: Any, where: str) -> list[float]:
    if (not isinstance(arg, list) or len(arg) != 3
            or not all(isinstance(_number(v), (int, float)) and not isinstance(v, bool)
                       for v in arg)):
        raise SpecError(f'{where}: {kind}: expected [low, high, count], got {arg!r}')
    lo, hi, n = (_number(v) for v in arg)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise SpecError(f'{where}: {kind}: low and high must be finite, got {arg!r}')
    if n != int(n) or n < 1:
        raise SpecError(f'{where}: empty range ({kind} count must be an integer >= 1, '
                        f'got {n!r})')
    if kind == 'logspace':
        if lo <= 0 or hi <= 0:
            raise SpecError(f'{where}: logspace: low and high must be > 0 (the values '
                            f'themselves, not exponents), got {arg!r}')
        return np.geomspace(lo, hi, int(n)).tolist()
    return np.linspace(lo, hi, int(n)).tolist()


def _random(arg: Any, where: str):
    if not isinstance(arg, dict):
        raise SpecError(f'{where}: random: expected {{low, high, n, seed, log}}')
    extra = sorted(set(arg) - {'low', 'high', 'n', 'seed', 'log'})
    if extra:
        raise SpecError(f'{where}: random.{extra[0]}: unknown key (low, high, n, seed, log)')
    try:
        lo, hi = float(_number(arg['low'])), float(_number(arg['high']))
        n = arg['n']
    except KeyError as exc:
        raise SpecError(f'{where}: random.{exc.args[0]}: missing') from None
    except (TypeError, ValueError):
        raise SpecError(f'{where}: random: low and high must be numbers') from None
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SpecError(f'{where}: empty range (random.n must be an integer >= 1, got {n!r})')
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
        raise SpecError(f'{where}: random: need finite low <= high, got {lo!r}, {hi!r}')
    seed = arg.get('seed')
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise SpecError(f'{where}: random.seed: must be an integer >= 0, got {seed!r}')
    log = arg.get('log', False)
    if not isinstance(log, bool):
        raise SpecError(f'{where}: random.log: must be true or false, got {log!r}')
    if log and lo <= 0:
        raise SpecError(f'{where}: random: log needs low > 0, got {lo!r}')
    return [lo, hi], n, seed, log


def _duration(doc: dict, mode: str, model: str, path: str) -> float:
    key = 'duration_s' if mode == 'si' else 'duration'
    other = 'duration' if mode == 'si' else 'duration_s'
    if other in doc:
        unit = ('seconds go with a params-file base' if other == 'duration_s'
                else 'the dimensionless duration (1/omega) goes with a dimensionless base')
        raise SpecError(f'{path}: {other}: {unit}; use {key}')
    v = doc.get(key, DEFAULT_DURATION_S if mode == 'si' else DEFAULT_DURATION_DIMLESS)
    v = _number(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v)
                                                                       and v > 0):
        raise SpecError(f'{path}: {key}: must be a positive number, got {v!r}')
    return float(v)


def _plots(plots: Any, spec: SweepSpec, path: str) -> tuple[PlotSpec, ...]:
    from .evaluate import result_columns
    if plots is None:
        return ()
    if not isinstance(plots, list):
        raise SpecError(f'{path}: plot: expected a list of {{x, y, value}} entries')
    columns = set(result_columns(spec.mode, spec.model))
    names = spec.names
    out = []
    for i, p in enumerate(plots):
        where = f'{path}: plot[{i}]'
        if not isinstance(p, dict):
            raise SpecError(f'{where}: expected {{x: .., y: .., value: ..}}')
        keys = ('x', 'y', 'value', 'at', 'x_per', 'y_per')
        extra = sorted(set(p) - set(keys))
        if extra:
            raise SpecError(f'{where}.{extra[0]}: unknown key ({", ".join(keys)})')
        for key in ('x_per', 'y_per'):
            per = p.get(key)
            if per is not None and (per in names or not isinstance(
                    spec.base_values.get(per), float) or spec.base_values[per] == 0):
                raise SpecError(f'{where}.{key}: {per!r} is not a non-zero number of the base '
                                f'that is held fixed (a varied parameter cannot divide an axis)')
        for key in ('x', 'y'):
            if key in p and p[key] not in names:
                raise SpecError(f'{where}.{key}: {p[key]!r} is not a varied parameter '
                                f'({", ".join(names)})')
        if 'x' not in p:
            raise SpecError(f'{where}.x: missing (a varied parameter)')
        values = p.get('value')
        values = [values] if isinstance(values, str) else values
        if not values or not isinstance(values, list):
            raise SpecError(f'{where}.value: missing (a result column, or a list of them)')
        for v in values:
            if v not in columns:
                raise SpecError(f'{where}.value: {v!r} is not a result column of model '
                                f'{spec.model} ({", ".join(sorted(columns))})')
        at = p.get('at') or {}
        if not isinstance(at, dict):
            raise SpecError(f'{where}.at: expected a mapping of varied parameters to values')
        for k in at:
            if k not in names or k in (p['x'], p.get('y')):
                raise SpecError(f'{where}.at.{k}: not a varied parameter off the plot axes')
        out.append(PlotSpec(p['x'], p.get('y'), tuple(values), at, p.get('x_per'),
                            p.get('y_per')))
    return tuple(out)
