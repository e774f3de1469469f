"""docs/gym_episode.png: one bd_ros/Cell-v0 episode with the planner policy, one with random
actions, drawn by the environment's own ``render()``.

``python docs/make_gym_figure.py`` (from the repository root, in the quick start's venv).
Prints each episode's steps, return and final distances.
"""
from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import bd_ros.gym  # noqa: E402,F401  (registers the environments)
from bd_ros.gym import PlannerPolicy, RandomPolicy  # noqa: E402

#: A goal per robot, 20 to 28 um from its start in the shipped cell (config/cell_steering.yaml).
GOALS = np.array([[20e-6, 0.0], [50e-6, 20e-6], [-20e-6, 50e-6]])


def episode(policy, env, seed: int = 0):
    obs, info = env.reset(seed=seed)
    if hasattr(policy, 'reset'):
        policy.reset()
    ret, steps = 0.0, 0
    while True:
        obs, r, te, tr, info = env.step(policy(obs))
        ret, steps = ret + r, steps + 1
        if te or tr:
            break
    return env.render(), steps, ret, info['distances_m'], te


def main() -> int:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.2))
    for ax, name in zip(axes, ('planner', 'random')):
        env = gym.make('bd_ros/Cell-v0', render_mode='rgb_array', goals=GOALS,
                       control_period_s=4.0, max_steps=300)
        policy = PlannerPolicy(env) if name == 'planner' else RandomPolicy(env, seed=0)
        img, steps, ret, dist, reached = episode(policy, env)
        print(f'{name}: {steps} steps, return {ret:.2f}, final distances '
              f'{np.round(dist * 1e6, 2).tolist()} um, {"reached" if reached else "truncated"}')
        ax.imshow(img)
        ax.set_axis_off()
        ax.set_title(f'{name} policy: {steps} steps of 4 s, return {ret:.1f}, '
                     f'{"goals reached" if reached else "truncated"}', fontsize=10)
    fig.tight_layout()
    out = REPO / 'docs' / 'gym_episode.png'
    fig.savefig(out, dpi=80)
    print(out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
