"""The heading controller on a tracked pose, with thermal noise and a background flow.

Closed loop in-process, as the nodes run it: the core's Simulator (room temperature, seeded) is
the plant, the tracker model (1 um, 30 Hz, 50 ms latency) the measurement, and the
HeadingController built from the node's parameters steers at 10 Hz. The course held is the
direction of the true displacement over ground in a 100 s window after the loop has settled.

Two robots: the shipped one (config/bd_ros.yaml, 0.66 um/s on a 30 degree course), whose
Brownian spread across the course over 100 s (about 1 um) is a degree of its travel, and one
ten times heavier (FAST, 6.5 um/s), for which the diffusion is negligible.
"""
import math
from pathlib import Path

import numpy as np
import pytest

from bd_ros.config import CONTROLLER_PARAMS, load_params_file, robot_from_values, validate_values
from bd_ros.core.model.noise import NoiseSettings
from bd_ros.core.model.params import RobotParams
from bd_ros.core.world.simulator import Simulator
from bd_ros.core.loops.tracked_loop import run_tracked_loop
from bd_ros.core.world.tracker import PoseTracker, TrackerSettings
from bd_ros.nodes.heading_controller_node import make_controller

FAST = dict(excess_mass_kg=8e-11)       # tens of um/s: 100 s of travel is mm, so the 1 um
FRAME_S, LATENCY_S = 1 / 30, 0.05       # Brownian spread (D_t) is far below 1 degree of it
COURSE = math.radians(30.0)


def closed_loop(goal, duration_s, drift_fraction=0.0, goal_tolerance_m=5e-6):
    ctl = make_controller(validate_values(CONTROLLER_PARAMS,
                                          dict(FAST, goal_tolerance_m=goal_tolerance_m)))
    speed = ctl.steering.for_course(COURSE).speed_m_s
    flow = (-math.sin(COURSE) * drift_fraction * speed, math.cos(COURSE) * drift_fraction * speed)
    sim = Simulator(RobotParams(**FAST), 'averaged', (0.0, 0.0, None),
                    noise=NoiseSettings(293.0, 1, 5e-3, flow))
    tracker = PoseTracker(TrackerSettings(1 / FRAME_S, 1e-6, 0.0, LATENCY_S, 0.0), 1)
    if goal == 'course':
        ctl.set_course_goal(COURSE)
    else:
        ctl.set_goal_pose(*goal)
    return run_tracked_loop(ctl, sim, tracker, duration_s), ctl


def window_course_error(path, t0, t1):
    a, b = path[np.searchsorted(path[:, 0], t0)], path[np.searchsorted(path[:, 0], t1) - 1]
    course = math.atan2(b[2] - a[2], b[1] - a[1])
    return abs(math.remainder(course - COURSE, 2 * math.pi))


def test_course_held_within_one_degree_over_100_s_with_a_cross_flow():
    path, _ = closed_loop('course', 150.0, 0.2)
    assert window_course_error(path, 50.0, 150.0) < math.radians(1.0)


def test_the_guidance_measures_the_cross_flow():
    # Its integral is the cross-track velocity it cancels: the flow's component across the
    # course (the model is the plant's here). Statistical: the integral averages the lateral
    # Brownian velocity over about its integral time T_I = 16/k (8 s here), leaving
    # sqrt(2 D_t / T_I) = 0.04 um/s, 3% of the flow; 12% is 4 of those.
    path, ctl = closed_loop('course', 100.0, 0.2)
    speed = ctl.steering.for_course(COURSE).speed_m_s
    flow = ctl.update(path[-1, 0]).status['cross_flow_m_s']
    assert flow == pytest.approx(0.2 * speed, rel=0.12)


def test_goal_point_reached_within_goal_tolerance_with_drift():
    goal = (1e-3 * math.cos(COURSE), 1e-3 * math.sin(COURSE))
    path, ctl = closed_loop(goal, 60.0, 0.2)
    assert ctl.arrived
    # Where it stopped (the arrival zeroes the forcing; the flow carries it on).
    t_arrival = next(t for t, x, y, _ in path if math.hypot(x - goal[0], y - goal[1]) <= 5e-6)
    assert t_arrival < 60.0


