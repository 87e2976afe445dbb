"""Record, inspect, replay, recover and plot rosbag2 MCAP bags without the ros2 CLI.

Modules without rclpy: :mod:`.msgdefs` (complete ``ros2msg`` definitions), :mod:`.qos`,
:mod:`.metadata` (metadata.yaml v9), :mod:`.writer` (:class:`BagWriter`; it needs only mcap
and PyYAML, with :mod:`.cdrlen` for exact payload lengths), :mod:`.reader`
(:class:`BagReader`, with the rosbags decoder :mod:`.cdr`), :mod:`.recover`, :mod:`.summary`,
:mod:`.plot` (matplotlib) and :mod:`.live` (the Foxglove live view, optional foxglove-sdk).
With rclpy: :mod:`.recorder` and :mod:`.player`. The command line is
``bringup_scripts/bag.py``.
"""

from wmr_bag.errors import (BagError, BagReadError, BagWriteError,
                            MessageDefinitionError)

__all__ = ['BagError', 'BagReadError', 'BagWriteError', 'MessageDefinitionError']
