"""Thermal noise and background drift (bd_ros.core.model.noise, in Simulator and Cell).

Statistical tests use fixed seeds; each tolerance is four standard errors of the estimate,
derived in the test from the sample count N:
- mean squared displacement in 2D, |dX|^2 = 2 D t chi^2_2: mean 4 D t, standard deviation
  4 D t, so the standard error of the ensemble mean is 4 D t / sqrt(N);
- a variance estimated from N zero-mean Gaussian samples: standard error var * sqrt(2 / N);
- the ensemble mean of one Gaussian component of variance s^2: standard error s / sqrt(N).
"""
import math

import numpy as np
import pytest

from bd_ros.core.world.cell import Cell, CellRobot
from bd_ros.core.model.noise import (BOLTZMANN_J_K, GridNormals, NoiseSettings,
                               diffusion_coefficients, grid_segments, noise_diagnostics)
from bd_ros.core.model.params import RobotParams
from bd_ros.core.world.simulator import Simulator

ROBOT = RobotParams()
T_ROOM = 293.0
FORCING = (200.0, 80.0, None)


def ensemble(n, model, forcing, noise):
    return Cell([CellRobot(f'r{i}', ROBOT) for i in range(n)], model, forcing, noise=noise)


def test_diffusion_coefficients_of_the_shipped_robot_match_the_physics_reference():
    # physics.md sec. 7 quotes D_t = 5.4e-15 m^2/s and D_r = 1.0e-8 rad^2/s at 293 K.
    dt, dr = diffusion_coefficients(ROBOT, T_ROOM)
    assert dt == pytest.approx(5.4e-15, rel=0.01)
    assert dr == pytest.approx(1.0e-8, rel=0.05)
    # Independently: translation friction is the sum of the spheres' Stokes drags; rotation
    # friction about the centre of friction is sum zeta_i d_i^2.
    z1, z2 = (6 * math.pi * 1e-3 * r for r in (ROBOT.radius1_m, ROBOT.radius2_m))
    L = ROBOT.rest_length_m
    d1, d2 = z2 / (z1 + z2) * L, z1 / (z1 + z2) * L
    kT = BOLTZMANN_J_K * T_ROOM
    assert dt == pytest.approx(kT / (z1 + z2), rel=1e-12)
    assert dr == pytest.approx(kT / (z1 * d1 ** 2 + z2 * d2 ** 2), rel=1e-12)
    d = noise_diagnostics(ROBOT, T_ROOM, 0.5e-6)
    assert d.peclet_number == pytest.approx(0.5e-6 * L / dt)
    # After 4 D_t / v^2 the drift v t equals the diffusive spread sqrt(4 D_t t).
    t = d.drift_dominates_after_s
    assert 0.5e-6 * t == pytest.approx(math.sqrt(4 * dt * t))


def test_zero_forcing_averaged_model_msd_and_heading_variance():
    n, t = 1000, 1.0
    cell = ensemble(n, 'averaged', (0.0, 0.0, None), NoiseSettings(T_ROOM, 3, 1e-2))
    cell.advance(0.37)
    cell.advance(t - 0.37)
    dt, dr = diffusion_coefficients(ROBOT, T_ROOM)
    msd = np.mean(np.sum(cell.poses[:, :2] ** 2, axis=1))
    assert abs(msd - 4 * dt * t) < 4 * (4 * dt * t) / math.sqrt(n)
    var_phi = np.mean(cell.continuous_headings ** 2)
    assert abs(var_phi - 2 * dr * t) < 4 * 2 * dr * t * math.sqrt(2 / n)


