"""Compiled kernels: the full model's closed-form rates and DOP853 integrator, and the averaged
model's RK4 across many noise cells.

The full model's right-hand side costs a few dozen floating-point operations, so in Python the
interpreter, not the arithmetic, is the cost. These kernels are compiled with numba when it is
importable; numba is optional, the extra ``bd_ros[fast]`` (``pip install ".[fast]"`` in a
checkout), and without it the very same functions run as plain Python, slower but identical in
result (:data:`HAVE_NUMBA` says which); ``bench/bench_full_model.py`` measures the compiled
kernels.

The integrator is DOP853 exactly as ``scipy.integrate.solve_ivp(method='DOP853')`` does it
(Hairer's tableau, owned in :mod:`bd_ros.core.model.dop853`; the same error norm and step-size
control), without dense output: steps are shortened to land on the requested output times.

:func:`averaged_pieces` is the averaged model's one integrator (sub-stepped classical RK4): it
advances robots through a run of pieces of time (one piece, or the noise cells a tick covers),
each with its own constant extra rate, in one call per tick instead of one Python call per
noise cell; :func:`trig` is the one evaluation of the rates' trigonometric polynomials.
:func:`grid_pieces` cuts a tick at the noise grid by the rule ``noise.grid_segments`` cuts by
(:func:`grid_cut`, the one place it is written).
"""
from __future__ import annotations

import math

import numpy as np

from . import dop853 as _dop

try:  # numba is an accelerator, not a requirement
    from numba import njit
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    HAVE_NUMBA = False

    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

__all__ = ['HAVE_NUMBA', 'pack_params', 'pack_forcing', 'full_rates', 'integrate_dop853',
           'averaged_pieces', 'advance_averaged', 'grid_cut', 'grid_pieces', 'trig',
           'trig_py']

_NS = _dop.N_STAGES                      # 12 stages, plus the FSAL stage used by the error norm
_A = np.ascontiguousarray(_dop.A)
_B = np.ascontiguousarray(_dop.B)
_C = np.ascontiguousarray(_dop.C)
_E3 = np.ascontiguousarray(_dop.E3)
_E5 = np.ascontiguousarray(_dop.E5)
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0   # scipy's step-control constants
_ERR_EXP = -1.0 / 8.0                                 # 1 / (error order + 1)


def pack_params(p) -> np.ndarray:
    """``[spring?, kappa, delta*kappa, delta, m, Rm, k, eps]`` of a ``Dimensionless``.

    Six more entries, when present, are external terms: a background velocity ``(ux, uy)``
    and forces on sphere 1 and sphere 2 ``(f1x, f1y, f2x, f2y)``, dimensionless.
    """
    return np.array([1.0 if p.robot_type == 'spring' else 0.0, p.kappa, p.delta * p.kappa,
                     p.delta, p.m, p.Rm, p.k, p.eps])


def pack_forcing(f) -> np.ndarray:
    """Rows ``[j, Re gx, Im gx, Re gy, Im gy, Re lt, Im lt]`` of a ``Forcing``."""
    return np.column_stack([f.orders.astype(float), f.gx.real, f.gx.imag, f.gy.real,
                            f.gy.imag, f.lt.real, f.lt.imag]).copy()


@njit(cache=True)
def _rates_into(t, y, c, h, out):
    """Rates of the full equations (closed form of physics.md sec. 2, see full.py)."""
    kap, dk, d, m, Rm, k, eps = c[1], c[2], c[3], c[4], c[5], c[6], c[7]
    gx = 0.0
    gy = 0.0
    lt = 0.0
    ltr = 0.0
    for i in range(h.shape[0]):
        j = h[i, 0]
        cj = math.cos(j * t)
        sj = math.sin(j * t)
        gx += h[i, 1] * cj - h[i, 2] * sj
        gy += h[i, 3] * cj - h[i, 4] * sj
        lt += h[i, 5] * cj - h[i, 6] * sj
        ltr -= j * (h[i, 5] * sj + h[i, 6] * cj)
    phi = y[2]
    cp = math.cos(phi)
    sp = math.sin(phi)
    if c[0] > 0.5:   # spring: the length is a state
        l = y[3]
        gn = gx * cp + gy * sp
        c_l = 0.5 * kap + dk * kap / l - dk * dk * Rm * Rm / (2.0 * l * (l - 2.0 * dk))
        l_rate = -(m * gn + k * (l - 1.0)) / c_l
        out[3] = l_rate
    else:            # rod: the length is prescribed
        l = 1.0 + eps * lt
        l_rate = eps * ltr
    gs = -gx * sp + gy * cp
    phi_rate = -2.0 * m / kap * gs / (l + dk - d * dk * Rm * Rm / (4.0 * (l - dk)))
    v_s = -dk * Rm * l * phi_rate / (4.0 * (l - dk))
    v_n = -dk * Rm * l_rate / (2.0 * (l - 2.0 * dk))
    out[0] = v_n * cp - v_s * sp
    out[1] = v_n * sp + v_s * cp
    out[2] = phi_rate
    if c.shape[0] > 8:
        _add_external(c, cp, sp, l, out)


