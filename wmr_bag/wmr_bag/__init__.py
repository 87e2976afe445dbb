"""Record, inspect, replay, recover and plot rosbag2 MCAP bags without the ros2 CLI.

Modules without rclpy: :mod:`.msgdefs` (complete ``ros2msg`` definitions), :mod:`.qos`,
:mod:`.metadata` (metadata.yaml v9), :mod:`.writer` (:class:`BagWriter`), :mod:`.reader`
(:class:`BagReader`), :mod:`.recover`, :mod:`.summary` and :mod:`.plot`. With rclpy:
:mod:`.recorder` and :mod:`.player`. The command line is ``bringup_scripts/bag.py``.
"""

from wmr_bag.errors import (BagError, BagReadError, BagWriteError,
                            MessageDefinitionError)

__all__ = ['BagError', 'BagReadError', 'BagWriteError', 'MessageDefinitionError']
