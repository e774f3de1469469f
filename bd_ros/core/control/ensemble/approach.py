"""Random short plans: candidates for the final approach.

Near the goals the time-sharing's straight-line map misses by about a turning arc; short plans
of a few random segments, the best few refined through the model, do better there
(docs/ensemble.md, sec. 4, final approach).
"""
from __future__ import annotations

import math

import numpy as np

from .cost import PlanCost

__all__ = ['random_plans']


def random_plans(cost: PlanCost, rng: np.random.Generator, state, targets
                 ) -> list[np.ndarray]:
    """The n_refine cheapest of n_random random plans drawn from ``rng``."""
    d, tuning = cost.dictionary, cost.tuning
    # At least four segments, and enough that their parameters (three a segment) outnumber
    # the 2N coordinates to set, with two segments to spare.
    M = max(4, math.ceil(2 * cost.n / 3) + 2)
    B = tuning.n_random
    z = np.empty((B, M, 3))
    z[..., 0] = rng.uniform(-0.5 * math.pi, 0.5 * math.pi, (B, M))
    z[..., 1] = rng.uniform(*d.ls, (B, M))
    z[..., 2] = rng.uniform(0.0, tuning.random_segment_taus * d.tau_ref, (B, M))
    c, _ = cost(z, state, targets)
    return [z[i] for i in np.argsort(c)[:tuning.n_refine]]
