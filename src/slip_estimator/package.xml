<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>slip_estimator</name>
  <version>0.1.0</version>
  <description>Robust IRLS slip estimation from wheel speeds in information form: per-patch and position-aware slip maps, distributed IRLS rounds, the update schedule; the estimator node.</description>
  <maintainer email="maintainers@slipfleet.org">slip-fleet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>slip_common</exec_depend>
  <exec_depend>slip_domain</exec_depend>
  <exec_depend>slip_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
