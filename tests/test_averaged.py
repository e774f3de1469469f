"""Averaged model (bd_ros.core.model.averaged): closed forms, properties, rectilinear states."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bd_ros.core import Dimensionless, Forcing, MeanRates, correlations, integrate_averaged
from bd_ros.core.model.angles import wrap_angle
from bd_ros.core.model.averaged import (averaged_rates, motion_regime, rectilinear_states,
                                  rod_elliptic_sin_phi0, spring_elliptic_headings,
                                  spring_elliptic_Phi)

MULTI = Forcing.from_harmonics({1: 1j, 2: 0.3 + 0.2j}, {1: 0.5, 3: -0.2j}, {1: -1j, 2: 0.4})


def ang(a, b):
    return abs(wrap_angle(a - b))


@pytest.mark.parametrize('a, b, k', [(1.0, 0.4, 0.2), (0.3, 1.0, 1.5), (1.0, -0.6, 0.05),
                                     (-0.8, 0.5, 3.0), (1.0, 0.9, 0.7)])
def test_spring_general_computation_agrees_with_Phi_closed_form(a, b, k):
    p = Dimensionless(k=k)
    f = Forcing.elliptic(a, b)
    general = rectilinear_states(p, f)
    closed = spring_elliptic_headings(a, b, p.K)
    Phi = spring_elliptic_Phi(a, b, p.K)
    assert Phi == pytest.approx(-2 * a * b * p.K / (a * a - b * b))
    if abs(Phi) > 1:
        assert general == [] and closed == [] and motion_regime(MeanRates(p, f)) == 'rotating'
        return
    assert len(general) == len(closed) == 4
    for s, (h, stable) in zip(general, closed):
        assert ang(s.heading, h) < 1e-10 and bool(s.stable) == stable
        assert math.sin(2 * s.heading) == pytest.approx(Phi, abs=1e-10)
    stable_states = [s for s in general if s.stable]
    assert len(stable_states) == 2                  # phi0 and phi0 + pi
    h0, h1 = (s.heading for s in stable_states)
    assert ang(h0 + math.pi, h1) < 1e-10
    v0, v1 = (np.array(s.velocity) for s in stable_states)
    np.testing.assert_allclose(v0, -v1, rtol=1e-10)    # opposite directions
    # speed eps^2 |mu gamma a b| / 2, direction sign(mu a b) sigma(phi0)
    for s in stable_states:
        assert s.speed == pytest.approx(p.eps ** 2 * abs(p.mu * p.gamma * a * b) / 2, rel=1e-10)
        sigma = np.array([-math.sin(s.heading), math.cos(s.heading)])
        np.testing.assert_allclose(np.array(s.velocity),
                                   np.sign(p.mu * a * b) * s.speed * sigma, rtol=1e-9)


def test_rectilinear_state_gives_si_values_only_with_the_robots_scales():
    s = [s for s in rectilinear_states(Dimensionless(k=0.2), Forcing.elliptic(1.0, 0.4))
         if s.stable][0]
    with pytest.raises(ValueError, match='in_si'):
        s.speed_m_s
    si = s.in_si(velocity_scale_m_s=2e-3, time_scale_s=0.05)
    assert (si.heading_rad, si.course_rad, si.stable) == (s.heading, s.course, s.stable)
    assert si.speed_m_s == pytest.approx(2e-3 * s.speed, rel=1e-15)
    np.testing.assert_allclose(si.velocity_m_s, 2e-3 * np.array(s.velocity), rtol=1e-15)
    assert si.time_constant_s == pytest.approx(0.05 / abs(s.slope), rel=1e-15)


def test_speed_does_not_depend_on_stiffness():
    f = Forcing.elliptic(1.0, 0.4)
    speeds = [[s.speed for s in rectilinear_states(Dimensionless(k=k), f) if s.stable][0]
              for k in (0.05, 0.2, 0.35)]
    np.testing.assert_allclose(speeds, speeds[0], rtol=1e-10)


def test_printed_Phi_is_the_papers_formula_and_predicts_other_headings():
    a, b = 1.0, 0.4
    p = Dimensionless(k=0.2)
    Phi = spring_elliptic_Phi(a, b, p.K, 'printed')
    assert Phi == pytest.approx(2 * a * b / (a * a - b * b) * (2 / p.K + p.K))
    assert Phi > 1                                   # physics.md table: "no straight motion"
    assert rectilinear_states(p, Forcing.elliptic(a, b), 'printed') == []
    # A very stiff spring: the paper still finds straight motion, with another heading.
    p = Dimensionless(k=2.0)
    pr = rectilinear_states(p, Forcing.elliptic(1.0, 0.1), 'printed')
    co = rectilinear_states(p, Forcing.elliptic(1.0, 0.1), 'averaged')
    assert pr and co and min(ang(x.heading, y.heading) for x in pr for y in co) > 0.05


@pytest.mark.parametrize('variant', ['averaged', 'printed'])
def test_rod_closed_form(variant):
    a, b, l0 = 1.0, 0.3, 0.9
    p = Dimensionless(robot_type='rod', eps=0.05, alpha=1.0)
    f = Forcing.elliptic(a, b, lt={1: -1j * l0})
    sin0 = rod_elliptic_sin_phi0(b, l0, p.gamma, variant)
    assert sin0 == pytest.approx((-1 if variant == 'averaged' else 1) * p.gamma * b / l0)
    states = rectilinear_states(p, f, variant)
    assert len(states) == 2
    for s in states:
        assert math.sin(s.heading) == pytest.approx(sin0, abs=1e-10)
    # rectilinear iff |gamma b| <= |l0|
    assert rectilinear_states(p, Forcing.elliptic(a, 2.0, lt={1: -1j * l0}), variant) == []


@pytest.mark.parametrize('variant', ['averaged', 'printed'])
@pytest.mark.parametrize('a', [1.0, -0.7])
def test_rod_states_at_plus_minus_pi_are_found(variant, a):
    # Unidirectional forcing along x on the rod (lt = l0 sin t): G = 0 and
    # G1 = <lt g1> = -a l0 / 2, so dphi/dt is proportional to (a l0 / 2) sin(phi) in both
    # variants (physics.md sec. 3-4): zeros at 0 and pi, the stable one where a l0 cos(phi) < 0.
    # The zero at +-pi falls on the ends of the bracketing grid.
    l0 = 0.9
    p = Dimensionless(robot_type='rod', eps=0.05, alpha=1.0)
    f = Forcing.elliptic(a, 0.0, lt={1: -1j * l0})
    states = rectilinear_states(p, f, variant)
    assert sorted(round(abs(s.heading), 9) for s in states) == [0.0, round(math.pi, 9)]
    stable = [s for s in states if s.stable]
    assert len(stable) == 1
    assert a * l0 * math.cos(stable[0].heading) < 0
    assert motion_regime(MeanRates(p, f, variant)) == 'straight'


def _series(coefs, orders, t):
    """``Re sum_j c_j e^{i j t}``: a harmonic column of a Forcing sampled at ``t``."""
    return np.real(np.exp(1j * np.outer(t, orders)) @ np.asarray(coefs))


def _periodic_response(K, rhs, period=2 * np.pi):
    """The periodic solution of ``y' + K y = rhs(t)``, integrated with scipy (not per
    harmonic): one period from 0 gives ``y(T) = e^{-KT} y(0) + P``, hence ``y(0)``."""
    def f(t, y):
        return -K * y + rhs(t)
    kw = dict(method='DOP853', rtol=1e-12, atol=1e-14)
    P = solve_ivp(f, (0.0, period), [0.0], **kw).y[0, -1]
    y0 = P / (1.0 - math.exp(-K * period))
    return solve_ivp(f, (0.0, period), [y0], dense_output=True, **kw).sol


@pytest.mark.parametrize('robot', ['spring', 'rod'])
def test_correlations_and_rates_against_quadrature_over_one_period(robot):
    """``G = <g1^tau g2>``, ``G1 = <lt g1>``, ``G2 = <lt g2>``, ``U = <lt g.sigma>`` by
    quadrature over one period of the sampled forcing, with the antiderivative ``g1^tau`` and
    the spring's response ``lt' + K lt = -gamma g.n`` integrated numerically; the rates are
    then physics.md section 3's from these numbers."""
    p = Dimensionless(robot_type=robot, R1=0.8, R2=1.2, k=0.4, eps=0.03, delta=0.02, alpha=1.3)
    f = MULTI
    n = 512                                     # periodic trapezoid: spectrally accurate
    t = 2 * np.pi * np.arange(n) / n
    mean = np.mean
    g1, g2 = _series(f.gx, f.orders, t), _series(f.gy, f.orders, t)
    g1_tau = solve_ivp(lambda s, y: _series(f.gx, f.orders, np.array([s])), (0, 2 * np.pi),
                       [0.0], t_eval=t, method='DOP853', rtol=1e-12, atol=1e-14).y[0]
    g1_tau -= mean(g1_tau)
    G = mean(g1_tau * g2)
    e2, gam, mu = p.eps ** 2, p.gamma, p.mu
    for phi in (-2.6, -0.4, 0.9, 2.2):
        n_hat = np.array([math.cos(phi), math.sin(phi)])
        sigma = np.array([-math.sin(phi), math.cos(phi)])
        if robot == 'spring':
            def gn(s, n_hat=n_hat):
                s = np.atleast_1d(s)
                return -gam * (n_hat[0] * _series(f.gx, f.orders, s)
                               + n_hat[1] * _series(f.gy, f.orders, s))[0]
            lt = _periodic_response(p.K, gn)(t)[0]
        else:
            lt = _series(f.lt, f.orders, t)
        G1, G2 = mean(lt * g1), mean(lt * g2)
        U = mean(lt * (sigma[0] * g1 + sigma[1] * g2))
        c = correlations(p, f, phi)
        scale = mean(g1 ** 2 + g2 ** 2)
        for name, q in (('G', G), ('G1', G1), ('G2', G2), ('U', U)):
            assert float(c[name]) == pytest.approx(q, abs=1e-9 * scale), name
        w, v = averaged_rates(p, f, phi, 'averaged')
        assert float(w) == pytest.approx(e2 * gam * (U + gam * G), abs=1e-9 * e2 * scale)
        np.testing.assert_allclose(v, -(e2 * mu / 2) * (3 * U + gam * G) * sigma,
                                   atol=1e-9 * e2 * scale)
        w, v = averaged_rates(p, f, phi, 'printed')
        assert float(w) == pytest.approx(e2 * gam * (U - gam * G), abs=1e-9 * e2 * scale)
        np.testing.assert_allclose(v, -e2 * mu * U * sigma, atol=1e-9 * e2 * scale)


