"""A fluid cell of robots under one forcing (bd_ros.core.world.cell)."""
import math

import numpy as np
import pytest

from bd_ros.core.model.angles import angle_difference
from bd_ros.core.model.averaged import MeanRates, spring_elliptic_Phi
from bd_ros.core.world.cell import Cell, CellRobot
from bd_ros.core.model.params import RobotParams
from bd_ros.core.world.simulator import Simulator

STIFFNESS = 9.5e-6
THREE = (
    CellRobot('r1', RobotParams(), 1.0, (0.0, 0.0, 0.3)),
    CellRobot('r2', RobotParams(radius1_m=20e-6, radius2_m=18e-6, rest_length_m=1.2e-3,
                                excess_mass_kg=5e-12), 2.0, (1e-3, 0.0, 1.0)),
    CellRobot('r3', RobotParams(robot_type='rod', rod_amplitude_m=60e-6), 1.0,
              (0.0, 2e-3, -1.0)),
)
#: (duration_s, (a, b, stiffness)): straight motion, a turn, a stiffer spring, rest.
COMMANDS = [(40.0, (200.0, 80.0, STIFFNESS)), (30.0, (-150.0, 120.0, STIFFNESS)),
            (30.0, (180.0, -60.0, 2 * STIFFNESS)), (5.0, (0.0, 0.0, STIFFNESS))]


def alone(robot: CellRobot, model: str, forcing) -> Simulator:
    """The single-robot simulator for one robot of a cell under the cell's command."""
    a, b, k = forcing
    third = (robot.stiffness_scale * k if robot.build.robot_type == 'spring'
             else robot.build.rod_amplitude_m)
    return Simulator(robot.build, model, forcing=(a, b, third), pose=robot.initial_pose)


def command_alone(sim: Simulator, robot: CellRobot, forcing) -> None:
    a, b, k = forcing
    sim.set_forcing(a, b, robot.stiffness_scale * k if robot.build.robot_type == 'spring'
                    else robot.build.rod_amplitude_m)


def run_both(robots, model, commands, dt):
    cell = Cell(robots, model, commands[0][1])
    sims = [alone(r, model, commands[0][1]) for r in robots]
    for duration, forcing in commands:
        cell.set_forcing(*forcing)
        for r, s in zip(robots, sims):
            command_alone(s, r, forcing)
        for _ in range(int(round(duration / dt))):
            cell.advance(dt)
            for s in sims:
                s.advance(dt)
    return cell, sims


def assert_same_course(cell, sims, robots, rel=1e-9, moved_m=1e-7):
    poses = cell.poses
    for i, (r, s) in enumerate(zip(robots, sims)):
        x, y, h = s.pose
        dist = math.hypot(x - r.initial_pose[0], y - r.initial_pose[1])
        assert dist > moved_m, r.name                 # it moved
        assert math.hypot(poses[i, 0] - x, poses[i, 1] - y) < rel * dist, r.name
        assert abs(angle_difference(poses[i, 2], h)) < 1e-12, r.name
        np.testing.assert_allclose(cell.velocities[i], s.velocity, rtol=1e-9, atol=1e-20)
        np.testing.assert_allclose(cell.body_twists[i], s.body_twist, rtol=1e-9, atol=1e-20)


@pytest.mark.parametrize('variant', ['averaged', 'printed'])
@pytest.mark.parametrize('a, b, k', [(200.0, 80.0, STIFFNESS), (-150.0, 120.0, 3e-6),
                                     (0.0, 90.0, STIFFNESS), (100.0, 100.0, 0.0)])
def test_closed_form_coefficients_equal_the_harmonic_computation(variant, a, b, k):
    model = 'printed' if variant == 'printed' else 'averaged'
    cell = Cell(THREE, model, (a, b, k))
    for i in range(cell.n):
        p = cell.dimensionless(i)
        ref = MeanRates(p, cell.forcing, variant)
        # The size of the terms that may cancel (a = b, k = 0 cancels all of them).
        terms = p.eps ** 2 * (p.gamma * (a * a + b * b) + abs(a))
        np.testing.assert_allclose(cell._w[i], ref._w, rtol=0, atol=1e-12 * terms * p.gamma)
        np.testing.assert_allclose(cell._v[i], ref._v, rtol=0, atol=1e-12 * terms * abs(p.mu))


@pytest.mark.parametrize('model', ['averaged', 'printed'])
def test_each_robot_moves_as_it_would_alone(model):
    """Three builds under a sequence of commands: each equals the single-robot simulator."""
    cell, sims = run_both(THREE, model, COMMANDS, 0.02)
    assert_same_course(cell, sims, THREE)
    for pr, s in zip(cell.predictions(), sims):
        assert pr.regime == s.prediction().regime


