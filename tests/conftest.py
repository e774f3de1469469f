"""Fixtures shared by the node-test files, and the order the two workers take the tests in."""
from __future__ import annotations

import pytest

from ros_helpers import domain_id_lease


@pytest.fixture(scope='module')
def domain():
    """A ``ROS_DOMAIN_ID`` no other test process holds, for one test file's nodes."""
    with domain_id_lease() as d:
        yield d


#: Seconds each long group takes on the 2-core CI machine (the sum of its tests' setup, call
#: and teardown in a fresh clone's ``--durations=0``): xdist
#: (``--dist loadgroup --no-loadscope-reorder``, pytest.ini) hands the groups to the workers
#: in collection order, so the longest are collected first and the short files fill in at the
#: end; a long group handed out last would leave the other worker idle while it runs. Groups
#: not listed (a few seconds each) keep their file order after these.
GROUP_COST_S = {
    'test_real_time': 69,
    'test_heading_controller_node': 51,
    'test_cell_controller_node': 46,
    'test_controller_noise': 44,
    'test_cell_topics': 38,
    'test_demo': 36,
    'test_ensemble': 36,
    'test_sweep': 35,
    'test_forcing_replay': 29,
    'test_tracked_controller_node': 27,
    'test_cell_controller_node_b': 26,
    'test_dynamics_node': 26,
    'test_foxglove_view': 24,
    'test_recorder_node': 22,
    'test_cell_log': 21,
    'test_schedule_node': 19,
    'test_cell_controller_node_ten': 18,
    'test_package': 16,
    'test_replay_node': 15,
    'test_sim_cli': 13,
    'test_readme': 11,
    'test_report': 9,
    'test_log_fuzz': 8,
    'test_steering': 6,
    'test_gym': 6,
    'test_readme_b': 5,
    'test_tracked_pose_node': 5,
    'test_controller': 5,
}


def _group(item: pytest.Item) -> str:
    for mark in item.iter_markers('xdist_group'):
        return str(mark.args[0] if mark.args else mark.kwargs.get('name', 'default'))
    return item.path.stem


def pytest_collection_modifyitems(config, items):
    """Every test without an ``xdist_group`` mark is in its file's group (so a file's tests
    run in one worker, in their order, and a module's shared node processes start once);
    a file may put some of its tests in a group of their own (``xdist_group``) to split its
    time between the workers. Then the groups are ordered longest first (GROUP_COST_S),
    each group's tests kept together and in their order."""
    for item in items:
        if not any(item.iter_markers('xdist_group')):
            item.add_marker(pytest.mark.xdist_group(item.path.stem))
    first_seen: dict[str, int] = {}
    for item in items:
        first_seen.setdefault(_group(item), len(first_seen))
    items.sort(key=lambda it: (-GROUP_COST_S.get(_group(it), 0), first_seen[_group(it)]))
