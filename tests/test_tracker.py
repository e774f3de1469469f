"""The simulated tracker (bd_ros.core.world.tracker) as the dynamics node's ticker drives it.

Statistical tolerances are four standard errors from the sample count N, stated at each check:
a loss fraction p has standard error sqrt(p (1 - p) / N); a variance estimated from N
zero-mean Gaussian samples has standard error var * sqrt(2 / N).
"""
import math

import numpy as np
import pytest

from bd_ros.config import DYNAMICS_PARAMS, validate_values
from bd_ros.core.world.simulator import Simulator
from bd_ros.core.world.build import make_simulator
from bd_ros.core.world.ticker import DynamicsTicker
from bd_ros.core.world.tracker import PoseTracker, TrackerSettings

NS = 1_000_000_000
RATE, LATENCY, SIGMA, SIGMA_H, DROPOUT = 30.0, 0.05, 1e-6, 0.01, 0.2
TRACKING = dict(tracking_rate_hz=RATE, tracking_position_noise_m=SIGMA,
                tracking_heading_noise_rad=SIGMA_H, tracking_latency_s=LATENCY,
                tracking_dropout=DROPOUT, forcing_a_m_s2=200.0, forcing_b_m_s2=80.0,
                noise_seed=3)


def run(seconds, **extra):
    values = validate_values(DYNAMICS_PARAMS, {**TRACKING, **extra})
    ticker = DynamicsTicker(values)
    tick = NS // int(values['update_rate_hz'])
    got = []
    for k in range(1, int(seconds * values['update_rate_hz']) + 1):
        now = NS + k * tick
        ticker.tick(now)
        got += [(now, stamp, frame) for stamp, frame in ticker.take_tracked(now)]
    return values, got


def test_frames_rate_latency_dropout_and_noise_as_configured():
    seconds = 20.0
    values, got = run(seconds)
    # Frames 0, 1/30, ... of the run (origin at the first tick) whose publication is due by the
    # last tick.
    captured = math.floor((seconds - 0.02 - LATENCY) * RATE + 1e-9) + 1
    # Latency: published at the first tick at or after stamp + latency (ticks at 50 Hz).
    for now, stamp, frame in got:
        assert LATENCY * NS <= now - stamp < LATENCY * NS + NS / values['update_rate_hz']
        assert frame.capture_time_s == pytest.approx(frame.index / RATE, abs=1e-9)
        # The first tick (NS + one tick) is the time origin: frame 0 is captured there.
        origin = NS + NS // int(values['update_rate_hz'])
        assert stamp - origin == pytest.approx(frame.index * NS / RATE, abs=1)
    # Loss fraction: N = captured frames, 4 standard errors of a binomial fraction.
    lost = 1 - len(got) / captured
    assert abs(lost - DROPOUT) < 4 * math.sqrt(DROPOUT * (1 - DROPOUT) / captured)
    # Errors against the true pose at the capture time (the deterministic model).
    truth = Simulator(make_simulator(values).robot, 'averaged', (200.0, 80.0, None))
    err = []
    for _, _, frame in got:
        truth.advance(frame.capture_time_s - truth.time_s)
        err.append(np.array(frame.poses[0]) - np.array(truth.pose))
    err = np.array(err)
    n = len(err)
    var_xy = np.mean(err[:, :2] ** 2)       # 2n samples
    assert abs(var_xy - SIGMA ** 2) < 4 * SIGMA ** 2 * math.sqrt(2 / (2 * n))
    var_h = np.mean(err[:, 2] ** 2)
    assert abs(var_h - SIGMA_H ** 2) < 4 * SIGMA_H ** 2 * math.sqrt(2 / n)


def test_the_tracker_does_not_change_the_trajectory_and_repeats_with_the_seed():
    common = dict(temperature_k=293.0)
    _, with_tracker = run(2.0, **common)
    values = validate_values(DYNAMICS_PARAMS, {**TRACKING, **common})
    plain = DynamicsTicker({**values, 'tracking_rate_hz': 0.0})
    tracked = DynamicsTicker(values)
    for k in range(1, 101):
        plain.tick(NS + k * NS // 50)
        tracked.tick(NS + k * NS // 50)
    assert np.allclose(plain.sim.pose, tracked.sim.pose, rtol=0, atol=1e-15)
    _, again = run(2.0, **common)
    assert all(np.array_equal(a[2].poses, b[2].poses, equal_nan=True)
               for a, b in zip(with_tracker, again)) and len(again) == len(with_tracker)


def test_covariance_and_bad_settings():
    cov = TrackerSettings(30.0, 2e-6, 0.1).covariance
    assert cov[0] == cov[7] == pytest.approx(4e-12) and cov[35] == pytest.approx(0.01)
    assert sum(cov) == pytest.approx(8e-12 + 0.01)
    with pytest.raises(ValueError, match='dropout'):
        TrackerSettings(30.0, dropout=1.5)
    with pytest.raises(ValueError, match='rate_hz'):
        PoseTracker(TrackerSettings(), 0)
