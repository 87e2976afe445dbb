import importlib
import sys

# pytest's importlib mode registers the source directory wmr_etc_controller/ (which holds this
# test directory) as a namespace package of that name before the tests are imported; put the
# real (editable-installed) package in its place once, for every test module here.
if getattr(sys.modules.get('wmr_etc_controller'), '__file__', None) is None:
    sys.modules.pop('wmr_etc_controller', None)
    importlib.import_module('wmr_etc_controller')

from wmr_sim.testing import rclpy_context, ros_domain  # noqa: E402, F401
