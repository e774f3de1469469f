"""bd_ros.core.model.dop853: the owned Dormand-Prince 8(5,3) tableau.

It must be SciPy's table to the last bit where SciPy's private module is there (the compiled
integrator then steps exactly as ``solve_ivp(method='DOP853')``), and a tableau of order 8 with
consistent error estimators in any case.
"""
from __future__ import annotations

import importlib
import math

import numpy as np
from scipy.integrate import solve_ivp

from bd_ros.core.model import dop853


def test_the_table_is_scipys_where_scipy_has_one_else_of_order_eight():
    try:
        ref = importlib.import_module('scipy.integrate._ivp.dop853_coefficients')
    except ImportError:
        ref = None
    n = dop853.N_STAGES
    assert n == 12
    assert dop853.A.shape == (n, n) and dop853.B.shape == (n,) and dop853.C.shape == (n,)
    assert dop853.E3.shape == dop853.E5.shape == (n + 1,)
    if ref is not None:
        assert ref.N_STAGES == n
        np.testing.assert_array_equal(dop853.A, ref.A[:n, :n])
        np.testing.assert_array_equal(dop853.B, ref.B)
        np.testing.assert_array_equal(dop853.C, ref.C[:n])
        np.testing.assert_array_equal(dop853.E3, ref.E3)
        np.testing.assert_array_equal(dop853.E5, ref.E5)
    # Whatever SciPy holds: an explicit method whose nodes are the row sums, and the order
    # conditions of the quadrature, sum b c^(q-1) = 1/q up to order 8.
    A, b, c = dop853.A, dop853.B, dop853.C
    assert np.all(np.triu(A) == 0)
    np.testing.assert_allclose(A.sum(axis=1), c, rtol=0, atol=1e-14)
    for q in range(1, 9):
        assert abs(b @ c ** (q - 1) - 1.0 / q) < 1e-14, q
    # Two tree conditions beyond the quadrature: sum b A c = 1/6, sum b A c^2 = 1/12.
    assert abs(b @ (A @ c) - 1 / 6) < 1e-14
    assert abs(b @ (A @ c ** 2) - 1 / 12) < 1e-14
    # The error estimators vanish on a constant rate (each weights sum to zero).
    assert abs(dop853.E3.sum()) < 1e-14 and abs(dop853.E5.sum()) < 1e-14


def test_one_step_with_the_owned_table_is_one_step_of_solve_ivp():
    """A step of size h of a smooth non-linear ODE (a forced pendulum) taken with the owned
    table is the step SciPy's public ``solve_ivp(method='DOP853')`` takes (forced to one step
    of h by loose tolerances), to rounding."""
    def rhs(t, y):
        return np.array([y[1], -math.sin(y[0]) + 0.3 * math.cos(2.0 * t)])

    A, b, c = dop853.A, dop853.B, dop853.C
    t0, y0, h = 0.2, np.array([1.0, -0.4]), 0.3
    k = np.zeros((dop853.N_STAGES, 2))
    for s in range(dop853.N_STAGES):
        k[s] = rhs(t0 + c[s] * h, y0 + h * (A[s, :s] @ k[:s]))
    mine = y0 + h * (b @ k)
    ref = solve_ivp(rhs, (t0, t0 + h), y0, method='DOP853', first_step=h, max_step=h,
                    rtol=1e3, atol=1e3)
    assert ref.success and ref.t.size == 2       # one step
    np.testing.assert_allclose(ref.y[:, -1], mine, rtol=1e-15, atol=1e-15)
    # The step is 8th-order accurate: against a fine solution it errs by ~h^9, far below h^5.
    fine = solve_ivp(rhs, (t0, t0 + h), y0, method='DOP853', rtol=1e-13, atol=1e-15)
    assert np.max(np.abs(fine.y[:, -1] - mine)) < 1e-9