@njit(cache=True)
def _add_external(c, cp, sp, l, out):
    """Background velocity ``c[8:10]`` and sphere forces ``c[10:14]`` (f1, f2), applied
    through the drag of the spheres without their interaction (docs/noise.md section 1)."""
    Rm = c[5]
    R1 = 1.0 + 0.5 * Rm
    R2 = 1.0 - 0.5 * Rm
    out[0] += c[8] + 0.5 * (c[10] + c[12])
    out[1] += c[9] + 0.5 * (c[11] + c[13])
    wx = c[10] / R1 - c[12] / R2          # x1' - x2' the forces alone would give
    wy = c[11] / R1 - c[13] / R2
    out[2] += (-wx * sp + wy * cp) / l
    if c[0] > 0.5:
        out[3] += wx * cp + wy * sp


@njit(cache=True)
def full_rates(t, y, c, h):
    """Rates ``(X', Y', phi'[, l'])`` at time ``t`` and state ``y`` (new array)."""
    out = np.empty(y.shape[0])
    _rates_into(t, y, c, h, out)
    return out


@njit(cache=True)
def integrate_dop853(y0, t0, t_out, c, h, rtol, atol, h_abs):
    """Integrate from ``(t0, y0)`` through the ascending times ``t_out``.

    Returns ``(Y, h_abs, n_rhs, ok)``: states at ``t_out`` (rows), the step size to continue
    with, the number of right-hand-side evaluations, and False if the step size underflowed.
    """
    n = y0.shape[0]
    Y = np.empty((t_out.shape[0], n))
    K = np.empty((_NS + 1, n))
    y = y0.copy()
    y_new = np.empty(n)
    ys = np.empty(n)
    f = np.empty(n)
    t = t0
    _rates_into(t, y, c, h, f)
    nfev = 1
    if h_abs <= 0.0:   # initial step as scipy's select_initial_step, simplified
        d0 = 0.0
        d1 = 0.0
        for i in range(n):
            sc = atol + abs(y[i]) * rtol
            d0 += (y[i] / sc) ** 2
            d1 += (f[i] / sc) ** 2
        d0 = math.sqrt(d0 / n)
        d1 = math.sqrt(d1 / n)
        h_abs = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    for k_out in range(t_out.shape[0]):
        t_bound = t_out[k_out]
        while t < t_bound:
            min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
            rejected = False
            while True:
                if h_abs < min_step:
                    return Y, h_abs, nfev, False
                t_new = t + h_abs
                clipped = t_new > t_bound
                if clipped:
                    t_new = t_bound
                hh = t_new - t
                for i in range(n):
                    K[0, i] = f[i]
                for s in range(1, _NS):
                    for i in range(n):
                        acc = 0.0
                        for r in range(s):
                            acc += _A[s, r] * K[r, i]
                        ys[i] = y[i] + hh * acc
                    _rates_into(t + _C[s] * hh, ys, c, h, K[s])
                for i in range(n):
                    acc = 0.0
                    for r in range(_NS):
                        acc += _B[r] * K[r, i]
                    y_new[i] = y[i] + hh * acc
                _rates_into(t + hh, y_new, c, h, K[_NS])
                nfev += _NS
                e5 = 0.0
                e3 = 0.0
                for i in range(n):
                    sc = atol + max(abs(y[i]), abs(y_new[i])) * rtol
                    a5 = 0.0
                    a3 = 0.0
                    for r in range(_NS + 1):
                        a5 += K[r, i] * _E5[r]
                        a3 += K[r, i] * _E3[r]
                    e5 += (a5 / sc) ** 2
                    e3 += (a3 / sc) ** 2
                if e5 == 0.0 and e3 == 0.0:
                    err = 0.0
                else:
                    err = abs(hh) * e5 / math.sqrt((e5 + 0.01 * e3) * n)
                if err < 1.0:
                    # A step cut short to land on t_bound says little about the next one:
                    # keep the step size then.
                    if not clipped:
                        factor = _MAX_FACTOR if err == 0.0 else min(
                            _MAX_FACTOR, _SAFETY * err ** _ERR_EXP)
                        if rejected:
                            factor = min(1.0, factor)
                        h_abs *= factor
                    break
                h_abs *= max(_MIN_FACTOR, _SAFETY * err ** _ERR_EXP)
                rejected = True
            t = t_new
            for i in range(n):
                y[i] = y_new[i]
                f[i] = K[_NS, i]
        for i in range(n):
            Y[k_out, i] = y[i]
    return Y, h_abs, nfev, True


