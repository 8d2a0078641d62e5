"""Shared pytest configuration for the exo_afoftsmc test suite."""
import os


def pytest_configure(config):
    # Keep DDS discovery on the loopback interface for every test and for every node a test
    # starts (subprocesses inherit os.environ), whatever the user's shell says: nothing else
    # (the Makefile, exo_experiment without --isolated) limits it. Static peers would reach
    # other hosts, so they go too. ROS_DOMAIN_ID is not set here: each test that talks over DDS
    # picks its own, so parallel runs stay apart. A test that needs another range
    # (test_two_hosts.py) sets it in its processes' environment explicitly.
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)


# --- node/bag fixtures below ---

