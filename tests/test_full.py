"""Full model (bd_ros.core.model.full) and the averaged model's convergence to it.

The full equations are the independent reference: the averaged formulas must approach them as
``eps`` and ``delta`` shrink (first order), and the printed formulas must not.
"""
import math

import numpy as np
import pytest

from bd_ros.core import Dimensionless, Forcing, FullModel, wrap_angle
from bd_ros.core.model.averaged import rectilinear_states
from bd_ros.core.model.full import rates_linear_system
from bd_ros.core.model.validation import rate_errors

MULTI_G = ({1: 1j, 2: 0.3 + 0.2j}, {1: 0.5, 2: -0.2j, 3: 0.1})
CASES = {
    'spring-elliptic-R1>R2': (dict(robot_type='spring', R1=1.3, R2=0.7, k=0.2),
                              Forcing.elliptic(1.0, 0.4)),
    'spring-elliptic-R1<R2': (dict(robot_type='spring', R1=0.6, R2=1.4, k=0.5),
                              Forcing.elliptic(1.0, 0.3)),
    'spring-multi': (dict(robot_type='spring', R1=1.2, R2=0.8, k=0.3),
                     Forcing.from_harmonics(*MULTI_G)),
    'rod-elliptic-R1>R2': (dict(robot_type='rod', R1=1.3, R2=0.7), Forcing.elliptic(1.0, 0.4)),
    'rod-multi-R1<R2': (dict(robot_type='rod', R1=0.7, R2=1.3),
                        Forcing.from_harmonics({1: 1j, 2: 0.3}, {1: 0.5, 2: 0.4j},
                                               {1: -1j, 2: 0.5})),
}
EPS = (0.04, 0.02, 0.01)


@pytest.mark.parametrize('robot', ['spring', 'rod'])
def test_closed_form_rates_equal_the_linear_system_of_physics_md(robot):
    p = Dimensionless(robot_type=robot, R1=1.2, R2=0.8, delta=0.08, eps=0.1, alpha=1.3, k=0.4)
    f = Forcing.from_harmonics(*MULTI_G, lt={1: -1j, 2: 0.3})
    fm = FullModel(p, f)
    rng = np.random.default_rng(1)
    for _ in range(20):
        t = rng.uniform(0, 10)
        s = [rng.normal(), rng.normal(), rng.uniform(-4, 4), rng.uniform(0.9, 1.1)][:fm.n_state]
        np.testing.assert_allclose(fm.rates(t, s), rates_linear_system(p, f, t, s),
                                   rtol=1e-11, atol=1e-15)


@pytest.mark.parametrize('name', sorted(CASES))
def test_averaged_converges_to_full_at_first_order(name):
    kw, f = CASES[name]
    errs = np.array([rate_errors(Dimensionless(eps=e, delta=e / 4, alpha=1.0, **kw), f)
                     for e in EPS])
    for col, what in ((0, 'rotation'), (1, 'velocity')):
        e = errs[:, col]
        assert np.all(np.diff(e) < 0), f'{what} error does not shrink: {e}'
        ratios = e[:-1] / e[1:]                          # eps halves each time
        assert np.all((ratios > 1.6) & (ratios < 2.6)), f'{what}: not first order: {ratios}'
        assert e[-1] < 0.05, f'{what}: {e[-1]:.3f} at eps = 0.01'


@pytest.mark.parametrize('name', ['spring-elliptic-R1>R2', 'rod-elliptic-R1>R2',
                                  'spring-multi'])
def test_printed_model_does_not_converge_when_G_is_nonzero(name):
    kw, f = CASES[name]
    errs = np.array([rate_errors(Dimensionless(eps=e, delta=e / 4, alpha=1.0, **kw), f,
                                     'printed') for e in EPS])
    assert np.all(errs[:, 0] > 0.5), errs                # O(1) gap in the rotation rate
    assert abs(errs[-1, 0] - errs[0, 0]) < 0.2 * errs[0, 0]   # ... that does not shrink


def test_rectilinear_heading_holds_in_long_full_runs_and_improves_with_eps():
    """physics.md sec. 5: the full model settles near the corrected stable heading."""
    f = Forcing.elliptic(1.0, 0.4)
    errors = []
    for eps, delta in ((0.05, 0.01), (0.025, 0.005)):
        p = Dimensionless(eps=eps, delta=delta, k=0.2)
        stable = [s for s in rectilinear_states(p, f) if s.stable]
        target = min(stable, key=lambda s: abs(wrap_angle(s.heading - 1.8)))
        fm = FullModel(p, f)
        n_settle = int(10 * target.time_constant / (2 * np.pi))
        state = fm.simulate(fm.initial_state(phi=target.heading + 0.5), [2 * np.pi * n_settle])
        phi_mean, rot, vel, _ = fm.period_means(state[-1], 4, t0=2 * np.pi * n_settle)
        errors.append(abs(wrap_angle(phi_mean[-1] - target.heading)))
        # it moves straight: per-period velocity constant, at the predicted speed
        np.testing.assert_allclose(np.linalg.norm(vel, axis=1), target.speed, rtol=0.05)
        np.testing.assert_allclose(vel, vel[:1].repeat(4, 0), rtol=1e-3, atol=0)
    assert errors[0] < 0.05 and errors[1] < 0.6 * errors[0], errors


def test_spring_axis_turns_perpendicular_to_unidirectional_forcing_in_the_full_model():
    p = Dimensionless(robot_type='spring', k=0.3, eps=0.05, delta=0.01)
    f = Forcing.from_harmonics({1: 0.6}, {1: 0.8})
    fm = FullModel(p, f)
    y = fm.simulate(fm.initial_state(phi=-1.0), [2 * np.pi * 3000])
    assert abs(math.cos(y[-1, 2] - math.atan2(0.8, 0.6))) < 0.01


def test_stepper_continues_exactly_like_one_long_run():
    p = Dimensionless()
    f = Forcing.elliptic(1.0, 0.4)
    fm = FullModel(p, f)
    s0 = fm.initial_state(phi=0.4)
    whole = fm.simulate(s0, [50.0])[-1]
    st = fm.integrator(s0)
    for t in np.linspace(0.37, 50.0, 135):
        st.advance_to(t)
    np.testing.assert_allclose(st.y, whole, rtol=1e-8, atol=1e-11)
    with pytest.raises(ValueError, match='backwards'):
        st.advance_to(10.0)
    with pytest.raises(ValueError, match='finite'):
        fm.integrator([0, 0, float('nan'), 1.0])


def test_full_model_matches_scipy_solve_ivp_reference():
    from scipy.integrate import solve_ivp
    p = Dimensionless(robot_type='rod', eps=0.05, delta=0.02)
    f = Forcing.from_harmonics(*MULTI_G)
    fm = FullModel(p, f)
    s0 = fm.initial_state(phi=2.0)
    ref = solve_ivp(lambda t, s: rates_linear_system(p, f, t, s), (0, 40.0), s0,
                    method='DOP853', rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(fm.simulate(s0, [40.0])[-1], ref.y[:, -1], rtol=1e-8,
                               atol=1e-11)
