"""Fixtures shared by the node-test files."""
from __future__ import annotations

import pytest

from ros_helpers import domain_id_lease


@pytest.fixture(scope='module')
def domain():
    """A ``ROS_DOMAIN_ID`` no other test process holds, for one test file's nodes."""
    with domain_id_lease() as d:
        yield d