def test_zero_forcing_full_model_msd_heading_variance_and_spring_equipartition():
    # 0.2 s is more than ten relaxation times of the spring (about 18 ms).
    n, t = 300, 0.2
    cell = ensemble(n, 'full', (0.0, 0.0, None), NoiseSettings(T_ROOM, 5, 1e-3))
    cell.advance(t)
    dt, dr = diffusion_coefficients(ROBOT, T_ROOM)
    msd = np.mean(np.sum(cell.poses[:, :2] ** 2, axis=1))
    assert abs(msd - 4 * dt * t) < 4 * (4 * dt * t) / math.sqrt(n)
    var_phi = np.mean(cell.continuous_headings ** 2)
    assert abs(var_phi - 2 * dr * t) < 4 * 2 * dr * t * math.sqrt(2 / n)
    # Equipartition: k <(l - L)^2> = kT (the spring's one degree of freedom).
    stretch = cell.lengths_m - ROBOT.rest_length_m
    var_l = np.mean(stretch ** 2)
    expected = BOLTZMANN_J_K * T_ROOM / ROBOT.stiffness_n_m
    assert abs(var_l - expected) < 4 * expected * math.sqrt(2 / n)


def test_forcing_on_ensemble_mean_follows_the_noise_free_trajectory_and_spreads_diffusively():
    n, t = 400, 10.0
    heading = Simulator(ROBOT, 'averaged', FORCING).prediction().stable_states[0].heading
    start = (0.0, 0.0, heading)
    cell = Cell([CellRobot(f'r{i}', ROBOT, initial_pose=start) for i in range(n)],
                'averaged', FORCING, noise=NoiseSettings(T_ROOM, 11, 1e-2))
    free = Simulator(ROBOT, 'averaged', FORCING, pose=start)
    for _ in range(10):
        cell.advance(t / 10)
        free.advance(t / 10)
    dt, _ = diffusion_coefficients(ROBOT, T_ROOM)
    xy = cell.poses[:, :2]
    travelled = math.hypot(*free.pose[:2])
    assert travelled > 4 * math.sqrt(4 * dt * t)           # drift dominates the spread
    mean_err = xy.mean(axis=0) - np.array(free.pose[:2])
    assert np.all(np.abs(mean_err) < 4 * math.sqrt(2 * dt * t / n))
    spread = np.mean(np.sum((xy - np.array(free.pose[:2])) ** 2, axis=1))
    assert abs(spread - 4 * dt * t) < 4 * (4 * dt * t) / math.sqrt(n)


@pytest.mark.parametrize('model', ['averaged', 'full'])
def test_same_seed_same_trajectory_at_any_tick_split_and_another_seed_differs(model):
    def run(seed, ticks):
        sim = Simulator(ROBOT, model, FORCING, noise=NoiseSettings(T_ROOM, seed, 1e-3))
        for d in ticks:
            sim.advance(d)
        return np.array(sim.pose)

    total = 1.0
    regular = [0.02] * 50
    rng = np.random.default_rng(0)
    cuts = np.sort(rng.uniform(0, total, 37))
    irregular = np.diff(np.concatenate([[0.0], cuts, [total]]))
    a, b = run(4, regular), run(4, regular)
    assert np.array_equal(a, b)
    c = run(4, irregular)
    assert np.all(np.abs(c[:2] - a[:2]) < 1e-15) and abs(c[2] - a[2]) < 1e-12
    d = run(5, regular)
    # Another seed: apart by about the diffusive spread (0.1 um), far beyond rounding.
    assert np.hypot(*(d[:2] - a[:2])) > 1e-9


@pytest.mark.parametrize('model', ['averaged', 'full'])
def test_temperature_zero_is_bit_identical_to_no_noise(model):
    a = Simulator(ROBOT, model, FORCING)
    b = Simulator(ROBOT, model, FORCING, noise=NoiseSettings(0.0, 9, 1e-3))
    for _ in range(20):
        a.advance(0.02)
        b.advance(0.02)
    assert a.pose == b.pose and a.velocity == b.velocity


@pytest.mark.parametrize('model', ['averaged', 'full'])
def test_background_velocity_carries_the_robot_without_changing_its_motion(model):
    v = (3e-7, -2e-7)
    a = Simulator(ROBOT, model, FORCING)
    b = Simulator(ROBOT, model, FORCING, noise=NoiseSettings(background_velocity_m_s=v))
    for _ in range(25):
        a.advance(0.02)
        b.advance(0.02)
    t = 0.5
    assert b.pose[0] - a.pose[0] == pytest.approx(v[0] * t, rel=1e-6)
    assert b.pose[1] - a.pose[1] == pytest.approx(v[1] * t, rel=1e-6)
    assert b.pose[2] == pytest.approx(a.pose[2], abs=1e-9)
    assert b.velocity[0] - a.velocity[0] == pytest.approx(v[0], rel=1e-6)


