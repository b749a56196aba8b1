"""Publishes one latched /tf_static message (tf2's static broadcaster QoS) and stays until killed
or ``--timeout`` s: a /tf_static publisher on the graph whose transform is not the one asked for.

    python tests/helpers/tf_static_publisher.py PARENT CHILD [--timeout S]
"""
import argparse
import time

import rclpy
from geometry_msgs.msg import TransformStamped
from tf2_msgs.msg import TFMessage

from gnss_ins_ekf import contract, rosio


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('parent')
    ap.add_argument('child')
    ap.add_argument('--timeout', type=float, default=120.0)
    a = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node('tf_static_publisher')
    pub = node.create_publisher(TFMessage, contract.TF_STATIC, rosio.LATCHED_QOS)
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id = a.parent, a.child
    t.transform.translation.x, t.transform.rotation.w = 0.5, 1.0
    pub.publish(TFMessage(transforms=[t]))
    print('published', flush=True)
    end = time.monotonic() + a.timeout
    try:
        while time.monotonic() < end:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass


if __name__ == '__main__':
    main()