def test_poses_at_three_halves_of_the_forcing_frequency_are_fitted():
    # 30 Hz poses of a 20 Hz forcing, stamped in integer ns as the nodes do: the phases cycle
    # through three values, so the two wobble harmonics alias onto each other; the fit must
    # drop that direction (before, the measured heading was off by radians).
    ctl = make_controller(validate_values(CONTROLLER_PARAMS, FAST))
    sim = Simulator(RobotParams(**FAST), 'averaged', (0.0, 0.0, None))
    ctl.set_course_goal(COURSE)
    start = path = None
    for k in range(1, 30 * 40):
        t = round(k * 1e9 / 30) * 1e-9
        sim.advance(t - sim.time_s)
        ctl.add_pose(t, *sim.pose)
        if k % 3 == 0:
            out = ctl.update(t)
            if out.forcing is not None:
                sim.set_forcing(*out.forcing)
        if k == 30 * 20:
            start = sim.pose
        path = sim.pose
    course = math.atan2(path[1] - start[1], path[0] - start[0])
    assert abs(math.remainder(course - COURSE, 2 * math.pi)) < math.radians(1.0)


# --------------------------------------------------------------------------- shipped robot

CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'bd_ros.yaml'
SHIPPED = load_params_file(str(CONFIG), 'heading_controller_node')
SEEDS = (1, 2, 3, 4, 5)


def shipped_loop(goal, duration_s, seed, drift_fraction=0.0, on_update=None):
    """The shipped robot as a user configures it (the controller from config/bd_ros.yaml's
    heading_controller_node section, the plant the same robot at 293 K)."""
    ctl = make_controller(SHIPPED)
    speed = ctl.steering.for_course(COURSE).speed_m_s
    flow = (-math.sin(COURSE) * drift_fraction * speed, math.cos(COURSE) * drift_fraction * speed)
    sim = Simulator(robot_from_values(SHIPPED), 'averaged', (0.0, 0.0, None),
                    noise=NoiseSettings(293.0, seed, 1e-2, flow))
    tracker = PoseTracker(TrackerSettings(1 / FRAME_S, 1e-6, 0.0, LATENCY_S, 0.0), seed)
    if goal == 'course':
        ctl.set_course_goal(COURSE)
    else:
        ctl.set_goal_pose(*goal)
    return run_tracked_loop(ctl, sim, tracker, duration_s, on_update=on_update), ctl


def test_shipped_robot_is_slow_enough_for_the_diffusion_to_matter():
    # What makes these tests hard: 1 um of Brownian spread across the course in 100 s
    # (sqrt(2 D_t T)) is 0.9 degree of the 66 um travelled.
    ctl = make_controller(SHIPPED)
    v = ctl.steering.for_course(COURSE).speed_m_s
    d_t = 1.380649e-23 * 293.0 / (6 * math.pi * SHIPPED['viscosity_pa_s']
                                  * (SHIPPED['radius1_m'] + SHIPPED['radius2_m']))
    assert math.degrees(math.sqrt(2 * d_t * 100.0) / (v * 100.0)) > 0.8


#: The standard deviation of one 100 s window's course error for the shipped robot at 293 K on
#: the 1 um / 30 Hz / 50 ms tracked pose, in degrees: measured over 36 windows (12 seeds, three
#: windows each, as the test below takes them), 0.41 (docs/noise.md: 0.39 over 24; the linear
#: estimate of sec. 6, 0.35). A controller of the course alone (no position feedback) would
#: leave the 0.9 degree diffusive spread.
COURSE_WINDOW_SIGMA_DEG = 0.41


def course_windows(path, first_s, n, gap_s=25.0, length_s=100.0):
    """Signed course errors [deg] of ``n`` windows ``length_s`` long, from ``first_s`` on,
    ``gap_s`` apart. The cross-track error the guidance leaves has a correlation time of 2/k
    (5.8 s, docs/noise.md sec. 6), so windows 25 s apart are independent samples."""
    out = []
    for j in range(n):
        t0 = first_s + j * (length_s + gap_s)
        a = path[np.searchsorted(path[:, 0], t0)]
        b = path[np.searchsorted(path[:, 0], t0 + length_s) - 1]
        course = math.atan2(b[2] - a[2], b[1] - a[1])
        out.append(math.degrees(math.remainder(course - COURSE, 2 * math.pi)))
    return out


