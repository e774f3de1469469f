"""The Gymnasium environments (bd_ros.gym): contracts, scaling, seeding, the batched copy, the
planner as a policy.

Every judgement of the motion is made from the core's own simulators (a Cell stepped in
process, gymnasium's SyncVectorEnv of the single environment), never from the environment
under test alone.
"""
from __future__ import annotations

import math
import subprocess
import sys
import textwrap
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import bd_ros.gym
from bd_ros.core.world.build import make_simulator
from bd_ros.gym import CellEnv, CellVectorEnv, PlannerPolicy, RobotEnv, make_reference_planner

UM = 1e-6

#: Two robots of the default build, the second's spring twice as stiff (the smallest cell the
#: planner can steer apart), 50 um apart.
TWO_ROBOTS = """\
/**/dynamics_node:
  ros__parameters:
    robots: [r1, r2]
    temperature_k: {temperature}
    noise_step_s: 0.05
    tracking_rate_hz: {tracking}
    tracking_position_noise_m: 0.5e-6
    tracking_latency_s: 0.2
    tracking_dropout: 0.2
    r1:
      initial_heading_rad: 0.3
    r2:
      stiffness_scale: 2.0
      initial_x_m: 50.0e-6
      initial_heading_rad: 0.3
/**/cell_controller_node:
  ros__parameters:
    robots: [r1, r2]
    goal_tolerance_m: 2.0e-6
    r2:
      stiffness_scale: 2.0
"""


def two_robots(tmp_path, temperature=0.0, tracking=0.0) -> str:
    path = tmp_path / f'two_{temperature:g}_{tracking:g}.yaml'
    path.write_text(TWO_ROBOTS.format(temperature=temperature, tracking=tracking))
    return str(path)


def quiet_check_env(env):
    """check_env, without its warning that the positions' bounds are infinite (they are)."""
    with warnings.catch_warnings():
        warnings.filterwarnings('ignore', message='.*Box observation space (minimum|maximum)')
        check_env(env)


def run_episode(env, actions, seed):
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info['poses_m'])]
    for a in actions:
        obs, r, te, tr, info = env.step(a)
        out.append((obs, r, te, tr, info['poses_m']))
        if te or tr:
            break
    return out


# ---------------------------------------------------------------------- the package

@pytest.mark.timeout(60)
def test_import_without_gymnasium_names_the_extra():
    code = textwrap.dedent("""
        import sys
        sys.modules['gymnasium'] = None      # what an install without the extra has
        try:
            import bd_ros.gym
        except ImportError as exc:
            print(exc)
        else:
            print('imported')
    """)
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=50)
    assert 'pip install bd_ros[gym]' in proc.stdout, proc.stdout + proc.stderr


@pytest.mark.timeout(60)
def test_the_environments_do_not_import_ros():
    code = ('import sys, gymnasium as gym, bd_ros.gym; gym.make("bd_ros/Cell-v0").reset(seed=0);'
            ' print("rclpy" in sys.modules)')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=50)
    assert proc.stdout.strip() == 'False', proc.stdout + proc.stderr


@pytest.mark.timeout(30)
@pytest.mark.parametrize('env_id, kwargs, n', [('bd_ros/Robot-v0', {}, 1),
                                                ('bd_ros/Robot-v0', {'goal': 'course'}, 1),
                                                ('bd_ros/Cell-v0', {}, 3)])
def test_registered_environments_pass_check_env_with_no_arguments(env_id, kwargs, n):
    env = gym.make(env_id, render_mode='rgb_array', **kwargs)
    assert env.observation_space.shape == (n, 6)
    assert env.action_space.shape == (3,)
    quiet_check_env(env.unwrapped)


@pytest.mark.timeout(30)
def test_check_env_with_noise_and_tracker(tmp_path):
    env = gym.make('bd_ros/Cell-v0', config=two_robots(tmp_path, 293.0, 2.0),
                   render_mode='rgb_array')
    quiet_check_env(env.unwrapped)


# ---------------------------------------------------------------------- construction

