"""The Fast DDS profile and recorder QoS of lockstep runs (``wmr_bringup.dds_profile``)."""

import xml.etree.ElementTree as ElementTree

import yaml

from wmr_bringup import dds_profile

NS = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def test_profile_is_a_default_writer_profile_with_fast_heartbeats(tmp_path):
    env = dds_profile.lockstep_environ(tmp_path / 'params', {})
    path = env['FASTRTPS_DEFAULT_PROFILES_FILE']
    writer = ElementTree.parse(path).getroot().find('f:data_writer', NS)
    assert writer.get('is_default_profile') == 'true'
    period = writer.find('f:times/f:heartbeatPeriod', NS)
    assert (int(period.find('f:sec', NS).text), int(period.find('f:nanosec', NS).text)) == \
        (0, 20_000_000)
    blocking = writer.find('f:qos/f:reliability/f:max_blocking_time/f:sec', NS)
    assert int(blocking.text) == dds_profile.MAX_BLOCKING_S


def test_a_profiles_file_of_the_user_is_kept(tmp_path):
    for name in dds_profile.PROFILE_VARIABLES:
        assert dds_profile.lockstep_environ(tmp_path, {name: '/mine.xml'}) == {}
    assert not list(tmp_path.iterdir())


def test_recorder_overrides_name_each_robots_streams(tmp_path):
    path = dds_profile.recorder_overrides(tmp_path / 'q.yaml', ['', '/robot2'])
    data = yaml.safe_load(path.read_text())
    assert '/odom' in data and '/robot2/sim/ground_truth' in data and '/robot2/cmd_vel' in data
    assert len(data) == 2 * len(dds_profile.RECORDER_OVERRIDES)
    from rclpy.qos import HistoryPolicy, ReliabilityPolicy

    from wmr_bag.recorder import load_qos_overrides, profile_to_qos
    for profile in load_qos_overrides(str(path)).values():
        qos = profile_to_qos(profile)
        assert qos.history == HistoryPolicy.KEEP_ALL
        assert qos.reliability == ReliabilityPolicy.RELIABLE
