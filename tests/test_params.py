"""SI robot <-> the paper's dimensionless groups, and validation (bd_ros.core.model.params)."""
import math
import warnings

import numpy as np
import pytest

from bd_ros.core import Dimensionless, Forcing, ModelValidityWarning, RobotParams
from bd_ros.core.model.averaged import averaged_rates, rectilinear_states
from bd_ros.core.model.full import FullModel


def test_mapping_to_groups_follows_physics_md_section_1():
    r = RobotParams(radius1_m=3e-6, radius2_m=1e-6, rest_length_m=100e-6,
                    viscosity_pa_s=2e-3, omega_rad_s=300.0, excess_mass_kg=4e-14,
                    stiffness_n_m=5e-8)
    p = r.dimensionless()
    R = 2e-6
    F = 6 * math.pi * 2e-3 * R * 100e-6 * 300.0
    assert p.R1 == pytest.approx(1.5) and p.R2 == pytest.approx(0.5)
    assert p.R1 + p.R2 == pytest.approx(2.0)
    assert p.delta == pytest.approx(3 * R / (4 * 100e-6))
    assert p.m == pytest.approx(4e-14 / F)
    assert p.k == pytest.approx(5e-8 / (6 * math.pi * 2e-3 * R * 300.0))
    assert r.velocity_scale_m_s == pytest.approx(100e-6 * 300.0)
    assert p.kappa == pytest.approx(0.75) and p.Rm == pytest.approx(1.0)
    assert p.gamma == pytest.approx(2 * p.alpha / 0.75)
    assert p.K == pytest.approx(2 * p.k / 0.75)


def test_rod_splits_m_into_eps_and_alpha():
    r = RobotParams(robot_type='rod', rod_amplitude_m=60e-6)
    p = r.dimensionless()
    assert p.eps == pytest.approx(60e-6 / r.rest_length_m)
    assert p.eps * p.alpha == pytest.approx(r.excess_mass_kg / r.force_scale_n)


@pytest.mark.parametrize('split', [(0.05, 1.0), (0.01, 5.0), (0.25, 0.2)])
def test_spring_results_depend_only_on_eps_times_alpha(split):
    """For the spring only m = eps*alpha enters, in every model."""
    f = Forcing.elliptic(1.0, 0.4)
    ref = Dimensionless(eps=0.05, alpha=1.0, delta=0.01, k=0.2)
    p = Dimensionless(eps=split[0], alpha=split[1], delta=0.01, k=0.2)
    phi = np.linspace(-3, 3, 13)
    w0, v0 = averaged_rates(ref, f, phi)
    w1, v1 = averaged_rates(p, f, phi)
    np.testing.assert_allclose(w1, w0, rtol=1e-12, atol=0)
    np.testing.assert_allclose(v1, v0, rtol=1e-12, atol=1e-30)
    h0 = [s.heading for s in rectilinear_states(ref, f)]
    h1 = [s.heading for s in rectilinear_states(p, f)]
    np.testing.assert_allclose(h1, h0, atol=1e-12)
    t = np.linspace(0, 20, 5)
    y0 = FullModel(ref, f).simulate([0, 0, 0.3, 1.0], t)
    y1 = FullModel(p, f).simulate([0, 0, 0.3, 1.0], t)
    np.testing.assert_allclose(y1, y0, rtol=1e-9, atol=1e-14)


@pytest.mark.parametrize('kwargs, words', [
    (dict(radius1_m=0.0), ['radius1_m', 'positive']),
    (dict(radius2_m=-1e-6), ['radius2_m', 'positive']),
    (dict(rest_length_m=float('nan')), ['rest_length_m', 'finite']),
    (dict(viscosity_pa_s=float('inf')), ['viscosity_pa_s', 'finite']),
    (dict(stiffness_n_m=-1.0), ['stiffness_n_m', '>= 0']),
    (dict(omega_rad_s=0.0), ['omega_rad_s', 'positive']),
    (dict(rest_length_m=30e-6), ['rest_length_m', 'overlap']),
    (dict(robot_type='tripod'), ['robot_type']),
    (dict(robot_type='rod', rod_amplitude_m=0.0), ['rod_amplitude_m']),
    (dict(excess_mass_kg='heavy'), ['excess_mass_kg', 'number']),
])
def test_invalid_si_parameters_raise_naming_the_parameter(kwargs, words):
    with pytest.raises(ValueError) as exc:
        RobotParams(**kwargs)
    for w in words:
        assert w in str(exc.value)


@pytest.mark.parametrize('kwargs, words', [
    (dict(delta=1.0), ['delta', '< 1']),
    (dict(delta=0.0), ['delta', 'positive']),
    (dict(R1=1.5, R2=1.0), ['R1 + R2', '2']),
    (dict(k=-0.1), ['k', '>= 0']),
    (dict(eps=-0.01), ['eps']),
    (dict(alpha=float('nan')), ['alpha', 'finite']),
    (dict(robot_type='rod', eps=0.0), ['eps', 'rod']),
])
def test_invalid_dimensionless_parameters_raise(kwargs, words):
    with pytest.raises(ValueError) as exc:
        Dimensionless(**kwargs)
    for w in words:
        assert w in str(exc.value)


def test_validity_warnings_say_which_parameter_and_why():
    ok = Dimensionless(eps=0.05, delta=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        assert ok.warn_if_invalid(g_max=1.0) == []
    with pytest.warns(ModelValidityWarning, match='delta'):
        Dimensionless(delta=0.3).warn_if_invalid()
    with pytest.warns(ModelValidityWarning, match=r'eps = 0\.3'):
        Dimensionless(robot_type='rod', eps=0.3, alpha=0.1).warn_if_invalid()
    problems = Dimensionless(eps=0.1, alpha=1.0).validity_problems(g_max=5.0)
    assert len(problems) == 1 and 'm*|g|' in problems[0] and 'too strong' in problems[0]


def test_default_robot_is_inside_the_validity_range_for_its_forcing():
    r = RobotParams()
    p = r.dimensionless()
    assert p.validity_problems(Forcing.elliptic(200.0, 80.0).g_max) == []
    assert 0.005 < p.delta < 0.05
