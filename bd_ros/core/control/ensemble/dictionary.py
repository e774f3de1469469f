"""The dictionary of shared forcings the ensemble planner time-shares, and its copy patterns.

A forcing at the amplitude bound is an ellipse angle ``th`` and a stiffness; the dictionary is a
grid of them, split into two families within each of which every robot keeps the copy of its
stable heading (docs/ensemble.md, sec. 3). :class:`ForcingDictionary` holds each forcing's
settled headings, velocities and time constants per robot, and lists the copy patterns one or
two of its forcings reach from given headings.
"""
from __future__ import annotations

import math

import numpy as np

from ..ensemble_response import CellResponse
from .tuning import PlannerTuning

__all__ = ['ForcingDictionary']


class ForcingDictionary:
    """Shared forcings ``(th, log s)`` on a grid, with each robot's response to each.

    Parameters
    ----------
    model : CellResponse
    amplitude_m_s2 : float
        The amplitude bound ``A`` (``|a|, |b| <= A``).
    log_stiffness : (float, float)
        Bounds of ``log s`` [log N/m].
    tuning : PlannerTuning
    """

    def __init__(self, model: CellResponse, amplitude_m_s2: float,
                 log_stiffness: tuple[float, float], tuning: PlannerTuning):
        self.model = model
        self.n = model.n
        self.A = amplitude_m_s2
        self.ls = log_stiffness
        self.tuning = tuning
        n_angles = tuning.n_angles
        th = -0.5 * math.pi + (np.arange(n_angles) + 0.5) * math.pi / n_angles
        ls = np.linspace(*self.ls, tuning.n_stiffnesses)
        T, L = np.meshgrid(th, ls, indexing='ij')
        self.z = np.stack([T.ravel(), L.ravel()], axis=-1)        # (J, 2)
        a, b, s = self.forcing_of(self.z)
        self.abs = (a, b, s)
        #: Family: 0 where |a| > |b| (stable axes within pi/4 of +-y), 1 otherwise (of +-x);
        #: within one family every robot keeps its copy (docs/ensemble.md, sec. 3).
        self.family = (np.abs(b) > np.abs(a)).astype(int)
        # Reference headings of each family's "copy 0" region, and each forcing's stable
        # state there (NaN: the robot turns for ever under that forcing).
        ref = np.where(self.family == 1, 0.0, 0.5 * math.pi)[:, None]
        self.heading, self.velocity = model.settled(ref, a, b, s)
        c = model.coefficients(a, b, s)
        lam = np.sqrt(np.maximum(c['nu'] ** 2 - c['wpsi'] ** 2, 0.0))   # |d psi' / d psi|
        with np.errstate(divide='ignore'):
            self.tau = np.where(lam > 0, 1.0 / np.maximum(lam, 1e-300), np.inf)
        finite = self.tau[np.isfinite(self.tau)]
        #: The typical time constant [s]: the median over forcings and robots.
        self.tau_ref = float(np.median(finite)) if finite.size else tuning.fallback_tau_s

    def forcing_of(self, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(a, b, s)`` of parameters ``z[..., 0] = th`` (ellipse angle, at the amplitude
        bound) and ``z[..., 1] = log s``."""
        z = np.asarray(z, float)
        th = z[..., 0]
        c, s = np.cos(th), np.sin(th)
        m = np.maximum(np.abs(c), np.abs(s))
        return self.A * c / m, self.A * s / m, np.exp(z[..., 1])

    def segments(self, z) -> np.ndarray:
        """``(a, b, s, T)`` rows of plans ``z`` (``B + (M, 3)``: th, log s, T)."""
        a, b, s = self.forcing_of(z)
        return np.stack([a, b, s, np.asarray(z, float)[..., 2]], axis=-1)

    def top_speed(self) -> np.ndarray:
        """Each robot's fastest straight-line speed over the dictionary [m/s] (0: none)."""
        return np.nanmax(np.hypot(self.velocity[..., 0], self.velocity[..., 1]),
                         axis=0, initial=0.0)

    def settle_time(self, j: int) -> float:
        """How long forcing ``j`` is held to settle every robot (settle_taus of the slowest's
        time constants) [s]."""
        tau = self.tau[j]
        return float(self.tuning.settle_taus * np.max(tau[np.isfinite(tau)], initial=0.0))

    @staticmethod
    def bits(heading, family):
        """Which copy (0/1) of a family's stable states the headings are in."""
        return np.where(family == 1, np.cos(heading) < 0, np.sin(heading) < 0).astype(int)

    def columns(self, family: int, bits: np.ndarray):
        """Dictionary columns of one family usable with copies ``bits``: indices and velocity
        matrix (2N x J), held robots' rows included."""
        idx = np.flatnonzero((self.family == family)
                             & np.all(np.isfinite(self.heading), axis=1))
        sign = np.where(bits == 1, -1.0, 1.0)
        V = self.velocity[idx] * sign[None, :, None]              # (J, N, 2)
        return idx, V.transpose(1, 2, 0).reshape(2 * self.n, len(idx))

    def entries(self, phi):
        """Entry sequences (one or two dictionary forcings from the headings ``phi``) and the
        family and copies each leaves the robots in: ``[(entry indices, family, bits)]``, one
        per pattern reached (the shortest entry found for it)."""
        a, b, s = self.abs
        fam = self.family
        weights = 2 ** np.arange(self.n)
        h1, _ = self.model.settled(phi, a, b, s)                          # (J, N)
        ok1 = np.all(np.isfinite(h1), axis=1)
        code1 = self.bits(h1, fam[:, None]) @ weights + fam * 2 ** self.n
        # Two steps: the second forcing sets the copies from where the first left them.
        h2, _ = self.model.settled(np.where(ok1[:, None, None], h1[:, None, :], 0.0),
                                   a[None, :], b[None, :], s[None, :])     # (J, J, N)
        ok2 = ok1[:, None] & np.all(np.isfinite(h2), axis=2)
        code2 = self.bits(h2, fam[None, :, None]) @ weights + fam[None, :] * 2 ** self.n
        j1 = np.flatnonzero(ok1)
        p1, p2 = np.nonzero(ok2)
        codes = np.concatenate([code1[j1], code2[p1, p2]])
        seqs = [(int(j),) for j in j1] + list(zip(p1.tolist(), p2.tolist()))
        _, first = np.unique(codes, return_index=True)        # one-step entries come first
        out = []
        for k in first:
            c = int(codes[k])
            bits = (c % 2 ** self.n) // weights % 2
            out.append((seqs[k], c >> self.n, bits))
        return out
