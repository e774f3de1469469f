"""Make docs/convergence.png: averaged (corrected and printed) against the full model.

For the rod and the spring robot under the paper's elliptic forcing, the relative error of the
mean rotation rate and of the drift velocity against direct simulation, as ``eps`` and
``delta = eps/4`` shrink together. Run: ``python docs/make_convergence_figure.py``.
"""
from pathlib import Path

import matplotlib
matplotlib.use('Agg')
import matplotlib.ticker  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bd_ros.core import Dimensionless, Forcing  # noqa: E402
from bd_ros.core.model.validation import rate_errors  # noqa: E402

EPS = np.array([0.08, 0.04, 0.02, 0.01, 0.005])
CASES = {'spring (k* = 0.2)': dict(robot_type='spring', R1=1.3, R2=0.7, k=0.2),
         'rod (lt = sin t)': dict(robot_type='rod', R1=1.3, R2=0.7)}


def main(out=Path(__file__).with_name('convergence.png')):
    f = Forcing.elliptic(1.0, 0.4)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for ax, (title, kw) in zip(axes, CASES.items()):
        for variant, style in (('averaged', '-o'), ('printed', '--s')):
            errs = np.array([rate_errors(Dimensionless(eps=e, delta=e / 4, **kw), f, variant)
                             for e in EPS])
            label = 'corrected' if variant == 'averaged' else 'as printed'
            ax.loglog(EPS, errs[:, 0], style, label=f'{label}: rotation rate')
            ax.loglog(EPS, errs[:, 1], style, mfc='none', label=f'{label}: velocity')
        ax.loglog(EPS, EPS * 2, ':', color='grey', label='slope 1 (first order)')
        ax.set_title(f'{title}, a = 1, b = 0.4')
        ax.set_xticks(EPS, [f'{e:g}' for e in EPS])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel('eps  (delta = eps / 4)')
        ax.grid(True, which='both', alpha=0.3)
    axes[0].set_ylabel('relative error against the full model')
    axes[1].legend(fontsize=8, loc='lower right')
    fig.suptitle('Averaged models against direct simulation of the full equations')
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(out)


if __name__ == '__main__':
    main()
