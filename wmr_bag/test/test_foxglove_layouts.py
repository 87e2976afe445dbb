"""The shipped Foxglove layouts: the perception one is the base one plus the LiDAR (issue 25).

``wmr_layout.json`` names only topics every run records (test/test_system_scenarios.py checks
it against a recorded bag); ``wmr_layout_perception.json`` is the same with the scan in the 3D
panel and a panel of ``wmr/perceived_obstacles``. Oracle for the names: the topics
``run_scenario.py`` records (``RUN_TOPICS`` of wmr_bringup/run_parameters.py, read as text: a
test of wmr_bag imports nothing above it) and the fields of the message types.
"""

import ast
import copy
import json
import pathlib
import re

from sensor_msgs.msg import LaserScan

from wmr_interfaces.msg import ObstacleArray

ROOT = pathlib.Path(__file__).resolve().parents[2]
FOXGLOVE = ROOT / 'bringup_scripts' / 'foxglove'
TYPES = {'/scan': LaserScan, '/wmr/perceived_obstacles': ObstacleArray}


def _recorded_topics():
    tree = ast.parse((ROOT / 'wmr_bringup' / 'wmr_bringup' / 'run_parameters.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == 'RUN_TOPICS' for t in node.targets):
            return {'/' + name for name in ast.literal_eval(node.value)}
    raise AssertionError('RUN_TOPICS not found in run_parameters.py')


def _panels(layout):
    """Every panel id the layout tree places."""
    found, stack = [], [layout['layout']]
    while stack:
        node = stack.pop()
        if isinstance(node, str):
            found.append(node)
        else:
            stack += [node['first'], node['second']]
    return sorted(found)


def test_the_perception_layout_is_the_base_one_plus_the_lidar():
    base = json.loads((FOXGLOVE / 'wmr_layout.json').read_text())
    lidar = json.loads((FOXGLOVE / 'wmr_layout_perception.json').read_text())
    assert '/scan' not in json.dumps(base)       # fig1 bags have no scan (system test)
    assert _panels(lidar) == sorted(lidar['configById'])
    assert _panels(base) == sorted(base['configById'])
    added = set(lidar['configById']) - set(base['configById'])
    assert added == {'RawMessages!wmr_perceived'}
    plane, base_plane = lidar['configById']['3D!wmr_plane'], base['configById']['3D!wmr_plane']
    assert set(plane['topics']) - set(base_plane['topics']) == {'/scan'}
    assert plane['topics']['/scan']['visible'] is True
    rest = copy.deepcopy(plane)
    del rest['topics']['/scan']
    rest['foxglovePanelTitle'] = base_plane['foxglovePanelTitle']
    assert rest == base_plane
    for panel in base['configById']:
        if panel != '3D!wmr_plane':
            assert lidar['configById'][panel] == base['configById'][panel]


def test_the_perception_layout_names_recorded_topics_and_existing_fields():
    lidar = json.loads((FOXGLOVE / 'wmr_layout_perception.json').read_text())
    recorded = _recorded_topics()
    assert {'/scan', '/wmr/perceived_obstacles', '/tf_static'} <= recorded
    for config in lidar['configById'].values():
        for topic in config.get('topics') or {}:
            assert topic in recorded, topic
        path = config.get('topicPath')
        if path:
            topic, field = re.match(r'^(/[^.]+)\.?(.*)$', path).groups()
            assert topic in recorded
            msg = TYPES[topic]()
            for part in [p for p in field.split('.') if p]:
                msg = getattr(msg, part)           # AttributeError: no such field
