<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wmr_bag</name>
  <version>0.2.0</version>
  <description>
    rosbag2 MCAP bags without the ros2 CLI: writer, reader, recorder, player, recovery, summary and plot.
  </description>
  <maintainer email="wmr@example.com">WMR maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>wmr_common</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- The writer needs only mcap. summary, plot and the tests also need rosbags and
       matplotlib (optional: install them for bag.py plot / summary). mcap and rosbags come from
       PyPI: these keys are defined in rosdep/wmr.yaml. -->
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- Optional, from PyPI (requirements/): foxglove-sdk for the live view of bag.py record
       (option foxglove), websockets for its test. Without foxglove-sdk the option names the
       install command. -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>ament_mypy</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
