"""PNG maps of a sweep's table: a heat map over two varied parameters, a line over one.

Several values of one plot entry are drawn side by side in one figure. Parameters varied but
not on the plot's axes are held at the entry's ``at`` values (nearest point), or at their
first values. Angles use a cyclic colour map, relative errors a logarithmic one; a cell
without a value (no straight motion, for the heading, course and speed) is grey.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from .spec import PlotSpec, SweepSpec

__all__ = ['plot_entry', 'base_note']

_ANGLES = ('heading_rad', 'course_rad', 'full_heading_rad')
_NO_VALUE = '#d9d9d9'


def _select(table: dict[str, np.ndarray], spec: SweepSpec, p: PlotSpec
            ) -> tuple[np.ndarray, list[str]]:
    """Rows of the plot (the other axes held fixed) and the title's note of what is held."""
    keep = np.ones(len(table['point']), dtype=bool)
    notes = []
    for a in spec.axes:
        if a.name in (p.x, p.y):
            continue
        col = table[a.name]
        want = p.at.get(a.name, a.values[0])
        if col.dtype == object:
            held = want
        else:
            held = col[np.argmin(np.abs(col.astype(float) - float(want)))]
        keep &= col == held
        notes.append(f'{a.name} = {held:.4g}' if not isinstance(held, str)
                     else f'{a.name} = {held}')
    return keep, notes


def _numeric(name: str, col: np.ndarray) -> tuple[np.ndarray, list[str] | None]:
    """A column as numbers; categories (the regime) as codes with their names."""
    if col.dtype == object:
        names = sorted(set(col.tolist()))
        return np.array([names.index(v) for v in col], dtype=float), names
    return col.astype(float), None


def _per(spec: SweepSpec, name: str | None) -> float:
    """The base value an axis is divided by (1 for none)."""
    return 1.0 if name is None else float(spec.base_values[name])


def _label(name: str, per: str | None) -> str:
    return name if per is None else f'{name} / {per}'


def _norm(name: str, values: np.ndarray):
    from matplotlib.colors import LogNorm, Normalize
    finite = values[np.isfinite(values)]
    if name in _ANGLES:
        lo = 0.0 if name == 'heading_rad' else -math.pi
        return Normalize(lo, math.pi), 'twilight'
    if name.endswith('_error') and finite.size and np.all(finite > 0):
        return LogNorm(finite.min(), max(finite.max(), finite.min() * 1.0001)), 'viridis'
    return None, 'viridis'


def _axis_scale(spec: SweepSpec, name: str) -> str:
    a = next(a for a in spec.axes if a.name == name)
    return 'log' if a.log else 'linear'


def _edges(v: np.ndarray, log: bool) -> np.ndarray:
    """Cell edges around sorted centres ``v``."""
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if log else np.array([v[0] - 0.5, v[0] + 0.5])
    t = np.log(v) if log else v
    mid = 0.5 * (t[1:] + t[:-1])
    e = np.concatenate([[t[0] - (mid[0] - t[0])], mid, [t[-1] + (t[-1] - mid[-1])]])
    return np.exp(e) if log else e


def _heat(ax, fig, x, y, z, name, cats, spec, p, gridded):
    import matplotlib.pyplot as plt
    norm, cmap_name = _norm(name, z)
    cmap = plt.get_cmap(cmap_name if cats is None else 'tab10').with_extremes(bad=_NO_VALUE)
    xlog = _axis_scale(spec, p.x) == 'log'
    ylog = _axis_scale(spec, p.y) == 'log'
    if gridded:
        xs, ys = np.unique(x), np.unique(y)
        Z = np.full((ys.size, xs.size), np.nan)
        Z[np.searchsorted(ys, y), np.searchsorted(xs, x)] = z
        kw = {'norm': norm} if norm is not None else {}
        if cats is not None:
            kw = {'vmin': -0.5, 'vmax': 9.5}
        m = ax.pcolormesh(_edges(xs, xlog), _edges(ys, ylog), np.ma.masked_invalid(Z),
                          cmap=cmap, shading='flat', **kw)
    else:
        kw = {'norm': norm} if norm is not None else {}
        ax.set_facecolor('white')
        m = ax.scatter(x, y, c=z, cmap=cmap, s=16, plotnonfinite=True,
                       **kw)
    ax.set_xscale('log' if xlog else 'linear')
    ax.set_yscale('log' if ylog else 'linear')
    ax.set_ylabel(_label(p.y, p.y_per))
    bar = fig.colorbar(m, ax=ax)
    if cats is not None:
        bar.set_ticks(range(len(cats)))
        bar.set_ticklabels(cats)
        m.set_clim(-0.5, 9.5)
        bar.ax.set_ylim(-0.5, len(cats) - 0.5)
    bar.set_label(name)


def plot_entry(table: dict[str, np.ndarray], spec: SweepSpec, p: PlotSpec, path: str,
               extra_title: str = '') -> str:
    """Draw one plot entry of the spec into ``path`` (PNG); returns ``path``."""
    from bd_ros.extras import require
    matplotlib = require('matplotlib', 'sweep', 'bd-sweep\'s plots')
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    keep, notes = _select(table, spec, p)
    n = len(p.values)
    fig, axes = plt.subplots(1, n, figsize=(5.6 * n, 4.4), squeeze=False)
    x = table[p.x][keep].astype(float) / _per(spec, p.x_per)
    gridded = p.y is not None and not any(a.random for a in spec.axes
                                          if a.name in (p.x, p.y))
    for ax, name in zip(axes[0], p.values):
        z, cats = _numeric(name, table[name][keep])
        if p.y is None:
            order = np.argsort(x)
            if cats is None:
                ax.plot(x[order], z[order], '.-')
            else:
                ax.plot(x[order], z[order], '.')
                ax.set_yticks(range(len(cats)), cats)
            ax.set_xscale(_axis_scale(spec, p.x))
            ax.set_ylabel(name)
            if name.endswith('_error') and np.all(z[np.isfinite(z)] > 0):
                ax.set_yscale('log')
            ax.grid(True, alpha=0.3)
        else:
            y = table[p.y][keep].astype(float) / _per(spec, p.y_per)
            _heat(ax, fig, x, y, z, name, cats, spec, p, gridded)
        ax.set_xlabel(_label(p.x, p.x_per))
        ax.set_title(name, fontsize=10)
    title = f'bd-sweep: {spec.model} model'
    if notes:
        title += ' at ' + ', '.join(notes)
    if extra_title:
        title += '\n' + extra_title
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def base_note(spec: SweepSpec) -> str:
    """What the base holds fixed that a reader of the figure needs (forcing, run length)."""
    b: dict[str, Any] = spec.base_values
    if spec.mode == 'si':
        keys = ('forcing_a_m_s2', 'forcing_b_m_s2', 'stiffness_n_m')
        heading, run = 'initial_heading_rad', f'{spec.duration:.4g} s'
    else:
        keys = ('a', 'b', 'k', 'eps', 'delta', 'alpha')
        heading, run = 'heading', f'{spec.duration / (2 * math.pi):.4g} periods'
    fixed = [f'{k} = {b[k]:.4g}' for k in keys if k not in spec.names]
    if spec.model in ('full', 'compare'):
        fixed.append(f'full model over {run} from heading {b[heading]:.3g} rad')
    return ', '.join(fixed) + '; grey: no value (no straight motion, or none measured)'
