<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wmr_bringup</name>
  <version>0.2.0</version>
  <description>
    The composition layer: the ROS-free closed loop (controller and simulator cores), the scenario runner library and the sweeps. Depends on every other WMR package; nothing depends on it.
  </description>
  <maintainer email="wmr@example.com">WMR maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>wmr_common</exec_depend>
  <exec_depend>wmr_bag</exec_depend>
  <exec_depend>wmr_planner</exec_depend>
  <exec_depend>wmr_safety</exec_depend>
  <exec_depend>wmr_perception</exec_depend>
  <exec_depend>wmr_etc_controller</exec_depend>
  <exec_depend>wmr_sim</exec_depend>
  <exec_depend>wmr_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- sweep.png of bringup_scripts/sweep.py -->
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>ament_mypy</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
