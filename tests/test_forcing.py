"""Harmonics and correlations (bd_ros.core.model.forcing), checked against quadrature in time."""
import numpy as np
import pytest

from bd_ros.core import Dimensionless, Forcing, correlations
from bd_ros.core.model.forcing import spring_lt_harmonics

T = np.linspace(0, 2 * np.pi, 4096, endpoint=False)   # exact for trigonometric polynomials


def mean(x):
    return x.mean(axis=-1)


MULTI = Forcing.from_harmonics({1: 1j, 2: 0.3 + 0.2j}, {1: 0.5, 3: -0.2j}, {1: -1j, 2: 0.4})


def test_elliptic_example_is_what_the_paper_writes():
    f = Forcing.elliptic(1.3, 0.4)
    g = f.g(T)
    np.testing.assert_allclose(g[0], -1.3 * np.sin(T), atol=1e-14)
    np.testing.assert_allclose(g[1], 0.4 * np.cos(T), atol=1e-14)
    np.testing.assert_allclose(f.lt_value(T), np.sin(T), atol=1e-14)
    np.testing.assert_allclose(f.lt_rate(T), np.cos(T), atol=1e-14)


def test_g_tau_is_the_zero_mean_antiderivative():
    gt = MULTI.g_tau(T)
    assert np.abs(mean(gt)).max() < 1e-14
    d = np.gradient(gt, T, axis=1)
    np.testing.assert_allclose(d[:, 5:-5], MULTI.g(T)[:, 5:-5], atol=2e-5)


@pytest.mark.parametrize('robot', ['rod', 'spring'])
@pytest.mark.parametrize('f', [Forcing.elliptic(1.0, 0.4), MULTI])
def test_correlations_match_time_averages(robot, f):
    p = Dimensionless(robot_type=robot, k=0.3)
    for phi in (-2.0, 0.4, 1.9):
        g, gt = f.g(T), f.g_tau(T)
        if robot == 'rod':
            lt = f.lt_value(T)
        else:
            lt = (spring_lt_harmonics(p, f, phi)[None, :]
                  * np.exp(1j * np.outer(T, f.orders))).sum(axis=1).real
        c = correlations(p, f, phi)
        n = np.array([np.cos(phi), np.sin(phi)])
        s = np.array([-np.sin(phi), np.cos(phi)])
        assert c['G'] == pytest.approx(mean(gt[0] * g[1]), abs=1e-13)
        assert c['G1'] == pytest.approx(mean(lt * g[0]), abs=1e-13)
        assert c['G2'] == pytest.approx(mean(lt * g[1]), abs=1e-13)
        assert c['U'] == pytest.approx(mean(lt * (s @ g)), abs=1e-13)
        # the identity used in physics.md sec. 3: <(g^tau.sigma)(g.n)> = -G
        assert mean((s @ gt) * (n @ g)) == pytest.approx(-c['G'], abs=1e-13)


def test_spring_length_response_solves_its_equation():
    """lt' + K lt = -gamma g.n (eq. eqn-l-A), checked in time."""
    p = Dimensionless(k=0.35)
    phi = 0.8
    c = spring_lt_harmonics(p, MULTI, phi)
    e = np.exp(1j * np.outer(T, MULTI.orders))
    lt = (e * c).sum(axis=1).real
    dlt = (e * c * 1j * MULTI.orders).sum(axis=1).real
    gn = np.cos(phi) * MULTI.g(T)[0] + np.sin(phi) * MULTI.g(T)[1]
    np.testing.assert_allclose(dlt + p.K * lt, -p.gamma * gn, atol=1e-12)


def test_paper_example_correlations():
    """Eq. example: G1 = -a l0/2, G2 = 0, G = ab/2 for the rod with lt = l0 sin t."""
    a, b, l0 = 1.2, 0.5, 0.7
    f = Forcing.elliptic(a, b, lt={1: -1j * l0})
    c = correlations(Dimensionless(robot_type='rod'), f, 0.3)
    assert c['G1'] == pytest.approx(-a * l0 / 2) and c['G2'] == pytest.approx(0, abs=1e-15)
    assert c['G'] == pytest.approx(a * b / 2)


def test_spring_U_closed_form():
    """physics.md sec. 4: U = gamma/(2(1+K^2)) (K/2 (a^2-b^2) sin 2phi - ab)."""
    a, b = 1.0, 0.4
    p = Dimensionless(k=0.2)
    phi = np.linspace(-3, 3, 25)
    U = correlations(p, Forcing.elliptic(a, b), phi)['U']
    K, g = p.K, p.gamma
    np.testing.assert_allclose(U, g / (2 * (1 + K * K)) * (K / 2 * (a * a - b * b)
                                                          * np.sin(2 * phi) - a * b), atol=1e-14)


def test_forcing_file_format_round_trip_and_errors():
    doc = {'harmonics': [{'order': 1, 'x': [0, 1.0], 'y': [0.4, 0]},
                         {'order': 2, 'x': [0.1, 0.2]}],
           'rod': [{'order': 1, 'value': [0, -1]}]}
    f = Forcing.from_dict(doc)
    np.testing.assert_allclose(f.g(T)[0], -np.sin(T) + 0.1 * np.cos(2 * T) - 0.2 * np.sin(2 * T),
                               atol=1e-14)
    g = Forcing.from_dict(f.to_dict())
    np.testing.assert_allclose(g.g(T), f.g(T), atol=1e-15)
    for bad, word in [({'harmonics': []}, 'non-empty'), ({}, 'harmonics'),
                      ({'harmonics': [{'order': 0, 'x': [1, 0]}]}, 'order'),
                      ({'harmonics': [{'order': 1, 'x': [1]}]}, 'x'),
                      ({'harmonics': [{'order': 1.5, 'x': [1, 0]}]}, 'order')]:
        with pytest.raises(ValueError, match=word):
            Forcing.from_dict(bad)
    with pytest.raises(ValueError, match='finite'):
        Forcing.elliptic(float('nan'), 1.0)
