<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>slip_view</name>
  <version>0.1.0</version>
  <description>The fleet seen live in the Foxglove app: a viewer node that serves the fleet's topics (raw CDR) and the learned slip map, the robots and the ring's state over Foxglove's WebSocket protocol, and the Foxglove layout.</description>
  <maintainer email="maintainers@slipfleet.org">slip-fleet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>slip_common</exec_depend>
  <exec_depend>slip_domain</exec_depend>
  <exec_depend>slip_estimator</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