def test_cell_robot_i_moves_as_the_single_robot_with_index_i():
    noise = NoiseSettings(T_ROOM, 2, 1e-3, (1e-7, 0.0))
    pose1 = (1e-4, 0.0, 0.5)
    cell = Cell([CellRobot('a', ROBOT), CellRobot('b', ROBOT, initial_pose=pose1)],
                'averaged', FORCING, noise=noise)
    single = Simulator(ROBOT, 'averaged', FORCING, pose=pose1, noise=noise, robot_index=1)
    for _ in range(10):
        cell.advance(0.05)
        single.advance(0.05)
    assert np.allclose(cell.poses[1], single.pose, rtol=0, atol=1e-15)


def test_grid_normals_depend_on_seed_robot_and_cell_only():
    a = GridNormals(1, [0, 1], 3)
    later = [a.cell(j).copy() for j in (300, 5)]
    b = GridNormals(1, [0, 1], 3)
    assert np.array_equal(b.cell(5), later[1]) and np.array_equal(b.cell(300), later[0])
    assert not np.array_equal(a.cell(5)[0], a.cell(5)[1])
    assert not np.array_equal(GridNormals(2, [0], 3).cell(5)[0], later[1][0])
    pieces = list(grid_segments(0.0, 0.35, 0.1))
    assert [j for j, _ in pieces] == [0, 1, 2, 3] and pieces[-1][1] == 0.35


@pytest.mark.parametrize('kwargs, word', [({'temperature_k': -1.0}, 'temperature_k'),
                                          ({'seed': -2}, 'noise_seed'),
                                          ({'step_s': 0.0}, 'noise_step_s'),
                                          ({'background_velocity_m_s': (1.0,)},
                                           'background_velocity_m_s')])
def test_bad_settings_raise_a_named_error(kwargs, word):
    with pytest.raises(ValueError, match=word):
        NoiseSettings(**kwargs)


def test_the_small_example_robot_is_noise_dominated_yet_valid():
    from pathlib import Path

    from bd_ros import config
    from bd_ros.core.world.build import make_simulator
    path = Path(__file__).resolve().parent.parent / 'config' / 'small_robot.yaml'
    values = config.load_params_file(str(path))
    sim = make_simulator(values)
    pred = sim.prediction()
    assert pred.validity_problems == () and pred.regime == 'straight'
    d = noise_diagnostics(sim.robot, values['temperature_k'], pred.stable_states[0].speed_m_s)
    assert 1 < d.peclet_number < 100


def test_grid_normals_are_the_draws_of_philox_keyed_by_seed_stream_robot_block_counter():
    # docs/noise.md sec. 3: key (seed, stream << 32 | robot), counter [0, block, 0, 0], cells
    # of a block drawn in order; computed here with a new generator per block, independently
    # of how GridNormals keeps its generators.
    normals = GridNormals(7, [0, 3], 3, stream=1)
    for j in (0, 5, 127, 128, 300, 5, 1000):
        b, r = divmod(j, 128)
        for k, robot in enumerate((0, 3)):
            key = np.array([7, (1 << 32) | robot], dtype=np.uint64)
            bits = np.random.Philox(key=key, counter=np.array([0, b, 0, 0], dtype=np.uint64))
            block = np.random.Generator(bits).standard_normal((128, 3))
            assert np.array_equal(normals.cell(j)[k], block[r])


def test_batched_normals_of_cells_j0_to_j1_are_those_of_cell_j():
    # Ranges inside one block of 128 cells, across block boundaries, and empty.
    for j0, j1 in ((5, 9), (120, 300), (0, 128), (127, 129), (40, 40), (1000, 1001)):
        batch = GridNormals(7, [0, 3], 3).cells(j0, j1)
        one = GridNormals(7, [0, 3], 3)
        expected = np.array([one.cell(j) for j in range(j0, j1)]).reshape(j1 - j0, 2, 3)
        assert batch.shape == (j1 - j0, 2, 3)
        assert np.array_equal(batch, expected)


