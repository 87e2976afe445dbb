"""Fast DDS settings of a lockstep run (``run_scenario.py --lockstep``): prompt repairs.

A reliable writer re-sends a sample that one of its readers lost (a transport queue that
overflowed while the reader's process was not scheduled) only when the reader asks for it,
which the reader does in answer to the writer's heartbeat. Fast DDS sends heartbeats every
3 s by default, but a lockstep run publishes as fast as its nodes go: the sim's KEEP_LAST
1000 odometry history turns over in about half a second, the controller's commands are
gone as soon, so the lost sample is no longer held when it is asked for. Reliable delivery
is in order, so the reader then also withholds every later sample of that writer until the
writer goes away: the separate recorder lost whole tails of ``odom``, ``cmd_vel`` and
``wmr/critic`` (issue 14). With heartbeats every :data:`HEARTBEAT_PERIOD_NS` the repair
comes while the sample is still held.

Backpressure. In lockstep the sim's and the controller's streams are KEEP_ALL and the
recorder reads them KEEP_ALL (:data:`RECORDER_OVERRIDES`): a writer holds every sample until
the recorder's reader has it, and the reader takes at most Fast DDS's default 5000 unread
samples, so a recorder that falls that far behind makes ``publish`` block, and the run waits
for it (up to :data:`MAX_BLOCKING_S`, then ``publish`` fails: a hung recorder is an error;
Fast DDS's default is 100 ms).

The profile is the default data-writer profile of every process of the run (Fast DDS reads
``FASTRTPS_DEFAULT_PROFILES_FILE``); the ROS QoS of each writer (history, depth,
reliability, durability) still comes from the node. A profile file the user set is kept.
No rclpy here.
"""

from __future__ import annotations

import os
import pathlib
from typing import Mapping

#: Heartbeat period of every writer of a lockstep run [ns] (Fast DDS default: 3 s).
HEARTBEAT_PERIOD_NS = 20_000_000
#: Longest a lockstep ``publish`` waits for room in a reader [s].
MAX_BLOCKING_S = 30
#: Subscription QoS of the lockstep streams in the recorder (``--qos-profile-overrides-path``).
RECORDER_OVERRIDES = {name: {'history': 'keep_all', 'reliability': 'reliable',
                             'durability': 'volatile'}
                      for name in ('odom', 'sim/ground_truth', 'tf', 'cmd_vel', 'wmr/events',
                                   'wmr/critic')}
#: Environment variables naming a Fast DDS XML profiles file (the old and the new name).
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')

LOCKSTEP_PROFILE = f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written for a lockstep run of run_scenario.py (wmr_bringup.dds_profile). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="wmr_lockstep_writer" is_default_profile="true">
    <qos>
      <reliability><max_blocking_time><sec>{MAX_BLOCKING_S}</sec></max_blocking_time></reliability>
    </qos>
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>{HEARTBEAT_PERIOD_NS}</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""


def lockstep_environ(directory: os.PathLike | str, env: Mapping[str, str]) -> dict[str, str]:
    """Write the lockstep profile into ``directory``; return the variables to set.

    Nothing is written and ``{}`` returned when ``env`` already names a profiles file.
    """
    if any(env.get(name) for name in PROFILE_VARIABLES):
        return {}
    path = pathlib.Path(directory) / 'fastdds_lockstep.xml'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(LOCKSTEP_PROFILE)
    return {PROFILE_VARIABLES[0]: str(path)}


def recorder_overrides(path: os.PathLike | str, namespaces: list[str]) -> pathlib.Path:
    """Write the recorder's QoS overrides of the lockstep streams of every namespace."""
    import yaml

    topics = {}
    for namespace in namespaces:
        base = '/' + namespace.strip('/') if namespace.strip('/') else ''
        topics.update({f'{base}/{name}': dict(profile)
                       for name, profile in RECORDER_OVERRIDES.items()})
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(topics, sort_keys=True))
    return path