@pytest.mark.parametrize('robot', ['spring', 'rod'])
def test_mean_rates_fast_path_is_exact(robot):
    p = Dimensionless(robot_type=robot, k=0.3)
    r = MeanRates(p, MULTI)
    phi = np.linspace(-3.1, 3.1, 37)
    w, v = averaged_rates(p, MULTI, phi)
    np.testing.assert_allclose([r.rotation_rate(x) for x in phi], w, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose([r.velocity(x) for x in phi], v, rtol=1e-12, atol=1e-20)
    h = 1e-6
    np.testing.assert_allclose([r.slope(x) for x in phi],
                               [(r.rotation_rate(x + h) - r.rotation_rate(x - h)) / (2 * h)
                                for x in phi], rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize('robot', ['spring', 'rod'])
def test_rotating_forcing_and_frame_together_rotates_the_result(robot):
    p = Dimensionless(robot_type=robot, k=0.3)
    beta = 0.9
    phi = np.linspace(-3, 3, 9)
    w0, v0 = averaged_rates(p, MULTI, phi)
    w1, v1 = averaged_rates(p, MULTI.rotated(beta), phi + beta)
    np.testing.assert_allclose(w1, w0, rtol=1e-12, atol=1e-16)
    R = np.array([[math.cos(beta), -math.sin(beta)], [math.sin(beta), math.cos(beta)]])
    np.testing.assert_allclose(v1, v0 @ R.T, rtol=1e-12, atol=1e-18)
    s0 = rectilinear_states(p, MULTI)
    s1 = rectilinear_states(p, MULTI.rotated(beta))
    assert len(s0) == len(s1)
    for x in s0:
        assert min(ang(x.heading + beta, y.heading) for y in s1) < 1e-9


@pytest.mark.parametrize('robot', ['spring', 'rod'])
def test_time_shift_of_the_forcing_changes_no_mean_rate(robot):
    p = Dimensionless(robot_type=robot, k=0.3)
    phi = np.linspace(-3, 3, 9)
    w0, v0 = averaged_rates(p, MULTI, phi)
    for t0 in (0.4, 2.0, 5.5):
        w1, v1 = averaged_rates(p, MULTI.shifted(t0), phi)
        np.testing.assert_allclose(w1, w0, rtol=1e-12, atol=1e-16)
        np.testing.assert_allclose(v1, v0, rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize('robot, turn', [('spring', math.pi / 2), ('rod', 0.0)])
def test_unidirectional_forcing_gives_no_propulsion_and_the_corrected_circle(robot, turn):
    """G = 0: X - C = -(3 mu / (2 gamma)) n (physics.md sec. 4; the paper has mu / gamma).

    The axis settles at a fixed angle to the forcing direction: parallel for the rod whose
    length oscillates in phase with g (the paper's case), but perpendicular for the spring
    (whose response lags; the full model agrees, test_full.py).
    """
    p = Dimensionless(robot_type=robot, k=0.3, eps=0.05, delta=0.01)
    beta = math.atan2(0.8, 0.6)
    f = Forcing.from_harmonics({1: 0.6}, {1: 0.8}, lt={1: 0.7})   # g and lt in phase
    assert correlations(p, f)['G'] == 0.0
    for s in rectilinear_states(p, f):                    # headings exist, but no travel
        assert s.speed < 1e-15
    t_end = 60 / p.eps ** 2
    for variant, radius in (('averaged', 1.5), ('printed', 1.0)):
        t, y = integrate_averaged(p, f, (0.0, 0.0, -1.0), t_end, variant=variant,
                                  t_eval=np.linspace(0, t_end, 300))
        n = np.stack([np.cos(y[2]), np.sin(y[2])])
        C = y[:2] + radius * p.mu / p.gamma * n
        np.testing.assert_allclose(C - C[:, :1], 0.0, atol=1e-9 * abs(p.mu / p.gamma))
        assert np.hypot(*(y[:2, -1] - y[:2, 0])) <= 2 * radius * abs(p.mu / p.gamma) + 1e-12
    assert abs(math.sin(y[2, -1] - beta - turn)) < 1e-6


def test_no_forcing_means_still():
    p = Dimensionless()
    f = Forcing.elliptic(0.0, 0.0)
    assert motion_regime(MeanRates(p, f)) == 'still' and rectilinear_states(p, f) == []


def test_long_runs_keep_a_rectilinear_heading_and_wrap_angles():
    """1e6 forcing periods: the stable heading does not drift; angles stay in (-pi, pi]."""
    p = Dimensionless(eps=0.05, delta=0.01, k=0.2)
    f = Forcing.elliptic(1.0, 0.4)
    stable = [s for s in rectilinear_states(p, f) if s.stable][0]
    T_end = 2 * np.pi * 1e6
    t, y = integrate_averaged(p, f, (0.0, 0.0, stable.heading + 0.3), T_end,
                              t_eval=np.linspace(0, T_end, 201))
    assert np.all(np.abs(y[2]) <= np.pi)
    assert ang(y[2, -1], stable.heading) < 1e-9
    # settled: straight line at the predicted velocity over the last half
    v = (y[:2, -1] - y[:2, 100]) / (t[-1] - t[100])
    np.testing.assert_allclose(v, stable.velocity, rtol=1e-7)
    # from far away (across an unstable state) it reaches one of the two stable copies
    t, y = integrate_averaged(p, f, (0.0, 0.0, stable.heading + 2.0), T_end)
    assert min(ang(y[2, -1], s.heading) for s in rectilinear_states(p, f) if s.stable) < 1e-9


@pytest.mark.parametrize('robot', ['spring', 'rod'])
def test_rk4_stepper_matches_high_accuracy_solution(robot):
    p = Dimensionless(robot_type=robot, k=0.3, eps=0.05)
    rates = MeanRates(p, MULTI)
    t_end = 3000.0
    _, ref = integrate_averaged(p, MULTI, (0.0, 0.0, 2.5), t_end, t_eval=[t_end])
    x, y, phi = 0.0, 0.0, 2.5
    for _ in range(10000):
        x, y, phi = rates.step(x, y, phi, t_end / 10000)
    dist = np.hypot(ref[0, -1], ref[1, -1])
    assert np.hypot(x - ref[0, -1], y - ref[1, -1]) < 1e-6 * dist
    assert ang(phi, ref[2, -1]) < 1e-9