def _per_cell(sim, dt_s, ticks):
    """The state after each tick, integrated cell by cell with MeanRates.step (the reference
    the compiled batch must reproduce): grid_segments, GridNormals.cell, the same extra rate."""
    x, y, phi, tau = sim._x, sim._y, sim._phi, sim.tau
    ux, uy = sim._background
    h = sim.noise.step_s * sim.robot.omega_rad_s
    normals = GridNormals(sim.noise.seed, [sim.robot_index], 3)
    out = []
    for _ in range(ticks):
        dtau = dt_s * sim.robot.omega_rad_s
        t = tau
        for j, end in grid_segments(tau, tau + dtau, h):
            xi = normals.cell(j)[0] * sim._amplitudes
            x, y, phi = sim._rates.step(x, y, phi, end - t,
                                        extra=(ux + xi[0], uy + xi[1], xi[2]))
            t = end
        tau += dtau
        out.append((x, y, phi))
    return np.array(out)


@pytest.mark.parametrize('model, forcing', [('averaged', FORCING), ('printed', FORCING),
                                            ('averaged', (0.0, 0.0, None))])
@pytest.mark.parametrize('step_s, tick_s', [(1e-3, 0.02), (0.05, 0.02), (0.0137, 0.0613),
                                            (0.05, 0.3)])
def test_batched_noisy_step_reproduces_the_per_cell_path(model, forcing, step_s, tick_s):
    # Ticks shorter and longer than a cell, not commensurate with it; a drifting fluid; the
    # zero forcing exercises the robot without mean rates (moved by the extra rates alone).
    noise = NoiseSettings(T_ROOM, 4, step_s, (1e-7, -2e-7))
    sim = Simulator(ROBOT, model, forcing, pose=(1e-4, -2e-4, 0.3), noise=noise)
    expected = _per_cell(Simulator(ROBOT, model, forcing, pose=(1e-4, -2e-4, 0.3),
                                   noise=noise), tick_s, 60)
    got = []
    for _ in range(60):
        sim.advance(tick_s)
        got.append((sim._x, sim._y, sim._phi))
    got = np.array(got)
    # Equal to rounding: 1e-12 of the size of the values (the states are O(0.1 .. 1)).
    assert np.all(np.abs(got - expected) <= 1e-12 * np.abs(expected).max(axis=0))


def test_plain_python_kernel_gives_what_the_compiled_one_gives():
    from bd_ros.core.model import _kernels
    rng = np.random.default_rng(0)
    sim = Simulator(ROBOT, 'averaged', FORCING)
    r = sim._rates
    n, m = 3, 50
    W = np.vstack([r.table.W, r.table.W * 0.5, np.zeros((1, 5))])
    V = np.vstack([r.table.V, r.table.V * 2.0, np.zeros((1, 5))])
    rb, sb = np.abs(W).sum(axis=1), np.abs(W).sum(axis=1) * 1.5
    moving = np.array([True, True, False])
    dts = rng.uniform(0.0, 20.0, m)
    E = rng.normal(0.0, 1e-3, (m, n, 3))
    start = (rng.normal(size=n), rng.normal(size=n), rng.normal(size=n))
    compiled = _kernels.advance_averaged(*start, W, V, rb, sb, moving, 0.01, dts, E)
    plain = _kernels._advance_averaged_python(*start, W, V, rb, sb, moving, 0.01, dts, E)
    for a, b in zip(compiled, plain):
        assert np.all(np.abs(a - b) <= 1e-12 * np.abs(b).max())
    # grid_pieces cuts as grid_segments, including ends within 1e-9 h of a grid point (and
    # a tick shorter than that: no piece).
    for t0, t1, h in ((0.1, 57.3, 0.37), (0.0, 0.35, 0.1), (0.3, 0.6 + 1e-12, 0.1),
                      (2.0, 2.0 + 1e-13, 0.1)):
        js, dts = _kernels.grid_pieces(t0, t1, h)
        segs = list(grid_segments(t0, t1, h))
        starts = [t0] + [e for _, e in segs[:-1]]
        assert js.tolist() == [j for j, _ in segs]
        assert dts.tolist() == [e - t for (_, e), t in zip(segs, starts)]


