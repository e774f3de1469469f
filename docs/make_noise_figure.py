"""Draw docs/noise_trajectory.png: the small robot of config/small_robot.yaml at room
temperature, noisy trajectories (seeds 0 to 4) against the noise-free one.

Run from the repository: ``python docs/make_noise_figure.py``. Uses the core only (the same
Simulator the dynamics node and bd-sim run).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib
import numpy as np

from bd_ros import config
from bd_ros.core.model.noise import noise_diagnostics
from bd_ros.core.world.build import initial_forcing, make_simulator

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
DURATION_S, SAMPLES, SEEDS = 2400.0, 600, range(5)


def trajectory(values) -> np.ndarray:
    sim = make_simulator(values)
    out = [sim.pose[:2]]
    for _ in range(SAMPLES):
        sim.advance(DURATION_S / SAMPLES)
        out.append(sim.pose[:2])
    return np.array(out) * 1e6


def main() -> None:
    values = config.load_params_file(str(HERE.parent / 'config' / 'small_robot.yaml'))
    free = trajectory(dict(values, temperature_k=0.0))
    fig, ax = plt.subplots(figsize=(6.5, 5))
    for seed in SEEDS:
        xy = trajectory(dict(values, noise_seed=seed))
        ax.plot(xy[:, 0], xy[:, 1], lw=0.8, label=f'293 K, seed {seed}')
    ax.plot(free[:, 0], free[:, 1], 'k-', lw=2, label='no noise')
    sim = make_simulator(values)
    speed = sim.prediction().stable_states[0].speed_m_s
    d = noise_diagnostics(sim.robot, values['temperature_k'], speed)
    ax.set_title(f'small robot, {DURATION_S:g} s: Pe = {d.peclet_number:.0f} over its length, '
                 f'drift dominates after {d.drift_dominates_after_s:.0f} s', fontsize=9)
    ax.set_xlabel('x [um]')
    ax.set_ylabel('y [um]')
    ax.set_aspect('equal', 'datalim')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(HERE / 'noise_trajectory.png', dpi=110)
    print(HERE / 'noise_trajectory.png', initial_forcing(values))


if __name__ == '__main__':
    main()
