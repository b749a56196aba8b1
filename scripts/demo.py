#!/usr/bin/env python3
"""`make demo`: the main job on the built-in default data.

At this stage of the project the demo shows what exists and says what does not yet.  It grows with each
issue and never claims more than it runs.
"""
import os
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]


def say(msg):
    print(f'[demo] {msg}', flush=True)


def main():
    say('set-up done (venv + colcon build).')
    robot_bag = ROOT.parent / 'shared' / 'data' / 'robot-localization-bag' / 'test1.bag'
    if robot_bag.exists():
        say(f'bag info of a real third-party ROS 1 bag: {robot_bag}')
        rc = subprocess.call([str(ROOT / 'scripts' / 'ros2run'), 'graft_imu', 'relacc-bag', 'info',
                              str(robot_bag)])
        if rc != 0:
            return rc
    say('not yet available at this stage: base-bag maker, grafting, EKF, analyzer, full experiment.')
    return 0


if __name__ == '__main__':
    sys.exit(main())
