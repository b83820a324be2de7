<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>slip_offline</name>
  <version>0.1.0</version>
  <description>Offline tools without ROS: the one-process closed loop and the learners that equal the fleet, oracle predictors, the exponential model's identification and the replay exporter.</description>
  <maintainer email="maintainers@slipfleet.org">slip-fleet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>slip_bringup</exec_depend>
  <exec_depend>slip_consensus</exec_depend>
  <exec_depend>slip_controller</exec_depend>
  <exec_depend>slip_domain</exec_depend>
  <exec_depend>slip_estimator</exec_depend>
  <exec_depend>slip_sim</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