def test_each_robot_moves_as_it_would_alone_full_model():
    commands = [(1.0, (200.0, 80.0, STIFFNESS)), (0.5, (-150.0, 120.0, 2 * STIFFNESS))]
    cell, sims = run_both(THREE, 'full', commands, 0.02)
    assert_same_course(cell, sims, THREE, moved_m=1e-8)
    np.testing.assert_allclose(cell.lengths_m, [s.length_m for s in sims], rtol=1e-12)
    for i, s in enumerate(sims):
        c1, c2 = s.sphere_centres()
        np.testing.assert_allclose(cell.sphere_centres()[0][i], c1, rtol=0, atol=1e-15)
        np.testing.assert_allclose(cell.sphere_centres()[1][i], c2, rtol=0, atol=1e-15)


def test_a_cell_of_one_is_the_single_robot():
    robot = CellRobot('only', RobotParams(), 1.0, (1e-4, -2e-4, 0.7))
    for model in ('averaged', 'full'):
        commands = COMMANDS[:2] if model == 'averaged' else [(0.6, (200.0, 80.0, STIFFNESS))]
        cell, (sim,) = run_both([robot], model, commands, 0.05)
        assert_same_course(cell, [sim], [robot], rel=1e-12, moved_m=1e-8)
        assert cell.time_s == pytest.approx(sim.time_s, rel=1e-15)


def test_robots_differing_only_in_spring_take_the_courses_the_model_predicts():
    """One forcing, two springs: each settles on its own sin 2 phi0 = Phi (closed form) and
    travels along its own predicted course."""
    robots = [CellRobot('soft', RobotParams(), 0.5, (0.0, 0.0, 1.2)),
              CellRobot('stiff', RobotParams(), 2.0, (0.0, 0.0, 1.2))]
    a, b = 200.0, 80.0
    cell = Cell(robots, 'averaged', (a, b, STIFFNESS))
    for _ in range(1200):                     # 1200 s: many time constants of either
        cell.advance(1.0)
    start = cell.poses
    for _ in range(100):
        cell.advance(0.5)
    end = cell.poses
    courses = np.arctan2(end[:, 1] - start[:, 1], end[:, 0] - start[:, 0])
    headings = end[:, 2]
    for i, r in enumerate(robots):
        K = cell.dimensionless(i).K
        assert math.sin(2 * headings[i]) == pytest.approx(spring_elliptic_Phi(a, b, K),
                                                          abs=1e-6)
        (state,) = [s for s in cell.predictions()[i].stable_states
                    if abs(angle_difference(s.heading_rad, headings[i])) < 1e-3]
        assert abs(angle_difference(courses[i], state.course_rad)) < 1e-6
        assert math.hypot(*(end[i, :2] - start[i, :2])) == pytest.approx(
            state.speed_m_s * 50.0, rel=1e-6)
    assert abs(angle_difference(courses[0], courses[1])) > 0.1   # different courses


def test_close_pairs_are_those_closer_than_the_larger_rest_length():
    rng = np.random.default_rng(3)
    n = 300
    builds = [RobotParams(rest_length_m=L) for L in rng.uniform(1.0e-3, 2.0e-3, n)]
    robots = [CellRobot(f'r{i}', b, 1.0, (*rng.uniform(0, 0.03, 2), 0.0))
              for i, b in enumerate(builds)]
    cell = Cell(robots)
    xy = cell.poses[:, :2]
    L = cell.rest_length_m
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    i, j = np.nonzero(np.triu(d < np.maximum(L[:, None], L[None, :]), k=1))
    expected = sorted(zip(i.tolist(), j.tolist()))
    found = cell.close_pairs()
    assert expected                                     # the sample has some
    assert sorted((p, q) for p, q, _ in found) == expected
    assert [dist for *_, dist in found] == sorted(d[i, j].tolist())
    assert Cell(robots[:1]).close_pairs() == []


def test_reset_and_poses():
    cell = Cell(THREE, 'averaged', (200.0, 80.0, STIFFNESS))
    cell.advance(30.0)
    assert not np.allclose(cell.poses, cell.initial_poses, rtol=0, atol=1e-9)
    cell.reset()
    np.testing.assert_array_equal(cell.poses, cell.initial_poses)
    cell.set_pose(1, 1.0, 2.0, 4.0)
    assert tuple(cell.poses[1]) == pytest.approx((1.0, 2.0, 4.0 - 2 * math.pi))


@pytest.mark.parametrize('robots, match', [
    ([], 'at least one'),
    ([CellRobot('a'), CellRobot('a')], "'a' appears twice"),
    ([CellRobot('a'), CellRobot('b', RobotParams(viscosity_pa_s=2e-3))],
     'robot b: viscosity_pa_s'),
    ([CellRobot('a'), CellRobot('b', RobotParams(omega_rad_s=10.0))], 'robot b: omega_rad_s'),
])
def test_bad_cells_are_refused_naming_the_robot(robots, match):
    with pytest.raises(ValueError, match=match):
        Cell(robots)


