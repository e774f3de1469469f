"""bd_ros.core.world.proximity against brute force over every pair."""
import itertools
import math

import numpy as np
import pytest

from bd_ros.core.world.proximity import Proximity, closest_pair, overlapping_pairs


def brute_pairs(xy):
    return sorted(((i, j, math.dist(xy[i], xy[j])) for i, j in
                   itertools.combinations(range(len(xy)), 2)), key=lambda p: p[2])


@pytest.mark.parametrize('n', [2, 7, 64, 65, 300])     # both sides of the all-pairs limit
def test_closest_pair_is_the_closest_of_all_pairs(n):
    rng = np.random.default_rng(n)
    xy = rng.uniform(0, 0.01, (n, 2))
    i, j, d = closest_pair(xy)
    bi, bj, bd = brute_pairs(xy)[0]
    assert (i, j) == (bi, bj) and d == pytest.approx(bd, rel=1e-12)
    assert closest_pair(xy[:1]) is None


def test_overlapping_pairs_are_those_closer_than_the_larger_rest_length():
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 0.005, (40, 2))
    L = rng.uniform(2e-4, 8e-4, 40)
    want = [(i, j, d) for i, j, d in brute_pairs(xy) if d < max(L[i], L[j])]
    got = overlapping_pairs(xy, L)
    assert want and [(i, j) for i, j, _ in got] == [(i, j) for i, j, _ in want]
    assert np.allclose([d for *_, d in got], [d for *_, d in want], rtol=1e-12)


def test_a_run_keeps_its_closest_approach_and_names_each_overlapping_pair_once():
    prox = Proximity(['p', 'q', 'r'])
    L = np.full(3, 1e-3)
    far = np.array([[0.0, 0.0, 0.0], [5e-3, 0.0, 0.0], [0.0, 5e-3, 0.0]])
    assert prox.update(far, L, 0.0) == []
    # q passes p: 0.6 mm, then 0.2 mm, then away again; r stays far.
    new = []
    for t, x in ((1.0, 6e-4), (2.0, 2e-4), (3.0, 4e-3)):
        poses = far.copy()
        poses[1, 0] = x
        new.append(prox.update(poses, L, t))
    assert [[(a.i, a.j) for a in n] for n in new] == [[(0, 1)], [], []]
    v = prox.values()
    assert v['closest_approach_pair'] == 'p q' and v['closest_approach_m'] == pytest.approx(2e-4)
    assert v['closest_approach_time_s'] == 2.0
    assert v['overlapping_pairs_seen'] == 1 and v['overlapping_pairs'] == 'p q'
    rep = prox.report()['overlapping_pairs']
    assert rep == [{'robots': ['p', 'q'], 'closest_m': pytest.approx(2e-4), 'first_time_s': 1.0}]


def test_one_robot_has_no_approach():
    prox = Proximity(['solo'])
    assert prox.update(np.zeros((1, 3)), [1e-3], 0.0) == []
    assert math.isnan(prox.values()['closest_approach_m'])
