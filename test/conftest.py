"""Fixtures shared by the test files."""
from __future__ import annotations

import pytest
from ros_helpers import Rig


@pytest.fixture
def rig():
    """Node processes on a private ROS domain with a test-side listener node (ros_helpers.Rig)."""
    r = Rig()
    yield r
    r.close()
