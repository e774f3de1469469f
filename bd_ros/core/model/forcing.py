"""Periodic forcing as Fourier harmonics, and the correlations of the averaged model.

A forcing is the effective oscillating gravity ``g(t) = -xi_tt`` (eq. gravity) in dimensionless
time (period ``2 pi``), given as harmonics::

    g_x(t) = sum_j Re(gx_j exp(i j t)),   g_y(t) = sum_j Re(gy_j exp(i j t)),   j >= 1

and, for the rod robot, the shape of the length oscillation ``l = 1 + eps*lt(t)`` likewise
(``lt_j``). The paper's example (eq. example) ``g = (-a sin t, b cos t)`` is order 1 with
``gx = i a``, ``gy = b``; the default rod shape ``lt = sin t`` is order 1 with ``lt = -i``.

Correlations (physics.md section 3): for same-order harmonics
``<Re(A e^{ijt}) Re(B e^{ijt})> = Re(A conj(B)) / 2``; different orders average to zero.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .params import Dimensionless, finite_number

__all__ = ['Forcing', 'correlations', 'spring_lt_harmonics']

_ORDER_1 = np.array([1], dtype=int)


def _as_harmonics(orders, values, what: str) -> tuple[np.ndarray, np.ndarray]:
    orders = np.asarray(orders, dtype=float).ravel()
    values = np.asarray(values, dtype=complex).ravel()
    if orders.shape != values.shape:
        raise ValueError(f'{what}: orders and values differ in length')
    if orders.size and (np.any(orders != np.round(orders)) or np.any(orders < 1)):
        raise ValueError(f'{what}: harmonic orders must be integers >= 1 (zero-mean forcing), '
                         f'got {orders.tolist()}')
    if not (np.all(np.isfinite(values.real)) and np.all(np.isfinite(values.imag))):
        raise ValueError(f'{what}: harmonic values must be finite')
    return orders.astype(int), values


@dataclass(frozen=True, eq=False)
class Forcing:
    """Harmonics of ``g`` (and of the rod shape ``lt``) on common integer orders.

    Attributes
    ----------
    orders : ndarray of int, shape (n,)
        Distinct harmonic orders ``j >= 1``, ascending.
    gx, gy : ndarray of complex, shape (n,)
        Complex amplitudes of ``g_x`` and ``g_y`` at ``orders``.
    lt : ndarray of complex, shape (n,)
        Complex amplitudes of the rod shape ``lt`` at ``orders`` (ignored by the spring robot).
    """

    orders: np.ndarray
    gx: np.ndarray
    gy: np.ndarray
    lt: np.ndarray

    @classmethod
    def from_harmonics(cls, gx: Mapping[int, complex], gy: Mapping[int, complex],
                       lt: Mapping[int, complex] | None = None) -> 'Forcing':
        """Build from ``{order: complex amplitude}`` maps; ``lt`` defaults to ``sin t``."""
        lt = {1: -1j} if lt is None else lt
        parts = {}
        for name, src in (('gx', gx), ('gy', gy), ('lt', lt)):
            o, v = _as_harmonics(list(src.keys()), list(src.values()), name)
            parts[name] = dict(zip(o.tolist(), v.tolist()))
        orders = sorted(set(parts['gx']) | set(parts['gy']) | set(parts['lt']))
        col = {n: np.array([parts[n].get(j, 0j) for j in orders], dtype=complex)
               for n in parts}
        return cls(np.array(orders, dtype=int), col['gx'], col['gy'], col['lt'])

    @classmethod
    def elliptic(cls, a: float, b: float, lt: Mapping[int, complex] | None = None
                 ) -> 'Forcing':
        """The paper's example ``g = (-a sin t, b cos t)`` (eq. example)."""
        a = finite_number('forcing amplitude a', a)
        b = finite_number('forcing amplitude b', b)
        if lt is None:      # the common case, built directly (a node does it per command)
            return cls(_ORDER_1.copy(), np.array([1j * a]), np.array([complex(b)]),
                       np.array([-1j]))
        return cls.from_harmonics({1: 1j * a}, {1: complex(b)}, lt)

    @classmethod
    def from_dict(cls, doc: Any) -> 'Forcing':
        """Parse the forcing-file format.

        ``{harmonics: [{order: j, x: [re, im], y: [re, im]}, ...],
        rod: [{order: j, value: [re, im]}]}`` (``rod`` optional, default ``lt = sin t``).
        """
        if not isinstance(doc, Mapping) or 'harmonics' not in doc:
            raise ValueError("forcing file: expected a mapping with a 'harmonics' list")

        def pair(entry, key, where):
            v = entry.get(key, [0.0, 0.0])
            if (not isinstance(v, (list, tuple)) or len(v) != 2
                    or not all(isinstance(c, (int, float)) and not isinstance(c, bool)
                               for c in v)):
                raise ValueError(f'forcing file: {where}.{key} must be [re, im] numbers, '
                                 f'got {v!r}')
            return complex(v[0], v[1])

        def order(entry, where):
            j = entry.get('order') if isinstance(entry, Mapping) else None
            if isinstance(j, bool) or not isinstance(j, int) or j < 1:
                raise ValueError(f'forcing file: {where}.order must be an integer >= 1, '
                                 f'got {j!r}')
            return j

        gx: dict[int, complex] = {}
        gy: dict[int, complex] = {}
        harmonics = doc['harmonics']
        if not isinstance(harmonics, list) or not harmonics:
            raise ValueError('forcing file: harmonics must be a non-empty list')
        for i, h in enumerate(harmonics):
            where = f'harmonics[{i}]'
            j = order(h, where)
            gx[j] = gx.get(j, 0j) + pair(h, 'x', where)
            gy[j] = gy.get(j, 0j) + pair(h, 'y', where)
        lt = None
        if doc.get('rod') is not None:
            if not isinstance(doc['rod'], list):
                raise ValueError('forcing file: rod must be a list')
            lt = {}
            for i, h in enumerate(doc['rod']):
                where = f'rod[{i}]'
                j = order(h, where)
                lt[j] = lt.get(j, 0j) + pair(h, 'value', where)
        return cls.from_harmonics(gx, gy, lt)

    def to_dict(self) -> dict:
        return {
            'harmonics': [{'order': int(j), 'x': [float(x.real), float(x.imag)],
                           'y': [float(y.real), float(y.imag)]}
                          for j, x, y in zip(self.orders, self.gx, self.gy) if x or y],
            'rod': [{'order': int(j), 'value': [float(v.real), float(v.imag)]}
                    for j, v in zip(self.orders, self.lt) if v],
        }

    # Evaluation in time.
    def _eval(self, coef: np.ndarray, t, scale=None) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        c = coef if scale is None else coef * scale
        phase = np.exp(1j * np.multiply.outer(t, self.orders))
        return (phase @ c).real if c.size else np.zeros_like(t)

    def g(self, t) -> np.ndarray:
        """``g(t)``, shape ``(2,) + t.shape``."""
        return np.stack([self._eval(self.gx, t), self._eval(self.gy, t)])

    def g_tau(self, t) -> np.ndarray:
        """Zero-mean antiderivative ``g^tau`` (eq. oper-7), shape ``(2,) + t.shape``."""
        inv = 1.0 / (1j * self.orders)
        return np.stack([self._eval(self.gx, t, inv), self._eval(self.gy, t, inv)])

    def lt_value(self, t) -> np.ndarray:
        return self._eval(self.lt, t)

    def lt_rate(self, t) -> np.ndarray:
        return self._eval(self.lt, t, 1j * self.orders)

    @property
    def g_max(self) -> float:
        """Upper bound of ``|g(t)|`` (sum of harmonic magnitudes)."""
        return float(np.sum(np.hypot(np.abs(self.gx), np.abs(self.gy))))

    @property
    def is_zero(self) -> bool:
        return not (np.any(self.gx) or np.any(self.gy))

    def rotated(self, angle: float) -> 'Forcing':
        """The same forcing seen in a frame rotated by ``-angle`` (g rotated by ``angle``)."""
        c, s = math.cos(angle), math.sin(angle)
        return Forcing(self.orders, c * self.gx - s * self.gy, s * self.gx + c * self.gy,
                       self.lt)

    def shifted(self, t0: float) -> 'Forcing':
        """``g(t + t0)`` (and ``lt(t + t0)``)."""
        ph = np.exp(1j * self.orders * t0)
        return Forcing(self.orders, self.gx * ph, self.gy * ph, self.lt * ph)

    def __repr__(self):
        return (f'Forcing(orders={self.orders.tolist()}, gx={self.gx.tolist()}, '
                f'gy={self.gy.tolist()}, lt={self.lt.tolist()})')


