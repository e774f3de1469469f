"""Fixtures shared by the node-test files, and the order the two workers take the tests in."""
from __future__ import annotations

import pytest

from ros_helpers import domain_id_lease


@pytest.fixture(scope='module')
def domain():
    """A ``ROS_DOMAIN_ID`` no other test process holds, for one test file's nodes."""
    with domain_id_lease() as d:
        yield d


#: Rough seconds each long group takes on the 2-core CI machine (``--durations``; the
#: CPU-bound in-process files grow most on a loaded machine): xdist
#: (``--dist loadgroup --no-loadscope-reorder``, pytest.ini) hands the groups to the workers
#: in collection order, so the longest are collected first and the short files fill in at the
#: end; a long group handed out last would leave the other worker idle while it runs. Groups
#: not listed (a few seconds each) keep their file order after these.
GROUP_COST_S = {
    'test_controller_noise': 145,
    'test_heading_controller_node': 85,
    'test_cell_controller_node': 86,
    'test_dynamics_node': 76,
    'test_sweep': 73,
    'test_real_time': 78,
    'test_package': 67,
    'test_ensemble': 64,
    'test_demo': 57,
    'test_cell_topics': 57,
    'test_recorder_node': 50,
    'test_foxglove_view': 47,
    'test_tracked_controller_node': 30,
    'test_forcing_replay': 42,
    'test_sim_cli': 42,
    'test_cell_controller_node_b': 40,
    'test_cell_controller_node_ten': 45,
    'test_report': 30,
    'test_log_fuzz': 30,
    'test_cell_log': 30,
    'test_replay_node': 28,
    'test_schedule_node': 26,
    'test_steering': 22,
    'test_controller': 19,
    'test_gym': 18,
    'test_readme': 8,
    'test_readme_b': 5,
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
