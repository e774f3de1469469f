"""How different two robots must be to be steered apart: relative speed against steering ratio.

Two robots of the shipped build (config/bd_ros.yaml) in one cell, the second's spring
``q`` times stiffer (``stiffness_scale`` 1 and ``q``: their steering ratios differ by ``q``).
Over every forcing of the amplitude bound (ellipse angles on the box ``|a|, |b| <= A``, 721 of
them) and commanded stiffnesses (200, log-spaced over the bounds), both settled
(the closed-form stable headings of ``CellResponse.settled``), the largest speed at which they
move apart: how fast one forcing can change their separation. Printed per ``q``: that speed, as
a fraction of the faster robot's top speed, the heading difference there (against its bound
``acos(1 / q) / 2``, reached where the stiffer robot's lock is marginal), and the time to move
them a given distance apart at that speed: a lower bound on the time a planner needs to send
two such robots to goals that far apart in different directions.

Run: ``python bench/bench_steering_ratio.py [--distance-mm 1] [--amplitude 300]``.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bd_ros.config import load_params_file, robot_from_values  # noqa: E402
from bd_ros.core.control.ensemble_response import CellResponse, ModelRobot  # noqa: E402

RATIOS = (1.01, 1.03, 1.1, 1.3, 2.0, 4.0)


def box_forcings(amplitude: float, n_angles: int = 721):
    """``(a, b)`` on the boundary of ``|a|, |b| <= amplitude``, by ellipse angle."""
    th = np.linspace(-0.5 * math.pi, 0.5 * math.pi, n_angles)
    c, s = np.cos(th), np.sin(th)
    scale = amplitude / np.maximum(np.abs(c), np.abs(s))
    return c * scale, s * scale


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--distance-mm', type=float, default=1.0)
    p.add_argument('--amplitude', type=float, default=300.0, help='|a|, |b| bound [m/s^2]')
    p.add_argument('--min-stiffness', type=float, default=1e-7)
    p.add_argument('--max-stiffness', type=float, default=1e-4)
    args = p.parse_args(argv)
    base = robot_from_values(load_params_file(str(ROOT / 'config' / 'bd_ros.yaml')))
    a, b = box_forcings(args.amplitude)
    s = np.geomspace(args.min_stiffness, args.max_stiffness, 200)
    A, S = np.meshgrid(a, s, indexing='ij')
    B, _ = np.meshgrid(b, s, indexing='ij')
    print(f'two robots of the shipped build, springs 1 : q; |a|, |b| <= {args.amplitude:g} '
          f'm/s^2, stiffness in [{args.min_stiffness:g}, {args.max_stiffness:g}] N/m')
    print(f'{"q":>6} {"apart um/s":>11} {"of top":>7} {"dphi deg":>9} {"bound deg":>10} '
          f'{args.distance_mm:g} mm apart in s')
    for q in RATIOS:
        model = CellResponse([ModelRobot(base, 1.0), ModelRobot(base, q)])
        h, v = model.settled(np.zeros(A.shape + (2,)), A, B, S)
        ok = np.all(np.isfinite(h), axis=-1)
        apart = np.where(ok, np.linalg.norm(v[..., 0, :] - v[..., 1, :], axis=-1), 0.0)
        top = np.max(np.where(ok[..., None], np.linalg.norm(v, axis=-1), 0.0))
        k = np.unravel_index(np.argmax(apart), apart.shape)
        dphi = abs(h[k][0] - h[k][1])
        print(f'{q:6.2f} {apart[k] * 1e6:11.4f} {apart[k] / top:7.3f} '
              f'{math.degrees(dphi):9.2f} {math.degrees(0.5 * math.acos(1 / q)):10.2f} '
              f'{args.distance_mm * 1e-3 / apart[k]:10.0f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