@pytest.mark.timeout(30)
@pytest.mark.parametrize('kwargs, name', [
    ({'control_period_s': 0.0}, 'control_period_s'),
    ({'control_period_s': math.nan}, 'control_period_s'),
    ({'max_steps': 0}, 'max_steps'),
    ({'goal_distance_m': -1.0}, 'goal_distance_m'),
    ({'goal_tolerance_m': 0.0}, 'goal_tolerance_m'),
    ({'distance_scale_m': 0.0}, 'distance_scale_m'),
    ({'stiffness_mapping': 'cubic'}, 'stiffness_mapping'),
    ({'max_amplitude_m_s2': 600.0}, 'max_amplitude_m_s2'),     # above the node's 500
    ({'min_stiffness_n_m': 1e-4, 'max_stiffness_n_m': 1e-5}, 'min_stiffness_n_m'),
    ({'goals': [[0.0, 0.0]]}, 'goals'),
    ({'render_mode': 'human'}, 'render_mode'),
    ({'config': ''}, 'config'),
])
def test_bad_constructor_input_names_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        CellEnv(**kwargs)


@pytest.mark.timeout(30)
def test_robot_env_refuses_a_cell_and_bad_goal_kinds():
    with pytest.raises(ValueError, match='config'):
        RobotEnv(bd_ros.gym.scenario.find_config('cell_steering.yaml'))
    with pytest.raises(ValueError, match='goal'):
        RobotEnv(goal='orbit')
    with pytest.raises(ValueError, match='course_tolerance_rad'):
        RobotEnv(course_tolerance_rad=0.0)


# ---------------------------------------------------------------------- actions

@pytest.mark.timeout(30)
def test_actions_scale_to_the_bounds():
    env = CellEnv(max_amplitude_m_s2=300.0, min_stiffness_n_m=1e-7, max_stiffness_n_m=1e-4)
    s = env.scenario
    f = s.forcing(np.array([[-1.0, 1.0, -1.0], [1.0, -1.0, 1.0], [0.5, 0.0, 0.0]]))
    assert f[0] == pytest.approx([-300.0, 300.0, 1e-7], rel=1e-12)
    assert f[1] == pytest.approx([300.0, -300.0, 1e-4], rel=1e-12)
    # The log map: the middle of the range is the geometric mean.
    assert f[2] == pytest.approx([150.0, 0.0, math.sqrt(1e-7 * 1e-4)], rel=1e-12)
    # Outside [-1, 1] is clipped to the bounds.
    assert s.forcing([5.0, -7.0, 3.0]) == pytest.approx([300.0, -300.0, 1e-4], rel=1e-12)
    with pytest.raises(ValueError, match='action'):
        s.forcing([math.nan, 0.0, 0.0])
    rng = np.random.default_rng(0)
    for u in rng.uniform(-1, 1, (20, 3)):
        assert s.action(s.forcing(u)) == pytest.approx(u, abs=1e-12)
    linear = CellEnv(min_stiffness_n_m=0.0, max_stiffness_n_m=1e-4,
                     stiffness_mapping='linear').scenario
    assert linear.forcing([0.0, 0.0, -1.0])[2] == 0.0
    assert linear.forcing([0.0, 0.0, 0.0])[2] == pytest.approx(5e-5, rel=1e-12)
    # A zero lower bound with the log map is the planner's 1e-3 of the upper one.
    zero = CellEnv(min_stiffness_n_m=0.0).scenario
    assert zero.min_stiffness_n_m == pytest.approx(1e-3 * zero.max_stiffness_n_m)


@pytest.mark.timeout(30)
def test_the_applied_forcing_is_the_scaled_action():
    env = CellEnv()
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.2, -0.4, 0.6]))
    assert info['forcing'] == pytest.approx(env.scenario.forcing([0.2, -0.4, 0.6]), rel=1e-15)
    assert env._ticker.sim.forcing_command == pytest.approx(tuple(info['forcing']), rel=1e-15)


# ---------------------------------------------------------------------- seeding

@pytest.mark.timeout(30)
def test_the_same_seed_and_actions_give_the_same_episode(tmp_path):
    """With room-temperature noise and a lossy, delayed tracker: everything random is drawn
    from the seed."""
    config = two_robots(tmp_path, 293.0, 2.0)
    actions = np.random.default_rng(1).uniform(-1, 1, (15, 3))
    a = run_episode(CellEnv(config), actions, seed=7)
    b = run_episode(CellEnv(config), actions, seed=7)
    env = CellEnv(config)
    run_episode(env, actions[:3], seed=3)          # an earlier episode changes nothing
    c = run_episode(env, actions, seed=7)
    for x, y, z in zip(a, b, c):
        for u, v, w in zip(x, y, z):
            np.testing.assert_array_equal(u, v)
            np.testing.assert_array_equal(u, w)
    d = run_episode(CellEnv(config), actions, seed=8)
    assert not np.array_equal(a[0][0][:, 4:], d[0][0][:, 4:])       # other goals
    # The tracker: the observed poses are not the true ones.
    obs, true = a[-1][0], a[-1][4]
    assert not np.allclose(obs[:, 0] * 10 * UM, true[:, 0], atol=1e-9)
    assert np.allclose(obs[:, 0] * 10 * UM, true[:, 0], atol=5 * UM)