def test_bad_robots_and_commands_are_refused():
    with pytest.raises(ValueError, match='robot r1: stiffness_scale must be >= 0'):
        CellRobot('r1', stiffness_scale=-1.0)
    with pytest.raises(ValueError, match='robot r1: initial heading'):
        CellRobot('r1', initial_pose=(0.0, 0.0, math.nan))
    cell = Cell(THREE)
    before = cell.forcing_command
    with pytest.raises(ValueError, match='stiffness must be >= 0'):
        cell.set_forcing(1.0, 2.0, -1.0)
    with pytest.raises(ValueError, match='forcing b'):
        cell.set_forcing(1.0, math.inf, 1.0)
    assert cell.forcing_command == before
    with pytest.raises(ValueError, match='robot r2: pose must be finite'):
        cell.set_poses([[0, 0, 0], [0, math.nan, 0], [0, 0, 0]])


@pytest.mark.parametrize('model', ['averaged', 'printed'])
def test_closed_form_predictions_equal_the_general_ones(model):
    """Regimes and first stable states of many robots at once, against the root finding of
    MeanRates robot by robot (sprung, rod, rotating, still)."""
    rng = np.random.default_rng(5)
    robots = [CellRobot(f'r{i}', RobotParams(robot_type='rod' if i % 4 == 0 else 'spring',
                                             rest_length_m=rng.uniform(1e-3, 2e-3)),
                        rng.uniform(0.1, 3.0)) for i in range(24)]
    for forcing in [(200.0, 80.0, STIFFNESS), (-150.0, 140.0, 3 * STIFFNESS),
                    (0.0, 0.0, STIFFNESS), (90.0, 5.0, STIFFNESS)]:
        cell = Cell(robots, model, forcing)
        fast = cell.predicted_motion()
        assert set(fast.regime) >= ({'still'} if forcing[0] == forcing[1] == 0 else set())
        for i, pr in enumerate(cell.predictions()):
            assert fast.regime[i] == pr.regime
            stable = pr.stable_states
            if not stable:
                assert math.isnan(fast.stable_heading_rad[i])
                continue
            s = stable[0]
            assert fast.stable_heading_rad[i] == pytest.approx(s.heading_rad, abs=1e-9)
            assert fast.speed_m_s[i] == pytest.approx(s.speed_m_s, rel=1e-9)
            assert abs(angle_difference(fast.course_rad[i], s.course_rad)) < 1e-9
            assert fast.time_constant_s[i] == pytest.approx(s.time_constant_s, rel=1e-6)
    assert {'straight', 'rotating'} <= set(Cell(robots, model, (-150.0, 140.0, 3 * STIFFNESS))
                                           .predicted_motion().regime)


@pytest.mark.parametrize('model', ['averaged', 'printed', 'full'])
@pytest.mark.parametrize('noisy', [False, True])
def test_a_single_robot_is_its_cell_of_one_bit_for_bit(model, noisy):
    """One stepper: a Simulator and each robot of a cell, placed, commanded and advanced
    alike, are the same to the last bit (the robot drawing the cell's noise stream ``i`` as
    ``robot_index=i``), whatever the other robots of the cell."""
    from bd_ros.core.model.noise import NoiseSettings
    noise = NoiseSettings(293.0, 11, 0.02, (1e-7, -5e-8)) if noisy else NoiseSettings()
    dt, ticks = (0.05, 4) if model == 'full' else (0.37, 30)
    cell = Cell(THREE, model, COMMANDS[0][1], noise=noise)
    sims = []
    for i, r in enumerate(THREE):
        a, b, k = COMMANDS[0][1]
        third = (r.stiffness_scale * k if r.build.robot_type == 'spring'
                 else r.build.rod_amplitude_m)
        sims.append(Simulator(r.build, model, forcing=(a, b, third), pose=r.initial_pose,
                              noise=noise, robot_index=i))
    for k in range(ticks):
        if k == ticks // 2:
            cell.set_forcing(*COMMANDS[1][1])
            for r, s in zip(THREE, sims):
                command_alone(s, r, COMMANDS[1][1])
        cell.advance(dt)
        for s in sims:
            s.advance(dt)
    for i, s in enumerate(sims):
        assert tuple(cell.poses[i]) == s.pose, THREE[i].name
        assert tuple(cell.velocities[i]) == s.velocity, THREE[i].name
        assert cell.lengths_m[i] == s.length_m, THREE[i].name
        one = s.cell                          # the Simulator's own cell of one
        assert one.n == 1 and one.poses.tolist() == [list(s.pose)]