def spring_lt_harmonics(p: Dimensionless, f: Forcing, phi) -> np.ndarray:
    """Harmonics of the spring's periodic length response ``lt(t; phi)``.

    Solves ``lt' + K lt = -gamma g.n(phi)`` (eq. eqn-l-A) per harmonic:
    ``lt_j = -gamma (gx_j cos phi + gy_j sin phi) / (i j + K)``.

    Returns an array of shape ``phi.shape + (n_orders,)``.
    """
    phi = np.asarray(phi, dtype=float)[..., None]
    gn = f.gx * np.cos(phi) + f.gy * np.sin(phi)
    return -p.gamma * gn / (1j * f.orders + p.K)


def _corr(A, B) -> np.ndarray:
    """``<Re(A e^{ijt}) Re(B e^{ijt})>`` summed over the last axis (orders)."""
    return 0.5 * np.sum((A * np.conj(B)).real, axis=-1)


def correlations(p: Dimensionless, f: Forcing, phi=0.0) -> dict[str, np.ndarray]:
    """The correlations ``G, G1, G2, U(phi)`` of physics.md section 3 (eq. psi).

    ``G = <g1^tau g2>``, ``G1 = <lt g1>``, ``G2 = <lt g2>``, ``U = -G1 sin phi + G2 cos phi``.
    For the spring robot ``lt`` is the periodic response to the forcing at axis angle ``phi``,
    so ``G1``, ``G2`` and ``U`` depend on ``phi``; for the rod they do not (except ``U``).
    Each value has the shape of ``phi``.
    """
    phi = np.asarray(phi, dtype=float)
    G = _corr(f.gx / (1j * f.orders), f.gy) if f.orders.size else 0.0
    if p.robot_type == 'spring':
        lt = spring_lt_harmonics(p, f, phi)
    else:
        lt = np.broadcast_to(f.lt, phi.shape + f.lt.shape)
    G1 = _corr(lt, f.gx)
    G2 = _corr(lt, f.gy)
    U = -G1 * np.sin(phi) + G2 * np.cos(phi)
    return {'G': np.broadcast_to(G, phi.shape) * 1.0, 'G1': G1, 'G2': G2, 'U': U}
