"""The cost of an ensemble plan, and the residuals whose squares sum to it.

A plan is a list of segments ``(th, log s, T)``; its cost, in squared goal tolerances, sums the
squared final distances to the targets, a cost per second, a cost beyond a time cap, each
robot's expected miss from model error along its path and a cost for starting a segment near an
unstable heading (docs/ensemble.md, sec. 4). :class:`PlanCost` evaluates it for batches of plans
through the closed-form rollout.
"""
from __future__ import annotations

import math

import numpy as np

from ...model.params import G_SCALE
from .dictionary import ForcingDictionary
from .tuning import PlannerTuning

__all__ = ['PlanCost']


class PlanCost:
    """Cost of plans from a state toward targets.

    ``t_cap`` (the time cap, :meth:`time_cap`) and ``path_error`` (the relative path error
    counted, path_error_fraction or 0 near the goals) are set by the planner each call.
    """

    def __init__(self, dictionary: ForcingDictionary, tolerance_m: float,
                 tuning: PlannerTuning):
        self.dictionary = dictionary
        self.model = dictionary.model
        self.n = dictionary.n
        self.tol = tolerance_m
        self.tuning = tuning
        self.t_cap = math.inf
        self.path_error = tuning.path_error_fraction
        #: Per robot, the path [m] that costs nothing (:meth:`free_path`, set by the planner
        #: each call).
        self.path_free = np.zeros(self.n)

    def time_cap(self, dist) -> float:
        """Plan duration [s] beyond which time costs: time_cap_factor times what the slowest
        robot would need at its fastest straight-line speed, plus settling."""
        speed = self.dictionary.top_speed()
        need = np.where(speed > 0, dist / np.maximum(speed, 1e-300), 0.0)
        return float(self.tuning.time_cap_factor * need.max()
                     + self.tuning.time_cap_settle_taus * self.dictionary.tau_ref)

    def free_path(self, dist) -> np.ndarray:
        """Per robot, the path [m] that costs nothing: path_free_ratio times what it travels
        at its top speed (``|a| = |b|`` at the bound) in the least time the distances
        ``dist`` need (the slowest robot's, at its fastest straight-line speed)."""
        speed = self.dictionary.top_speed()
        need = np.where(speed > 0, dist / np.maximum(speed, 1e-300), 0.0).max()
        ab = (self.dictionary.A / G_SCALE) ** 2
        return self.tuning.path_free_ratio * need * ab * self.model.speed_per_ab

    def __call__(self, z, state, targets) -> tuple[np.ndarray, np.ndarray]:
        """Cost of plans ``z`` (``B + (M, 3)``) from ``state``: squared final distances in
        tolerances (all robots, held ones at their anchors) plus the time term. Returns the
        cost (``B``) and the final positions (``B + (N, 2)``)."""
        x, y, phi = state
        z = np.asarray(z, float)
        risk = 0.0
        if z.shape[-2] == 0:
            X = np.broadcast_to(np.stack([x, y], -1), z.shape[:-2] + (self.n, 2))
        else:
            xe, ye, _, margin = self.model.rollout(x, y, phi, self.dictionary.segments(z),
                                                   margin=True)
            X = np.stack([xe, ye], axis=-1)
            risk = np.sum(self.margin_residuals(z, margin) ** 2, axis=-1)
        err = np.sum((X - targets) ** 2, axis=(-1, -2)) / self.tol ** 2
        total = np.sum(z[..., 2], axis=-1)
        over = self.tuning.overtime_weight * np.maximum(total / self.t_cap - 1.0, 0.0)
        path = np.sum(self.path_residuals(z) ** 2, axis=-1) if z.shape[-2] else 0.0
        return err + self.tuning.time_weight * total + over ** 2 + path + risk, X

    def of(self, z, state, targets) -> float:
        """The cost of one plan ``z`` (``(M, 3)``)."""
        return float(self(z[None], state, targets)[0][0])

    def residuals(self, z, state, targets) -> np.ndarray:
        """Residuals whose squares sum to the cost (``B + (2N + 2 + N + M N,)``)."""
        x, y, phi = state
        xe, ye, _, margin = self.model.rollout(x, y, phi, self.dictionary.segments(z),
                                               margin=True)
        r = (np.stack([xe, ye], axis=-1) - targets) / self.tol
        r = r.reshape(r.shape[:-2] + (2 * self.n,))
        rm = self.margin_residuals(z, margin)
        total = np.maximum(np.sum(z[..., 2], axis=-1), 0.0)
        rt = np.sqrt(self.tuning.time_weight * total)
        rcap = self.tuning.overtime_weight * np.maximum(total / self.t_cap - 1.0, 0.0)
        return np.concatenate([r, rt[..., None], rcap[..., None], self.path_residuals(z), rm],
                              axis=-1)

    def margin_residuals(self, z, margin) -> np.ndarray:
        """``B + (M N,)``: how near each segment starts a robot to an unstable heading (1 on
        it, 0 beyond margin_rad), weighted by how much of a transient the segment has: a
        plan must not rest on which side of one a mismatched or noisy robot falls."""
        near = np.maximum(1.0 - margin / self.tuning.margin_rad, 0.0)
        weight = 1.0 - np.exp(-np.asarray(z, float)[..., 2] / self.dictionary.tau_ref)
        r = self.tuning.margin_weight * near * weight[..., None]
        return r.reshape(r.shape[:-2] + (-1,))

    def path_residuals(self, z) -> np.ndarray:
        """``B + (N,)``: each robot's expected miss from model error, in tolerances:
        ``path_error`` (path_error_fraction, 0 near the goals, see path_error_beyond_tols)
        times its straight-line path over plans ``z`` (speed ``eps^2 mu gamma |ab| / 2``,
        physics.md sec. 4, times the durations) beyond ``path_free``."""
        a, b, _ = self.dictionary.forcing_of(z)
        ab_t = np.sum(np.abs(a * b) / G_SCALE ** 2 * np.asarray(z, float)[..., 2], axis=-1)
        path = ab_t[..., None] * self.model.speed_per_ab
        return (self.path_error / self.tol) * np.maximum(path - self.path_free, 0.0)