@pytest.mark.timeout(30)
def test_noise_moves_the_robots_off_the_deterministic_path(tmp_path):
    actions = np.tile([0.8, 0.3, 0.0], (10, 1))
    cold = run_episode(CellEnv(two_robots(tmp_path)), actions, seed=0)
    warm = run_episode(CellEnv(two_robots(tmp_path, 293.0)), actions, seed=0)
    gap = np.abs(cold[-1][4][:, :2] - warm[-1][4][:, :2]).max()
    assert 1e-9 < gap < 5 * UM


# ---------------------------------------------------------------------- reward and ends

@pytest.mark.timeout(30)
def test_reward_is_progress_and_reaching_the_goals_terminates(tmp_path):
    config = two_robots(tmp_path)
    env = CellEnv(config, goal_tolerance_m=2 * UM)
    start = env.scenario.start_poses[:, :2]
    # Goals within the tolerance: no forcing keeps the robots there, and the first step ends.
    _, info = env.reset(seed=0, options={'goals': start + 1 * UM})
    obs, r, te, tr, info = env.step(np.array([0.0, 0.0, 0.0]))
    assert (r, te, tr) == (0.0, True, False)
    # Reward: the decrease of the summed distances over D.
    env = CellEnv(config, max_steps=3, distance_scale_m=5 * UM)
    _, info = env.reset(seed=0, options={'goals': start + 100 * UM})
    for k in range(3):
        before = info['distances_m'].sum()
        _, r, te, tr, info = env.step(np.array([0.9, 0.5, 0.2]))
        assert r == pytest.approx((before - info['distances_m'].sum()) / (5 * UM), rel=1e-12)
        assert r != 0.0 and not te
        assert tr == (k == 2)


@pytest.mark.timeout(30)
def test_a_course_is_rewarded_along_it_and_reached():
    env = RobotEnv(goal='course')
    cell = make_simulator(env.scenario.values)
    forcing = env.scenario.forcing([0.9, 0.4, 0.0])
    cell.set_forcing(*forcing)
    cell.advance(400.0)          # settled on the stable heading it turns to from the start
    vx, vy, _ = cell.velocities[0]
    course = math.atan2(vy, vx)
    obs, info = env.reset(seed=0, options={'course_rad': course})
    assert obs[0, 4:] == pytest.approx([math.cos(course), math.sin(course)])
    for k in range(300):
        before = info['poses_m'][0, :2]
        obs, r, te, tr, info = env.step(np.array([0.9, 0.4, 0.0]))
        d = info['poses_m'][0, :2] - before
        assert r == pytest.approx((d[0] * math.cos(course) + d[1] * math.sin(course)) / 10e-6,
                                  rel=1e-9)
        if te:
            break
    assert te and not tr and r > 0


# ---------------------------------------------------------------------- rendering

@pytest.mark.timeout(30)
@pytest.mark.parametrize('make', [lambda: CellEnv(render_mode='rgb_array'),
                                  lambda: RobotEnv(goal='course', render_mode='rgb_array')])
def test_render_draws_an_rgb_array(make):
    env = make()
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    img = env.render()
    assert img.shape == (480, 480, 3) and img.dtype == np.uint8
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10
    assert CellEnv().render() is None


# ---------------------------------------------------------------------- the batched copy