def test_cell_batched_noisy_step_moves_each_robot_as_the_per_cell_path():
    # Robots of different build, one of them not moved by the forcing (zero excess mass).
    builds = [ROBOT, RobotParams(radius1_m=30e-6, excess_mass_kg=1.2e-11),
              RobotParams(excess_mass_kg=0.0)]
    noise = NoiseSettings(T_ROOM, 9, 0.05, (0.0, 1e-7))
    cell = Cell([CellRobot(f'r{i}', b) for i, b in enumerate(builds)], 'averaged', FORCING,
                noise=noise)
    for _ in range(40):
        cell.advance(0.07)
    for i, b in enumerate(builds):
        ref = _per_cell(Simulator(b, 'averaged', FORCING, noise=noise, robot_index=i), 0.07,
                        40)[-1]
        got = np.array([cell._x[i], cell._y[i], cell._phi[i]])
        assert np.all(np.abs(got - ref) <= 1e-12 * max(1.0, np.abs(ref).max()))


def test_averaged_heading_variance_under_forcing_at_a_forcing_period_noise_step():
    # With the forcing on, the heading relaxes to the stable one at the rate |s| (slope of
    # dphi/dt there, 1/s): linearised, an Ornstein-Uhlenbeck process, whose variance from a
    # start on the stable heading is D_r / |s| (1 - exp(-2 |s| t)). Cells of one forcing
    # period (50 ms), 2000 robots: standard error var sqrt(2 / N).
    n, step = 2000, 2 * math.pi / ROBOT.omega_rad_s
    state = Simulator(ROBOT, 'averaged', FORCING).prediction().stable_states[0]
    start = (0.0, 0.0, state.heading_rad)
    cell = Cell([CellRobot(f'r{i}', ROBOT, initial_pose=start) for i in range(n)],
                'averaged', FORCING, noise=NoiseSettings(T_ROOM, 12, step))
    t = 2 * state.time_constant_s
    for _ in range(20):
        cell.advance(t / 20)
    _, dr = diffusion_coefficients(ROBOT, T_ROOM)
    s = 1.0 / state.time_constant_s
    expected = dr / s * (1 - math.exp(-2 * s * t))
    dev = cell.continuous_headings - state.heading_rad
    var = np.mean(dev ** 2)
    assert abs(var - expected) < 4 * expected * math.sqrt(2 / n)
    # The spread about the noise-free position: the diffusion 4 D_t t plus what the heading's
    # wander adds through the velocity's dependence on it, |dv/dphi|^2 Var(int dphi dt), with
    # Var(int_0^t dphi) = 2 D_r / s^2 [t - 2 (1 - e^-st) / s + (1 - e^-2st) / (2 s)] for the
    # same process (small here). Standard error of a 2D mean squared displacement: its value
    # / sqrt(N) (chi^2 with 2 degrees of freedom).
    free = Simulator(ROBOT, 'averaged', FORCING, pose=start)
    free.advance(t)
    dt, _ = diffusion_coefficients(ROBOT, T_ROOM)
    e = 1e-6
    v_plus, v_minus = (np.array(Simulator(ROBOT, 'averaged', FORCING,
                                          pose=(0.0, 0.0, state.heading_rad + d)).velocity[:2])
                       for d in (e, -e))
    dv2 = np.sum(((v_plus - v_minus) / (2 * e)) ** 2)
    var_int = 2 * dr / s ** 2 * (t - 2 * (1 - math.exp(-s * t)) / s
                                 + (1 - math.exp(-2 * s * t)) / (2 * s))
    expected = 4 * dt * t + dv2 * var_int
    spread = np.mean(np.sum((cell.poses[:, :2] - np.array(free.pose[:2])) ** 2, axis=1))
    assert abs(spread - expected) < 4 * expected / math.sqrt(n)


