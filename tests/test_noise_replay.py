"""``bd-sim --forcing-from`` on a noisy run: the logged seed and temperature reproduce it.

The log is written with the core's tick (as the dynamics node runs it, irregular ticks and
commands between them; see ``test_forcing_replay.write_ticker_log``) with thermal noise and a
background flow; the replay ticks at the logged pose stamps only, and still reproduces every
pose to rounding, because the noise is a function of the seed and simulated time alone.
"""
from dataclasses import replace

from bd_ros import forcing_replay
from test_forcing_replay import ARRIVALS, replay_json, write_ticker_log

NOISE = dict(temperature_k=293.0, noise_seed=12, noise_step_s=2e-3,
             background_velocity_m_s=(2e-7, -1e-7))


def test_a_noisy_run_replays_exactly_and_not_with_another_seed(tmp_path):
    write_ticker_log(tmp_path / 'noisy', ARRIVALS, n_ticks=200, **NOISE)
    doc = replay_json(tmp_path / 'noisy')
    assert doc['max_position_difference'] < 1e-12 and doc['max_heading_difference'] < 1e-9
    # Replayed with another seed, the same log is not explained: off by about the diffusive
    # spread (0.1 um after 4 s), far above rounding.
    log = forcing_replay.load_log(tmp_path / 'noisy')
    wrong = forcing_replay.replay(replace(log, values=dict(log.values, noise_seed=13)))
    assert wrong['max_position_difference'] > 1e-9
