"""Fixtures for the integration tests: an isolated ROS domain per test, and the closed loop
of the three real nodes run once per controller (shared by the tests that read its bag)."""
from __future__ import annotations

import pytest

from helpers import domain_id_for


@pytest.fixture
def ros_domain(request) -> int:
    """A ROS_DOMAIN_ID of this test's own."""
    return domain_id_for(request.node.nodeid)