_NOISY_RUN = '''
import json, sys
if sys.argv[1] == 'without':
    sys.modules['numba'] = None          # "import numba" now raises ImportError
from bd_ros.core.model import _kernels
from bd_ros.core.world.cell import Cell, CellRobot
from bd_ros.core.model.noise import NoiseSettings
from bd_ros.core.model.params import RobotParams
from bd_ros.core.world.simulator import Simulator
noise = NoiseSettings(293.0, 5, 0.05, (1e-7, 0.0))
sim = Simulator(RobotParams(), 'averaged', (200.0, 80.0, None), noise=noise)
cell = Cell([CellRobot(f'r{i}', RobotParams()) for i in range(3)], 'averaged',
            (200.0, 80.0, None), noise=noise)
# Without noise the same one RK4 steps (one piece per tick).
quiet_sim = Simulator(RobotParams(), 'printed', (200.0, 80.0, None), pose=(0.0, 0.0, 0.5))
quiet_cell = Cell([CellRobot(f'r{i}', RobotParams(), 1.0, (0.0, 0.0, 0.5 * i))
                   for i in range(3)], 'averaged', (200.0, 80.0, None))
for _ in range(30):
    for s in (sim, cell, quiet_sim, quiet_cell):
        s.advance(0.37)
print(json.dumps({'numba': _kernels.HAVE_NUMBA, 'sim': [sim._x, sim._y, sim._phi],
                  'cell': [cell._x.tolist(), cell._y.tolist(), cell._phi.tolist()],
                  'quiet_sim': [quiet_sim._x, quiet_sim._y, quiet_sim._phi],
                  'quiet_cell': [quiet_cell._x.tolist(), quiet_cell._y.tolist(),
                                 quiet_cell._phi.tolist()]}))
'''


def test_the_noisy_averaged_model_runs_the_same_without_numba():
    import json
    import subprocess
    import sys
    runs = {}
    for mode in ('with', 'without'):
        r = subprocess.run([sys.executable, '-c', _NOISY_RUN, mode], capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, f'{mode} numba:\n{r.stderr[-3000:]}'
        runs[mode] = json.loads(r.stdout.splitlines()[-1])
    assert runs['without']['numba'] is False
    for what in ('sim', 'cell', 'quiet_sim', 'quiet_cell'):
        a, b = np.array(runs['with'][what]), np.array(runs['without'][what])
        assert np.all(np.abs(a - b) <= 1e-12 * np.abs(b).max())
    # Robot 0 of the cell is the single robot (index 0), either way.
    assert np.allclose(np.array(runs['without']['cell'])[:, 0], runs['without']['sim'],
                       rtol=0, atol=1e-12)


def test_a_tick_of_many_chunks_of_cells_is_the_per_cell_path(monkeypatch):
    # A tick longer than a chunk of cells (made small here) goes to the kernel in pieces.
    from bd_ros.core.world import cell as cell_module
    from bd_ros.core.world import simulator as simulator_module
    monkeypatch.setattr(simulator_module, 'CHUNK_CELLS', 7)
    monkeypatch.setattr(cell_module, 'CHUNK_CELLS', 7)
    noise = NoiseSettings(T_ROOM, 6, 0.01, (1e-7, 0.0))
    sim = Simulator(ROBOT, 'averaged', FORCING, noise=noise, robot_index=1)
    expected = _per_cell(Simulator(ROBOT, 'averaged', FORCING, noise=noise, robot_index=1),
                         1.713, 3)
    cell = Cell([CellRobot('a', ROBOT), CellRobot('b', ROBOT)], 'averaged', FORCING,
                noise=noise)
    for k in range(3):
        sim.advance(1.713)
        cell.advance(1.713)
        for got in ((sim._x, sim._y, sim._phi), (cell._x[1], cell._y[1], cell._phi[1])):
            assert np.all(np.abs(np.array(got) - expected[k])
                          <= 1e-12 * np.abs(expected[k]).max())
