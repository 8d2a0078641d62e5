"""Fixtures for the integration tests: an isolated ROS domain per test, and the closed loop
of the three real nodes run once per controller (shared by the tests that read its bag)."""
from __future__ import annotations

import os

import pytest

from helpers import domain_id_for, with_fastdds_profiles

# The nodes a test builds in its own process use the same Fast DDS profiles as the spawned ones
# (set before rclpy loads Fast DDS).
with_fastdds_profiles(os.environ)


@pytest.fixture
def ros_domain(request) -> int:
    """A ROS_DOMAIN_ID of this test's own."""
    return domain_id_for(request.node.nodeid)
