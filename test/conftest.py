"""Shared pytest configuration for the exo_afoftsmc test suite."""
import os


def pytest_configure(config):
    # Keep DDS discovery on the loopback interface for every test and for every node a test
    # starts (subprocesses inherit os.environ). ROS_DOMAIN_ID is not set here: each test that
    # talks over DDS picks its own, so parallel runs stay apart.
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


# --- node/bag fixtures below ---