@njit(cache=True)
def trig(c0, c1, c2, c3, c4, cs, sn):
    """``c0 + c1 cos + c2 sin + c3 cos 2 + c4 sin 2`` of a heading from its cosine ``cs`` and
    sine ``sn``: the one evaluation of the averaged rates' trigonometric polynomials (plain
    Python, :data:`trig_py`, on floats or numpy arrays alike)."""
    return c0 + c1 * cs + c2 * sn + c3 * (cs * cs - sn * sn) + c4 * (2 * sn * cs)


#: :func:`trig` as plain Python: on floats, or elementwise on arrays (one robot per entry).
trig_py = getattr(trig, 'py_func', trig)


@njit(cache=True)
def _mean_rates(p, w0, w1, w2, w3, w4, v0, v1, v2, v3, v4, ex, ey, ep):
    """``(dx/dt, dy/dt, dphi/dt)`` of the averaged model at heading ``p`` plus the extra
    rates: the rotation rate ``trig(w)`` and the velocity ``trig(v) sigma``."""
    cs, sn = math.cos(p), math.sin(p)
    vs = trig(v0, v1, v2, v3, v4, cs, sn)
    return (-vs * sn + ex, vs * cs + ey, trig(w0, w1, w2, w3, w4, cs, sn) + ep)


@njit(cache=True)
def averaged_pieces(x, y, phi, W, V, rate_bound, slope_bound, moving, max_turn, dts, E):
    """Advance robots of the averaged model through consecutive pieces of time, in place.

    Robot ``i`` has the state ``x[i], y[i], phi[i]``, the coefficients ``W[i]`` of ``dphi/dt``
    and ``V[i]`` of the velocity along ``sigma`` (``[c0, a1, b1, a2, b2]``, as
    the rows of ``averaged.RateTable``), the bounds ``rate_bound[i]``, ``slope_bound[i]`` and
    ``moving[i]`` (False where all its coefficients are zero). Piece ``k`` lasts ``dts[k]``
    (dimensionless) with the constant extra rates ``E[k][i] = (ex, ey, ephi)`` added.

    This is the averaged models' one integrator: classical RK4, ``n`` equal sub-steps per
    piece with ``n`` the least for which the heading turns, and the linearised rate changes it,
    by at most ``max_turn`` rad per sub-step (``MeanRates.step``, ``Cell.advance`` and the
    vectorized gym environment all step through it). Indexing is ``A[i][j]`` so that the
    plain-Python fallback can be given lists (float arithmetic, faster there than numpy
    scalars).
    """
    for i in range(len(x)):
        xi = x[i]
        yi = y[i]
        ph = phi[i]
        Wi = W[i]
        Vi = V[i]
        w0, w1, w2, w3, w4 = Wi[0], Wi[1], Wi[2], Wi[3], Wi[4]
        v0, v1, v2, v3, v4 = Vi[0], Vi[1], Vi[2], Vi[3], Vi[4]
        rb = rate_bound[i]
        sb = slope_bound[i]
        mv = moving[i]
        for k in range(len(dts)):
            dt = dts[k]
            if dt == 0.0:
                continue
            e = E[k][i]
            ex, ey, ep = e[0], e[1], e[2]
            if not mv:
                xi = xi + ex * dt
                yi = yi + ey * dt
                ph = ph + ep * dt
                continue
            n = max(1, math.ceil(abs(dt) * max(rb + abs(ep), sb) / max_turn))
            h = dt / n
            for _ in range(n):
                k1x, k1y, k1p = _mean_rates(ph, w0, w1, w2, w3, w4, v0, v1, v2, v3, v4,
                                            ex, ey, ep)
                k2x, k2y, k2p = _mean_rates(ph + 0.5 * h * k1p, w0, w1, w2, w3, w4,
                                            v0, v1, v2, v3, v4, ex, ey, ep)
                k3x, k3y, k3p = _mean_rates(ph + 0.5 * h * k2p, w0, w1, w2, w3, w4,
                                            v0, v1, v2, v3, v4, ex, ey, ep)
                k4x, k4y, k4p = _mean_rates(ph + h * k3p, w0, w1, w2, w3, w4,
                                            v0, v1, v2, v3, v4, ex, ey, ep)
                xi += h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
                yi += h / 6 * (k1y + 2 * k2y + 2 * k3y + k4y)
                ph += h / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
        x[i] = xi
        y[i] = yi
        phi[i] = ph


