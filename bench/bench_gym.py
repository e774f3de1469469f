"""Benchmark of the batched Gymnasium environment against gymnasium's own SyncVectorEnv.

``python bench/bench_gym.py [--num-envs 64] [--steps 300] [--config PATH] [--temperature K]
[--json OUT]``

Both vector environments run ``--num-envs`` copies of ``bd_ros/Cell-v0`` (default: the shipped
``config/cell_steering.yaml``, three robots, 1 s control period), in the same run, one after the
other: :class:`bd_ros.gym.CellVectorEnv` (every copy's robots in one array call) and
``gymnasium.vector.SyncVectorEnv`` of the single :class:`bd_ros.gym.CellEnv` (the copies one by
one). Each is reset with the same seed and stepped with the same uniform random actions
(next-step autoreset, episodes of 100 steps so that resets are part of the cost), after a
warm-up of a few steps (numba's compilation is not timed). Printed: environment steps per
second (copies times vector steps over wall time) of each, and their ratio. The goal is a
ratio of at least 10 at 64 environments.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import gymnasium as gym  # noqa: E402

from bd_ros.gym import CellEnv, CellVectorEnv  # noqa: E402
from bd_ros.gym.scenario import find_config  # noqa: E402

WARMUP_STEPS = 5
EPISODE_STEPS = 100


def steps_per_second(vec, actions: np.ndarray) -> float:
    """Environment steps per second of ``vec`` over ``actions`` ``(steps, num_envs, 3)``."""
    vec.reset(seed=0)
    for a in actions[:WARMUP_STEPS]:
        vec.step(a)
    t0 = time.perf_counter()
    for a in actions[WARMUP_STEPS:]:
        vec.step(a)
    wall = time.perf_counter() - t0
    return (actions.shape[0] - WARMUP_STEPS) * actions.shape[1] / wall


def with_temperature(config: str, temperature_k: float) -> str:
    """A copy of ``config`` whose dynamics node runs at ``temperature_k``."""
    import yaml
    doc = yaml.safe_load(Path(config).read_text())
    for key, section in doc.items():
        if str(key).endswith('dynamics_node'):
            section['ros__parameters']['temperature_k'] = temperature_k
    fd, path = tempfile.mkstemp(suffix='.yaml')
    with os.fdopen(fd, 'w') as f:
        yaml.safe_dump(doc, f)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--num-envs', type=int, default=64)
    p.add_argument('--steps', type=int, default=300, help='vector steps timed per env')
    p.add_argument('--config', default=find_config('cell_steering.yaml'))
    p.add_argument('--temperature', type=float, default=0.0,
                   help='thermal noise of the robots [K] (0: the configuration\'s)')
    p.add_argument('--json', help='write the figures here')
    args = p.parse_args(argv)
    config = with_temperature(args.config, args.temperature) if args.temperature else args.config
    kw = dict(config=config, max_steps=EPISODE_STEPS)
    n = args.num_envs
    actions = np.random.default_rng(0).uniform(-1, 1, (args.steps + WARMUP_STEPS, n, 3))
    batched = steps_per_second(CellVectorEnv(n, **kw), actions)
    sync = steps_per_second(
        gym.vector.SyncVectorEnv([lambda: CellEnv(**kw) for _ in range(n)],
                                 autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP), actions)
    robots = CellEnv(**kw).scenario.n
    print(f'bd_ros/Cell-v0, {robots} robots per env, {n} envs, {args.steps} vector steps, '
          f'temperature {args.temperature or "as configured"}')
    print(f'  CellVectorEnv (one array call):  {batched:12.0f} env steps/s')
    print(f'  SyncVectorEnv of CellEnv:        {sync:12.0f} env steps/s')
    print(f'  ratio:                           {batched / sync:12.1f}x  (goal >= 10x)')
    if args.json:
        Path(args.json).write_text(json.dumps({
            'num_envs': n, 'robots_per_env': robots, 'steps': args.steps,
            'temperature_k': args.temperature, 'batched_steps_per_s': batched,
            'sync_steps_per_s': sync, 'ratio': batched / sync}, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
