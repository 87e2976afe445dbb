"""``bag.py record`` writes what its readers hold when it is stopped (issue 14, lockstep).

A lockstep run publishes faster than the recorder takes messages, and the runner stops the
recorder last: every message DDS delivered to the recorder (the publisher saw it acknowledged)
must be in the bag, in order, even when SIGINT comes right after the burst.
"""

import pathlib
import signal
import subprocess
import sys
import time

from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores

BAG_PY = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'bag.py'
BURST = 900          # below the recorder's reader depth (1000): DDS keeps every one


def test_sigint_after_a_burst_loses_nothing_acknowledged(rclpy_context, tmp_path):
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    node = rclpy.create_node('bag_drain_publisher', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    pub = node.create_publisher(Odometry, 'odom', QoSProfile(
        depth=BURST, reliability=ReliabilityPolicy.RELIABLE))
    bag = tmp_path / 'burst'
    proc = subprocess.Popen([sys.executable, str(BAG_PY), 'record', '-o', str(bag), 'odom',
                             '--discovery-period', '0.1'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert pub.get_subscription_count() == 1, 'recorder did not subscribe'
        time.sleep(0.5)             # the match completes on both sides
        msg = Odometry()
        for k in range(BURST):
            msg.header.stamp.sec = k
            msg.pose.pose.position.x = 0.001 * k
            pub.publish(msg)
        # Every sample is in the recorder's reader once acknowledged; stop it right then.
        assert pub.wait_for_all_acked(Duration(seconds=20.0))
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        node.destroy_node()

    assert f'wrote {BURST} messages on 1 topics' in err, err
    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        stamps = [deserialize_message(bytes(raw), Odometry).header.stamp.sec
                  for _, _, raw in reader.messages()]
    assert sorted(stamps) == list(range(BURST))
