"""``bd-report ENSEMBLE.json``: the mean squared displacement of a ``bd-sim --runs N --json``
ensemble against time, with the theory line.

Draws ``msd.png``: the spread about the ensemble mean ``<|X - <X>|^2>`` (the diffusive part;
with zero forcing it is the mean squared displacement) and the mean squared displacement from
the start, against ``4 D_t t`` with ``D_t`` of the theory (docs/noise.md section 2), with the
band of four standard errors of the spread for ``N`` runs.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ['is_ensemble_file', 'load_ensemble', 'format_ensemble', 'plot_msd']


def is_ensemble_file(path: str) -> bool:
    """True for a ``.json`` file (a ``bd-sim --json`` document), not a log."""
    return Path(path).suffix == '.json' and Path(path).is_file()


def load_ensemble(path: str) -> dict[str, Any]:
    """The ``ensemble`` of a ``bd-sim --runs N --json`` document; ``ValueError`` naming the
    file if it has none."""
    try:
        doc = json.loads(Path(path).read_text(encoding='utf-8'))
    except json.JSONDecodeError as exc:
        raise ValueError(f'{path}: not JSON ({exc.msg} at line {exc.lineno})') from None
    if not isinstance(doc, dict) or not isinstance(doc.get('ensemble'), dict):
        raise ValueError(f'{path}: no ensemble (write one with bd-sim --runs N --json)')
    ens = doc['ensemble']
    for key in ('times', 'msd', 'spread', 'theory_translational_diffusion_m2_s', 'n_runs'):
        if key not in ens:
            raise ValueError(f'{path}: ensemble without {key}')
    return ens


def format_ensemble(ens: dict[str, Any]) -> str:
    fit, theory = (ens['fitted_translational_diffusion_m2_s'],
                   ens['theory_translational_diffusion_m2_s'])
    return '\n'.join([
        f'ensemble of {ens["n_runs"]} runs over {ens["times"][-1]:.4g} s',
        f'mean squared displacement {ens["mean_squared_displacement"] * 1e12:.4g} um^2',
        f'D_t fitted {fit:.4g} m^2/s, theory {theory:.4g} m^2/s'
        + ('' if fit is None or not math.isfinite(fit) or theory == 0
           else f' (ratio {fit / theory:.3f})')])


def plot_msd(ens: dict[str, Any], out_dir: Path) -> Path:
    """Write ``msd.png`` into ``out_dir``; return its path."""
    from bd_ros.extras import require
    matplotlib = require('matplotlib', 'plots', 'bd-report\'s plots')
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    t = np.asarray(ens['times'])
    theory = 4 * ens['theory_translational_diffusion_m2_s'] * t
    n = ens['n_runs']
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    ax.plot(t, np.asarray(ens['spread']) * 1e12, 'o', ms=3, label='spread about the mean')
    ax.plot(t, np.asarray(ens['msd']) * 1e12, '.', ms=3, color='0.5',
            label='mean squared displacement')
    ax.plot(t, theory * 1e12, 'k-', label=r'theory $4 D_t t$')
    if n > 1:
        band = 4 * math.sqrt(2 / (n - 1)) * theory
        ax.fill_between(t, (theory - band) * 1e12, (theory + band) * 1e12, color='k',
                        alpha=0.1, label='4 standard errors')
    ax.set_xlabel('time [s]')
    ax.set_ylabel(r'[$\mu$m$^2$]')
    ax.set_title(f'{n} runs')
    ax.legend()
    fig.tight_layout()
    path = out_dir / 'msd.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
