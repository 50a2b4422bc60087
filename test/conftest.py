"""Fixtures and hooks shared by the test files; their helpers are in ros_helpers.py (``import
ros_helpers``: pytest puts test/, this conftest's directory, on sys.path; no test edits sys.path).

* ROS domains (ros_helpers): every started process gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
  and a domain of its own test (``ros_helpers.new_domain_id``, given back after the test's
  teardown); ``$ROS_DOMAIN_ID`` of the whole run is the run's own domain, for anything started
  without one.
* Tiers: a test that starts ROS nodes or uses rclpy/DDS is marked ``ros`` (setup.cfg), by its
  module's ``pytestmark`` or here: a test using a ROS fixture (:data:`ROS_FIXTURES`) or importing
  rclpy in its body. ``make test-fast`` (``-m "not ros and not acceptance"``) imports no rclpy.
"""

from __future__ import annotations

import inspect
import os
import re

import pytest
import ros_helpers
from ros_helpers import Rig

#: Fixtures that start ROS nodes: a test using one is marked ``ros``.
ROS_FIXTURES = frozenset({"rig"})
_IMPORTS_RCLPY = re.compile(r"^\s*(import|from)\s+rclpy\b", re.M)


def pytest_configure(config):
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(ros_helpers.session_domain_id())


def _imports_rclpy(fn, cache={}) -> bool:  # noqa: B006 - a cache per function object
    if fn not in cache:
        try:
            cache[fn] = bool(_IMPORTS_RCLPY.search(inspect.getsource(fn)))
        except (OSError, TypeError):
            cache[fn] = False
    return cache[fn]


@pytest.hookimpl(tryfirst=True)  # before -m deselects
def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("ros"):
            continue
        fn = getattr(item, "function", None)
        if ROS_FIXTURES.intersection(getattr(item, "fixturenames", ())) or (
            fn and _imports_rclpy(fn)
        ):
            item.add_marker(pytest.mark.ros)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item, nextitem):
    yield
    ros_helpers.release_test_domains()  # the test's processes are stopped: its domains are free


@pytest.fixture
def rig():
    """Node processes on a private ROS domain with a test-side listener node (ros_helpers.Rig)."""
    r = Rig()
    yield r
    r.close()


@pytest.fixture
def procs():
    """A list for the test's ros_helpers.Proc processes: killed (the process group) at teardown."""
    started = []
    yield started
    for p in started:
        p.kill()
