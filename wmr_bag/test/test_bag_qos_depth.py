"""The recorder's subscription depth: a floor of 1000 for reliable streams (issue 14)."""

from wmr_bag import qos


def _offered(reliability, depth=0, n=1):
    return [qos.default_profile(reliability=reliability, depth=depth) for _ in range(n)]


def test_reliable_streams_get_the_floor_best_effort_keeps_100():
    # Discovery reports the offered depth as 0: the floor decides.
    assert qos.recording_depth(_offered('reliable'), reliable=True) == 1000
    assert qos.recording_depth(_offered('best_effort'), reliable=False) == 100
    assert qos.recording_depth([], reliable=False) == 100
    # A larger offered depth is kept.
    assert qos.recording_depth(_offered('reliable', 5000), reliable=True) == 5000
    assert qos.recording_depth(_offered('best_effort', 300), reliable=False) == 300


def test_subscription_qos_uses_the_depth_rule():
    from rclpy.qos import ReliabilityPolicy

    from wmr_bag.recorder import subscription_qos

    reliable = subscription_qos(_offered('reliable', n=2))
    assert reliable.reliability == ReliabilityPolicy.RELIABLE and reliable.depth == 1000
    mixed = subscription_qos(_offered('reliable') + _offered('best_effort'))
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT and mixed.depth == 100
    assert subscription_qos(_offered('reliable'), depth=7).depth == 7
