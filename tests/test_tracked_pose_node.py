"""The dynamics node's tracked_pose, as a user receives it: a real node process, real DDS.

Measured from the messages: frame rate, loss fraction, latency (stamp = capture time against
the receive time on the system clock, the node's clock here) and the error of the tracked
position against the node's own pose (interpolated to the capture time). Tolerances: four
standard errors from the sample count N (loss fraction: sqrt(p (1 - p) / N); a variance from N
zero-mean Gaussian samples: var sqrt(2 / N)).
"""
from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
# Imported plainly: without ROS the suite fails here rather than skipping the test.
import rclpy  # noqa: F401
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped

from bd_ros import conversions as conv
from ros_helpers import Proc, domain_id_lease, ros_env, wait_for
from test_dynamics_node import FAST, TIMEOUT, Client, _exe, _ros_args

RATE, LATENCY, SIGMA, DROPOUT, TICK_HZ = 30.0, 0.05, 1e-6, 0.2, 50.0
PARAMS = dict(FAST, update_rate_hz=TICK_HZ, forcing_a_m_s2=100.0, forcing_b_m_s2=40.0,
              tracking_rate_hz=RATE, tracking_latency_s=LATENCY,
              tracking_position_noise_m=SIGMA, tracking_heading_noise_rad=0.01,
              tracking_dropout=DROPOUT, noise_seed=7)


def test_tracked_pose_rate_latency_dropout_and_noise_as_configured():
    with domain_id_lease() as domain:
        client = Client(domain)
        received = []
        client.node.create_subscription(
            PoseWithCovarianceStamped, '/k/tracked_pose',
            lambda m: received.append((time.time_ns(), m)), 100)
        client.sub('/k/pose', PoseStamped, 1000)
        try:
            with Proc([_exe(), *_ros_args(PARAMS, '/k')], env=ros_env(domain)) as proc:
                wait_for(lambda: len(received) > 0, TIMEOUT, what='tracked_pose')
                start = len(received)
                wait_for(lambda: len(received) >= start + 100, 20.0, what='100 frames')
                proc.send_signal(signal.SIGINT)
                assert proc.wait(5) == 0, proc.describe()
        finally:
            client.close()
    frames = [(t, *conv.tracked_pose_from_msg(m, 'odom')) for t, m in received[start:]]
    stamps = np.array([f[1] for f in frames])
    # Stamps lie on the 1/30 s capture grid: the number of frame periods between the first
    # and the last stamp counts the frames captured, lost ones included.
    periods = (stamps - stamps[0]) * RATE / 1e9
    assert np.allclose(periods, np.round(periods), atol=1e-3)
    captured = int(round(periods[-1])) + 1
    lost = 1 - len(frames) / captured
    assert abs(lost - DROPOUT) < 4 * math.sqrt(DROPOUT * (1 - DROPOUT) / captured)
    # Latency: published at the first tick after stamp + latency, then delivered by DDS; the
    # median shows the configured delay plus at most one tick and a few ms of delivery.
    latency = np.median([(t - s) / 1e9 for t, s, *_ in frames])
    assert LATENCY <= latency < LATENCY + 1 / TICK_HZ + 0.03
    cov = frames[0][3]
    assert cov[0] == cov[7] == pytest.approx(SIGMA ** 2) and cov[35] == pytest.approx(1e-4)
    # Noise: the tracked position against the true pose at the capture time.
    truth = sorted((conv.stamp_from_msg(m.header.stamp), m.pose.position.x, m.pose.position.y)
                   for _, m in client.msgs['/k/pose'])
    ts, xs, ys = (np.array(c) for c in zip(*truth))
    inside = [f for f in frames if ts[0] <= f[1] <= ts[-1]]
    err = np.array([(f[2][0] - np.interp(f[1], ts, xs), f[2][1] - np.interp(f[1], ts, ys))
                    for f in inside]).ravel()
    n = err.size
    assert n > 150
    assert abs(np.mean(err ** 2) - SIGMA ** 2) < 4 * SIGMA ** 2 * math.sqrt(2 / n)
