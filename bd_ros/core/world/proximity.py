"""How close the robots of a cell come to one another over a run.

The cell model is dilute: robots do not interact, so two robots closer than the larger of
their rest lengths (their springs overlap) are outside it, and a plan that drives two robots
through each other is not a plan a lab could run. :class:`Proximity` watches the poses a run
produces and keeps, from its start:

- the closest approach of any two robots (distance between their centres of reaction, the
  pair, and the simulated time);
- every pair that has come closer than the larger of its rest lengths, each once, with the
  time it first did and the closest it came (:meth:`Proximity.update` returns the pairs new
  at that call, so that a caller can say so once per pair).

Poses are sampled where the caller looks (each tick of the dynamics node, each step of a loop):
between samples a robot moves a small fraction of its length.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ['Approach', 'Proximity', 'closest_pair', 'overlapping_pairs']


def closest_pair(xy: np.ndarray) -> tuple[int, int, float] | None:
    """``(i, j, distance)`` with ``i < j`` of the two closest points of ``xy`` (shape
    ``(n, 2)``), ``None`` for fewer than two."""
    n = len(xy)
    if n < 2:
        return None
    if n <= 64:     # all pairs: cheaper than building a tree
        d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
        d[np.tril_indices(n)] = np.inf
        k = int(np.argmin(d))
        i, j = divmod(k, n)
        return i, j, float(d[i, j])
    from scipy.spatial import cKDTree   # imported where used: scipy.spatial is slow to import
    dist, idx = cKDTree(xy).query(xy, k=2)
    i = int(np.argmin(dist[:, 1]))
    j = int(idx[i, 1])
    return min(i, j), max(i, j), float(dist[i, 1])


def overlapping_pairs(xy: np.ndarray, rest_length_m: np.ndarray) -> list[tuple[int, int, float]]:
    """Pairs ``(i, j, distance)``, ``i < j``, closer than the larger of their rest lengths,
    sorted by distance."""
    if len(xy) < 2:
        return []
    from scipy.spatial import cKDTree
    L = np.asarray(rest_length_m, float)
    pairs = cKDTree(xy).query_pairs(float(L.max()), output_type='ndarray')
    if pairs.size == 0:
        return []
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.hypot(*(xy[i] - xy[j]).T)
    keep = d < np.maximum(L[i], L[j])
    i, j, d = np.minimum(i, j)[keep], np.maximum(i, j)[keep], d[keep]
    order = np.argsort(d, kind='stable')
    return [(int(i[k]), int(j[k]), float(d[k])) for k in order]


@dataclass
class Approach:
    """Two robots (indices ``i < j``) at ``distance_m`` at simulated time ``t_s``."""

    i: int
    j: int
    distance_m: float
    t_s: float


class Proximity:
    """The closest approach and the overlapping pairs of a run (module docstring).

    Parameters
    ----------
    names : sequence of str
        The robots' names, in the order of the poses.
    """

    def __init__(self, names):
        self.names = list(names)
        self.closest: Approach | None = None
        #: ``(i, j) ->`` the pair's closest approach while overlapping, first time kept in
        #: :attr:`first_overlap_s`.
        self.overlaps: dict[tuple[int, int], Approach] = {}
        self.first_overlap_s: dict[tuple[int, int], float] = {}

    def update(self, poses: np.ndarray, rest_length_m, t_s: float) -> list[Approach]:
        """Look at the poses (shape ``(n, 3)`` or ``(n, 2)``) of simulated time ``t_s``, with
        each robot's rest length [m]; returns the pairs that overlap for the first time."""
        xy = np.asarray(poses, float)[:, :2]
        rest_length_m = np.asarray(rest_length_m, float)
        c = closest_pair(xy)
        if c is not None and (self.closest is None or c[2] < self.closest.distance_m):
            self.closest = Approach(*c, t_s)
        new = []
        if c is None or c[2] >= rest_length_m.max():
            return new
        for i, j, d in overlapping_pairs(xy, rest_length_m):
            seen = self.overlaps.get((i, j))
            if seen is None:
                self.first_overlap_s[(i, j)] = t_s
                new.append(Approach(i, j, d, t_s))
            if seen is None or d < seen.distance_m:
                self.overlaps[(i, j)] = Approach(i, j, d, t_s)
        return new

    def pair_name(self, a: Approach) -> str:
        return f'{self.names[a.i]} {self.names[a.j]}'

    def values(self) -> dict:
        """Diagnostics-style values: ``closest_approach_m`` (NaN before two robots were seen),
        ``closest_approach_pair`` (``'p q'``), ``closest_approach_time_s``,
        ``overlapping_pairs_seen`` and ``overlapping_pairs`` (names, closest first)."""
        c = self.closest
        seen = sorted(self.overlaps.values(), key=lambda a: a.distance_m)
        return {
            'closest_approach_m': c.distance_m if c else math.nan,
            'closest_approach_pair': self.pair_name(c) if c else '',
            'closest_approach_time_s': c.t_s if c else math.nan,
            'overlapping_pairs_seen': len(seen),
            'overlapping_pairs': ', '.join(self.pair_name(a) for a in seen),
        }

    def report(self) -> dict:
        """What a run reports at its end: :meth:`values` with the overlapping pairs as a list of
        ``{'robots': [p, q], 'closest_m', 'first_time_s'}``."""
        out = self.values()
        out['overlapping_pairs'] = [
            {'robots': [self.names[a.i], self.names[a.j]], 'closest_m': a.distance_m,
             'first_time_s': self.first_overlap_s[(a.i, a.j)]}
            for a in sorted(self.overlaps.values(), key=lambda a: a.distance_m)]
        return out
