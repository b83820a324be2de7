<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>slip_recording</name>
  <version>0.1.0</version>
  <description>Recording and playback of fleet runs: the recorder node, the rosbag2 (MCAP) writer, recovery of a bag whose recorder died, the bag reader, play.</description>
  <maintainer email="maintainers@slipfleet.org">slip-fleet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>slip_common</exec_depend>
  <exec_depend>slip_msgs</exec_depend>
  <exec_depend>slip_view</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
