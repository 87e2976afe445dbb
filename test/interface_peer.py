"""A talker or a listener of wmr_interfaces/TriggerEvent, as a separate process.

    python test/interface_peer.py talk COUNT [WAIT]  publish COUNT events (index 0..COUNT-1) at
                                                    10 Hz, waiting up to WAIT s (default 20)
                                                    for a subscriber first
    python test/interface_peer.py listen COUNT  print each received index; exit 0 after COUNT

Used by test_two_process.py to check that two processes discover each other over DDS.
"""

import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException

from wmr_interfaces.msg import TriggerEvent

TOPIC = 'wmr_test/events'


def talk(node, count, wait):
    pub = node.create_publisher(TriggerEvent, TOPIC, 10)
    deadline = time.monotonic() + wait
    while pub.get_subscription_count() == 0:
        if time.monotonic() > deadline:
            print(f'talker: no subscriber within {wait} s', file=sys.stderr)
            return 1
        rclpy.spin_once(node, timeout_sec=0.05)
    for k in range(count):
        msg = TriggerEvent(index=k, time=0.1 * k, reason='trigger', v=0.5, omega=-0.1 * k)
        msg.tracking_error = [0.01 * k, -0.02, 0.003]
        pub.publish(msg)
        time.sleep(0.1)
    # Exit once the listener has every event (acknowledged), not after a fixed delay.
    from rclpy.duration import Duration
    return 0 if pub.wait_for_all_acked(Duration(seconds=30.0)) else 1


def listen(node, count):
    seen = []

    def on_event(msg):
        seen.append(msg.index)
        print(f'{msg.index} {msg.reason} {msg.v:.3f} {msg.omega:.3f} '
              f'{msg.tracking_error[0]:.3f}', flush=True)

    node.create_subscription(TriggerEvent, TOPIC, on_event, 10)
    deadline = time.monotonic() + 30.0
    while len(seen) < count and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    return 0 if len(seen) >= count else 1


def main():
    role, count = sys.argv[1], int(sys.argv[2])
    wait = float(sys.argv[3]) if len(sys.argv) > 3 else 20.0
    rclpy.init()
    node = rclpy.create_node(f'wmr_test_{role}')
    try:
        return talk(node, count, wait) if role == 'talk' else listen(node, count)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