def _compare_with_sync(tmp_path, temperature, rtol, atol_m):
    """CellVectorEnv against gymnasium's SyncVectorEnv of CellEnv (next-step autoreset),
    through truncations, with the same seeds and actions."""
    config = two_robots(tmp_path, temperature)
    kw = dict(config=config, max_steps=4, control_period_s=2.0)
    n_envs = 3
    vec = CellVectorEnv(n_envs, **kw)
    sync = gym.vector.SyncVectorEnv([lambda: CellEnv(**kw) for _ in range(n_envs)],
                                    autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    ov, iv = vec.reset(seed=11)
    os_, is_ = sync.reset(seed=11)
    np.testing.assert_array_equal(ov, os_)
    np.testing.assert_array_equal(iv['noise_seed'], is_['noise_seed'])
    rng = np.random.default_rng(2)
    D = vec.scenario.distance_scale_m
    resets = 0
    for k in range(11):
        actions = rng.uniform(-1, 1, (n_envs, 3))
        ov, rv, tv, uv, iv = vec.step(actions)
        os_, rs, ts, us, is_ = sync.step(actions)
        np.testing.assert_allclose(ov[..., :2], os_[..., :2], rtol=0, atol=atol_m / D)
        np.testing.assert_allclose(ov[..., 2:], os_[..., 2:], rtol=rtol, atol=1e-9)
        np.testing.assert_allclose(rv, rs, rtol=rtol, atol=atol_m / D)
        np.testing.assert_array_equal(tv, ts)
        np.testing.assert_array_equal(uv, us)
        np.testing.assert_allclose(iv['time_s'], is_['time_s'], rtol=1e-12)
        resets += int(uv.sum())
    assert resets >= n_envs          # every copy went through an autoreset


@pytest.mark.timeout(30)
def test_vector_env_equals_the_single_envs_stepped_one_by_one(tmp_path):
    _compare_with_sync(tmp_path, 0.0, rtol=1e-9, atol_m=1e-15)


@pytest.mark.timeout(30)
def test_vector_env_with_noise_equals_the_single_envs(tmp_path):
    _compare_with_sync(tmp_path, 293.0, rtol=1e-9, atol_m=1e-15)


@pytest.mark.timeout(30)
def test_vector_env_conventions(tmp_path):
    vec = gym.make_vec('bd_ros/Cell-v0', num_envs=4, vectorization_mode='vector_entry_point')
    assert isinstance(vec.unwrapped, CellVectorEnv)
    assert vec.metadata['autoreset_mode'] == gym.vector.AutoresetMode.NEXT_STEP
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (4, 3, 6) and vec.observation_space.contains(obs)
    obs, r, te, tr, info = vec.step(vec.action_space.sample())
    assert r.shape == te.shape == tr.shape == (4,) and info['distances_m'].shape == (4, 3)
    with pytest.raises(ValueError, match='tracking_rate_hz'):
        CellVectorEnv(2, config=two_robots(tmp_path, tracking=2.0))
    with pytest.raises(ValueError, match='control_period_s'):
        CellVectorEnv(2, config=two_robots(tmp_path, 293.0), control_period_s=0.12)
    with pytest.raises(ValueError, match='num_envs'):
        CellVectorEnv(0)


# ---------------------------------------------------------------------- the planner

@pytest.mark.timeout(60)
def test_the_planner_policy_reaches_the_goals_as_the_in_process_loop(tmp_path):
    """The planner through the environment (observation in, scaled action out) against the
    planner closing the loop on a Cell stepped in process. The direct loop hands the planner
    the poses as the observation carries them and commands its forcing as the action space
    carries it: the planner's least-squares refinement turns a difference in the last bit of
    its input into one of 1e-6 in its plan, so only the same inputs give the same plans."""
    config = two_robots(tmp_path)
    goals = np.array([[10 * UM, 15 * UM], [45 * UM, -10 * UM]])
    env = gym.make('bd_ros/Cell-v0', config=config, control_period_s=4.0, goals=goals,
                   max_steps=150)
    policy = PlannerPolicy(env)
    obs, info = env.reset(seed=0)
    policy.reset()
    for steps in range(1, 151):
        obs, _, te, tr, info = env.step(policy(obs))
        if te or tr:
            break
    assert te and not tr
    assert np.all(info['distances_m'] <= 2 * UM)

    s = env.unwrapped.scenario
    planner, cell = make_reference_planner(s), make_simulator(s.values)
    t = 0.0
    for k in range(150):
        poses, _ = s.poses_from_observation(s.observation(cell.poses, goals))
        cmd = planner.update(t, poses, [tuple(g) for g in goals])
        if cmd.status['mode'] != 'planning':
            break
        cell.set_forcing(*s.forcing(s.action(cmd.forcing)))
        cell.advance(s.control_period_s)
        t += s.control_period_s
    assert cmd.status['mode'] == 'reached'
    assert k == steps
    np.testing.assert_allclose(cell.poses, info['poses_m'], rtol=0, atol=1e-15)