@njit(cache=True)
def grid_cut(t, t1, h):
    """``(j, end)``: the noise cell ``j`` of the piece of ``[t, t1]`` that starts at ``t`` and
    where it ends (the next grid point ``(j + 1) h``, or ``t1``). A time within ``1e-9 h`` of a
    grid point counts as on it (accumulated tick times are not exact multiples of ``h``). The
    one cutting rule of :func:`grid_pieces` and ``noise.grid_segments``."""
    j = math.floor(t / h)
    if (j + 1) * h - t <= 1e-9 * h:
        j += 1
    end = min((j + 1) * h, t1)
    if t1 - end <= 1e-9 * h:
        end = t1
    return max(j, 0), end


#: :func:`grid_cut` as plain Python (for callers in Python: no boxing, the same arithmetic).
grid_cut_py = getattr(grid_cut, 'py_func', grid_cut)


@njit(cache=True)
def grid_pieces(t0, t1, h):
    """``(cells, durations)``: the pieces of ``[t0, t1]`` cut at the grid ``j h`` by
    :func:`grid_cut`, as arrays: the cells ``j`` that ``noise.grid_segments`` yields and the
    durations ``end - start`` of its pieces (each start is the previous end)."""
    m = max(1, int(math.ceil((t1 - t0) / h)) + 2)
    js = np.empty(m, dtype=np.int64)
    dts = np.empty(m)
    t = t0
    k = 0
    while t1 - t > 1e-9 * h:
        j, end = grid_cut(t, t1, h)
        if k == m:   # never expected: grow rather than fail
            js = np.concatenate((js, np.empty(m, dtype=np.int64)))
            dts = np.concatenate((dts, np.empty(m)))
            m *= 2
        js[k] = j
        dts[k] = end - t
        t = end
        k += 1
    return js[:k], dts[:k]


def advance_averaged(x, y, phi, W, V, rate_bound, slope_bound, moving, max_turn, dts, E):
    """:func:`averaged_pieces` on new float arrays ``(x, y, phi)`` returned (the inputs are not
    changed). ``W``, ``V``: float arrays of shape ``(n, 5)``; ``rate_bound``, ``slope_bound``:
    ``(n,)`` floats, ``moving`` ``(n,)`` bools; ``dts``: ``(m,)``; ``E``: ``(m, n, 3)`` (all
    C-contiguous). Without numba the plain-Python kernel is given lists (the same values)."""
    x = np.array(x, dtype=float)
    y = np.array(y, dtype=float)
    phi = np.array(phi, dtype=float)
    if HAVE_NUMBA:
        averaged_pieces(x, y, phi, W, V, rate_bound, slope_bound, moving, float(max_turn), dts,
                        E)
        return x, y, phi
    return _advance_averaged_python(x, y, phi, W, V, rate_bound, slope_bound, moving,
                                    max_turn, dts, E)


def _advance_averaged_python(x, y, phi, W, V, rate_bound, slope_bound, moving, max_turn, dts,
                             E):
    """The plain-Python :func:`averaged_pieces` on lists (what runs without numba)."""
    xs, ys, ps = x.tolist(), y.tolist(), phi.tolist()
    kernel = getattr(averaged_pieces, 'py_func', averaged_pieces)
    kernel(xs, ys, ps, np.asarray(W, dtype=float).tolist(), np.asarray(V, dtype=float).tolist(),
           np.asarray(rate_bound, dtype=float).tolist(),
           np.asarray(slope_bound, dtype=float).tolist(), np.asarray(moving, dtype=bool).tolist(),
           float(max_turn), np.asarray(dts, dtype=float).tolist(),
           np.asarray(E, dtype=float).tolist())
    return np.array(xs), np.array(ys), np.array(ps)
