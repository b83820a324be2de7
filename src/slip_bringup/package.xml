<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>slip_bringup</name>
  <version>0.1.0</version>
  <description>Bringup of the slip fleet: the fleet configuration, its schema and shipped presets, the orchestrator (one process per node, one part per host), the monitor and the in-process fleet.</description>
  <maintainer email="maintainers@slipfleet.org">slip-fleet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>slip_common</exec_depend>
  <exec_depend>slip_consensus</exec_depend>
  <exec_depend>slip_controller</exec_depend>
  <exec_depend>slip_domain</exec_depend>
  <exec_depend>slip_estimator</exec_depend>
  <exec_depend>slip_msgs</exec_depend>
  <exec_depend>slip_recording</exec_depend>
  <exec_depend>slip_sim</exec_depend>
  <exec_depend>slip_view</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
