"""Shared fixtures for the cross-package and end-to-end tests.

- ``shared_data``: path of ``../shared/data`` (real third-party recordings).  Tests that need it fail
  with a clear message when it is missing (CI always has it; end users may not).
- ``ros_env``: environment for child processes that run real rclpy nodes over DDS: a private
  ``ROS_DOMAIN_ID`` per test and localhost-only discovery, so parallel runs never cross-talk.
- ``ros2run``: argv prefix that starts a node the way users do (``ros2 run`` or the project's runner).
"""
import os
import random
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / 'shared' / 'data'


@pytest.fixture(scope='session')
def shared_data():
    if not SHARED_DATA.is_dir():
        pytest.fail(f'real test data missing: {SHARED_DATA} (clone the project next to ../shared)')
    return SHARED_DATA


@pytest.fixture
def ros_env():
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 100))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)
    env['PYTHONUNBUFFERED'] = '1'
    return env


@pytest.fixture(scope='session')
def ros2run():
    return [str(ROOT / 'scripts' / 'ros2run')]
