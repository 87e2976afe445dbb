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
#: Environment variables naming a Fast DDS XML profiles file (the old and the new name).
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')

LOCKSTEP_PROFILE = f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written by run_scenario.py --lockstep (wmr_bringup.dds_profile): prompt repairs. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="wmr_lockstep_writer" is_default_profile="true">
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