def test_shipped_robot_holds_the_course_to_its_noise_floor_over_100_s_windows():
    # The guidance holds the cross-track error to about sqrt(5 D_t / k) ~ 0.28 um (docs/noise.md,
    # sec. 6): each 100 s window's course error is about N(0, s^2), s = COURSE_WINDOW_SIGMA_DEG,
    # so 1 degree is 2.4 s for one window, which misses it about one time in sixty: a bound on
    # every window of a few seeds would be a draw. Instead the mean and the RMS of N = 12
    # independent windows (4 seeds, 3 windows each, after 50 s of settling) at 4 standard
    # errors (assert_at_the_noise_floor): mean within 0.47 degree, RMS within 0.74. A spread
    # of 0.74 degree would fail half the time, the heading loop alone (0.9) nearly always.
    assert_at_the_noise_floor(seed_windows(SEEDS[:4], 50.0, 3))


def _seed_windows(seed, first_s, n, drift_fraction):
    path, _ = shipped_loop('course', first_s + n * 125.0, seed, drift_fraction)
    return course_windows(path, first_s, n)


def seed_windows(seeds, first_s, n, drift_fraction=0.0):
    """:func:`course_windows` of :func:`shipped_loop` runs, one per seed (``n`` windows from
    ``first_s`` on, ``drift_fraction`` of cross flow), in seed order. The seeds run in two
    processes: each run is a few seconds of CPU, and a node test in the other worker leaves
    a core idle while it waits on start-up or a paced clock."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context('spawn')) as pool:
        runs = [pool.submit(_seed_windows, seed, first_s, n, drift_fraction) for seed in seeds]
        return [e for run in runs for e in run.result()]


def assert_at_the_noise_floor(errors):
    """``errors``: course errors [deg] of N independent windows, each about N(0, s^2) with
    s = COURSE_WINDOW_SIGMA_DEG. Their mean (a bias of the course held) within 4 standard
    errors, 4 s / sqrt(N); their root mean square within 4 standard errors of s: the RMS of N
    Gaussian samples has a standard error s / sqrt(2 N), so the bound is s (1 + 4 / sqrt(2 N))
    (N RMS^2 / s^2 is chi-squared with N degrees of freedom: beyond the bound about once in
    1e4 for the N here)."""
    n, s = len(errors), COURSE_WINDOW_SIGMA_DEG
    assert abs(np.mean(errors)) < 4 * s / math.sqrt(n), errors
    assert math.sqrt(np.mean(np.square(errors))) < s * (1 + 4 / math.sqrt(2 * n)), errors


def test_shipped_robot_holds_the_course_against_a_cross_flow_of_a_fifth_of_its_speed():
    # The flow pushes it towards the faster courses of its sector: it steers some 12 degrees
    # off the course, nearer 45 degrees, where a turn buys cross-track speed fastest (the
    # other side is docs/noise.md's limit: most of the robot's cross-track authority). The
    # integral learns the flow in about 16/k (50 s): the windows start after twice that.
    # Unlearnt, the flow would turn the course by asin(0.2) = 11.5 degrees: the mean shows
    # that it is learnt, the RMS that the spread stays the one without flow (measured under
    # this flow: 0.36 degree over 20 windows, 10 seeds). N = 6 windows (3 seeds, 2 windows):
    # mean within 0.67 degree, RMS within 0.88 (assert_at_the_noise_floor).
    assert_at_the_noise_floor(seed_windows(SEEDS[:3], 100.0, 2, -0.2))


def test_shipped_robot_reaches_a_goal_point_within_goal_tolerance():
    goal = (150e-6 * math.cos(COURSE), 150e-6 * math.sin(COURSE))
    arrival = []

    def on_update(t, out):
        if out.status['arrived'] and not arrival:
            arrival.append(t)
    for seed in SEEDS[:2]:
        arrival.clear()
        path, ctl = shipped_loop(goal, 280.0, seed, on_update=on_update)
        assert arrival, f'seed {seed}: not arrived'
        # The true distance when it said arrived (then it stops and only diffuses).
        x, y = path[np.searchsorted(path[:, 0], arrival[0] - 1e-9), 1:3]
        assert math.hypot(x - goal[0], y - goal[1]) <= SHIPPED['goal_tolerance_m'], seed
