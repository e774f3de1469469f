"""``bd-sim --temperature K --runs N``: an ensemble of noisy runs of one robot, and its statistics.

Run ``i`` is robot ``i`` of a :class:`~bd_ros.core.world.cell.Cell` of identical robots (a dilute
cell: they do not interact), so run ``i`` draws noise stream ``i`` of the seed; run 0 is the
trajectory the dynamics node simulates with the same parameters and seed. The statistics:

* the mean displacement from the start and the mean squared displacement, at ``samples``
  times;
* the spread about the ensemble mean, ``<|X - <X>|^2>``, and the translational diffusion
  coefficient fitted to it, ``D_fit = sum(s_k t_k) / (4 sum t_k^2)`` (least squares of
  ``4 D t`` through the origin), against the theory ``D_t`` (docs/noise.md section 2) with the
  standard error of the spread at one time in units of ``D_t``, ``D_t sqrt(2 / (N - 1))`` (a
  2D spread of N runs has ``2 (N - 1)`` degrees of freedom), the scale of the fit's error.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from bd_ros.core.model.angles import wrap_angle
from bd_ros.core.world.cell import Cell, CellRobot
from bd_ros.core.model.noise import diffusion_coefficients

__all__ = ['run_ensemble', 'ensemble_statistics', 'text_ensemble']


def run_ensemble(case, runs: int, samples: int = 50) -> tuple[dict[str, Any], np.ndarray]:
    """Run ``runs`` copies of the case's SI robot with its noise; return the ensemble document
    and the final continuous states ``(runs, 3)`` (x, y in m, heading in rad)."""
    robot = case.robot
    x0, y0, phi0 = case.state0
    L = case.length_scale
    start = (x0 * L, y0 * L, phi0)
    a, b = case.elliptic
    # The stiffness is the robot's own (a rod keeps its length oscillation).
    cell = Cell([CellRobot(f'run{i}', robot, initial_pose=start) for i in range(runs)],
                case.model, (a, b, None), noise=case.noise)
    t_end = case.end_time
    times = t_end * np.arange(1, samples + 1) / samples
    xy = np.empty((samples, runs, 2))
    done = 0.0
    for k, t in enumerate(times):
        cell.advance(t - done)
        done = t
        xy[k] = cell.poses[:, :2]
    final = np.column_stack([xy[-1], cell.continuous_headings])
    doc = ensemble_statistics(times, xy, np.array(start[:2]),
                              diffusion_coefficients(robot, case.noise.temperature_k)[0])
    doc.update(temperature_k=case.noise.temperature_k, seed=case.noise.seed,
               noise_step_s=case.noise.step_s,
               background_velocity_m_s=list(case.noise.background_velocity_m_s))
    doc['runs'] = [{'final': {'x': float(x), 'y': float(y), 'heading': wrap_angle(float(h))}}
                   for x, y, h in final]
    return doc, final


def ensemble_statistics(times: np.ndarray, xy: np.ndarray, start: np.ndarray,
                        theory_d_t: float) -> dict[str, Any]:
    """Statistics of positions ``xy`` of shape ``(samples, runs, 2)`` at ``times`` (see the
    module docstring)."""
    n = xy.shape[1]
    disp = xy - start
    msd = np.mean(np.sum(disp ** 2, axis=2), axis=1)
    mean = xy.mean(axis=1, keepdims=True)
    spread = np.sum((xy - mean) ** 2, axis=2).sum(axis=1) / max(n - 1, 1)
    fitted = float(np.sum(spread * times) / (4 * np.sum(times ** 2))) if n > 1 else math.nan
    return {
        'n_runs': n,
        'times': times.tolist(),
        'mean_displacement': disp[-1].mean(axis=0).tolist(),
        'mean_squared_displacement': float(msd[-1]),
        'msd': msd.tolist(),
        'spread': spread.tolist(),
        'fitted_translational_diffusion_m2_s': fitted,
        'theory_translational_diffusion_m2_s': theory_d_t,
        'fit_standard_error_m2_s': (theory_d_t * math.sqrt(2 / (n - 1)) if n > 1
                                    else math.nan),
    }


def text_ensemble(doc: dict[str, Any]) -> list[str]:
    """The ensemble's lines of ``bd-sim``'s text output."""
    dx, dy = doc['mean_displacement']
    fit, theory = (doc['fitted_translational_diffusion_m2_s'],
                   doc['theory_translational_diffusion_m2_s'])
    lines = ['', f'ensemble of {doc["n_runs"]} runs at {doc["temperature_k"]:g} K '
                 f'(seed {doc["seed"]}, noise step {doc["noise_step_s"]:g} s):',
             f'  mean displacement        ({dx * 1e6:.4g}, {dy * 1e6:.4g}) um',
             f'  mean squared displacement {doc["mean_squared_displacement"] * 1e12:.4g} um^2']
    if math.isfinite(fit):
        lines.append(f'  D_t fitted to the spread {fit:.4g} m^2/s (theory {theory:.4g} m^2/s, '
                     f'standard error {doc["fit_standard_error_m2_s"]:.2g})')
    return lines
