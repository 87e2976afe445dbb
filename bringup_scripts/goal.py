#!/usr/bin/env python3
"""Send a goal pose to a running stack, as RViz's "2D Goal Pose" or Foxglove's publish panel.

Usage (with the project's interpreter, .venv/bin/python)::

    goal.py X Y [YAW] [--ns /robot1] [--frame odom] [--topic goal_pose] [--timeout 10]

Publishes one ``geometry_msgs/PoseStamped`` on ``goal_pose`` (under ``--ns``, as a namespaced
planner subscribes it; RViz publishes the absolute ``/goal_pose``, see docs/nodes.md for the
remap), stamped now, in ``--frame``, and waits until every subscriber has acknowledged it.
It uses the environment's ``ROS_DOMAIN_ID`` (``run_scenario.py`` prints the domain of its
run) and discovery range.

Exit codes: 0 delivered; 1 no subscriber within ``--timeout`` (no planner on that topic in
this domain), or not acknowledged; 2 bad input (a non-finite coordinate, a bad namespace).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='goal.py', description=__doc__.splitlines()[0])
    parser.add_argument('x', type=float, help='goal x [m]')
    parser.add_argument('y', type=float, help='goal y [m]')
    parser.add_argument('yaw', type=float, nargs='?', default=0.0,
                        help='goal heading [rad] (default 0)')
    parser.add_argument('--ns', default='', help="the robot's namespace, e.g. /robot1")
    parser.add_argument('--frame', default='odom', help='frame of the goal (default odom)')
    parser.add_argument('--topic', default='goal_pose', help='topic (default goal_pose)')
    parser.add_argument('--timeout', type=float, default=10.0,
                        help='seconds to wait for a subscriber (default 10)')
    return parser


def _topic(ns: str, topic: str) -> str:
    if topic.startswith('/'):
        return topic
    ns = '/' + ns.strip('/') if ns.strip('/') else ''
    return f'{ns}/{topic}'


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    args = _parser().parse_args(argv)
    for name in ('x', 'y', 'yaw', 'timeout'):
        if not math.isfinite(getattr(args, name)):
            print(f'goal.py: {name} must be a finite number, got {getattr(args, name)!r}',
                  file=sys.stderr)
            return 2
    if any(c.isspace() for c in args.ns + args.topic + args.frame) or not args.frame:
        print('goal.py: --ns, --topic and --frame must be non-empty names without white '
              'space', file=sys.stderr)
        return 2
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    topic = _topic(args.ns, args.topic)
    rclpy.init(args=['goal', '--ros-args', '--disable-rosout-logs'])
    node = rclpy.create_node('goal_sender')
    try:
        pub = node.create_publisher(PoseStamped, topic, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE))
        deadline = time.monotonic() + args.timeout
        while pub.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                domain = os.environ.get('ROS_DOMAIN_ID', '0')
                print(f'goal.py: no subscriber on {topic} within {args.timeout:g} s '
                      f'(ROS_DOMAIN_ID={domain}): is a planner running there?',
                      file=sys.stderr)
                return 1
            time.sleep(0.05)
        msg = PoseStamped()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.header.frame_id = args.frame
        msg.pose.position.x, msg.pose.position.y = args.x, args.y
        msg.pose.orientation.z = math.sin(0.5 * args.yaw)
        msg.pose.orientation.w = math.cos(0.5 * args.yaw)
        pub.publish(msg)
        if not pub.wait_for_all_acked(Duration(seconds=5.0)):
            print(f'goal.py: the goal on {topic} was not acknowledged', file=sys.stderr)
            return 1
        print(f'goal.py: sent ({args.x:g}, {args.y:g}, {args.yaw:g} rad) in {args.frame} on '
              f'{topic} to {pub.get_subscription_count()} subscriber(s)')
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
